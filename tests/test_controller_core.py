"""The 20 Hz controller core on a kinematic arm (joint targets reached each tick, a gripper
whose fingers stop on an object of a given width): phases, events, re-targeting, failures."""
import numpy as np
import pytest

from dsp_primitives.controller import Controller, ControllerConfig, LinearDS, ObjectObs, Status
from dsp_primitives.kinematics import HOME_Q, PandaKinematics
from dsp_primitives.library import (BLOCK_GRASPS, BLOCK_HEIGHT, CUP_GRASP, HANDLE_GRASP,
                                    PREGRASP, STYLE_ROTATION, all_ds_names, places_from_layout,
                                    primitive_spec, yaw_rotation)
from sil_common import contract

DT = 1.0 / contract.CONTROL_HZ
REACH_TOL = primitive_spec("H").phases[0].tol + 1e-3    # the pre-grasp convergence radius


class KinematicArm:
    """Joint targets are reached within one tick; fingers move at 0.1 m/s and stop at
    ``object_width`` when something is between them. ``carry(name, pos)`` makes that object
    follow the hand while the fingers hold it (what perception would then report)."""

    def __init__(self, q7=HOME_Q, width=0.08):
        self.q = np.concatenate([q7, [width / 2, width / 2]])
        self.cmd_width = width
        self.object_width = 0.0
        self.objects = {}
        self.kin = PandaKinematics()

    def held(self):
        w = self.q[7] + self.q[8]
        return self.object_width > 0 and self.cmd_width < w <= self.object_width + 1e-9

    def apply(self, out):
        tool_before = self.kin.fk(self.q)[0]
        if out.q_target is not None:
            self.q[:7] = out.q_target
        if self.held():
            for name in self.objects:
                self.objects[name] = self.objects[name] + self.kin.fk(self.q)[0] - tool_before
        if out.gripper is not None:
            self.cmd_width = out.gripper
        w = self.q[7] + self.q[8]
        stop = max(self.cmd_width, self.object_width if self.cmd_width < w else 0.0)
        w = w + np.clip(stop - w, -0.1 * DT, 0.1 * DT)
        self.q[7:] = w / 2

    def seen(self, t):
        return {name: obs(pos, t) for name, pos in self.objects.items()}


@pytest.fixture(scope="module")
def kin():
    return PandaKinematics()


@pytest.fixture
def ctrl(kin):
    prims = {name: LinearDS() for name in all_ds_names()}
    return Controller(prims, places_from_layout(), kinematics=kin)


def obs(pos, t):
    return ObjectObs(np.asarray(pos, float), np.array([0, 0, 0, 1.0]), t, True)


def run(ctrl, arm, objects_at, t0=0.0, max_s=20.0, on_tick=None):
    """Tick until the primitive ends; returns (final output, list of outputs)."""
    outs, t = [], t0
    while t < t0 + max_s:
        out = ctrl.step(t, arm.q.copy(), objects_at(t), joint_stamp=t)
        outs.append(out)
        arm.apply(out)
        if on_tick:
            on_tick(t, arm, out)
        if out.status not in (Status.RUNNING, Status.HOLD):
            return out, outs
        t += DT
    raise AssertionError(f"primitive still {out.status} after {max_s} s ({out.phase})")


def test_every_symbol_has_a_primitive_and_known_events():
    for table in (contract.MANIP_TABLE, contract.BLOCK_TABLE):
        for sym in table.symbols + ("#",):
            spec = primitive_spec(sym, table.name)
            for ph in spec.phases:
                assert ph.on_end in (None, "open", "close")
    assert primitive_spec("_").phases == ()
    assert primitive_spec("B", "blocks").meaning == "move blue"
    with pytest.raises(ValueError, match="no primitive"):
        primitive_spec("Z")


def test_approach_converges_to_pregrasp_pose(ctrl, kin):
    arm = KinematicArm()
    ball = np.array([0.42, 0.0, 0.021])
    ctrl.start("H")
    out, outs = run(ctrl, arm, lambda t: {"ball": obs(ball, t)})
    assert out.status is Status.DONE
    pos, R = kin.fk(arm.q)
    R_goal = STYLE_ROTATION["top"]
    assert np.linalg.norm(pos - (ball + [0, 0, PREGRASP])) < REACH_TOL    # above the grasp
    assert np.degrees(np.linalg.norm(ctrl.orientation_error(R, R_goal))) < 6
    assert outs[0].gripper == pytest.approx(0.08)                          # opened at start
    # every command within the joint velocity limits and the joint limits
    qs = np.array([o.q_target for o in outs if o.q_target is not None])
    assert np.all(np.abs(np.diff(qs, axis=0)) <= kin.velocity_limits * DT + 1e-9)
    assert all(kin.within_limits(q) for q in qs)


def test_cup_inside_the_cabinet_is_reached(ctrl, kin):
    arm = KinematicArm()
    cup = places_from_layout()["place_cup_inside"][0]
    ctrl.start("G")
    out, _ = run(ctrl, arm, lambda t: {"cup": obs(cup, t)})
    assert out.status is Status.DONE
    pos, R = kin.fk(arm.q)
    assert np.linalg.norm(pos - (cup + CUP_GRASP + [0, 0, PREGRASP])) < REACH_TOL
    assert np.linalg.norm(ctrl.orientation_error(R, STYLE_ROTATION["top"])) < 0.1


def test_block_grasp_turns_with_the_block(ctrl, kin):
    bctrl = Controller(ctrl.primitives, places_from_layout(), table="blocks", kinematics=kin)
    arm = KinematicArm()
    yaw = 0.6
    block = np.array([0.45, -0.1, 0.0175])
    quat = np.array([0, 0, np.sin(yaw / 2), np.cos(yaw / 2)])
    bctrl.start("G")                                         # green: fingers along its x
    arm.object_width = 0.03

    def seen(t):
        return {"block_green": ObjectObs(block, quat, t, True)}
    t = 0.0
    while bctrl.phase == "reach":
        arm.apply(bctrl.step(t, arm.q.copy(), seen(t)))
        t += DT
        assert t < 10
    pos, R = kin.fk(arm.q)
    grasp, finger_yaw = BLOCK_GRASPS["green"]
    g = block + yaw_rotation(yaw) @ np.array(grasp)
    assert np.linalg.norm(pos - (g + [0, 0, PREGRASP])) < REACH_TOL
    fingers = R[:, 1]
    axis = yaw_rotation(yaw + finger_yaw)[:, 1]     # yaw 0: along y; green: along its x
    assert abs(abs(fingers @ axis) - 1) < 0.02


def test_moved_object_moves_the_attractor_without_replanning(ctrl, kin):
    arm = KinematicArm()
    a, b = np.array([0.40, -0.15, 0.021]), np.array([0.45, 0.12, 0.021])
    back = PREGRASP * STYLE_ROTATION["top"][:, 2]
    ctrl.start("H")
    out, outs = run(ctrl, arm, lambda t: {"ball": obs(a if t < 1.0 else b, t)})
    assert out.status is Status.DONE
    assert np.linalg.norm(kin.fk(arm.q)[0] - (b - back)) < REACH_TOL
    assert any(np.allclose(o.goal_pos, a - back) for o in outs)


def test_pick_and_place_fires_gripper_events_in_order(ctrl, kin):
    arm = KinematicArm()
    arm.objects["ball"] = np.array([0.42, -0.05, 0.021])
    ctrl.start("H")
    run(ctrl, arm, arm.seen)
    arm.object_width = 0.042                  # the ball sits between the fingers
    ctrl.start("B")
    out, outs = run(ctrl, arm, arm.seen, t0=10.0, max_s=40.0)
    assert out.status is Status.DONE, out.message
    events = [o.gripper for o in outs if o.gripper is not None]
    assert events == [0.0, 0.08]              # close at the grasp, open at the place
    phases = [o.phase for o in outs]
    assert [p for i, p in enumerate(phases) if i == 0 or p != phases[i - 1]] == \
        ["grasp", "lift", "carry", "lower", "retreat"]
    assert ctrl.holding is None
    assert np.linalg.norm(arm.objects["ball"] - places_from_layout()["place_ball_front"][0]) < 0.015


def test_grasp_on_nothing_is_missed(ctrl):
    arm = KinematicArm()
    ball = np.array([0.42, -0.05, 0.021])
    ctrl.start("B")                           # object_width 0: the fingers close fully
    out, _ = run(ctrl, arm, lambda t: {"ball": obs(ball, t)})
    assert out.status is Status.FAILED_GRASP_MISSED
    assert out.q_target is None


def test_grasp_lost_while_carrying(ctrl):
    arm = KinematicArm()
    arm.objects["ball"] = np.array([0.42, -0.05, 0.021])
    arm.object_width = 0.042

    def drop(t, arm, out):
        if out.phase == "carry":
            arm.object_width = 0.0            # it slipped out: the fingers close

    ctrl.start("B")
    out, _ = run(ctrl, arm, arm.seen, on_tick=drop)
    assert out.status is Status.FAILED_GRASP_LOST, out.message


def test_held_object_seen_away_from_hand_is_lost(ctrl):
    arm = KinematicArm()
    ball = np.array([0.42, -0.05, 0.021])
    arm.object_width = 0.042
    ctrl.start("C")
    # perception sees the ball stay on the table while the hand lifts and carries
    out, _ = run(ctrl, arm, lambda t: {"ball": obs(ball, t),
                                       "cup": obs([0.42, 0.1, 0.0], t)})
    assert out.status is Status.FAILED_GRASP_LOST and "where the hand holds it" in out.message


def test_nan_and_stale_inputs_hold_then_fail(ctrl):
    arm = KinematicArm()
    ball = np.array([0.42, 0.0, 0.021])
    ctrl.start("H")
    for i in range(5):
        ctrl.step(i * DT, arm.q, {"ball": obs(ball, i * DT)}, joint_stamp=i * DT)
    q = arm.q.copy()
    q[2] = np.nan
    out = ctrl.step(0.3, q, {"ball": obs(ball, 0.3)}, joint_stamp=0.3)
    assert out.status is Status.HOLD and out.q_target is None and "joint" in out.message
    out = ctrl.step(0.35, arm.q, {"ball": obs(ball, 0.35)}, joint_stamp=0.0)   # stale
    assert out.status is Status.HOLD and out.q_target is None and "old" in out.message
    out = ctrl.step(0.4, arm.q, {"ball": obs(ball, 0.4)}, joint_stamp=0.4)
    assert out.status is Status.RUNNING and out.q_target is not None        # recovers
    # a NaN object pose is ignored; the last good sighting is used while it is recent
    nan_ball = ObjectObs(np.full(3, np.nan), np.zeros(4), 0.45, True)
    out = ctrl.step(0.45, arm.q, {"ball": nan_ball}, joint_stamp=0.45)
    assert out.status is Status.RUNNING and np.all(np.isfinite(out.q_target))
    t = 0.5
    while out.status is not Status.FAILED_BAD_INPUT:   # then bad for too long -> failed
        out = ctrl.step(t, q, {}, joint_stamp=t)
        assert out.q_target is None
        t += DT
        assert t < 4.0
    assert ctrl.step(t, arm.q, {"ball": obs(ball, t)}).status is Status.FAILED_BAD_INPUT


def test_object_never_seen_holds(ctrl):
    arm = KinematicArm()
    ctrl.start("G")
    out = ctrl.step(0.0, arm.q, {"ball": obs([0.4, 0, 0.02], 0.0)})
    assert out.status is Status.HOLD and "cup" in out.message and out.q_target is None
    old = ObjectObs(np.array([0.4, 0.0, 0.0]), np.zeros(4), -10.0, True)
    assert ctrl.step(0.05, arm.q, {"cup": old}).status is Status.HOLD       # too old


def test_unreachable_target_fails_without_progress_and_stays_in_limits(ctrl, kin):
    arm = KinematicArm()
    far = np.array([1.6, 0.0, 0.3])
    ctrl.start("G")
    out, outs = run(ctrl, arm, lambda t: {"cup": obs(far, t)}, max_s=30.0)
    assert out.status is Status.FAILED_NO_PROGRESS
    qs = np.array([o.q_target for o in outs if o.q_target is not None])
    assert np.all(np.abs(np.diff(qs, axis=0)) <= kin.velocity_limits * DT + 1e-9)
    assert all(kin.within_limits(q) for q in qs)


def test_terminal_symbol_goes_home(ctrl, kin):
    arm = KinematicArm(q7=np.array(HOME_Q) + [0.4, 0.3, -0.2, 0.3, 0.2, -0.3, 0.4], width=0.0)
    ctrl.start("#")
    out, outs = run(ctrl, arm, lambda t: {})
    assert out.status is Status.DONE
    assert outs[0].gripper == pytest.approx(0.08)
    home_pos, home_R = kin.fk(np.array(HOME_Q))
    pos, R = kin.fk(arm.q)
    assert np.linalg.norm(pos - home_pos) < 0.01


def test_no_action_is_done_at_once(ctrl):
    ctrl.start("_")
    assert ctrl.step(0.0, KinematicArm().q).status is Status.DONE


def test_missing_primitive_and_place_are_clear_errors(kin):
    with pytest.raises(ValueError, match="not loaded"):
        Controller({}, places_from_layout(), kinematics=kin).start("#")
    prims = {name: LinearDS() for name in all_ds_names()}
    with pytest.raises(ValueError, match="place_cup_front"):
        Controller(prims, {}, kinematics=kin).start("A")
    with pytest.raises(ValueError, match="lack velocity"):
        Controller({"home": object()}, {}, kinematics=kin)


@pytest.mark.parametrize("field,value", [("pos_tol", 0.0), ("rate_hz", -20.0),
                                         ("min_grasp_width", 0.5), ("home_q", (0.0,) * 3),
                                         ("max_hold_s", float("nan")), ("final_radius", -0.1),
                                         ("final_gain", 0.0), ("final_lateral_gain", -1.0),
                                         ("wrist_margin", 0.0)])
def test_config_validation_names_field(field, value):
    with pytest.raises(ValueError, match=field):
        ControllerConfig(**{field: value})


def test_library_geometry_matches_the_world_layout():
    from sim_bridge import assets
    assert CUP_GRASP[2] == pytest.approx(assets.CUP_HEIGHT - 0.02)      # 2 cm below the rim
    assert HANDLE_GRASP[0] == pytest.approx(assets.HANDLE_GRASP_X - 0.5 * sum(assets.HANDLE_X))
    for colour, shape in assets.BLOCK_SHAPES.items():
        grasp, yaw = BLOCK_GRASPS[colour]
        assert np.allclose(grasp[:2], shape.grasp_offset(), atol=1e-9), colour
        assert yaw == pytest.approx(0.0 if shape.grasp_axis == "y" else np.pi / 2), colour


def test_clock_reset_forgets_sightings_from_the_future(ctrl, kin):
    arm = KinematicArm()
    old, new = np.array([0.40, -0.2, 0.021]), np.array([0.45, 0.1, 0.021])
    ctrl.start("H")
    ctrl.step(50.0, arm.q, {"ball": obs(old, 50.0)})        # an episode that ended at t = 50 s
    ctrl.start("H")                                          # the world was reset: t = 0 again
    out = ctrl.step(0.0, arm.q, {"ball": obs(new, 0.0)})
    assert np.allclose(out.goal_pos[:2], new[:2])
    ctrl.reset()
    ctrl.start("H")
    assert ctrl.step(0.05, arm.q, {}).status is Status.HOLD  # reset() forgot the ball


class WildDS:
    """A broken model: jumps 1 m per step, or returns NaN."""

    def __init__(self, nan=False):
        self.nan = nan

    def velocity(self, x):
        return np.full(3, np.nan) if self.nan else -20.0 * np.asarray(x)

    def step(self, x, dt):
        return np.full(3, np.nan) if self.nan else np.asarray(x) + np.array([1.0, 0.0, 0.0])


def test_a_wild_model_is_capped_and_a_nan_model_fails_cleanly(kin):
    cfg = ControllerConfig()
    arm = KinematicArm()
    ctrl = Controller({n: WildDS() for n in all_ds_names()}, places_from_layout(), cfg,
                      kinematics=kin)
    ctrl.start("H")
    for i in range(10):
        p0 = kin.fk(arm.q)[0]
        out = ctrl.step(i * DT, arm.q.copy(), {"ball": obs([0.45, 0, 0.021], i * DT)})
        arm.apply(out)
        assert np.linalg.norm(kin.fk(arm.q)[0] - p0) <= cfg.max_tool_speed * DT + 1e-3
    ctrl = Controller({n: WildDS(nan=True) for n in all_ds_names()}, places_from_layout(),
                      kinematics=kin)
    ctrl.start("H")
    out = ctrl.step(0.0, arm.q, {"ball": obs([0.45, 0, 0.021], 0.0)})
    assert out.status is Status.FAILED_BAD_INPUT and out.q_target is None
    assert "approach_ball" in out.message


def test_ds_state_is_zero_at_the_attractor_and_turns_with_the_frame():
    ph = primitive_spec("G", "blocks").phases[0]             # reach, yaw frame, pre-grasp
    R_f = ph.frame_rotation([0, 0, np.sin(0.4), np.cos(0.4)])  # yaw 0.8
    assert np.allclose(R_f, yaw_rotation(0.8))
    goal_R = ph.goal_rotation(R_f)
    target = np.array([0.5, -0.1, 0.0175])
    goal = target + R_f @ ph.attractor(goal_R, R_f)
    assert np.allclose(ph.ds_state(goal, target, R_f, goal_R), 0.0)
    assert np.allclose(goal[2] - target[2], BLOCK_GRASPS["green"][0][2] + PREGRASP)
    step = np.array([0.01, 0.0, 0.0])                          # base-frame motion of the tool
    assert np.allclose(ph.ds_state(goal + step, target, R_f, goal_R), R_f.T @ step)


def test_place_spot_avoids_objects_on_the_table(ctrl):
    arm = KinematicArm()
    spots = places_from_layout()["place_ball_front"]
    arm.objects["ball"] = np.array([0.42, -0.25, 0.021])
    arm.object_width = 0.042
    cup = spots[0] * [1, 1, 0]                   # the cup stands on the preferred spot
    ctrl.start("B")
    out, outs = run(ctrl, arm, lambda t: {**arm.seen(t), "cup": obs(cup, t)})
    assert out.status is Status.DONE, out.message
    assert np.linalg.norm((arm.objects["ball"] - cup)[:2]) >= ctrl.config.place_clearance - 0.02
    assert np.min(np.linalg.norm(spots - arm.objects["ball"], axis=1)) < 0.015   # on a spot


def test_cup_held_at_its_rim_is_not_lost_while_carried(ctrl):
    arm = KinematicArm()
    arm.objects["cup"] = np.array([0.42, -0.2, 0.0])         # its frame: the bottom centre
    arm.object_width = 0.066
    ctrl.start("G")
    run(ctrl, arm, arm.seen)
    ctrl.start("A")
    out, outs = run(ctrl, arm, arm.seen, t0=10.0, max_s=40.0)
    assert out.status is Status.DONE, out.message
    assert "lower" in [o.phase for o in outs]


def test_reaching_into_the_cabinet_enters_through_the_opening(kin):
    prims = {name: LinearDS() for name in all_ds_names()}
    front = 0.56
    ctrl = Controller(prims, places_from_layout(), ControllerConfig(cabinet_front_x=front),
                      kinematics=kin)
    inside, outside = np.array([0.68, -0.1, 0.0]), np.array([0.42, 0.1, 0.0])
    for cup, entered in ((inside, True), (outside, False)):
        arm = KinematicArm()
        ctrl.reset()
        ctrl.start("G")
        out, outs = run(ctrl, arm, lambda t: {"cup": obs(cup, t)})
        assert out.status is Status.DONE
        assert ("enter" in [o.phase for o in outs]) is entered
    # inside: the hand was level with the cup in front of the opening before going in
    ctrl.reset()
    arm = KinematicArm()
    ctrl.start("G")
    xs = []
    run(ctrl, arm, lambda t: {"cup": obs(inside, t)},
        on_tick=lambda t, a, o: xs.append((o.phase, kin.fk(a.q)[0])))
    last_enter = [p for ph, p in xs if ph == "enter"][-1]
    assert last_enter[0] < front - 0.1 and abs(last_enter[1] - inside[1]) < 0.04


LAG = 0.3


def test_held_object_seen_late_is_compared_with_the_tool_then(ctrl):
    """Perception lags the arm (camera period + processing); while the ball is carried fast, its
    0.3 s old pose is far from the tool now but right where the tool was at that stamp."""
    arm = KinematicArm()
    arm.objects["ball"] = np.array([0.42, -0.05, 0.021])     # KinematicArm carries these
    cup = obs([0.42, 0.25, 0.0], 0.0)
    arm.object_width = 0.042
    history = []

    def late(t):
        history.append((t, arm.objects["ball"].copy()))
        t_seen, ball = next((ts, b) for ts, b in history if ts >= t - LAG)
        return {"ball": obs(ball, t_seen), "cup": cup._replace(stamp=t)}

    ctrl.start("H")
    run(ctrl, arm, late)
    ctrl.start("C")
    out, _ = run(ctrl, arm, late, t0=10.0, max_s=40.0)
    assert out.status is Status.DONE, out.message


class CrawlDS:
    """x_dot = -c |x|^2 x: stable, but crawls in its last centimetres (a slow learned tail)."""

    def velocity(self, x):
        return -30.0 * float(x @ x) * np.asarray(x, float)

    def step(self, x, dt):
        return np.asarray(x, float) + dt * self.velocity(x)


@pytest.mark.parametrize("final_radius", [0.0, 0.15])
def test_final_linear_phase_finishes_a_slow_tail(kin, final_radius):
    cfg = ControllerConfig(final_radius=final_radius)
    ctrl = Controller({n: CrawlDS() for n in all_ds_names()}, places_from_layout(), cfg,
                      kinematics=kin)
    ball = np.array([0.42, 0.0, 0.021])
    ctrl.start("H")
    out, outs = run(ctrl, KinematicArm(), lambda t: {"ball": obs(ball, t)}, max_s=25.0)
    if final_radius == 0:       # the switch off: the crawl trips the no-progress rule
        assert out.status is Status.FAILED_NO_PROGRESS
        return
    assert out.status is Status.DONE and len(outs) < 3 * contract.CONTROL_HZ
    # Inside the radius the error decays as the linear DS's: never grows once switched.
    errs = np.array([o.error for o in outs if o.q_target is not None])
    inside = errs[np.argmax(errs <= final_radius):]
    assert np.all(np.diff(inside) <= 1e-3)


def test_per_axis_linear_ds_shrinks_every_coordinate():
    lin = LinearDS((7.5, 7.5, 2.5), vmax=0.5)
    x = np.random.default_rng(0).uniform(-0.3, 0.3, (200, 3))
    for xi in x:
        y = lin.step(xi, DT)
        assert np.all(np.abs(y) <= np.abs(xi) + 1e-15) and np.linalg.norm(y - xi) <= 0.5 * DT + 1e-12
    # horizontal first: from (2.5 cm, 0, 6 cm) the offset is all but gone two thirds of the way down
    x = np.array([0.025, 0.0, 0.06])
    while x[2] > 0.02:
        x = lin.step(x, DT)
    assert abs(x[0]) < 0.004
    with pytest.raises(ValueError, match="gains"):
        LinearDS((1.0, -1.0, 1.0))


def test_grasp_variant_keeps_the_wrist_in_range(ctrl, kin):
    """With joint 7 near its upper limit, the nearer of the two symmetric grasps would need it
    beyond the limit: the controller takes the other one and the reach converges."""
    bctrl = Controller(ctrl.primitives, places_from_layout(), table="blocks", kinematics=kin)
    q = np.array(HOME_Q)
    q[6] = 2.6
    _, R0 = kin.fk(q)
    block = np.array([0.45, 0.0, 0.0175])
    from pinocchio import log3
    yaws = np.linspace(-np.pi / 2, np.pi / 2, 181)   # pink: finger yaw 0
    turn = np.array([log3(R0.T @ yaw_rotation(y) @ STYLE_ROTATION["top"])[2] for y in yaws])
    nearer = (turn + np.pi / 2) % np.pi - np.pi / 2    # the variant turned by pi is the nearer
    yaw = yaws[int(np.argmin(np.abs(nearer - 1.45)))]  # it would turn the wrist +1.45 rad
    quat = np.array([0, 0, np.sin(yaw / 2), np.cos(yaw / 2)])
    arm = KinematicArm(q7=q)
    bctrl.start("P")
    t = 0.0
    while bctrl.phase == "reach":
        out = bctrl.step(t, arm.q.copy(), {"block_pink": ObjectObs(block, quat, t, True)})
        assert out.status is Status.RUNNING, out.message
        arm.apply(out)
        assert arm.q[6] <= kin.upper[6] - ControllerConfig().ik.limit_margin + 1e-9
        t += DT
        assert t < 10
    assert arm.q[6] < 1.6          # it turned the other way, by about pi - 1.45 (the nearer
    # variant stalls this reach: joint 7 saturates and the other joints cannot make up the turn)


def test_settle_tol_is_validated():
    from dsp_primitives.library import Phase
    with pytest.raises(ValueError, match="settle_tol"):
        Phase("lower", "lower", "cup", tol=0.02, settle_tol=0.01)
    assert primitive_spec("A").phases[3].settle_tol == 0.025     # lower: set down on contact


class FloorArm(KinematicArm):
    """A lowered ball stops on a support 2 cm above the place: joint targets that would take
    the tool lower are not reached (the arm stays where it was)."""

    floor = places_from_layout()["place_ball_front"][0][2] + 0.02

    def apply(self, out):
        if out.q_target is not None and out.phase == "lower" and \
                self.kin.fk(np.concatenate([out.q_target, self.q[7:]]))[0][2] < self.floor:
            out.q_target = self.q[:7].copy()
        super().apply(out)


def _reach_ball_then_start_B(ctrl, arm):
    """Ball on the floor, reached (H); B started: the set-up of the release tests below."""
    arm.objects["ball"] = np.array([0.42, -0.05, 0.021])
    ctrl.start("H")
    run(ctrl, arm, arm.seen)
    arm.object_width = 0.042
    ctrl.start("B")


@pytest.mark.parametrize("settle_tol", [None, 0.025])
def test_a_lowered_object_blocked_by_its_support_is_released_there(kin, settle_tol):
    import dataclasses
    ctrl = Controller({n: LinearDS() for n in all_ds_names()}, places_from_layout(), kinematics=kin)
    spec = primitive_spec("B")
    phases = tuple(dataclasses.replace(p, settle_tol=settle_tol) if p.name == "lower" else p
                   for p in spec.phases)
    arm = FloorArm()
    _reach_ball_then_start_B(ctrl, arm)
    ctrl._phases = [type(ctrl._phases[0])(p) for p in phases]   # B with this lower phase
    out, outs = run(ctrl, arm, arm.seen, t0=10.0, max_s=40.0)
    if settle_tol is None:                             # without it the stall is a failure
        assert out.status is Status.FAILED_NO_PROGRESS and out.phase == "lower"
        return
    assert out.status is Status.DONE, out.message
    assert [o.gripper for o in outs if o.gripper is not None] == [0.0, 0.08]


class TiltingFloorArm(FloorArm):
    """As FloorArm, and the support's contact turns the blocked hand by ``tilt`` rad (joint 7),
    as a cup set down on its place tilted the hand in the world."""

    def __init__(self, tilt):
        super().__init__()
        self.tilt, self.tilted = tilt, False

    def apply(self, out):
        blocked = out.q_target is not None and out.phase == "lower" and \
            self.kin.fk(np.concatenate([out.q_target, self.q[7:]]))[0][2] < self.floor
        super().apply(out)
        if blocked and not self.tilted:
            self.q[6] += self.tilt
            self.tilted = True


@pytest.mark.parametrize("tilt, settle_rot_tol, done", [(0.15, 0.25, True), (0.15, 0.1, False),
                                                        (0.35, 0.25, False)])
def test_a_lowered_object_blocked_and_tilted_is_released_within_settle_rot_tol(kin, tilt, settle_rot_tol, done):
    ctrl = Controller({n: LinearDS() for n in all_ds_names()}, places_from_layout(),
                      ControllerConfig(settle_rot_tol=settle_rot_tol), kinematics=kin)
    arm = TiltingFloorArm(tilt)
    _reach_ball_then_start_B(ctrl, arm)
    out, _ = run(ctrl, arm, arm.seen, t0=10.0, max_s=40.0)
    assert arm.tilted
    if done:
        assert out.status is Status.DONE, out.message
    else:
        assert out.status is Status.FAILED_NO_PROGRESS and out.phase == "lower", out.message


@pytest.mark.parametrize("clearance", [0.04, 0.0])
def test_after_a_release_the_next_motion_does_not_come_down_beside_it(kin, clearance):
    ctrl = Controller({n: LinearDS() for n in all_ds_names()}, places_from_layout(),
                      ControllerConfig(release_clearance=clearance), kinematics=kin)
    arm = KinematicArm()
    _reach_ball_then_start_B(ctrl, arm)
    out, _ = run(ctrl, arm, arm.seen, t0=10.0, max_s=40.0)
    assert out.status is Status.DONE and ctrl._release[0] == "ball"   # a real release records it
    # as if a cup had just been let go 2 cm below the hand: a reach for a ball 30 cm away and
    # 5 cm lower must not descend until the hand is release_radius away horizontally
    start = kin.fk(arm.q)[0]
    ctrl._release = ("cup", start - [0, 0, 0.02])
    arm.objects = {"ball": start + [0.0, 0.30, -0.05 - 0.06]}
    arm.object_width = 0.0
    ctrl.start("H")
    near_z = []
    out, _ = run(ctrl, arm, arm.seen, t0=60.0, on_tick=lambda t, a, o: near_z.append(
        kin.fk(a.q)[0][2]) if np.linalg.norm(kin.fk(a.q)[0][:2] - start[:2]) < 0.07 else None)
    assert out.status is Status.DONE, out.message
    assert len(near_z) > 3
    if clearance:
        assert min(near_z) >= start[2] - 1e-4
    else:
        assert min(near_z) < start[2] - 0.005


def test_block_hidden_by_the_hand_is_not_lost_on_its_pregrasp_sighting(kin):
    """The closed loop's camera loses a block once the hand is over it: its last sighting is
    from before the grasp, on the table. That old pose says nothing about the grasp (the
    closed loop compared it with the tool 3.2 s back, 15 cm away, and aborted carries), while
    a sighting taken after the grasp, away from the hand, still fails it."""
    cfg = ControllerConfig(max_pose_age_s=30.0, lost_distance=0.15, max_tool_speed=0.1)
    prims = {name: LinearDS() for name in all_ds_names()}
    bctrl = Controller(prims, places_from_layout(), cfg, table="blocks", kinematics=kin)
    start = np.array([0.62, 0.25, BLOCK_HEIGHT / 2])   # far from its spot: a carry of >3.2 s
    for seen_after in (False, True):
        arm = KinematicArm()
        arm.objects["block_yellow"] = start.copy()
        arm.object_width = 0.03
        bctrl.reset()
        bctrl.start("Y")
        hidden = []

        def seen(t):
            if not hidden and bctrl.holding is None:
                return arm.seen(t)
            hidden.append(t)                    # the hand hides it from the grasp on ...
            return {"block_yellow": obs(start, t)} if seen_after and t > hidden[0] + 1.0 else {}
        out, outs = run(bctrl, arm, seen, max_s=40.0)
        if seen_after:                          # ... unless it is seen left on the table
            assert out.status is Status.FAILED_GRASP_LOST and "holds it" in out.message
        else:
            assert out.status is Status.DONE, out.message
            assert "lower" in [o.phase for o in outs] and hidden[-1] - hidden[0] > 3.5


def test_a_block_set_down_unseen_is_remembered_where_the_hand_put_it(kin):
    """Yellow is hidden by the hand from its grasp on and not seen again where it was set down
    (the arm in front of it): G must still stack green on it there, not on yellow's old spot."""
    prims = {name: LinearDS() for name in all_ds_names()}
    bctrl = Controller(prims, places_from_layout(), ControllerConfig(max_pose_age_s=30.0),
                       table="blocks", kinematics=kin)
    old = np.array([0.62, 0.25, BLOCK_HEIGHT / 2])
    arm = KinematicArm()
    arm.objects["block_yellow"] = old.copy()
    arm.object_width = 0.03
    bctrl.start("Y")
    out, _ = run(bctrl, arm, lambda t: arm.seen(t) if bctrl.holding is None and t < 3 else {})
    assert out.status is Status.DONE, out.message
    yellow = arm.objects.pop("block_yellow")
    assert np.linalg.norm(yellow - old) > 0.2                 # it was moved far
    arm.objects["block_green"] = np.array([0.45, -0.05, BLOCK_HEIGHT / 2])
    bctrl.start("G")
    out, outs = run(bctrl, arm, lambda t: arm.seen(t) if bctrl.holding is None else {},
                    t0=20.0, max_s=30.0)
    assert out.status is Status.DONE, out.message
    lowered = [o.goal_pos for o in outs if o.phase == "lower"][-1]
    grasp, _ = BLOCK_GRASPS["green"]
    assert np.linalg.norm(lowered[:2] - yellow[:2]) < np.linalg.norm(grasp) + 0.01
    assert abs(lowered[2] - (yellow[2] + BLOCK_HEIGHT + grasp[2])) < 0.01


def test_hand_at_a_grasp_variant_keeps_it_with_the_wrist_in_its_margin(ctrl, kin):
    """The reach left the hand over the block in one of the two symmetric grasps; when the grasp
    begins, the block's pose (re-read every tick) has turned a little, so that variant now asks
    joint 7 to go inside ``wrist_margin`` of its limit (still within it): the grasp keeps the
    variant and goes straight down. (Taking the other one turned the open hand by ~pi just
    above the block and shoved it.)"""
    bctrl = Controller(ctrl.primitives, places_from_layout(), table="blocks", kinematics=kin)
    q = np.array(HOME_Q)
    q[6] = kin.upper[6] - bctrl.config.wrist_margin - 0.05     # just outside the margin
    tool, R0 = kin.fk(np.concatenate([q, [0.04, 0.04]]))
    M = R0 @ STYLE_ROTATION["top"].T               # the tool's top-down pose: yaw about z
    yaw0 = float(np.arctan2(M[1, 0], M[0, 0]))
    grasp, _ = BLOCK_GRASPS["pink"]                # pink: finger yaw 0
    block = tool - [0, 0, PREGRASP] - yaw_rotation(yaw0) @ np.array(grasp)
    for turn_by in (0.15, -0.15):                  # one of them turns joint 7 into the margin
        arm = KinematicArm(q7=q)
        arm.object_width = 0.03
        bctrl.reset()
        bctrl.start("P")
        t, turn = 0.0, 0.0
        while bctrl.phase in ("reach", "grasp"):
            yaw = yaw0 + (turn_by if bctrl.phase == "grasp" else 0.0)
            quat = np.array([0, 0, np.sin(yaw / 2), np.cos(yaw / 2)])
            out = bctrl.step(t, arm.q.copy(), {"block_pink": ObjectObs(block, quat, t, True)})
            assert out.status is Status.RUNNING, out.message
            arm.apply(out)
            assert arm.q[6] <= kin.upper[6] - bctrl.config.ik.limit_margin + 1e-9
            turn = max(turn, float(np.linalg.norm(ctrl.orientation_error(kin.fk(arm.q)[1], R0))))
            t += DT
            assert t < 10
        assert bctrl.holding == "block_pink" and turn < 0.3, (turn_by, turn)


def test_a_block_with_another_on_it_is_not_picked_up(ctrl, kin):
    """P ran before R and stacked pink on red where red stood (the goal's stack): R must not
    take red from under it. Pink beside red, R runs."""
    bctrl = Controller(ctrl.primitives, places_from_layout(), table="blocks", kinematics=kin)
    red = np.array([0.45, 0.1, BLOCK_HEIGHT / 2])
    for pink, stacked in ((red + [0.005, -0.01, BLOCK_HEIGHT], True), (red + [0, 0.08, 0], False)):
        arm = KinematicArm()
        bctrl.reset()
        bctrl.start("R")
        out = bctrl.step(0.0, arm.q.copy(), {"block_red": obs(red, 0.0),
                                             "block_pink": obs(pink, 0.0)}, joint_stamp=0.0)
        if stacked:
            assert out.status is Status.FAILED_PRECONDITION and out.q_target is None
            assert "'block_pink' rests on 'block_red'" in out.message
        else:
            assert out.status is Status.RUNNING and out.q_target is not None

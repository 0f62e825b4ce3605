"""The teleoperation core without ROS: a twist moves the tool point that far and keeps its
orientation, the target never leaves the joint limits, the workspace or the velocity cap, the
deadman holds, bad twists are refused and fast ones capped."""
import math

import numpy as np
import pinocchio as pin
import pytest

from sil_common import contract, scene_layout
from teleop.core import HOLD, MOVING, SHOULDER, WAITING, Teleop, TeleopConfig, check_twist

DT = 0.05
#: A working posture: the tool point 0.45 m in front of the robot, 0.2 m above the table,
#: pointing down (IK of that pose from the Panda's ready posture).
WORK_POS = np.array([0.45, 0.0, 0.20])
TOP_DOWN = np.diag([1.0, -1.0, -1.0])


@pytest.fixture(scope="module")
def work_q():
    t = Teleop()
    q, ok, _ = t.kin.solve_ik(WORK_POS, TOP_DOWN)
    assert ok
    return q


class Arm:
    """A perfect position-controlled arm: it reaches every target in one tick."""

    def __init__(self, teleop: Teleop, q):
        self.t, self.q, self.now = teleop, np.array(q, float), 0.0
        self.t.joint_state(self.q, self.now)
        self.targets: list[np.ndarray] = []
        self.out = self.t.step(self.now)

    def run(self, seconds: float, linear=(0, 0, 0), angular=(0, 0, 0), twist=True):
        for _ in range(int(round(seconds / DT))):
            self.now = round(self.now + DT, 9)
            if twist:
                assert self.t.twist(linear, angular, self.now) == ""
            self.t.joint_state(self.q, self.now)
            self.out = self.t.step(self.now)
            if self.out.q_target is not None:
                self.q = self.out.q_target.copy()
                self.targets.append(self.q)
        return self.out

    def tool(self):
        return self.t.kin.fk(self.q)


def test_tool_point_follows_a_commanded_twist_and_keeps_its_orientation(work_q):
    arm = Arm(Teleop(), work_q)
    assert arm.out.status == HOLD       # joint states but no twist yet
    p0, R0 = arm.tool()
    assert arm.run(1.0, linear=(0.1, 0, 0)).status == MOVING
    p1, R1 = arm.tool()
    assert p1 - p0 == pytest.approx([0.1, 0.0, 0.0], abs=2e-3)
    assert np.linalg.norm(pin.log3(R1 @ R0.T)) < np.deg2rad(0.5)
    arm.run(1.0, linear=(0, -0.05, 0.05))
    p2, _ = arm.tool()
    assert p2 - p1 == pytest.approx([0.0, -0.05, 0.05], abs=2e-3)
    # a turn about the base z axis at 0.5 rad/s for 1 s turns the tool frame by 0.5 rad
    arm.run(1.0, angular=(0, 0, 0.5))
    p3, R3 = arm.tool()
    assert np.linalg.norm(p3 - p2) < 3e-3
    assert pin.log3(R3 @ R0.T) == pytest.approx([0, 0, 0.5], abs=1e-2)


def test_a_lagging_arm_does_not_make_the_target_drift(work_q):
    """The target is integrated from the last commanded pose: an arm that follows only part of
    the way each tick (lag, sag) changes neither the distance nor a zero twist's stillness."""
    t = Teleop()
    q, now = np.array(work_q), 0.0
    t.joint_state(q, now)
    t.step(now)
    p0, _ = t.kin.fk(q)
    for i in range(40):
        now = round(now + DT, 9)
        t.twist((0.1, 0, 0) if i < 20 else (0, 0, 0), (0, 0, 0), now)
        t.joint_state(q, now)
        out = t.step(now)
        q = q + 0.3 * (out.q_target - q) - 0.001     # follows 30 %, sags a milliradian
    p_cmd, _ = t.kin.fk(out.q_target)
    assert p_cmd - p0 == pytest.approx([0.1, 0, 0], abs=2e-3)


def _blocked_then_released(cfg, work_q, push=(0, 0.25, 0), blocked_s=3.0):
    """The arm stuck at ``work_q`` (contact) while the operator pushes for ``blocked_s``, then
    free (it reaches each target in one tick) with the push going on; per tick the commanded
    pose's and the target joints' distance from the measured tool point, while blocked, and the
    tool's travel per tick after the release."""
    t = Teleop(cfg)
    q_stuck, now = np.array(work_q), 0.0
    p_stuck, _ = t.kin.fk(q_stuck)
    t.joint_state(q_stuck, now)
    t.step(now)
    lead, target_lead = [], []
    for _ in range(int(round(blocked_s / DT))):
        now = round(now + DT, 9)
        t.twist(push, (0, 0.8, 0), now)
        t.joint_state(q_stuck, now)
        out = t.step(now)
        lead.append(np.linalg.norm(t.commanded_pose()[0] - p_stuck))
        target_lead.append(np.linalg.norm(t.kin.fk(out.q_target)[0] - p_stuck))
    q, hops = q_stuck, []
    for _ in range(10):
        now = round(now + DT, 9)
        t.twist(push, (0, 0, 0), now)
        t.joint_state(q, now)
        out = t.step(now)
        hops.append(np.linalg.norm(t.kin.fk(out.q_target)[0] - t.kin.fk(q)[0]))
        q = out.q_target
    return t, np.array(lead), np.array(target_lead), np.array(hops)


def test_a_blocked_arm_does_not_wind_the_target_up_nor_jump_when_released(work_q):
    cfg = TeleopConfig()
    t, lead, target_lead, hops = _blocked_then_released(cfg, work_q)
    # Blocked: the target and the joint setpoint stay within the tether of the measured pose
    # (one IK step's slack on the setpoint), and the tether is what held them.
    assert lead.max() <= cfg.tether_m + 1e-9
    assert target_lead.max() <= cfg.tether_m + 5e-3
    assert t.limited["tether"] > 0
    # Released: the tool moves on at the commanded speed, never the wound-up distance at once.
    assert hops.max() <= cfg.tether_m + cfg.max_linear_speed * DT + 5e-3
    assert hops[-1] == pytest.approx(cfg.max_linear_speed * DT, abs=2e-3)
    # Without the tether the same push winds the target up far away: what the check catches.
    loose = TeleopConfig(tether_m=10.0, tether_rad=10.0)
    _, lead, _, hops = _blocked_then_released(loose, work_q)
    assert lead.max() > 0.3 and hops.max() > 0.1


def test_an_arm_that_keeps_up_is_never_tethered(work_q):
    arm = Arm(Teleop(), work_q)
    arm.run(1.0, linear=(0.25, 0, 0), angular=(0, 0, 1.0))
    assert arm.t.limited["tether"] == 0


@pytest.mark.parametrize("linear", [(0.25, 0, 0), (0, 0.25, 0), (0, -0.25, 0), (0, 0, -0.25),
                                    (0, 0, 0.25), (-0.25, 0, 0), (0.2, 0.1, -0.2)])
def test_targets_at_and_beyond_the_workspace_edge_stay_within_joint_limits(work_q, linear):
    cfg = TeleopConfig()
    arm = Arm(Teleop(cfg), work_q)
    arm.run(8.0, linear=linear)     # 2 m of commanded travel: far past every edge
    lo, hi = cfg.box
    kin = arm.t.kin
    for q in arm.targets:
        assert np.all(q >= kin.lower) and np.all(q <= kin.upper), q
        p, _ = kin.fk(q)
        assert np.all(p >= lo - 2e-3) and np.all(p <= hi + 2e-3), p
        assert np.linalg.norm(p - SHOULDER) <= cfg.max_reach + 2e-3, p
    # it got to the edge: the box, the reach sphere or the arm's own limits stop it there
    p, _ = arm.tool()
    stopped = arm.t.limited["workspace"] + arm.t.limited["reach"] + arm.t.limited["windup"]
    assert stopped > 0, (p, arm.t.limited)
    assert np.linalg.norm(p - WORK_POS) > 0.15, p
    # reversing acts at once: no wound-up target to unwind first
    before, _ = arm.tool()
    arm.run(0.4, linear=tuple(-np.asarray(linear)))
    after, _ = arm.tool()
    assert (after - before) @ -np.asarray(linear) > 0.5 * 0.4 * np.linalg.norm(linear) ** 2


def test_the_tool_point_stays_above_the_table(work_q):
    arm = Arm(Teleop(), work_q)
    arm.run(3.0, linear=(0, 0, -0.25))
    p, _ = arm.tool()
    assert p[2] == pytest.approx(TeleopConfig().z_min, abs=2e-3)
    assert all(arm.t.kin.fk(q)[0][2] >= -2e-3 for q in arm.targets)


def test_joint_step_per_tick_never_exceeds_the_velocity_cap():
    cap = (0.5,) * 7            # well under what the IK asks for on a fast turn and move
    cfg = TeleopConfig(joint_velocity_cap=cap)
    t = Teleop(cfg)
    arm = Arm(t, scene_layout.HOME_Q)
    arm.run(3.0, linear=(0.25, -0.25, -0.1), angular=(0.8, 0.0, 0.6))
    steps = np.abs(np.diff(np.array([scene_layout.HOME_Q] + arm.targets), axis=0))
    assert steps.max() <= 0.5 * DT + 1e-9
    assert steps.max() > 0.9 * 0.5 * DT         # the cap was reached, so it was tested
    # the default cap is the contract's
    assert TeleopConfig().joint_velocity_cap == contract.ARM_VELOCITY_LIMITS


def test_deadman_holds_after_half_a_second_without_input(work_q):
    arm = Arm(Teleop(), work_q)
    arm.run(1.0, linear=(0.1, 0, 0))
    last_twist = arm.now
    seen = []
    for _ in range(30):     # 1.5 s of joint states, no twist
        arm.run(DT, twist=False)
        seen.append((arm.now - last_twist, arm.out.status, arm.q.copy()))
    moving = [s for s in seen if s[1] == MOVING]
    held = [s for s in seen if s[1] == HOLD]
    assert moving and held and max(s[0] for s in moving) <= 0.5 + 1e-9
    assert min(s[0] for s in held) <= 0.55
    # once held, the target stops changing
    assert all(np.array_equal(s[2], held[0][2]) for s in held)
    # the last twist keeps the arm moving until the deadman, then nothing more
    p_hold, _ = arm.t.kin.fk(held[0][2])
    p_start = arm.t.kin.fk(work_q)[0]
    assert p_hold[0] - p_start[0] == pytest.approx(0.1 + 0.1 * 0.5, abs=3e-3)


def test_input_after_a_hold_reanchors_at_the_measured_pose(work_q):
    t = Teleop()
    arm = Arm(t, work_q)
    arm.run(1.0, twist=False)
    assert arm.out.status == HOLD
    # someone moves the arm while it is held (the driver reports where it is)
    moved = arm.q.copy()
    moved[0] += 0.2
    arm.q = moved
    arm.run(DT, linear=(0, 0, 0))
    assert arm.out.status == MOVING
    assert np.abs(arm.out.q_target - moved).max() < 0.02     # from there, not back to the hold
    p, _ = t.commanded_pose()
    assert p == pytest.approx(t.kin.fk(moved)[0], abs=2e-3)


def test_waits_for_fresh_joint_states():
    t = Teleop()
    assert t.step(0.0).status == WAITING and t.step(0.0).q_target is None
    t.joint_state(scene_layout.HOME_Q, 0.0)
    assert t.twist((0.1, 0, 0), (0, 0, 0), 0.05) == ""
    assert t.step(0.05).status == MOVING
    out = t.step(1.0)           # the last joint state is 1 s old
    assert out.status == WAITING and out.q_target is None
    assert "finite" in t.joint_state([0.0, math.nan, 0, 0, 0, 0, 0], 1.0)
    assert t.dropped["joint_states"] == 1


@pytest.mark.parametrize("linear,angular,key,words", [
    ((math.nan, 0, 0), (0, 0, 0), "twist_non_finite", "not finite"),
    ((0, 0, 0), (0, math.inf, 0), "twist_non_finite", "not finite"),
    ((0, 0, -math.inf), (0, 0, 0), "twist_non_finite", "not finite"),
    ((2.6, 0, 0), (0, 0, 0), "twist_too_fast", "linear speed 2.6 m/s is over 10 x"),
    ((0, 0, 0), (0, 0, 11.0), "twist_too_fast", "angular speed 11 rad/s is over 10 x"),
    ((1e300, 1e300, 0), (0, 0, 0), "twist_too_fast", "linear speed"),
])
def test_bad_twists_are_dropped_with_a_reason(work_q, linear, angular, key, words):
    arm = Arm(Teleop(), work_q)
    arm.run(0.5, linear=(0.05, 0, 0))
    before = arm.q.copy()
    for _ in range(15):         # only bad twists for 0.75 s
        arm.now = round(arm.now + DT, 9)
        why = arm.t.twist(linear, angular, arm.now)
        assert words in why
        arm.t.joint_state(arm.q, arm.now)
        arm.out = arm.t.step(arm.now)
        arm.q = arm.out.q_target
    assert arm.t.dropped[key] == 15
    assert sum(arm.t.dropped.values()) == 15
    # a refused twist is no input: the arm held after the deadman, having run on only with
    # the last good twist
    assert arm.out.status == HOLD
    p0, p1 = arm.t.kin.fk(before)[0], arm.t.kin.fk(arm.q)[0]
    assert p1[0] - p0[0] == pytest.approx(0.05 * 0.5, abs=2e-3)


def test_fast_twists_are_scaled_to_the_cap(work_q):
    cfg = TeleopConfig()
    c = check_twist((0.6, 0.8, 0.0), (0.0, 0.0, 3.0), cfg)
    assert not c.refused and c.scaled
    assert c.linear == pytest.approx([0.15, 0.2, 0.0]) and c.angular == pytest.approx([0, 0, 1])
    c = check_twist((0.25, 0, 0), (1.0, 0, 0), cfg)     # exactly the caps
    assert not c.refused and not c.scaled and c.linear == pytest.approx([0.25, 0, 0])
    arm = Arm(Teleop(cfg), work_q)
    p0, _ = arm.tool()
    arm.run(0.4, linear=(0, 2.0, 0))        # 8 x the cap: capped, not refused
    p1, _ = arm.tool()
    assert p1 - p0 == pytest.approx([0, 0.25 * 0.4, 0], abs=3e-3)
    assert arm.t.scaled == 8 and sum(arm.t.dropped.values()) == 0


def test_gripper_commands_go_out_once_per_change():
    t = Teleop()
    t.joint_state(scene_layout.HOME_Q, 0.0)
    assert t.step(0.0).gripper is None          # nothing asked yet
    t.gripper(True)
    assert t.step(0.05).gripper == 0.0
    t.gripper(True)
    assert t.step(0.10).gripper is None         # same command again: no new event
    t.gripper(False)
    assert t.step(0.15).gripper == contract.GRIPPER_MAX_WIDTH
    assert t.step(0.20).gripper is None


def test_clock_going_back_drops_the_old_twist(work_q):
    t = Teleop()
    t.joint_state(work_q, 5.0)
    t.twist((0.1, 0, 0), (0, 0, 0), 5.0)
    assert t.step(5.0).status == MOVING
    # the world was reset: time starts again, the arm is back at its rest pose
    t.joint_state(scene_layout.HOME_Q, 0.05)
    assert t.step(0.05).status == HOLD
    t.twist((0.1, 0, 0), (0, 0, 0), 0.10)
    out = t.step(0.10)
    assert out.status == MOVING
    assert np.abs(out.q_target - scene_layout.HOME_Q).max() < 0.05


@pytest.mark.parametrize("field,value,words", [
    ("rate_hz", 0.0, "rate_hz must be > 0"),
    ("deadman_s", math.nan, "deadman_s must be > 0"),
    ("max_linear_speed", -1.0, "max_linear_speed must be > 0"),
    ("z_min", 0.8, "z_min (0.8) must be < z_max"),
    ("joint_velocity_cap", (1.0,) * 6, "joint_velocity_cap must be 7 values"),
    ("refuse_factor", 0.5, "refuse_factor must be >= 1"),
    ("tether_m", 0.01, "tether_m (0.01) must exceed one tick's travel"),
    ("tether_rad", math.inf, "tether_rad must be > 0 and finite"),
])
def test_config_checks_name_the_field(field, value, words):
    with pytest.raises(ValueError, match=words.replace("(", r"\(").replace(")", r"\)")):
        TeleopConfig(**{field: value})


def test_the_node_yaml_names_real_fields_and_keeps_the_defaults():
    import dataclasses
    from pathlib import Path

    import yaml
    path = Path(__file__).resolve().parents[1] / "config" / "teleop.yaml"
    params = yaml.safe_load(path.read_text())["teleop"]["ros__parameters"]
    fields = {f.name for f in dataclasses.fields(TeleopConfig)}
    assert set(params) <= fields, set(params) - fields
    values = {k: tuple(v) if isinstance(v, list) else v for k, v in params.items()}
    assert TeleopConfig(**values) == TeleopConfig()

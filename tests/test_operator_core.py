"""The scripted operator's core (no ROS): its waypoints mirror the demonstrator's geometry, its
twist is a capped proportional command toward the waypoint, and its own labels follow the
demonstrator's rules. Episodes run on a kinematic stand-in for the teleop node and the arm: the
twist integrated into a target pose, one differential-IK step per tick."""
import itertools
import json

import numpy as np
import pytest

from dsp_primitives.kinematics import IKConfig, PandaKinematics
from sil_common import contract
from sim_bridge import assets
from sim_bridge.demonstrator import PRE_GRASP, SAFE_Z
from sim_bridge.driver import scene_for
from sim_bridge.operator import (Grip, Label, Move, Operator, OperatorConfig, Planner, Wait,
                                 episode_plan, load_operator_record, operator_record, rotvec,
                                 twist_toward, write_json_atomic)


@pytest.fixture(scope="module")
def kin():
    return PandaKinematics()


def _rot(w):
    """Rotation matrix of rotation vector ``w`` (Rodrigues)."""
    a = np.linalg.norm(w)
    if a < 1e-12:
        return np.eye(3)
    k = np.asarray(w) / a
    K = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    return np.eye(3) + np.sin(a) * K + (1 - np.cos(a)) * K @ K


def run_episode(op, kin, closed_width=0.042, limit_s=200.0):
    """Drive ``op`` to its end; per tick labels, tool positions, and the times the gripper
    was closed / opened."""
    q, dt, t = np.array(assets.HOME_Q), 0.05, 0.0
    target_p, target_R = kin.fk(q)
    width, closed = contract.GRIPPER_MAX_WIDTH, False
    labels, tools, grips = [], [], []
    while not op.done and t < limit_s:
        pos, R = kin.fk(q)
        cmd = op.step(t, pos, R, width)
        if cmd.gripper_close is not None:
            closed = cmd.gripper_close
            grips.append((t, closed, pos.copy()))
        width = closed_width if closed else contract.GRIPPER_MAX_WIDTH
        target_p = target_p + cmd.linear * dt
        target_R = _rot(cmd.angular * dt) @ target_R
        q = kin.diff_ik_step(q, target_p, target_R, dt, IKConfig())
        labels.append(op.label)
        tools.append(pos)
        t += dt
    return labels, np.array(tools), grips


def compact(labels):
    return "".join(k for k, _ in itertools.groupby(labels))


def test_scene_and_plan_are_the_bridges():
    sc, plan = episode_plan("ABC", 5)
    assert sc.to_dict() == scene_for("ABC", 5).to_dict()
    assert sorted(plan[:2]) == ["A", "B"] and plan[2] == "C"


def test_waypoints_of_a_c_scene(kin):
    op = Operator(OperatorConfig(task="C", seed=3), kin)
    planner = Planner(op.cfg, op.belief, np.random.default_rng(0))
    ball, _ = op.belief.objects["ball"]
    cup, _ = op.belief.objects["cup"]
    steps = planner.action("C", op.ready[0])
    assert isinstance(steps[0], Grip) and not steps[0].close        # approach with an open hand
    i_label = next(i for i, s in enumerate(steps) if isinstance(s, Label) and s.symbol == "C")
    i_close = next(i for i, s in enumerate(steps) if isinstance(s, Grip) and s.close)
    i_open = next(i for i, s in enumerate(steps) if isinstance(s, Grip) and not s.close
                  and i > i_close)
    moves = [s for s in steps[:i_label] if isinstance(s, Move)]
    # The approach ends PRE_GRASP above the ball, having travelled at the safe height.
    np.testing.assert_allclose(moves[-1].pos, ball + (0, 0, PRE_GRASP), atol=1e-9)
    assert max(m.pos[2] for m in moves) >= SAFE_Z - 1e-9
    # Down to the ball, close on it; release above the cup's centre; `_` after the retreat.
    np.testing.assert_allclose(steps[i_close - 1].pos, ball, atol=1e-9)
    assert steps[i_close].obj == "ball"
    release = steps[i_open - 1].pos
    np.testing.assert_allclose(release[:2], cup[:2], atol=1e-9)
    assert release[2] == pytest.approx(assets.CUP_HEIGHT + assets.BALL_RADIUS + 0.03)
    assert isinstance(steps[-1], Label) and steps[-1].symbol == contract.NO_ACTION
    # Every grasp is top-down: the tool's z axis points down.
    for m in (s for s in steps if isinstance(s, Move)):
        assert m.R[:, 2] @ (0, 0, -1) == pytest.approx(1.0)


def test_twist_saturates_and_points_at_the_waypoint():
    cfg = OperatorConfig()
    pos, R = np.array([0.4, 0.0, 0.3]), np.eye(3)
    far = Move(np.array([0.7, 0.2, 0.1]), _rot([0, 0, 2.0]), speed=1.0)
    lin, ang = twist_toward(pos, R, far, cfg)
    assert np.linalg.norm(lin) == pytest.approx(cfg.max_linear_speed)
    d = far.pos - pos
    assert lin @ d / (np.linalg.norm(lin) * np.linalg.norm(d)) == pytest.approx(1.0)
    assert np.linalg.norm(ang) == pytest.approx(cfg.max_angular_speed)
    np.testing.assert_allclose(ang / np.linalg.norm(ang), [0, 0, 1], atol=1e-9)
    slow = Move(far.pos, R, speed=0.07)                      # a waypoint's own, lower cap
    assert np.linalg.norm(twist_toward(pos, R, slow, cfg)[0]) == pytest.approx(0.07)
    near = Move(pos + (0.01, 0, 0), R, speed=1.0)            # inside the cap: proportional
    lin, ang = twist_toward(pos, R, near, cfg)
    np.testing.assert_allclose(lin, [cfg.pos_gain * 0.01, 0, 0])
    np.testing.assert_allclose(ang, 0, atol=1e-12)


def test_rotvec_inverts_rodrigues():
    for w in ([0.3, -0.2, 0.1], [0, 0, 3.1], [1e-10, 0, 0]):
        np.testing.assert_allclose(rotvec(_rot(w)), w, atol=1e-6)


def test_abc_labels_follow_the_demonstrators_rules(kin):
    op = Operator(OperatorConfig(task="ABC", seed=5), kin)
    labels, tools, grips = run_episode(op, kin)
    assert op.done and op.error is None
    expect = "_" + "".join(contract.APPROACH_OF[a] + a for a in op.plan) + "#"
    assert compact(labels) == expect
    # The action's symbol starts where its approach ended: the hand above the object, open;
    # the gripper closes once per action, under the action's symbol.
    closes = [g for g in grips if g[1]]
    assert len(closes) == len(op.plan)
    for (t, _, _), a in zip(closes, op.plan):
        assert labels[int(round(t / 0.05))] == a
    switch = [i for i in range(1, len(labels)) if labels[i] in op.plan and labels[i - 1] !=
              labels[i]]
    for i in switch:
        assert np.linalg.norm(tools[i][:2] - tools[i - 1][:2]) < 0.02   # stands above it
    # The tool never left the teleop node's box or dipped below the table.
    assert tools[:, 2].min() > 0.0 and tools[:, 0].max() < 0.80


def test_blocks_labels_mark_only_the_blocks_motion(kin):
    op = Operator(OperatorConfig(task="BLOCKS", seed=4), kin)
    labels, _, _ = run_episode(op, kin, closed_width=0.03)
    assert op.done and op.error is None
    assert compact(labels) == "_" + "_".join(op.plan) + "_"


def test_a_missed_grasp_is_retried_then_given_up(kin):
    op = Operator(OperatorConfig(task="C", seed=3, grasp_retries=1), kin)
    labels, _, grips = run_episode(op, kin, closed_width=0.0)
    assert op.done and "did not hold after 1 retries" in op.error
    assert sum(1 for g in grips if g[1]) == 2                       # the try and one retry
    assert contract.TERMINAL not in labels


def test_operator_file_round_trip(tmp_path, kin):
    op = Operator(OperatorConfig(task="C", seed=3), kin)
    path = tmp_path / "x.operator.json"
    write_json_atomic(str(path), operator_record(op, [1, 2, 3], ["_", "H", "H"]))
    d = load_operator_record(path)
    assert d["symbols"] == "_HH" and d["frame_stamps_ns"] == [1, 2, 3] and d["plan"] == ["C"]
    assert [p.name for p in tmp_path.iterdir()] == ["x.operator.json"]    # no temp file left
    with pytest.raises(ValueError, match="2 stamps but 1 symbols"):
        operator_record(op, [1, 2], ["_"])
    bad = tmp_path / "bad.operator.json"
    bad.write_text(json.dumps({**d, "symbols": "_H"}))
    with pytest.raises(ValueError, match="bad.operator.json"):
        load_operator_record(bad)


@pytest.mark.parametrize("field,value", [("rate_hz", 0.0), ("travel_speed", (0.1, 0.5)),
                                         ("task", "X"), ("pause", (1.0, 0.5))])
def test_bad_config_names_the_field(field, value):
    with pytest.raises(ValueError, match=field if field != "task" else "unknown task"):
        OperatorConfig(**{field: value})


def _tick(op, t, pos, R, width):
    cmd = op.step(t, pos, R, width)
    return cmd


def test_a_waypoint_the_arm_stalls_short_of_counts_as_reached_within_blocked_tol(kin):
    """Contact holds the tool 1.5 cm short: after stall_s without motion the waypoint counts as
    reached (and is counted); 4 cm short is a real failure at the timeout."""
    for short, reached in ((0.015, True), (0.04, False)):
        op = Operator(OperatorConfig(task="C", seed=3), kin)
        pos, R = kin.fk(np.array(assets.HOME_Q))
        goal = pos + (0.0, 0.2, 0.0)
        op._steps = [Move(goal, R, 0.2), Label("X"), Wait(100.0)]
        stuck = goal - (0.0, short, 0.0)
        t = 0.0
        while t < op.cfg.waypoint_timeout_s + 1.0 and op.label != "X" and not op.done:
            _tick(op, t, stuck, R, contract.GRIPPER_MAX_WIDTH)
            t = round(t + 0.05, 9)
        assert (op.label == "X") == reached and (op.blocked == 1) == reached
        assert op.done != reached and (reached or "could not reach" in op.error)
        if reached:
            assert t <= op.cfg.stall_s + 0.5


def test_the_twist_changes_no_faster_than_the_accelerations(kin):
    op = Operator(OperatorConfig(task="C", seed=3), kin)
    q, dt, t = np.array(assets.HOME_Q), 0.05, 0.0
    target_p, target_R = kin.fk(q)
    prev = (np.zeros(3), np.zeros(3))
    big = 0.0
    for _ in range(300):
        pos, R = kin.fk(q)
        cmd = op.step(t, pos, R, contract.GRIPPER_MAX_WIDTH)
        dl = np.linalg.norm(cmd.linear - prev[0])
        da = np.linalg.norm(cmd.angular - prev[1])
        assert dl <= op.cfg.max_linear_accel * dt + 1e-9
        assert da <= op.cfg.max_angular_accel * dt + 1e-9
        big = max(big, np.linalg.norm(cmd.linear))
        prev = (cmd.linear, cmd.angular)
        target_p = target_p + cmd.linear * dt
        target_R = _rot(cmd.angular * dt) @ target_R
        q = kin.diff_ik_step(q, target_p, target_R, dt, IKConfig())
        t += dt
    assert big > 0.15                       # it did travel at speed


def test_a_jammed_release_is_closed_and_opened_again(kin):
    """The fingers stay shut after the first open command (wedged on the object): the operator
    closes and opens again, and the episode goes on to its end."""
    op = Operator(OperatorConfig(task="C", seed=3), kin)
    q, dt, t = np.array(assets.HOME_Q), 0.05, 0.0
    target_p, target_R = kin.fk(q)
    closed, opens, cmds = False, 0, []
    while not op.done and t < 200:
        pos, R = kin.fk(q)
        width = 0.042 if closed or opens == 1 else contract.GRIPPER_MAX_WIDTH
        cmd = op.step(t, pos, R, width)
        if cmd.gripper_close is not None:
            closed = cmd.gripper_close
            cmds.append(closed)
            opens += not closed
        target_p = target_p + cmd.linear * dt
        target_R = _rot(cmd.angular * dt) @ target_R
        q = kin.diff_ik_step(q, target_p, target_R, dt, IKConfig())
        t += dt
    assert op.done and op.error is None and op.unjammed == 1
    assert cmds[:4] == [False, True, False, True] or cmds.count(False) >= 3


def test_the_door_belief_follows_the_perceived_handle(kin):
    op = Operator(OperatorConfig(task="ABCDEF", seed=3), kin)
    op.belief.door = 0.0
    closed_y = assets.DOOR_Y_CLOSED + assets.HANDLE_DY
    handle = lambda door: (np.array([assets.HANDLE_GRASP_X, closed_y + door, 0.25]), 0.0)  # noqa
    op.observe_poses({"handle": handle(0.3)})             # far off: a misdetection
    assert op.belief.door == 0.0
    op.belief.door = assets.DOOR_TRAVEL
    op.observe_poses({"handle": handle(assets.DOOR_TRAVEL + 0.024)})    # pushed further open
    assert op.belief.door == pytest.approx(assets.DOOR_TRAVEL + 0.024)
    assert op.belief.handle()[1] == pytest.approx(closed_y + assets.DOOR_TRAVEL + 0.024)


def test_the_cup_goes_back_inside_only_where_the_arm_fits(kin):
    from sim_bridge.operator import INSIDE_Y_CLEAR
    op = Operator(OperatorConfig(task="ABCD", seed=3), kin)
    ys = [op.planner.free_spot("cup", "inside").y for _ in range(40)]
    assert max(ys) <= INSIDE_Y_CLEAR
    assert max(op.planner.free_spot("cup", "front").y for _ in range(40)) > INSIDE_Y_CLEAR


def test_free_space_via_points_keep_off_the_cabinet_face(kin):
    from sim_bridge.operator import VIA_X_MAX
    op = Operator(OperatorConfig(task="ABCDEF", seed=3), kin)
    R = np.diag([1.0, -1.0, -1.0])
    at_handle = np.array([assets.HANDLE_GRASP_X, 0.53, 0.33])
    for i in range(30):
        planner = Planner(op.cfg, op.belief, np.random.default_rng(i))
        steps = planner.route(at_handle, np.array([0.70, -0.05, 0.12]), R)
        i = next(i for i, s in enumerate(steps) if isinstance(s, Move) and not s.stop and
                 s.pos[2] < 0.3)
        mid, stage = steps[i].pos, steps[i + 1].pos          # the bent leg's midpoint, its end
        assert mid[0] <= max(VIA_X_MAX, at_handle[0], stage[0]) + 1e-12
        assert stage[0] <= VIA_X_MAX + planner.cfg.via_jitter


def test_block_grasps_keep_the_fingers_off_neighbouring_cells():
    from sim_bridge.operator import PAD_CLEARANCE, pad_clearance
    s = assets.BLOCK_SHAPES
    np.testing.assert_allclose(pad_clearance(s["green"]), [0, PAD_CLEARANCE])   # off the T's bar
    np.testing.assert_allclose(pad_clearance(s["red"]), [-PAD_CLEARANCE, 0])    # off the L's foot
    for name in ("blue", "yellow", "pink"):
        np.testing.assert_allclose(pad_clearance(s[name]), 0)


def test_a_placed_block_turns_with_the_hand_folded(kin):
    """top_rotation folds the hand's yaw modulo pi: the block's offset from the grasp point turns
    by the hand's own turn, so its centre lands on the target whichever way the fold went."""
    op = Operator(OperatorConfig(task="BLOCKS", seed=4), kin)
    planner = op.planner
    name = "block_green"
    pos, yaw = op.belief.objects[name]
    g, R = planner.grasp_pose(name)
    for dyaw in (0.3, 2.0, -2.5):
        target = (0.5, 0.1, assets.BLOCK_HEIGHT / 2, yaw + dyaw)
        steps = planner.block("G", op.ready[0], target)
        i_open = max(i for i, st in enumerate(steps) if isinstance(st, Grip) and not st.close)
        place = steps[i_open - 1]
        turn = np.arctan2(*(place.R @ R.T)[[1, 0], 0])
        c, s = np.cos(turn), np.sin(turn)
        d = g - pos
        centre = place.pos - (c * d[0] - s * d[1], s * d[0] + c * d[1], d[2])
        np.testing.assert_allclose(centre[:2], target[:2], atol=1e-9)
        note = next(st for st in steps if type(st).__name__ == "Note")
        assert np.cos(note.yaw - (yaw + turn)) == pytest.approx(1.0)

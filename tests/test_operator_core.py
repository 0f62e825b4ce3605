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
from sim_bridge.operator import (Grip, Label, Move, Operator, OperatorConfig, Planner,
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

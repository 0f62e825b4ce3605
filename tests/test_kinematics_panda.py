"""Pinocchio kinematics of the Panda against PyBullet (same URDF), IK accuracy and safety."""
import numpy as np
import pybullet as p
import pytest

from dsp_primitives.kinematics import HOME_Q, IKConfig, PandaKinematics, default_urdf_path
from sil_common import contract


@pytest.fixture(scope="module")
def kin():
    return PandaKinematics()


@pytest.fixture(scope="module")
def bullet():
    cid = p.connect(p.DIRECT)
    robot = p.loadURDF(default_urdf_path(), useFixedBase=True, physicsClientId=cid)
    names = {p.getJointInfo(robot, j, physicsClientId=cid)[1].decode(): j
             for j in range(p.getNumJoints(robot, physicsClientId=cid))}
    links = {p.getJointInfo(robot, j, physicsClientId=cid)[12].decode(): j
             for j in range(p.getNumJoints(robot, physicsClientId=cid))}
    yield cid, robot, [names[n] for n in contract.ARM_JOINTS], links[contract.EE_FRAME]
    p.disconnect(cid)


def workspace_poses(kin, n, seed):
    """Reachable poses in front of the robot, made by FK of random in-limit postures."""
    rng = np.random.default_rng(seed)
    lo, hi = kin.lower + 0.15, kin.upper - 0.15
    lo[3], hi[3] = -2.8, -0.4       # keep the elbow bent: a straight arm is singular
    out = []
    while len(out) < n:
        q = rng.uniform(lo, hi)
        pos, R = kin.fk(q)
        if pos[0] > 0.25 and pos[2] > 0.05:
            out.append((q, pos, R))
    return out


def rot_angle(Ra, Rb):
    return np.arccos(np.clip((np.trace(Ra.T @ Rb) - 1) / 2, -1, 1))


def test_fk_matches_pybullet(kin, bullet):
    cid, robot, joints, ee_link = bullet
    rng = np.random.default_rng(0)
    for _ in range(25):
        q = rng.uniform(kin.lower, kin.upper)
        for j, qi in zip(joints, q):
            p.resetJointState(robot, j, qi, physicsClientId=cid)
        st = p.getLinkState(robot, ee_link, computeForwardKinematics=True, physicsClientId=cid)
        pos, R = kin.fk(np.concatenate([q, [0.02, 0.02]]))     # 9-vector accepted too
        assert np.linalg.norm(pos - np.array(st[4])) < 1e-3
        R_bullet = np.array(p.getMatrixFromQuaternion(st[5])).reshape(3, 3)
        assert rot_angle(R, R_bullet) < 1e-3


def test_jacobian_matches_finite_differences(kin):
    q = np.array(HOME_Q) + 0.1
    J = kin.jacobian(q)
    assert J.shape == (6, 7)
    pos0, R0 = kin.fk(q)
    for i in range(7):
        dq = np.zeros(7)
        dq[i] = 1e-6
        pos1, R1 = kin.fk(q + dq)
        assert np.allclose((pos1 - pos0) / 1e-6, J[:3, i], atol=1e-4)
        assert np.allclose(kin.pose_error(pos0, R0, pos1, R1)[3:] / 1e-6, J[3:, i], atol=1e-4)


def test_ik_reaches_random_reachable_poses(kin):
    cfg = IKConfig()
    for _, pos, R in workspace_poses(kin, 30, seed=1):
        q, ok, err = kin.solve_ik(pos, R, config=cfg)
        assert ok, err
        pos2, R2 = kin.fk(q)
        assert np.linalg.norm(pos2 - pos) <= 1e-3
        assert np.rad2deg(rot_angle(R2, R)) <= 1.0
        assert kin.within_limits(q, cfg.limit_margin - 1e-9)


def test_diff_ik_respects_velocity_and_position_limits(kin):
    cfg = IKConfig(velocity_scale=0.5)
    dt = 1.0 / contract.CONTROL_HZ
    vmax = kin.velocity_limits * cfg.velocity_scale
    rng = np.random.default_rng(2)
    for _, pos, R in workspace_poses(kin, 8, seed=3):
        q = np.array(HOME_Q) + rng.uniform(-0.3, 0.3, 7)
        for _ in range(60):
            q_next = kin.diff_ik_step(q, pos, R, dt, cfg)
            assert np.all(np.abs(q_next - q) <= vmax * dt + 1e-9)
            assert kin.within_limits(q_next, cfg.limit_margin - 1e-9)
            q = q_next


def test_state_inside_margin_never_moves_further_out(kin):
    cfg = IKConfig()
    q = np.array(HOME_Q)
    q[3] = kin.upper[3] - 0.001      # joint 4 inside the margin at its upper limit
    target, R = kin.fk(np.array(HOME_Q))
    for _ in range(20):
        q_next = kin.diff_ik_step(q, target + [0.0, 0.0, 0.3], R, 0.05, cfg)
        assert q_next[3] <= max(q[3], kin.upper[3] - cfg.limit_margin) + 1e-12
        assert kin.within_limits(q_next)
        q = q_next


@pytest.mark.parametrize("bad", [[np.nan, 0.0, 0.5], [np.inf, 0.0, 0.5], [0.1, 0.2]])
def test_bad_target_rejected(kin, bad):
    with pytest.raises(ValueError, match="target position"):
        kin.diff_ik_step(np.array(HOME_Q), bad, np.eye(3), 0.05)
    with pytest.raises(ValueError, match="target position"):
        kin.solve_ik(bad, np.eye(3))


def test_bad_rotation_and_joints_rejected(kin):
    with pytest.raises(ValueError, match="rotation"):
        kin.diff_ik_step(np.array(HOME_Q), [0.4, 0, 0.4], np.full((3, 3), np.nan), 0.05)
    with pytest.raises(ValueError, match="proper rotation"):
        kin.diff_ik_step(np.array(HOME_Q), [0.4, 0, 0.4], 2 * np.eye(3), 0.05)
    with pytest.raises(ValueError, match="joint vector"):
        kin.fk([0.0] * 6)
    with pytest.raises(ValueError, match="joint vector"):
        kin.fk([np.nan] * 7)
    with pytest.raises(ValueError, match="dt"):
        kin.diff_ik_step(np.array(HOME_Q), [0.4, 0, 0.4], np.eye(3), 0.0)


def test_unreachable_target_is_approached_safely(kin):
    cfg = IKConfig()
    dt = 0.05
    far = np.array([2.0, 0.0, 0.5])           # 2 m away: the Panda reaches ~0.85 m
    R = kin.fk(np.array(HOME_Q))[1]
    q = np.array(HOME_Q)
    d0 = np.linalg.norm(kin.fk(q)[0] - far)
    for _ in range(100):
        q_next = kin.diff_ik_step(q, far, R, dt, cfg)
        assert np.all(np.abs(q_next - q) <= kin.velocity_limits * dt + 1e-9)
        assert kin.within_limits(q_next, cfg.limit_margin - 1e-9)
        q = q_next
    assert np.linalg.norm(kin.fk(q)[0] - far) < d0 - 0.3     # it did move toward the target
    q_ik, ok, err = kin.solve_ik(far, R, restarts=1)
    assert not ok and err > 1.0
    assert not kin.reachable(far, R)


@pytest.mark.parametrize("field,value", [("damping", -1.0), ("pos_gain", 0.0),
                                         ("velocity_scale", 1.5), ("limit_margin", 0.5),
                                         ("home", (0.0,) * 6), ("rot_tol", float("nan"))])
def test_config_validation_names_field(field, value):
    with pytest.raises(ValueError, match=field):
        IKConfig(**{field: value})

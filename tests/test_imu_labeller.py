"""IMU labeller: Madgwick fusion and block motion labels on known synthetic motions."""
import numpy as np
import pytest

from sim_bridge.imu import (ImuConfig, label_agreement, label_from_states, madgwick,
                            quat_angle, quat_to_matrix)

HZ = 240.0


def _quat(axis, angle):
    axis = np.asarray(axis, float) / np.linalg.norm(axis)
    return np.r_[axis * np.sin(angle / 2), np.cos(angle / 2)]


def _qmul(a, b):  # xyzw
    x1, y1, z1, w1 = a
    x2, y2, z2, w2 = b
    return np.array([w1 * x2 + x1 * w2 + y1 * z2 - z1 * y2, w1 * y2 - x1 * z2 + y1 * w2 + z1 * x2,
                     w1 * z2 + x1 * y2 - y1 * x2 + z1 * w2, w1 * w2 - x1 * x2 - y1 * y2 - z1 * z2])


def _min_jerk(tau):
    tau = np.clip(tau, 0, 1)
    return 10 * tau**3 - 15 * tau**4 + 6 * tau**5, (30 * tau**2 - 60 * tau**3 + 30 * tau**4)


def block_motion(duration, moves=(), p0=(0.5, 0.0, 0.02), hz=HZ):
    """(N,13) states: at rest except during each (t1, t2, displacement, yaw) min-jerk move."""
    t = np.arange(int(duration * hz)) / hz
    pos = np.tile(np.asarray(p0, float), (len(t), 1))
    vel = np.zeros_like(pos)
    yaw = np.zeros(len(t))
    yaw_rate = np.zeros(len(t))
    for t1, t2, disp, dyaw in moves:
        T = t2 - t1
        s, ds = _min_jerk((t - t1) / T)
        inside = (t >= t1) & (t <= t2)
        # a lift of 5 cm that comes back down, on top of the horizontal carry
        tc = np.clip((t - t1) / T, 0, 1)
        lift = 0.05 * 64 * tc**3 * (1 - tc) ** 3
        dlift = 0.05 * 64 * 3 * tc**2 * (1 - tc) ** 2 * (1 - 2 * tc) / T * inside
        pos += np.outer(s, disp) + np.c_[0 * t, 0 * t, lift]
        vel += np.outer(ds * inside / T, disp) + np.c_[0 * t, 0 * t, dlift]
        yaw += s * dyaw
        yaw_rate += ds * inside / T * dyaw
    quat = np.stack([_quat([0, 0, 1], y) for y in yaw])
    omega = np.c_[0 * t, 0 * t, yaw_rate]
    return np.c_[pos, quat, vel, omega]


def _expected(stamps, intervals, symbol):
    """The ideal label: frame k (covering (stamp[k-1], stamp[k]]) shows motion overlap."""
    out = []
    for k, s in enumerate(stamps):
        lo = stamps[k - 1] if k else s - 0.1
        out.append(symbol if any(lo < t2 and s > t1 for t1, t2 in intervals) else "_")
    return "".join(out)


def test_madgwick_converges_to_a_static_tilt():
    rng = np.random.default_rng(0)
    q_true = _qmul(_quat([1, 0, 0], 0.5), _quat([0, 1, 0], -0.35))
    R = quat_to_matrix(q_true)
    n = int(12 * 100)
    accel = (R.T @ [0, 0, 9.81]) + rng.normal(0, 0.02, (n, 3))
    gyro = rng.normal(0, 0.005, (n, 3))
    q = madgwick(gyro, accel, 100.0, beta=0.1)
    g_est = quat_to_matrix(q[-1]).T @ [0, 0, 1]
    err = np.degrees(np.arccos(np.clip(g_est @ (R.T @ [0, 0, 1]), -1, 1)))
    assert err < 1.0
    g0 = quat_to_matrix(q[0]).T @ [0, 0, 1]
    assert np.degrees(np.arccos(g0 @ (R.T @ [0, 0, 1]))) > 25  # it started far away


def test_madgwick_tracks_a_known_rotation():
    rng = np.random.default_rng(1)
    hz, n = 200.0, 1200
    t = np.arange(n) / hz
    # body rates: spin about z plus a rocking roll; integrate the true quaternion exactly
    omega = np.c_[0.6 * np.cos(2 * t), 0 * t, 0.8 + 0 * t]
    q = [_quat([1, 0, 0], 0.2)]
    for w in omega[:-1]:
        a = np.linalg.norm(w)
        q.append(_qmul(q[-1], _quat(w / a, a / hz)))
    q_true = np.array(q)
    R = quat_to_matrix(q_true)
    accel = np.einsum("nji,j->ni", R, [0, 0, 9.81]) + rng.normal(0, 0.02, (n, 3))
    gyro = omega + rng.normal(0, 0.005, (n, 3))
    q_est = madgwick(gyro, accel, hz, beta=0.033, q0=q_true[0])
    err = np.degrees(quat_angle(q_est, q_true))
    assert err.max() < 3.0, err.max()
    assert np.degrees(quat_angle(q_true[0], q_true[-1])) > 90  # it really did rotate


@pytest.mark.parametrize("dyaw", [0.0, 0.6])
def test_one_block_moved_gets_its_symbol_during_the_move(dyaw):
    t1, t2 = 2.0, 4.5
    states = {"block_yellow": block_motion(8.0, [(t1, t2, (0.0, 0.3, 0.0), dyaw)]),
              "block_red": block_motion(8.0, p0=(0.4, 0.2, 0.02))}
    stamps = np.arange(1, 80) / 10.0
    labels = label_from_states(states, HZ, stamps, ImuConfig(), np.random.default_rng(2))
    expected = _expected(stamps, [(t1, t2)], "Y")
    assert set(labels) == {"_", "Y"}
    # the slow start and end of a min-jerk move may cost a frame at each boundary
    assert sum(a != b for a, b in zip(labels, expected)) <= 2, (labels, expected)
    inner = (stamps > t1 + 0.2) & (stamps < t2 - 0.1)
    assert all(labels[k] == "Y" for k in np.flatnonzero(inner))
    outer = (stamps < t1 - 0.05) | (stamps > t2 + 0.25)
    assert all(labels[k] == "_" for k in np.flatnonzero(outer))


def test_two_blocks_moving_the_larger_change_wins():
    # pink is carried 35 cm while red is nudged 3 cm (as when a block is bumped)
    states = {"block_pink": block_motion(7.0, [(2.0, 5.0, (0.35, 0.0, 0.0), 0.8)]),
              "block_red": block_motion(7.0, [(3.0, 3.8, (0.0, 0.03, 0.0), 0.0)],
                                        p0=(0.3, 0.3, 0.02)),
              "block_blue": block_motion(7.0, [(5.6, 6.4, (0.0, 0.03, 0.0), 0.0)],
                                         p0=(0.2, -0.3, 0.02))}
    stamps = np.arange(1, 70) / 10.0
    labels = label_from_states(states, HZ, stamps, ImuConfig(), np.random.default_rng(3))
    during = (stamps > 2.2) & (stamps < 4.9)
    assert all(labels[k] == "P" for k in np.flatnonzero(during)), labels
    alone = (stamps > 5.8) & (stamps < 6.3)          # blue's nudge, nothing else moving
    assert all(labels[k] == "B" for k in np.flatnonzero(alone)), labels
    assert "R" not in labels


def test_seeded_and_validated():
    states = {"block_green": block_motion(4.0, [(1.0, 2.5, (0.2, 0, 0), 0.0)])}
    stamps = np.arange(1, 40) / 10.0
    a = label_from_states(states, HZ, stamps, ImuConfig(), np.random.default_rng(5))
    assert a == label_from_states(states, HZ, stamps, ImuConfig(), np.random.default_rng(5))
    assert label_agreement(a, a) == 1.0 and label_agreement("GG", "G_") == 0.5
    with pytest.raises(ValueError, match="imu_hz must be"):
        label_from_states(states, 50.0, stamps)
    with pytest.raises(ValueError, match="unknown blocks"):
        label_from_states({"block_black": states["block_green"]}, HZ, stamps)
    with pytest.raises(ValueError, match=r"block_states\['block_green'\]"):
        label_from_states({"block_green": np.zeros((100, 12))}, HZ, stamps)
    with pytest.raises(ValueError, match="ImuConfig.beta"):
        ImuConfig(beta=-1.0)


def test_pybullet_block_carried_and_stacked():
    """Real contacts: green is carried by a constraint and set onto yellow, then left to settle
    (it creeps slowly in the physics; that creep must not read as motion)."""
    import pybullet as p
    cid = p.connect(p.DIRECT)
    try:
        p.setGravity(0, 0, -9.81, physicsClientId=cid)
        p.setPhysicsEngineParameter(fixedTimeStep=1 / 240, numSolverIterations=50,
                                    physicsClientId=cid)
        plane = p.createCollisionShape(p.GEOM_PLANE, physicsClientId=cid)
        p.createMultiBody(0, plane, physicsClientId=cid)
        shape = p.createCollisionShape(p.GEOM_BOX, halfExtents=[0.025, 0.025, 0.02],
                                       physicsClientId=cid)
        bodies = {n: p.createMultiBody(0.1, shape, -1, pos, physicsClientId=cid) for n, pos in
                  (("block_yellow", [0.5, 0, 0.02]), ("block_green", [0.4, 0.2, 0.02]),
                   ("block_blue", [0.3, -0.2, 0.02]))}
        for _ in range(100):
            p.stepSimulation(physicsClientId=cid)
        start, goal = np.array([0.4, 0.2, 0.02]), np.array([0.5, 0.0, 0.06])
        t1, t2, cons = 2.0, 5.7, None
        states = {n: [] for n in bodies}
        for i in range(int(12 * 240)):
            t = i / 240
            if i % 2 == 0:
                for n, b in bodies.items():
                    pos, q = p.getBasePositionAndOrientation(b, physicsClientId=cid)
                    lv, av = p.getBaseVelocity(b, physicsClientId=cid)
                    states[n].append(np.r_[pos, q, lv, av])
            if t1 <= t < t2:
                if cons is None:
                    cons = p.createConstraint(bodies["block_green"], -1, -1, -1, p.JOINT_FIXED,
                                              [0, 0, 0], [0, 0, 0], start, physicsClientId=cid)
                tau = min(1.0, (t - t1) / 3.3)
                s, _ = _min_jerk(tau)
                pos = start + (goal - start) * s + [0, 0, 0.08 * np.sin(np.pi * tau)]
                p.changeConstraint(cons, pos, p.getQuaternionFromEuler([0, 0, 0.5 * s]),
                                   maxForce=50, physicsClientId=cid)
            elif cons is not None:
                p.removeConstraint(cons, physicsClientId=cid)
                cons = None
            p.stepSimulation(physicsClientId=cid)
    finally:
        p.disconnect(cid)
    stamps = np.arange(1, 120) / 10.0
    labels = label_from_states({n: np.array(v) for n, v in states.items()}, 120.0, stamps,
                               ImuConfig(), np.random.default_rng(0))
    expected = _expected(stamps, [(t1, t2)], "G")
    assert sum(a != b for a, b in zip(labels, expected)) <= 3, (labels, expected)
    assert set(labels[int(t2 * 10) + 3:]) == {"_"}


def test_the_named_block_keeps_its_label_while_it_moves():
    # red starts moving while pink's carry slows down: pink keeps the name until red's change
    # is switch_ratio times larger; without that hysteresis red takes over at once
    states = {"block_pink": block_motion(7.0, [(2.0, 5.0, (0.35, 0.0, 0.0), 0.8)]),
              "block_red": block_motion(7.0, [(4.0, 5.4, (0.0, 0.03, 0.0), 0.0)],
                                        p0=(0.3, 0.3, 0.02))}
    stamps = np.arange(1, 70) / 10.0
    sticky = label_from_states(states, HZ, stamps, ImuConfig(), np.random.default_rng(0))
    eager = label_from_states(states, HZ, stamps, ImuConfig(switch_ratio=1.0),
                              np.random.default_rng(0))
    carry = np.flatnonzero((stamps > 2.2) & (stamps <= 4.6))
    assert {sticky[k] for k in carry} == {"P"}
    assert "R" in {eager[k] for k in carry}
    assert sticky.rstrip("_").endswith("R") and eager.rstrip("_").endswith("R")

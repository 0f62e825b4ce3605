"""Minimum-jerk Cartesian paths: exact endpoints, via-points, zero end velocity, slerp."""
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from dsp_primitives.trajectory import CartesianPath, min_jerk

R0 = np.eye(3)
R1 = Rotation.from_euler("xyz", [0.3, -0.2, 1.0]).as_matrix()


def test_endpoints_exact_and_duration_from_speed():
    a, b = np.array([0.4, -0.2, 0.3]), np.array([0.6, 0.2, 0.1])
    path = CartesianPath([a, b], [R0, R1], speed=0.2, angular_speed=10.0)
    assert path.duration == pytest.approx(np.linalg.norm(b - a) / 0.2, rel=1e-3)
    p0, Ra = path.sample(0.0)
    p1, Rb = path.sample(path.duration)
    assert np.allclose(p0, a, atol=1e-12) and np.allclose(p1, b, atol=1e-12)
    assert np.allclose(Ra, R0, atol=1e-9) and np.allclose(Rb, R1, atol=1e-9)
    # clamped outside [0, T]
    assert np.allclose(path.sample(-1.0)[0], a) and np.allclose(path.sample(1e3)[0], b)


def test_straight_line_is_min_jerk():
    a, b = np.zeros(3), np.array([0.3, 0.0, 0.0])
    path = CartesianPath([a, b], [R0, R0], duration=2.0)
    for t in np.linspace(0, 2, 9):
        s, _ = min_jerk(t / 2.0)
        assert np.allclose(path.sample(t)[0], a + s * (b - a), atol=1e-9)
    # peak speed of a min-jerk profile: 1.875 x mean speed, at mid-time
    assert np.linalg.norm(path.velocity(1.0)) == pytest.approx(1.875 * 0.3 / 2.0, rel=1e-6)


def test_passes_via_points_and_rest_at_ends():
    pts = np.array([[0.4, -0.3, 0.2], [0.5, -0.1, 0.45], [0.55, 0.1, 0.4], [0.6, 0.3, 0.15]])
    path = CartesianPath(pts, [R0, R1], speed=0.25)
    t, pos, rots = path.sample_at_rate(500.0)
    for v in pts[1:-1]:
        assert np.min(np.linalg.norm(pos - v, axis=1)) < 2e-3
    assert np.linalg.norm(path.velocity(0.0)) < 1e-12
    assert np.linalg.norm(path.velocity(path.duration)) < 1e-12
    # velocity agrees with finite differences of the sampled positions, is continuous
    fd = np.gradient(pos, t, axis=0)
    vel = np.stack([path.velocity(ti) for ti in t])
    assert np.abs(fd[5:-5] - vel[5:-5]).max() < 5e-3
    assert np.abs(np.diff(vel, axis=0)).max() < 0.01
    assert t[0] == 0.0 and t[-1] == pytest.approx(path.duration)


def test_orientation_slerp_through_key_rotations():
    pts = [[0.4, 0, 0.3], [0.5, 0, 0.3], [0.6, 0, 0.3]]
    Rm = Rotation.from_euler("z", 0.5).as_matrix()
    path = CartesianPath(pts, [R0, Rm, R1], speed=0.1)
    _, _, rots = path.sample_at_rate(200.0)
    angles = [np.min([Rotation.from_matrix(Rm.T @ R).magnitude() for R in rots])]
    assert angles[0] < 0.02
    # slerp: consecutive orientations change smoothly, never jump
    steps = [Rotation.from_matrix(a.T @ b).magnitude() for a, b in zip(rots[:-1], rots[1:])]
    assert max(steps) < 0.05


def test_pure_reorientation_holds_position():
    path = CartesianPath([[0.5, 0, 0.3], [0.5, 0, 0.3]], [R0, R1], angular_speed=0.5)
    assert path.duration == pytest.approx(Rotation.from_matrix(R1).magnitude() / 0.5)
    assert np.allclose(path.sample(path.duration / 2)[0], [0.5, 0, 0.3])


@pytest.mark.parametrize("kwargs,match", [
    (dict(waypoints=[[0, 0, 0]], rotations=[R0, R0]), "waypoints"),
    (dict(waypoints=[[0, 0, 0], [np.nan, 0, 0]], rotations=[R0, R0]), "waypoints"),
    (dict(waypoints=[[0, 0, 0], [1, 0, 0]], rotations=[R0]), "rotations"),
    (dict(waypoints=[[0, 0, 0], [1, 0, 0]], rotations=[R0, 2 * R0]), "rotations"),
    (dict(waypoints=[[0, 0, 0], [1, 0, 0]], rotations=[R0, R0], speed=0.0), "speed"),
    (dict(waypoints=[[0, 0, 0], [1, 0, 0]], rotations=[R0, R0], duration=-1.0), "duration"),
])
def test_bad_input_rejected(kwargs, match):
    with pytest.raises(ValueError, match=match):
        CartesianPath(**kwargs)

"""Cartesian tool paths for the scripted demonstrator: minimum-jerk timing through via-points.

The geometric path is an interpolating cubic spline through the waypoints (start, optional
via-points, goal), parameterised by normalised chord length u in [0, 1], so it passes every
via-point exactly without stopping there. Time enters only through the minimum-jerk profile
u(t) = 10 tau^3 - 15 tau^4 + 6 tau^5 (tau = t / T): velocity and acceleration are zero at both
ends, and a path without via-points is the exact minimum-jerk straight line. Orientation is
interpolated by slerp over the same u, between key rotations placed at the waypoints' u.

Duration: the largest of ``min_duration``, length / ``speed`` (``speed`` is the MEAN tool speed;
the minimum-jerk peak is 1.875 times it) and total rotation angle / ``angular_speed``.
"""
from __future__ import annotations

import numpy as np
from scipy.interpolate import CubicSpline
from scipy.spatial.transform import Rotation, Slerp


def min_jerk(tau):
    """Minimum-jerk phase s(tau) and its derivative ds/dtau, tau clipped to [0, 1]."""
    tau = np.clip(tau, 0.0, 1.0)
    return tau ** 3 * (10 - 15 * tau + 6 * tau ** 2), 30 * tau ** 2 * (1 - tau) ** 2


def _as_rotations(rotations, n: int) -> Rotation:
    mats = [np.asarray(r, dtype=float) for r in rotations]
    for i, m in enumerate(mats):
        if m.shape != (3, 3) or not np.all(np.isfinite(m)) or \
                np.abs(m.T @ m - np.eye(3)).max() > 1e-5 or np.linalg.det(m) < 0:
            raise ValueError(f"rotations[{i}] is not a finite proper 3x3 rotation matrix")
    if len(mats) not in (2, n):
        raise ValueError(f"give 2 rotations (start, goal) or one per waypoint ({n}), "
                         f"got {len(mats)}")
    return Rotation.from_matrix(np.stack(mats))


class CartesianPath:
    """A timed tool path; ``sample(t) -> (pos(3), R(3, 3))`` for t in [0, duration]."""

    def __init__(self, waypoints, rotations, speed: float = 0.15,
                 angular_speed: float = 1.0, min_duration: float = 0.5,
                 duration: float | None = None):
        pts = np.asarray(waypoints, dtype=float)
        if pts.ndim != 2 or pts.shape[1] != 3 or len(pts) < 2 or not np.all(np.isfinite(pts)):
            raise ValueError(f"waypoints must be >= 2 finite 3-D points, got shape {pts.shape}")
        for name, v in (("speed", speed), ("angular_speed", angular_speed),
                        ("min_duration", min_duration)):
            if not (np.isfinite(v) and v > 0):
                raise ValueError(f"{name} must be > 0 and finite, got {v!r}")
        if duration is not None and not (np.isfinite(duration) and duration > 0):
            raise ValueError(f"duration must be > 0 and finite, got {duration!r}")
        # Repeated points would give zero chord steps (a non-increasing spline parameter).
        keep = np.concatenate([[True], np.linalg.norm(np.diff(pts, axis=0), axis=1) > 1e-9])
        rots = _as_rotations(rotations, len(pts))
        if len(rots) == len(pts) and len(pts) > 2:
            rots = rots[np.flatnonzero(keep)]
        pts = pts[keep]
        if len(pts) == 1:      # a pure re-orientation: hold the position
            pts = np.stack([pts[0], pts[0]])
            self._u_knots = np.array([0.0, 1.0])
        else:
            chord = np.linalg.norm(np.diff(pts, axis=0), axis=1)
            self._u_knots = np.concatenate([[0.0], np.cumsum(chord) / chord.sum()])
        self._spline = CubicSpline(self._u_knots, pts, bc_type="natural")
        key_u = self._u_knots if len(rots) == len(pts) else np.array([0.0, 1.0])
        self._slerp = Slerp(key_u, rots)
        uu = np.linspace(0.0, 1.0, 200)
        self.length = float(np.linalg.norm(np.diff(self._spline(uu), axis=0), axis=1).sum())
        self.angle = float(sum((rots[i + 1] * rots[i].inv()).magnitude()
                               for i in range(len(rots) - 1)))
        self.duration = float(duration) if duration is not None else max(
            min_duration, self.length / speed, self.angle / angular_speed)
        self.waypoints = pts

    def _phase(self, t):
        return min_jerk(np.asarray(t, dtype=float) / self.duration)

    def sample(self, t: float) -> tuple[np.ndarray, np.ndarray]:
        """Tool position and rotation at time t (clamped to [0, duration])."""
        u, _ = self._phase(t)
        return self._spline(u), self._slerp(u).as_matrix()

    def velocity(self, t: float) -> np.ndarray:
        """Tool linear velocity (m/s) at time t."""
        u, du = self._phase(t)
        return self._spline(u, 1) * du / self.duration

    def sample_at_rate(self, rate_hz: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Times (N,), positions (N, 3), rotations (N, 3, 3) at ``rate_hz``, both ends included."""
        if not (np.isfinite(rate_hz) and rate_hz > 0):
            raise ValueError(f"rate_hz must be > 0 and finite, got {rate_hz!r}")
        n = max(2, int(np.ceil(self.duration * rate_hz)) + 1)
        t = np.minimum(np.arange(n) / rate_hz, self.duration)
        t[-1] = self.duration
        u, _ = self._phase(t)
        return t, self._spline(u), self._slerp(u).as_matrix()

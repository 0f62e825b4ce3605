"""The arm's own joint state as a second input of the sequence models (beyond the paper).

Why: the labels turn on where the arm goes next, and one camera frame shows the arm small and
often half out of view; the encoders of any real arm report it exactly, at no cost, on the
/joint_states topic the driver already publishes (docs/interfaces.md). A model with
``SeqConfig.joint_dim > 0`` reads, per camera frame, the joint positions and their velocity
since the previous camera frame, appended to the frame's image embedding. This is the robot's
proprioception, not the simulator's object poses: nothing about the scene is read.

One definition serves the offline data (``joint_features`` over an episode's recorded
positions) and the ROS node (``JointFeatures``, one camera frame at a time); the two agree
exactly at the camera rate (tests/test_joint_inputs.py).
"""
from __future__ import annotations

import numpy as np

from sil_common.contract import ARM_JOINTS, CAMERA_HZ, FINGER_JOINTS

#: The joints read, in this order (the data set's ``joint_positions`` columns).
JOINT_NAMES: tuple[str, ...] = ARM_JOINTS + FINGER_JOINTS
#: Per frame: positions, then velocities (rad/s, m/s for the fingers).
JOINT_FEATURES = 2 * len(JOINT_NAMES)


def _positions(q) -> np.ndarray:
    q = np.asarray(q, dtype=np.float64)
    if q.ndim != 2 or q.shape[1] != len(JOINT_NAMES):
        raise ValueError(f"joint positions must be (T, {len(JOINT_NAMES)}) for {JOINT_NAMES}, "
                         f"got shape {q.shape}")
    if not np.all(np.isfinite(q)):
        raise ValueError("joint positions hold non-finite values")
    return q


def _position_vector(q) -> np.ndarray:
    """One state's (J,) positions, checked as ``_positions`` checks a stream."""
    return _positions(np.asarray(q, dtype=np.float64).reshape(1, -1))[0]


def joint_features(positions, hz: float = CAMERA_HZ) -> np.ndarray:
    """(T, J) positions at the camera frames -> (T, 2J) float32 [q, dq/dt]; the first frame's
    velocity is 0 (nothing before it: the episode starts at rest)."""
    q = _positions(positions)
    vel = np.zeros_like(q)
    vel[1:] = np.diff(q, axis=0) * hz
    return np.concatenate([q, vel], axis=1).astype(np.float32)


class JointFeatures:
    """Streaming ``joint_features``: one camera frame's positions and stamp at a time.

    The velocity is taken over the real time since the previous frame, so a dropped camera
    frame gives the same velocity scale as the recorded data (not twice the step)."""

    def __init__(self):
        self.reset()

    def reset(self) -> None:
        self._q: np.ndarray | None = None
        self._t: float | None = None

    def __call__(self, q, stamp_s: float) -> np.ndarray:
        q = _position_vector(q)
        if self._q is None:
            vel = np.zeros_like(q)
        else:
            dt = stamp_s - self._t
            if not dt > 0:
                raise ValueError(f"joint features need increasing stamps: {stamp_s} after "
                                 f"{self._t} (reset for a new episode)")
            vel = (q - self._q) / dt
        self._q, self._t = q, float(stamp_s)
        return np.concatenate([q, vel]).astype(np.float32)


class JointBuffer:
    """The recent joint states by stamp, to pair each camera frame with the arm's state at that
    frame's time (/joint_states comes at >= 50 Hz, the frames at 10 Hz, independently)."""

    def __init__(self, horizon_s: float = 2.0):
        if not horizon_s > 0:
            raise ValueError(f"JointBuffer.horizon_s must be > 0, got {horizon_s!r}")
        self.horizon_s = horizon_s
        self.reset()

    def reset(self) -> None:
        self._t: list[float] = []
        self._q: list[np.ndarray] = []

    def add(self, stamp_s: float, q) -> None:
        q = _position_vector(q)
        if self._t and stamp_s < self._t[-1]:
            self.reset()                # the clock went back (a world reset): a new episode
        self._t.append(float(stamp_s))
        self._q.append(q)
        while self._t[0] < self._t[-1] - self.horizon_s:
            self._t.pop(0)
            self._q.pop(0)

    def at(self, stamp_s: float, tolerance_s: float) -> np.ndarray | None:
        """Positions of the state nearest ``stamp_s``, or None if none lies within
        ``tolerance_s`` of it."""
        if not self._t:
            return None
        i = int(np.argmin(np.abs(np.asarray(self._t) - stamp_s)))
        return self._q[i] if abs(self._t[i] - stamp_s) <= tolerance_s else None

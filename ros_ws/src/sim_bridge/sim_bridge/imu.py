"""Block-stacking labels from simulated IMUs, as in the paper (appendix, "Automatically
Capturing Action Symbols"): each block carries an IMU; its accelerometer and gyro are fused into
a quaternion (Madgwick), the quaternion is quantised, and a block counts as moving while the
quantised quaternion changes or its acceleration departs from gravity. Per camera frame the
moving block with the larger change names the frame; with none moving the frame is `_`.

The IMU signals are made from the physics states only (no demonstrator labels, no plan):
accelerometer = R^T (a - g) with a from finite differences of the world-frame velocity, gyro =
R^T omega, each with white noise and a constant per-block bias. Labelling is offline, so the
motion flag is cleaned non-causally: short gaps are bridged and short blips dropped (the
"short hysteresis"), which keeps labels aligned with the motion instead of trailing it.
"""
from __future__ import annotations

from dataclasses import dataclass, fields
from typing import Mapping

import numpy as np

from sil_common import contract

GRAVITY = np.array([0.0, 0.0, -9.81])
_SYMBOL_OF_BLOCK = {f"block_{colour}": sym for sym, colour in contract.BLOCK_COLOURS.items()}


@dataclass(frozen=True)
class ImuConfig:
    accel_noise: float = 0.02    # m/s^2, white noise sd per axis and sample (MEMS class)
    gyro_noise: float = 0.005    # rad/s
    accel_bias: float = 0.03     # m/s^2, sd of the constant per-axis bias
    gyro_bias: float = 0.01      # rad/s
    # Madgwick gain. Below his 0.033 because the gyro bias is calibrated at rest, and a small
    # gain keeps the tilt from absorbing slow carrying accelerations into "gravity".
    beta: float = 0.003
    calib_s: float = 0.5         # initial rest used to calibrate the gyro bias
    quant_step: float = 0.02     # quaternion component quantisation (~2.3 deg per step)
    window_s: float = 0.3        # quantised-quaternion change measured over this span
    # rad of quantised change that counts as motion: above the 3-cell diagonal (~0.07), so a
    # slow creep (a block settling) flickering across cell borders is not motion
    rot_min: float = 0.1
    accel_min: float = 0.06      # m/s^2 of smoothed acceleration departure that counts as motion
    smooth_s: float = 0.1        # moving average of the acceleration departure
    # running median of the accelerometer, its resting reading: long against a move (a few s)
    # so that the median stays on the rest around it
    baseline_s: float = 8.0
    gap_s: float = 0.35          # motion gaps shorter than this are bridged
    min_run_s: float = 0.15      # motion blips shorter than this are dropped
    speed_ref: float = 0.05      # m/s and rad/s that weigh speed and turn rate in the change
    turn_ref: float = 0.5
    # the block that named the last frame keeps the label while it moves, unless another's
    # change is this many times larger: a carried block that jolts its neighbours keeps its name
    switch_ratio: float = 2.0

    def __post_init__(self) -> None:
        for f in fields(self):
            v = getattr(self, f.name)
            if not isinstance(v, (int, float)) or not np.isfinite(v) or v < 0:
                raise ValueError(f"ImuConfig.{f.name}: must be a finite number >= 0, got {v!r}")
        for name in ("quant_step", "window_s", "rot_min", "accel_min", "calib_s"):
            if getattr(self, name) <= 0:
                raise ValueError(f"ImuConfig.{name}: must be > 0, got {getattr(self, name)!r}")


# ----------------------------------------------------------------------------------------------
# Quaternion helpers (xyzw, as pybullet and the data set store them)
# ----------------------------------------------------------------------------------------------


def quat_to_matrix(q: np.ndarray) -> np.ndarray:
    """(...,4) xyzw -> (...,3,3) rotation, body to world."""
    x, y, z, w = np.moveaxis(np.asarray(q, float), -1, 0)
    return np.stack([
        np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)], -1),
        np.stack([2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)], -1),
        np.stack([2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)], -1),
    ], -2)


def quat_angle(q1: np.ndarray, q2: np.ndarray) -> np.ndarray:
    """Rotation angle (rad) between unit quaternions, sign-invariant."""
    d = np.abs(np.sum(np.asarray(q1) * np.asarray(q2), -1))
    return 2 * np.arccos(np.clip(d, 0.0, 1.0))


# ----------------------------------------------------------------------------------------------
# Sensor model and fusion
# ----------------------------------------------------------------------------------------------


def _check_states(name: str, states: np.ndarray) -> np.ndarray:
    s = np.asarray(states, float)
    if s.ndim != 2 or s.shape[1] != 13 or len(s) < 3 or not np.all(np.isfinite(s)):
        raise ValueError(f"block_states[{name!r}]: expected finite (N>=3, 13) pos, quat xyzw, "
                         f"linvel, angvel; got shape {s.shape}")
    return s


def simulate_imu(states: np.ndarray, imu_hz: float, config: ImuConfig,
                 rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """Accelerometer (N,3) m/s^2 and gyro (N,3) rad/s in the body frame from (N,13) states."""
    s = _check_states("states", states)
    R_T = np.swapaxes(quat_to_matrix(s[:, 3:7]), -1, -2)
    a_world = np.gradient(s[:, 7:10], 1.0 / imu_hz, axis=0)
    accel = np.einsum("nij,nj->ni", R_T, a_world - GRAVITY)
    gyro = np.einsum("nij,nj->ni", R_T, s[:, 10:13])
    accel += rng.normal(0, config.accel_bias, 3) + rng.normal(0, config.accel_noise, accel.shape)
    gyro += rng.normal(0, config.gyro_bias, 3) + rng.normal(0, config.gyro_noise, gyro.shape)
    return accel, gyro


def tilt_quaternion(accel: np.ndarray) -> np.ndarray:
    """The yaw-free orientation (xyzw) whose R^T (0,0,1) is the measured gravity direction."""
    a = np.asarray(accel, float) / np.linalg.norm(accel)
    # Shortest rotation taking body vector a to world z: body-to-world.
    axis = np.cross(a, [0.0, 0.0, 1.0])
    s, c = np.linalg.norm(axis), a[2]
    if s < 1e-9:
        return np.array([0.0, 0.0, 0.0, 1.0]) if c > 0 else np.array([1.0, 0.0, 0.0, 0.0])
    half = np.arctan2(s, c) / 2
    return np.r_[axis / s * np.sin(half), np.cos(half)]


def madgwick(gyro: np.ndarray, accel: np.ndarray, hz: float, beta: float,
             q0: np.ndarray | None = None) -> np.ndarray:
    """Madgwick's IMU filter (gyro + accelerometer, no magnetometer), vectorised over a batch.

    gyro, accel: (N,3) or (B,N,3) body-frame signals; returns (N,4) / (B,N,4) quaternions xyzw
    (body to world). q0 (4,) or (B,4) xyzw defaults to identity. Yaw is unobservable without a
    magnetometer and follows the gyro alone.
    """
    g = np.asarray(gyro, float)
    a = np.asarray(accel, float)
    single = g.ndim == 2
    if single:
        g, a = g[None], a[None]
    if g.shape != a.shape or g.shape[-1] != 3:
        raise ValueError(f"madgwick: gyro {g.shape} and accel {a.shape} must both be (...,N,3)")
    if not hz > 0 or beta < 0:
        raise ValueError(f"madgwick: need hz > 0 and beta >= 0, got hz={hz}, beta={beta}")
    B, N, _ = g.shape
    dt = 1.0 / hz
    q = np.tile([1.0, 0, 0, 0], (B, 1)) if q0 is None else \
        np.broadcast_to(np.asarray(q0, float), (B, 4))[:, [3, 0, 1, 2]].copy()  # internal wxyz
    out = np.empty((B, N, 4))
    an = a / np.maximum(np.linalg.norm(a, axis=-1, keepdims=True), 1e-12)
    for n in range(N):
        q0_, q1, q2, q3 = q.T
        gx, gy, gz = g[:, n].T
        dq = 0.5 * np.stack([-q1 * gx - q2 * gy - q3 * gz,
                             q0_ * gx + q2 * gz - q3 * gy,
                             q0_ * gy - q1 * gz + q3 * gx,
                             q0_ * gz + q1 * gy - q2 * gx], -1)
        ax, ay, az = an[:, n].T
        # Gradient step on f(q) = R(q)^T e_z - a (Madgwick 2010, eqs. 25-26).
        f1 = 2 * (q1 * q3 - q0_ * q2) - ax
        f2 = 2 * (q0_ * q1 + q2 * q3) - ay
        f3 = 2 * (0.5 - q1 * q1 - q2 * q2) - az
        step = np.stack([-2 * q2 * f1 + 2 * q1 * f2,
                         2 * q3 * f1 + 2 * q0_ * f2 - 4 * q1 * f3,
                         -2 * q0_ * f1 + 2 * q3 * f2 - 4 * q2 * f3,
                         2 * q1 * f1 + 2 * q2 * f2], -1)
        norm = np.linalg.norm(step, axis=-1, keepdims=True)
        step = np.where(norm > 1e-12, step / np.maximum(norm, 1e-12), 0.0)
        q = q + (dq - beta * step) * dt
        q /= np.linalg.norm(q, axis=-1, keepdims=True)
        out[:, n] = q[:, [1, 2, 3, 0]]
    return out[0] if single else out


# ----------------------------------------------------------------------------------------------
# Motion flag and labels
# ----------------------------------------------------------------------------------------------


def _runs(flag: np.ndarray, value: bool) -> list[tuple[int, int]]:
    """[start, end) index runs where flag == value."""
    f = np.r_[False, flag == value, False].astype(int)
    d = np.diff(f)
    return list(zip(np.flatnonzero(d == 1), np.flatnonzero(d == -1)))


def _moving_average(x: np.ndarray, n: int) -> np.ndarray:
    if n <= 1:
        return x
    return np.convolve(np.pad(x, (n // 2, n - 1 - n // 2), mode="edge"), np.ones(n) / n, "valid")


def _running_median(x: np.ndarray, window: int, stride: int) -> np.ndarray:
    """Centred running median of (N,d) x, evaluated every ``stride`` samples and interpolated
    (a full-rate median over seconds-long windows costs seconds per episode)."""
    N = len(x)
    centres = np.unique(np.r_[np.arange(0, N, max(stride, 1)), N - 1])
    med = np.stack([np.median(x[max(0, c - window // 2):c + window // 2 + 1], axis=0)
                    for c in centres])
    return np.stack([np.interp(np.arange(N), centres, med[:, i]) for i in range(x.shape[1])], -1)


def motion_signals(q: np.ndarray, accel: np.ndarray, imu_hz: float, config: ImuConfig
                   ) -> tuple[np.ndarray, np.ndarray]:
    """Per IMU sample: the motion flag (N,) and the change (N,) that ranks moving blocks.

    Motion evidence: the quantised quaternion turns by more than ``rot_min`` across
    ``window_s``, or the accelerometer departs from its resting reading (gravity plus bias,
    a running median) by more than ``accel_min``. The departure is taken in the body frame,
    where it needs no orientation estimate: a small tilt error of the fusion would otherwise
    read as a lasting acceleration (0.01 rad ~ 0.1 m/s^2). The change is the block's speed,
    from that acceleration rotated to the world by the fused quaternion and integrated over
    its motion run with zero velocity at both ends (the block rests before and after), plus its
    turn rate: a carried block outranks one that is only jolted, even mid-carry.
    """
    N = len(q)
    qq = np.round(np.asarray(q) / config.quant_step) * config.quant_step
    qq /= np.maximum(np.linalg.norm(qq, axis=-1, keepdims=True), 1e-12)
    h = max(1, int(round(config.window_s * imu_hz / 2)))
    idx = np.arange(N)
    rot = quat_angle(qq[np.minimum(idx + h, N - 1)], qq[np.maximum(idx - h, 0)])
    rest = _running_median(accel, max(3, int(config.baseline_s * imu_hz)), int(imu_hz / 4))
    n_smooth = int(round(config.smooth_s * imu_hz))
    dep = np.stack([_moving_average(accel[:, i] - rest[:, i], n_smooth) for i in range(3)], -1)
    flag = (rot > config.rot_min) | (np.linalg.norm(dep, axis=-1) > config.accel_min)
    lin_s = np.einsum("nij,nj->ni", quat_to_matrix(q), dep)
    gap, min_run = config.gap_s * imu_hz, config.min_run_s * imu_hz
    for s, e in _runs(flag, False):
        if s > 0 and e < N and e - s < gap:
            flag[s:e] = True
    for s, e in _runs(flag, True):
        if e - s < min_run:
            flag[s:e] = False
    speed = np.zeros(N)
    for s, e in _runs(flag, True):
        v = np.cumsum(lin_s[s:e], axis=0) / imu_hz
        v -= np.outer(np.linspace(0, 1, e - s), v[-1])
        speed[s:e] = np.linalg.norm(v, axis=-1)
    change = speed / config.speed_ref + rot / config.window_s / config.turn_ref
    return flag, change


def imu_signals(block_states: Mapping[str, np.ndarray], imu_hz: float, config: ImuConfig,
                rng: np.random.Generator, t0: float = 0.0) -> dict[str, np.ndarray]:
    """The labeller's intermediate signals: names (B,), t (N,), fused q (B,N,4) xyzw,
    quantised q, motion flags (B,N) and changes (B,N)."""
    if not block_states:
        raise ValueError("imu_signals: block_states is empty")
    unknown = sorted(set(block_states) - set(_SYMBOL_OF_BLOCK))
    if unknown:
        raise ValueError(f"imu_signals: unknown blocks {unknown}; expected names from "
                         f"{sorted(_SYMBOL_OF_BLOCK)}")
    if not imu_hz >= 100:
        raise ValueError(f"imu_signals: imu_hz must be >= 100, got {imu_hz!r}")
    names = sorted(block_states)
    states = [_check_states(n, block_states[n]) for n in names]
    if len({len(s) for s in states}) != 1:
        raise ValueError("imu_signals: all blocks need the same number of samples")
    N = len(states[0])
    calib = max(3, int(config.calib_s * imu_hz))
    if N <= calib:
        raise ValueError(f"imu_signals: {N} samples, need more than the {calib} of the "
                         f"calibration rest")
    sensors = [simulate_imu(s, imu_hz, config, rng) for s in states]
    accel = np.stack([a for a, _ in sensors])
    gyro = np.stack([g for _, g in sensors])
    gyro = gyro - gyro[:, :calib].mean(axis=1, keepdims=True)
    q0 = np.stack([tilt_quaternion(a[:calib].mean(axis=0)) for a in accel])
    q = madgwick(gyro, accel, imu_hz, config.beta, q0)
    flags, changes = zip(*(motion_signals(q[b], accel[b], imu_hz, config)
                           for b in range(len(names))))
    return {"names": np.array(names), "t": t0 + np.arange(N) / imu_hz, "q": q,
            "q_quantised": np.round(q / config.quant_step) * config.quant_step,
            "flags": np.stack(flags), "changes": np.stack(changes)}


def label_from_states(block_states: Mapping[str, np.ndarray], imu_hz: float,
                      frame_stamps: np.ndarray, config: ImuConfig = ImuConfig(),
                      rng: np.random.Generator | None = None, t0: float = 0.0) -> str:
    """One BLOCK_TABLE symbol per camera frame from the blocks' physics states.

    block_states: {"block_<colour>": (N,13) world-frame pos, quat xyzw, linvel, angvel}, all
    sampled at ``imu_hz`` starting at sim time ``t0``; frame_stamps (T,) sim seconds. Frame k
    covers the IMU samples in (stamp[k-1], stamp[k]]. The blocks must rest for
    ``config.calib_s`` at the start (gyro bias calibration, like a real IMU's).
    """
    stamps = np.asarray(frame_stamps, float)
    if stamps.ndim != 1 or len(stamps) == 0 or np.any(np.diff(stamps) <= 0):
        raise ValueError("label_from_states: frame_stamps must be a non-empty increasing 1-D array")
    rng = np.random.default_rng() if rng is None else rng
    sig = imu_signals(block_states, imu_hz, config, rng, t0)
    flags, scores, names = sig["flags"], sig["changes"], sig["names"]
    first_dt = stamps[1] - stamps[0] if len(stamps) > 1 else 1.0 / contract.CAMERA_HZ
    edges = np.searchsorted(sig["t"], np.r_[stamps[0] - first_dt, stamps], side="right")
    out, last = [], None
    for k in range(len(stamps)):
        lo, hi = edges[k], edges[k + 1]
        moving = flags[:, lo:hi].any(axis=1) if hi > lo else np.zeros(len(names), bool)
        if not moving.any():
            out.append(contract.NO_ACTION)
            last = None
            continue
        change = np.where(moving, scores[:, lo:hi].mean(axis=1), -np.inf)
        best = int(np.argmax(change))
        if last is not None and moving[last] and \
                change[best] <= config.switch_ratio * max(change[last], 0.0):
            best = last
        last = best
        out.append(_SYMBOL_OF_BLOCK[str(names[best])])
    return "".join(out)


def label_agreement(a: str, b: str) -> float:
    """Fraction of frames where two label strings agree."""
    if len(a) != len(b) or not a:
        raise ValueError(f"label_agreement: need equal non-empty lengths, got {len(a)}, {len(b)}")
    return float(np.mean(np.frombuffer(a.encode(), np.uint8) == np.frombuffer(b.encode(), np.uint8)))

"""Panda kinematics on Pinocchio: forward kinematics, Jacobian, differential and iterative IK.

The model is built from a URDF given by the caller. By default it is the very URDF the PyBullet
world loads (pybullet_data's ``franka_panda/panda.urdf``), so the controller, the demonstrator and
the simulated robot agree on every link; a real arm passes its own description, and then
nothing here needs the simulator installed. The tool frame is ``contract.EE_FRAME`` (the
point between the fingertips), expressed in ``contract.BASE_FRAME`` (``panda_link0``).

Joint vectors: functions accept 7 arm joints or the 9 of ``joint_positions()`` (7 arm + 2
fingers; the fingers do not move the tool frame) and return 7 arm joints.

A ``PandaKinematics`` keeps one Pinocchio ``Data`` buffer: use one instance per thread.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pinocchio as pin

from sil_common import contract

N_ARM = len(contract.ARM_JOINTS)
PANDA_VELOCITY_LIMITS = contract.ARM_VELOCITY_LIMITS
#: The Panda "ready" posture: elbow up, tool pointing down, well inside every joint range.
HOME_Q = (0.0, -np.pi / 4, 0.0, -3 * np.pi / 4, 0.0, np.pi / 2, np.pi / 4)


def default_urdf_path() -> str:
    """The simulated Panda's URDF (the file ``sim_bridge.assets.fast_panda_urdf`` derives the
    world's arm from), for callers that name no URDF of their own."""
    try:
        import pybullet_data    # ships with the simulator: only the default needs it
    except ImportError:
        raise FileNotFoundError("no arm URDF given, and the simulator's Panda (pybullet_data) is "
                                "not installed: pass the arm's URDF (urdf_path)") from None
    return pybullet_data.getDataPath() + "/franka_panda/panda.urdf"


def _positive(name: str, value: float, allow_zero: bool = False) -> None:
    ok = np.isfinite(value) and (value >= 0 if allow_zero else value > 0)
    if not ok:
        raise ValueError(f"IKConfig.{name} must be {'>= 0' if allow_zero else '> 0'} and "
                         f"finite, got {value!r}")


@dataclass(frozen=True)
class IKConfig:
    """Differential-IK settings (damped least squares with a null-space posture term)."""

    damping: float = 0.02            # DLS damping lambda; trades accuracy near singularities
    pos_gain: float = 1.0            # fraction of the position error removed per step (0, 1]
    rot_gain: float = 1.0            # fraction of the orientation error removed per step (0, 1]
    limit_margin: float = 0.03       # rad kept clear of every URDF joint limit
    velocity_scale: float = 1.0      # fraction of the datasheet velocity limits (0, 1]
    posture_gain: float = 0.5        # 1/s pull toward ``home`` inside the task null space
    home: tuple[float, ...] = HOME_Q
    pos_tol: float = 1e-3            # solve_ik success: metres
    rot_tol: float = np.deg2rad(1.0)  # solve_ik success: radians

    def __post_init__(self) -> None:
        _positive("damping", self.damping, allow_zero=True)
        for name in ("pos_gain", "rot_gain", "velocity_scale"):
            v = getattr(self, name)
            if not (np.isfinite(v) and 0 < v <= 1):
                raise ValueError(f"IKConfig.{name} must be in (0, 1], got {v!r}")
        _positive("limit_margin", self.limit_margin, allow_zero=True)
        if self.limit_margin >= 0.3:
            raise ValueError(f"IKConfig.limit_margin must be < 0.3 rad, got {self.limit_margin!r}")
        _positive("posture_gain", self.posture_gain, allow_zero=True)
        _positive("pos_tol", self.pos_tol)
        _positive("rot_tol", self.rot_tol)
        home = np.asarray(self.home, dtype=float)
        if home.shape != (N_ARM,) or not np.all(np.isfinite(home)):
            raise ValueError(f"IKConfig.home must be {N_ARM} finite joint angles, got {self.home!r}")


def _check_target(target_pos, target_R) -> tuple[np.ndarray, np.ndarray]:
    p = np.asarray(target_pos, dtype=float)
    R = np.asarray(target_R, dtype=float)
    if p.shape != (3,) or not np.all(np.isfinite(p)):
        raise ValueError(f"target position must be 3 finite numbers, got {target_pos!r}")
    if R.shape != (3, 3) or not np.all(np.isfinite(R)):
        raise ValueError(f"target rotation must be a finite 3x3 matrix, got {target_R!r}")
    if np.abs(R.T @ R - np.eye(3)).max() > 1e-5 or np.linalg.det(R) < 0:
        raise ValueError(f"target rotation is not a proper rotation matrix: {R.tolist()}")
    return p, R


class PandaKinematics:
    """FK, Jacobian and IK of the tool frame of the Panda (see module docstring)."""

    def __init__(self, urdf_path: str | None = None, ee_frame: str = contract.EE_FRAME):
        urdf_path = urdf_path or default_urdf_path()
        self.model = pin.buildModelFromUrdf(urdf_path)
        self.data = self.model.createData()
        if not self.model.existFrame(ee_frame):
            raise ValueError(f"frame {ee_frame!r} not in {urdf_path}")
        self.ee_id = self.model.getFrameId(ee_frame)
        names = list(self.model.names)[1:]
        if tuple(names[:N_ARM]) != contract.ARM_JOINTS:
            raise ValueError(f"{urdf_path}: joints {names} do not start with {contract.ARM_JOINTS}")
        self.lower = self.model.lowerPositionLimit[:N_ARM].copy()
        self.upper = self.model.upperPositionLimit[:N_ARM].copy()
        self.velocity_limits = np.array(PANDA_VELOCITY_LIMITS)
        self._q = pin.neutral(self.model)

    # -- joint vectors ------------------------------------------------------------------------
    def _full(self, q) -> np.ndarray:
        q = np.asarray(q, dtype=float).ravel()
        if q.shape[0] not in (N_ARM, self.model.nq) or not np.all(np.isfinite(q)):
            raise ValueError(f"joint vector must be {N_ARM} or {self.model.nq} finite values, "
                             f"got {q.tolist()}")
        self._q[:N_ARM] = q[:N_ARM]
        return self._q

    # -- kinematics ---------------------------------------------------------------------------
    def fk(self, q) -> tuple[np.ndarray, np.ndarray]:
        """Tool-frame position (3,) and rotation (3, 3) in the base frame."""
        pin.forwardKinematics(self.model, self.data, self._full(q))
        M = pin.updateFramePlacement(self.model, self.data, self.ee_id)
        return M.translation.copy(), M.rotation.copy()

    def jacobian(self, q) -> np.ndarray:
        """(6, 7) tool-frame Jacobian, rows (v, omega) in base-frame axes (LOCAL_WORLD_ALIGNED)."""
        J = pin.computeFrameJacobian(self.model, self.data, self._full(q), self.ee_id,
                                     pin.LOCAL_WORLD_ALIGNED)
        return J[:, :N_ARM].copy()

    def _fk_jac(self, q) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        # computeFrameJacobian runs forward kinematics itself, so the placement is free after it.
        J = pin.computeFrameJacobian(self.model, self.data, self._full(q), self.ee_id,
                                     pin.LOCAL_WORLD_ALIGNED)[:, :N_ARM]
        M = pin.updateFramePlacement(self.model, self.data, self.ee_id)
        return M.translation, M.rotation, J

    @staticmethod
    def pose_error(pos, R, target_pos, target_R) -> np.ndarray:
        """6-D error (dp, rotation vector of R_target R^T), both in base-frame axes."""
        return np.concatenate([np.asarray(target_pos) - pos, pin.log3(target_R @ R.T)])

    # -- differential IK ----------------------------------------------------------------------
    def step_bounds(self, q7: np.ndarray, dt: float, config: IKConfig) -> tuple[np.ndarray, ...]:
        """Per-joint velocity box for one step: velocity limits, and never past the limits.

        A joint already inside the margin may only move back inward, so a state that starts
        there never makes the arm jump.
        """
        vmax = self.velocity_limits * config.velocity_scale
        lo = np.minimum(np.maximum(-vmax, (self.lower + config.limit_margin - q7) / dt), 0.0)
        hi = np.maximum(np.minimum(vmax, (self.upper - config.limit_margin - q7) / dt), 0.0)
        return lo, hi

    def diff_ik_step(self, q, target_pos, target_R, dt: float,
                     config: IKConfig = IKConfig()) -> np.ndarray:
        """One damped-least-squares step toward the target pose; returns the next 7 arm joints.

        The task velocity asks to remove ``pos_gain`` / ``rot_gain`` of the pose error in ``dt``;
        a posture velocity toward ``config.home`` acts in the null space. Joints that would
        exceed their velocity or position bounds are saturated at the bound and the rest
        re-solved without them (saturation in the null space), so the commanded motion keeps
        its direction where it can and never leaves the box. Unreachable targets are thus
        approached as far as the limits allow.
        """
        if not (np.isfinite(dt) and dt > 0):
            raise ValueError(f"dt must be > 0 and finite, got {dt!r}")
        return self._step(q, *_check_target(target_pos, target_R), dt, config)[0]

    def _step(self, q, p_t, R_t, dt, config) -> tuple[np.ndarray, np.ndarray]:
        """diff_ik_step on checked input; also returns the 6-D error at ``q``."""
        pos, R, J = self._fk_jac(q)
        q7 = self._q[:N_ARM].copy()
        err = self.pose_error(pos, R, p_t, R_t)
        v = np.concatenate([config.pos_gain * err[:3], config.rot_gain * err[3:]]) / dt
        posture = config.posture_gain * (np.asarray(config.home) - q7)
        lo, hi = self.step_bounds(q7, dt, config)
        lam2 = config.damping ** 2
        free = np.ones(N_ARM, dtype=bool)
        dq = np.zeros(N_ARM)
        for _ in range(N_ARM):
            # Damped pseudo-inverse for the task, but the EXACT null-space projector for the
            # posture: a damped projector leaks posture motion into the task and leaves a
            # residual pose error near singular configurations.
            U, sv, Vt = np.linalg.svd(J[:, free], full_matrices=True)
            rest = v - J[:, ~free] @ dq[~free]
            task = Vt[:len(sv)].T @ ((sv / (sv ** 2 + lam2)) * (U[:, :len(sv)].T @ rest))
            Vn = Vt[len(sv):]
            dq[free] = task + Vn.T @ (Vn @ posture[free])
            over = np.maximum(dq - hi, lo - dq)
            over[~free] = -np.inf
            worst = int(np.argmax(over))
            if over[worst] <= 1e-12:
                break
            dq[worst] = np.clip(dq[worst], lo[worst], hi[worst])
            free[worst] = False
            if not free.any():
                break
        return q7 + np.clip(dq, lo, hi) * dt, err

    # -- iterative IK -------------------------------------------------------------------------
    def solve_ik(self, target_pos, target_R, q0=None, config: IKConfig = IKConfig(),
                 max_iters: int = 300, restarts: int = 16, dt: float = 0.05,
                 seed: int = 0) -> tuple[np.ndarray, bool, float]:
        """Iterate ``diff_ik_step`` from ``q0`` (default: home) until within tolerance.

        Returns ``(q7, ok, err)`` with ``err`` = position residual (m) + rotation residual
        (rad). A local solver can stall in a poor basin; up to ``restarts`` further attempts
        start from seeded random postures. On failure the best attempt is returned with ok=False.
        """
        p_t, R_t = _check_target(target_pos, target_R)
        rng = np.random.default_rng(seed)
        starts = [np.array(config.home if q0 is None else self._full(q0)[:N_ARM], dtype=float)]
        margin = config.limit_margin
        starts += [rng.uniform(self.lower + 2 * margin, self.upper - 2 * margin)
                   for _ in range(restarts)]
        best = (starts[0], np.inf)
        for q in starts:
            q, since_best, attempt_best = q.copy(), 0, np.inf
            for _ in range(max_iters):
                q_next, e = self._step(q, p_t, R_t, dt, config)
                ep, er = np.linalg.norm(e[:3]), np.linalg.norm(e[3:])
                if ep <= config.pos_tol and er <= config.rot_tol:
                    return q, True, float(ep + er)
                if ep + er < best[1]:
                    best = (q.copy(), ep + er)
                # A stalled attempt (a joint-limit corner, a singular basin) yields to the next.
                since_best = 0 if ep + er < 0.99 * attempt_best else since_best + 1
                attempt_best = min(attempt_best, ep + er)
                if since_best > 40:
                    break
                q = q_next
        return best[0], False, float(best[1])

    def reachable(self, pos, R, q0=None, config: IKConfig = IKConfig()) -> bool:
        """Whether a joint configuration within the limits (and margin) reaches the pose."""
        return self.solve_ik(pos, R, q0, config)[1]

    def within_limits(self, q, margin: float = 0.0) -> bool:
        q7 = np.asarray(q, dtype=float).ravel()[:N_ARM]
        return bool(np.all(q7 >= self.lower + margin - 1e-12) and
                    np.all(q7 <= self.upper - margin + 1e-12))

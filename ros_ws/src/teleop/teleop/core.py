"""Teleoperation core (ROS-free): an operator's tool twist becomes the arm's next joint target.

Each tick the commanded tool twist (base frame ``panda_link0``, m/s and rad/s) is integrated
over one period into a target tool pose, the position kept inside a workspace box and a reach
sphere, and one damped-least-squares IK step (``PandaKinematics.diff_ik_step``) from the last
commanded joints gives the next 7 joint targets, clamped to the joint limits and to the joint
velocity cap. The target pose is integrated from the last *commanded* pose, not re-read from
the measured joints each tick: re-reading would add the arm's tracking lag (and gravity sag) to
every step, so a steady twist would creep and a zero twist would sink. It is re-anchored to the
measured pose only when input resumes after a hold, when the arm may have been moved.

Tether: an arm held back by contact (a wall, an object) does not move while the operator keeps
pushing. Integrated unchecked, the target would run on (tens of centimetres), the servos would
press ever harder, and the arm would leap there once released. So the target is kept within
``tether_m`` / ``tether_rad`` of the *measured* tool pose (pulled back onto that bound, so motion
along the obstacle still acts), and such a tick's IK step starts from the measured joints: the
setpoint never runs more than the bound ahead of the arm, and a released arm moves on from
where it is.

Deadman: when no valid twist came for ``deadman_s``, the target stays where it was commanded
last (status ``hold``). A twist that is not finite, or faster than ``refuse_factor`` times the
cap, is refused with a reason (a device fault, not an operator's wish); a finite one over the
cap is scaled down to it.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np
import pinocchio as pin

from dsp_primitives.kinematics import N_ARM, IKConfig, PandaKinematics
from sil_common import contract

WAITING = "waiting_for_joint_states"
HOLD = "hold"
MOVING = "moving"

#: The Panda's shoulder (panda_link2's origin, on joint 1's axis), the centre of the reach
#: sphere: the URDF's link1 -> link2 offset is z = 0.333 m.
SHOULDER = (0.0, 0.0, 0.333)


def _finite_positive(cls: str, name: str, value: float) -> None:
    if not (isinstance(value, (int, float)) and math.isfinite(value) and value > 0):
        raise ValueError(f"{cls}.{name} must be > 0 and finite, got {value!r}")


@dataclass(frozen=True)
class TeleopConfig:
    rate_hz: float = contract.CONTROL_HZ   # control ticks per second (one target each)
    deadman_s: float = 0.5                 # no valid twist this long: hold
    max_linear_speed: float = 0.25         # m/s of the tool point, the cap
    max_angular_speed: float = 1.0         # rad/s of the tool frame, the cap
    #: a twist faster than this times the cap is a device fault: refused, not scaled
    refuse_factor: float = 10.0
    # Workspace box for the tool point (m, panda_link0). From sil_common.scene_layout: the
    # table top is z = 0 and a block is grasped 2.5 mm above it; the cabinet's interior ends at
    # x = 0.785; the door handle slides to y = 0.53 when open; the rest pose's tool point lies at
    # x = 0.145. Beyond the Panda's reach the IK approaches as far as it can (max_reach and the
    # anti-windup below keep the target from running away).
    x_min: float = 0.10
    x_max: float = 0.80
    y_min: float = -0.60
    y_max: float = 0.60
    z_min: float = 0.0
    z_max: float = 0.70
    max_reach: float = 0.85                # m from SHOULDER to the tool point
    #: joint velocity cap (rad/s, panda_joint1..7): the datasheet limits the driver enforces
    joint_velocity_cap: tuple[float, ...] = contract.ARM_VELOCITY_LIMITS
    limit_margin: float = 0.03             # rad the IK keeps clear of the URDF joint limits
    posture_gain: float = 0.5              # 1/s null-space pull toward the IK's home posture
    #: when the IK falls this far behind the integrated target (an unreachable pose), the
    #: target is pulled back to what the arm reached, so reversing acts at once
    windup_m: float = 0.02
    windup_rad: float = 0.1
    #: how far the target may lead the measured tool pose (a blocked arm; module docstring);
    #: above one tick's travel at the caps, and above the servos' lag at full speed (~2 cm)
    tether_m: float = 0.04
    tether_rad: float = 0.3
    max_joint_age_s: float = 0.5           # joint state older than this: wait for a fresh one
    #: the arm's URDF; empty: the simulated Panda's (dsp_primitives.kinematics.default_urdf_path)
    urdf_path: str = ""

    def __post_init__(self) -> None:
        c = "TeleopConfig"
        for name in ("rate_hz", "deadman_s", "max_linear_speed", "max_angular_speed",
                     "max_reach", "windup_m", "windup_rad", "tether_m", "tether_rad",
                     "max_joint_age_s"):
            _finite_positive(c, name, getattr(self, name))
        # A bound under one tick's travel would hold back an arm that tracks perfectly.
        for name, cap, unit in (("tether_m", self.max_linear_speed, "m"),
                                ("tether_rad", self.max_angular_speed, "rad")):
            tick = cap / self.rate_hz
            if getattr(self, name) <= tick:
                raise ValueError(f"{c}.{name} ({getattr(self, name)!r}) must exceed one tick's "
                                 f"travel at the cap ({tick:.4g} {unit})")
        if not (math.isfinite(self.refuse_factor) and self.refuse_factor >= 1):
            raise ValueError(f"{c}.refuse_factor must be >= 1, got {self.refuse_factor!r}")
        for axis in "xyz":
            lo, hi = getattr(self, f"{axis}_min"), getattr(self, f"{axis}_max")
            if not (math.isfinite(lo) and math.isfinite(hi) and lo < hi):
                raise ValueError(f"{c}.{axis}_min ({lo!r}) must be < {axis}_max ({hi!r}), "
                                 f"both finite")
        cap = self.joint_velocity_cap
        if len(cap) != N_ARM or not all(math.isfinite(v) and v > 0 for v in cap):
            raise ValueError(f"{c}.joint_velocity_cap must be {N_ARM} values > 0, got {cap!r}")
        if not (math.isfinite(self.limit_margin) and 0 <= self.limit_margin < 0.3):
            raise ValueError(f"{c}.limit_margin must be in [0, 0.3) rad, got "
                             f"{self.limit_margin!r}")
        if not (math.isfinite(self.posture_gain) and self.posture_gain >= 0):
            raise ValueError(f"{c}.posture_gain must be >= 0, got {self.posture_gain!r}")

    @property
    def period_s(self) -> float:
        return 1.0 / self.rate_hz

    @property
    def box(self) -> tuple[np.ndarray, np.ndarray]:
        return (np.array([self.x_min, self.y_min, self.z_min]),
                np.array([self.x_max, self.y_max, self.z_max]))


@dataclass(frozen=True)
class TeleopOutput:
    status: str                          # WAITING | HOLD | MOVING
    q_target: np.ndarray | None = None   # 7 arm joints (rad); None: command nothing
    gripper: float | None = None         # width (m) when the gripper command changed
    limited: str = ""                    # why the target was limited this tick, if it was


class TwistCheck(NamedTuple):
    linear: np.ndarray       # m/s, capped
    angular: np.ndarray      # rad/s, capped
    refused: str = ""        # "" or the drop count it belongs to: twist_non_finite | twist_too_fast
    reason: str = ""         # one line, when refused
    scaled: bool = False     # over a cap and scaled down to it


def check_twist(linear, angular, config: TeleopConfig) -> TwistCheck:
    """The twist capped at the speed limits, or refused with a reason."""
    v = np.asarray(linear, dtype=float).reshape(-1)
    w = np.asarray(angular, dtype=float).reshape(-1)
    if v.shape != (3,) or w.shape != (3,):
        return TwistCheck(v, w, "twist_non_finite", f"twist must have 3 linear and 3 angular "
                                                    f"values, got {v.size} and {w.size}")
    if not (np.all(np.isfinite(v)) and np.all(np.isfinite(w))):
        return TwistCheck(v, w, "twist_non_finite",
                          f"twist is not finite (linear {v.tolist()}, angular {w.tolist()})")
    scaled = False
    out = []
    for vec, cap, unit, what in ((v, config.max_linear_speed, "m/s", "linear"),
                                 (w, config.max_angular_speed, "rad/s", "angular")):
        big = float(np.abs(vec).max())      # scaled first: the norm of 1e300s overflows
        speed = big * float(np.linalg.norm(vec / big)) if big > 0 else 0.0
        if speed > config.refuse_factor * cap:
            return TwistCheck(v, w, "twist_too_fast", f"{what} speed {speed:.4g} {unit} is over "
                              f"{config.refuse_factor:g} x the cap of {cap:g} {unit}")
        # A relative slack keeps an operator who sends exactly the cap from counting as scaled.
        if speed > cap * (1 + 1e-9):
            vec = vec * (cap / speed)
            scaled = True
        out.append(vec)
    return TwistCheck(out[0], out[1], scaled=scaled)


class Teleop:
    """Feed it ``joint_state`` / ``twist`` / ``gripper`` as they arrive, call ``step(now)`` once
    per period. Times are seconds on one clock (the node's: sim time in simulation)."""

    def __init__(self, config: TeleopConfig = TeleopConfig(),
                 kinematics: PandaKinematics | None = None):
        self.config = config
        self.kin = kinematics or PandaKinematics(config.urdf_path or None)
        # The IK saturates joints at their bound inside its solve (the others re-solved), which
        # keeps the tool's direction; capping only afterwards would bend the path.
        self.cap = np.minimum(np.asarray(self.kin.velocity_limits, float),
                              np.asarray(config.joint_velocity_cap, float))
        self.kin.velocity_limits = self.cap
        self.ik = IKConfig(limit_margin=config.limit_margin, posture_gain=config.posture_gain)
        self.lower, self.upper = self.kin.lower.copy(), self.kin.upper.copy()
        self.status = WAITING
        self.dropped = {"twist_non_finite": 0, "twist_too_fast": 0, "joint_states": 0}
        self.scaled = 0
        self.limited = {"workspace": 0, "reach": 0, "windup": 0, "tether": 0}
        self._q_meas: np.ndarray | None = None
        self._t_meas = -math.inf
        self._twist: tuple[np.ndarray, np.ndarray] | None = None
        self._t_twist = -math.inf
        self._q_cmd: np.ndarray | None = None
        self._p_cmd: np.ndarray | None = None
        self._R_cmd: np.ndarray | None = None
        self._grip_wanted: float | None = None
        self._grip_sent: float | None = None

    # -- inputs ---------------------------------------------------------------------------
    def joint_state(self, q, t: float) -> str:
        """The measured arm joints (7, or 9 with the fingers) at time ``t``; '' when taken,
        else the reason it was dropped."""
        q = np.asarray(q, dtype=float).reshape(-1)
        if q.shape[0] < N_ARM or not np.all(np.isfinite(q[:N_ARM])):
            self.dropped["joint_states"] += 1
            return f"joint state must hold {N_ARM} finite arm joints, got {q.tolist()}"
        self._q_meas, self._t_meas = q[:N_ARM].copy(), float(t)
        return ""

    def twist(self, linear, angular, t: float) -> str:
        """The operator's tool twist received at ``t``; '' when taken (capped if over the
        cap), else the reason it was refused. A refused twist does not feed the deadman."""
        c = check_twist(linear, angular, self.config)
        if c.refused:
            self.dropped[c.refused] += 1
            return c.reason
        self.scaled += c.scaled
        self._twist, self._t_twist = (c.linear, c.angular), float(t)
        return ""

    def gripper(self, close: bool) -> None:
        """True: close (width 0.0, the driver stops on the object); False: open fully."""
        self._grip_wanted = 0.0 if close else contract.GRIPPER_MAX_WIDTH

    # -- the tick -------------------------------------------------------------------------
    def step(self, now: float) -> TeleopOutput:
        cfg = self.config
        grip = None
        if self._grip_wanted is not None and self._grip_wanted != self._grip_sent:
            grip = self._grip_sent = self._grip_wanted
        # A joint state may lead this clock a little (it goes out just before its /clock
        # message in simulation); one from the previous episode leads it by far.
        age = now - self._t_meas
        if self._q_meas is None or not (-contract.STAMP_FUTURE_TOLERANCE_S <= age
                                        <= cfg.max_joint_age_s):
            self.status, self._q_cmd = WAITING, None
            return TeleopOutput(WAITING, None, grip)
        # A twist received "after" now is one from before a clock reset (a simulator reset):
        # no input, so the next one re-anchors to wherever the arm is then.
        live = self._twist is not None and 0.0 <= now - self._t_twist <= cfg.deadman_s
        if self._q_cmd is None or (live and self.status != MOVING):
            self._anchor()
        if not live:
            self.status = HOLD
            return TeleopOutput(HOLD, self._q_cmd.copy(), grip)
        self.status = MOVING
        q, why = self._move(*self._twist)
        return TeleopOutput(MOVING, q.copy(), grip, why)

    def _anchor(self) -> None:
        q = np.clip(self._q_meas, self.lower, self.upper)
        self._q_cmd = q
        self._p_cmd, self._R_cmd = self.kin.fk(q)

    def _move(self, v: np.ndarray, w: np.ndarray) -> tuple[np.ndarray, str]:
        cfg, dt = self.config, self.config.period_s
        p, why = self._limit_position(self._p_cmd, self._p_cmd + v * dt)
        R = pin.exp3(w * dt) @ self._R_cmd      # base-frame angular velocity: left-multiplied
        q_prev = self._q_cmd
        p, R, tethered = self._tether(p, R)
        if tethered:
            q_prev = np.clip(self._q_meas, self.lower, self.upper)
            why = why or "tether"
        q = self.kin.diff_ik_step(q_prev, p, R, dt, self.ik)
        q = np.clip(q, q_prev - self.cap * dt, q_prev + self.cap * dt)
        q = np.clip(q, self.lower, self.upper)
        if tethered:
            q = self._tether_joints(q_prev, q)
        p_got, R_got = self.kin.fk(q)
        if np.linalg.norm(p - p_got) > cfg.windup_m:
            p = p_got
            why = why or "windup"
        if np.linalg.norm(pin.log3(R @ R_got.T)) > cfg.windup_rad:
            R = R_got
            why = why or "windup"
        if tethered:        # what the IK reached may lie off the tethered target (saturation)
            p, R, _ = self._tether(p, R)
        if why:
            self.limited[why] += 1
        self._q_cmd, self._p_cmd, self._R_cmd = q, p, R
        return q, why

    def _tether(self, p: np.ndarray, R: np.ndarray) -> tuple[np.ndarray, np.ndarray, bool]:
        """``p``, ``R`` pulled back to within the tether of the measured tool pose; whether
        they had to be."""
        cfg = self.config
        p_meas, R_meas = self.kin.fk(np.clip(self._q_meas, self.lower, self.upper))
        held = False
        d = p - p_meas
        dist = float(np.linalg.norm(d))
        if dist > cfg.tether_m:
            p, held = p_meas + d * (cfg.tether_m / dist), True
        r = pin.log3(R @ R_meas.T)
        angle = float(np.linalg.norm(r))
        if angle > cfg.tether_rad:
            R, held = pin.exp3(r * (cfg.tether_rad / angle)) @ R_meas, True
        return p, R, held

    def _tether_joints(self, q_meas: np.ndarray, q: np.ndarray) -> np.ndarray:
        """``q`` shortened toward ``q_meas`` until its tool pose lies within the tether of the
        measured one: a velocity-capped IK step toward a turned target can swing the tool point
        off the target, and that setpoint would be what a released arm jumps to."""
        cfg = self.config
        p_meas, R_meas = self.kin.fk(q_meas)
        for _ in range(4):
            p, R = self.kin.fk(q)
            over = max(float(np.linalg.norm(p - p_meas)) / cfg.tether_m,
                       float(np.linalg.norm(pin.log3(R @ R_meas.T))) / cfg.tether_rad)
            if over <= 1.0:
                break
            q = q_meas + (q - q_meas) / over
        return q

    def _limit_position(self, p_old: np.ndarray, p_new: np.ndarray) -> tuple[np.ndarray, str]:
        """``p_new`` kept inside the box and the reach sphere. A target that is outside already
        (the arm was anchored there) may only move back in, so anchoring never makes it jump."""
        cfg = self.config
        lo, hi = cfg.box
        lo, hi = np.minimum(lo, p_old), np.maximum(hi, p_old)
        p = np.clip(p_new, lo, hi)
        why = "workspace" if np.any(p != p_new) else ""
        centre = np.asarray(SHOULDER)
        reach = max(cfg.max_reach, float(np.linalg.norm(p_old - centre)))
        d = p - centre
        dist = float(np.linalg.norm(d))
        if dist > reach:
            p = centre + d * (reach / dist)
            why = why or "reach"
        return p, why

    # -- reporting ------------------------------------------------------------------------
    def commanded_pose(self) -> tuple[np.ndarray, np.ndarray] | None:
        """The tool pose (position, rotation) the last target aims at; None before anchoring."""
        if self._p_cmd is None:
            return None
        return self._p_cmd.copy(), self._R_cmd.copy()

"""The reference arm + camera driver's rules (ROS-free): what the sim bridge accepts on
/arm_controller/joint_trajectory and /gripper_controller/command, and how its depth image marks
pixels without a return (docs/interfaces.md, "What a real arm driver must do").

A real driver refuses what the arm cannot do instead of trying: a joint target outside the arm
model's joint range is rejected whole (the arm holds its last target), and the joints never move
faster than ``ArmDriverConfig.max_joint_velocity`` (the Panda datasheet's limits by default),
however far the target is. Gripper commands are metres between the fingers: NaN or infinite
commands are dropped, finite ones outside 0..GRIPPER_MAX_WIDTH clamped. ``scene_for`` is how the
bridge turns its task / seed / scenario parameters into a scene, for a driver that simulates the
world itself.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from sil_common import contract

from . import scenario as scen

_N = len(contract.ARM_JOINTS)


def _seven(name: str, values, positive: bool = False) -> np.ndarray:
    v = np.asarray(values, dtype=float)
    if v.shape != (_N,) or not np.all(np.isfinite(v)) or (positive and np.any(v <= 0)):
        raise ValueError(f"{name} needs {_N} finite{' positive' if positive else ''} values "
                         f"(panda_joint1..7), got {values!r}")
    return v


@dataclass(frozen=True)
class JointLimits:
    """The arm model's joint ranges (rad) and velocity limits (rad/s), panda_joint1..7 order."""

    lower: tuple[float, ...]
    upper: tuple[float, ...]
    velocity: tuple[float, ...]

    def __post_init__(self) -> None:
        lo, hi = _seven("JointLimits.lower", self.lower), _seven("JointLimits.upper", self.upper)
        _seven("JointLimits.velocity", self.velocity, positive=True)
        if np.any(lo >= hi):
            raise ValueError(f"JointLimits: every lower limit must be below its upper one, got "
                             f"lower {self.lower!r}, upper {self.upper!r}")


@dataclass(frozen=True)
class ArmDriverConfig:
    #: rad/s per arm joint: the joints never move faster, whatever the target
    max_joint_velocity: tuple[float, ...] = contract.ARM_VELOCITY_LIMITS
    #: rad a target may lie outside the joint range and still be taken (clamped onto it): a
    #: joint resting at its limit reads a hair beyond it, and a controller stepping from that
    #: reading must not be refused
    limit_tolerance: float = 0.005

    def __post_init__(self) -> None:
        _seven("ArmDriverConfig.max_joint_velocity", self.max_joint_velocity, positive=True)
        if not (isinstance(self.limit_tolerance, (int, float)) and
                0.0 <= self.limit_tolerance <= 0.1):
            raise ValueError(f"ArmDriverConfig.limit_tolerance must be in 0..0.1 rad, got "
                             f"{self.limit_tolerance!r}")


def arm_target(names, positions, limits: JointLimits, tolerance: float) -> np.ndarray:
    """A trajectory point's ``positions`` by ``joint_names`` -> the 7 arm joint targets in
    contract.ARM_JOINTS order, or ValueError saying why the point is refused.

    ``names`` must be the 7 arm joints, each once, in any order: finger joints belong to the
    gripper command, so a trajectory naming them is refused whole (as a joint_trajectory_controller
    configured with the 7 arm joints refuses it). Targets more than ``tolerance`` outside the
    joint range are refused; those within it are clamped onto the range.
    """
    names = list(names)
    unknown = [n for n in names if n not in contract.ARM_JOINTS]
    missing = [n for n in contract.ARM_JOINTS if n not in names]
    repeated = sorted({n for n in names if names.count(n) > 1})
    if unknown or missing or repeated:
        fingers = [n for n in unknown if n in contract.FINGER_JOINTS]
        raise ValueError(f"joint_names {names}: " + "; ".join(
            part for part in (f"unknown {unknown}" if unknown else "",
                              f"missing {missing}" if missing else "",
                              f"repeated {repeated}" if repeated else "",
                              "finger joints are commanded on /gripper_controller/command"
                              if fingers else "") if part))
    pos = np.asarray(positions, dtype=float).ravel()
    if pos.shape != (len(names),) or not np.all(np.isfinite(pos)):
        raise ValueError(f"positions {pos.tolist()} are not {len(names)} finite values")
    q = pos[[names.index(n) for n in contract.ARM_JOINTS]]
    lo, hi = np.asarray(limits.lower), np.asarray(limits.upper)
    out = (q < lo - tolerance) | (q > hi + tolerance)
    if np.any(out):
        raise ValueError("targets outside the joint range: " + ", ".join(
            f"{contract.ARM_JOINTS[i]} {q[i]:.4g} not in [{lo[i]:.4f}, {hi[i]:.4f}]"
            for i in np.flatnonzero(out)))
    return np.clip(q, lo, hi)


def gripper_width(value) -> tuple[float, str | None]:
    """A gripper command (metres between the fingers) -> (width to execute, warning or None).

    NaN and infinite values mean nothing: ValueError (the command is dropped, the fingers keep
    their last command). A finite width outside 0..GRIPPER_MAX_WIDTH is clamped into it, with a
    warning: every such command still says open or close.
    """
    width = float(value)
    if not math.isfinite(width):
        raise ValueError(f"gripper command {width!r} is not a finite width")
    clamped = min(max(width, 0.0), contract.GRIPPER_MAX_WIDTH)
    if clamped != width:
        return clamped, (f"gripper command {width!r} m outside 0..{contract.GRIPPER_MAX_WIDTH} m: "
                         f"executed as {clamped} m")
    return width, None


def scene_for(task: str, seed: int = 0, scenario_file: str = ""):
    """The scene the sim bridge builds for its ``task`` / ``seed`` / ``scenario`` parameters
    (the launcher's --task / --seed / --scenario): the file if one is given (it must be for
    ``task``), else one sampled from ``seed``. A driver that simulates the world itself calls
    this to run the scene the bridge would have run."""
    if scenario_file:
        s = scen.load(scenario_file)
        if s.task != task:
            raise ValueError(f"scenario file {scenario_file} is for task {s.task}, the bridge "
                             f"runs task {task}")
        return s
    return scen.sample_scenario(task, np.random.default_rng(seed))


#: Depth at or beyond this fraction of the camera's far clip plane is "no return".
_FAR_FRACTION = 1.0 - 1e-4


def mark_no_return(depth: np.ndarray, far: float) -> np.ndarray:
    """The renderer's depth (the far clip plane where nothing was hit) -> the contract's depth
    image, where a pixel without a return is 0 (what a RealSense publishes too)."""
    out = np.asarray(depth, dtype=np.float32).copy()
    out[out >= far * _FAR_FRACTION] = 0.0
    return out


class ArmDriver:
    """The command side of the reference driver on a ``World``: checked arm targets, executed
    by the world's position servos under the velocity cap, and gripper widths.

    A target becomes the servos' setpoint at once, replacing the previous one: the joints move
    from where they are measured to be (no interpolation from an earlier setpoint), as fast as
    the servos and the cap allow.
    """

    def __init__(self, world, config: ArmDriverConfig | None = None):
        self.world = world
        self.config = config or ArmDriverConfig()
        self.limits: JointLimits = world.arm_joint_limits()
        self._cap = np.asarray(self.config.max_joint_velocity, dtype=float)

    def command_arm(self, names, positions) -> np.ndarray:
        """Check and execute one trajectory point; ValueError (nothing executed) if refused."""
        q = arm_target(names, positions, self.limits, self.config.limit_tolerance)
        self.world.set_arm_joint_targets(q, max_velocity=self._cap)
        return q

    def command_gripper(self, value) -> str | None:
        """Execute a gripper command; returns a warning when it was clamped, ValueError (nothing
        executed) when it is not a finite number."""
        width, warning = gripper_width(value)
        self.world.set_gripper(width)
        return warning

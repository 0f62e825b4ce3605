"""The 20 Hz controller core (ROS-free): runs one action symbol's primitive, tick by tick.

Each tick (``Controller.step``): joint state (9) + object observations + the active primitive ->
the DS in the phase's target frame gives the next tool position, an orientation DS the next tool
rotation -> ``PandaKinematics.diff_ik_step`` turns them into joint targets within position and
velocity limits (null-space posture toward home). Gripper events fire at phase boundaries
(library.py). The outcome of every tick is a status value, never an exception:

- ``RUNNING`` / ``DONE`` (all phases ended: converged, grasp made, released) / ``IDLE``;
- ``HOLD``: no motion command this tick, because an input is bad (NaN joint state, a stale
  joint state, a target object never seen or not seen for ``max_pose_age_s``);
- ``FAILED_*``: no progress within ``no_progress_s``, phase timeout, grasp missed (the fingers
  closed on nothing), grasp lost (fingers closed while carrying, or the held object seen away
  from the hand), inputs bad for longer than ``max_hold_s``, or (before any motion) a block to
  pick up that has another block on it. A failed primitive stays failed until the next
  ``start``.

Grasp state comes from the finger joints (as a real gripper reports it), object positions only
from the observations passed in: the controller never sees simulator ground truth.
"""
from __future__ import annotations

import enum
from collections import deque
from dataclasses import dataclass, field, replace
from typing import Mapping, NamedTuple, Protocol, runtime_checkable

import numpy as np

from sil_common import contract

from .kinematics import HOME_Q, N_ARM, IKConfig, PandaKinematics
from .library import (BLOCK_HEIGHT, LIBRARY, SPECIAL_TARGETS, Phase, PrimitiveSpec,
                      primitive_spec)


@runtime_checkable
class Primitive(Protocol):
    """A DS in its target frame, target at the origin: what the DS learners provide.

    ``step`` must make the Lyapunov function decrease over one control period (substeps or
    backtracking, speed cap); ``ds.StableDS`` is one.
    """

    def velocity(self, x: np.ndarray) -> np.ndarray: ...

    def step(self, x: np.ndarray, dt: float) -> np.ndarray: ...


class LinearDS:
    """x_dot = -K x (K = k, or diag(k) for per-axis gains) with a speed cap: the baseline
    primitive and the final phase of every learned one (globally stable; the exact per-axis
    exponential decay shrinks every coordinate, so |x|^2 decreases every tick, capped or not)."""

    def __init__(self, k=2.5, vmax: float = 0.3):
        k_arr = np.asarray(k, dtype=float)
        if not (k_arr.ndim <= 1 and np.all(np.isfinite(k_arr)) and np.all(k_arr > 0) and vmax > 0):
            raise ValueError(f"LinearDS needs gains k > 0 (a number or one per axis) and "
                             f"vmax > 0, got {k!r}, {vmax!r}")
        self.k = float(k_arr) if k_arr.ndim == 0 else k_arr
        self.vmax = float(vmax)

    def velocity(self, x):
        v = -self.k * np.asarray(x, dtype=float)
        n = np.linalg.norm(v)
        return v if n <= self.vmax else v * (self.vmax / n)

    def step(self, x, dt):
        x = np.asarray(x, dtype=float)
        dx = x * (np.exp(-self.k * dt) - 1.0)
        n = np.linalg.norm(dx)
        return x + (dx if n <= self.vmax * dt else dx * (self.vmax * dt / n))


class RotationPolicy(Protocol):
    """Converges a tool rotation to a goal rotation: ``step(R, R_goal, dt) -> R_next``."""

    def step(self, R: np.ndarray, R_goal: np.ndarray, dt: float) -> np.ndarray: ...


class ObjectObs(NamedTuple):
    """One perceived object: position (3), quaternion xyzw (4), stamp (s), detected this frame."""

    pos: np.ndarray
    quat: np.ndarray
    stamp: float
    visible: bool


class Status(str, enum.Enum):
    IDLE = "idle"
    RUNNING = "running"
    DONE = "done"
    HOLD = "hold"
    FAILED_NO_PROGRESS = "failed_no_progress"
    FAILED_TIMEOUT = "failed_timeout"
    FAILED_GRASP_MISSED = "failed_grasp_missed"
    FAILED_GRASP_LOST = "failed_grasp_lost"
    FAILED_BAD_INPUT = "failed_bad_input"
    FAILED_PRECONDITION = "failed_precondition"   # the block to pick up has another one on it

    @property
    def failed(self) -> bool:
        return self.value.startswith("failed")


@dataclass(frozen=True)
class ControllerConfig:
    rate_hz: float = contract.CONTROL_HZ
    pos_tol: float = 0.01             # m: a phase has converged within this radius ...
    rot_tol: float = 0.1              # rad: ... and this orientation error
    # rad: a phase blocked at its goal by contact (the library's settle_tol) ends within this
    # orientation error: a cup set down on its support tilts the hand 0.14-0.19 rad, which
    # rot_tol alone turned into no-progress failures although the cup stood at its place
    settle_rot_tol: float = 0.25
    no_progress_s: float = 3.0        # fail when the error has not shrunk for this long
    progress_eps: float = 0.005       # m (+ rad * rot_weight): what counts as progress
    rot_weight: float = 0.1           # m per rad in the progress measure
    max_pose_age_s: float = 3.0       # use an object's last sighting for this long (occlusion)
    max_joint_age_s: float = 0.25     # a joint state older than this is stale
    max_hold_s: float = 2.0           # HOLD longer than this fails the primitive
    open_width: float = contract.GRIPPER_MAX_WIDTH
    close_width: float = 0.0          # commanded; the fingers stop on the object
    min_grasp_width: float = 0.008    # fingers settled below this: nothing between them
    gripper_settle_s: float = 0.4     # fingers must not move for this long to count as settled
    gripper_settle_eps: float = 0.0015  # m of finger width change still counted as settled
    gripper_timeout_s: float = 3.0
    lost_distance: float = 0.05       # held object seen this far from its grasp point: lost
    max_tool_speed: float = 0.5       # m/s cap on the commanded tool motion, whatever the DS says
    final_radius: float = 0.15        # m: inside it a phase switches to the final linear DS; 0: never
    final_gain: float = 2.5           # 1/s: that linear DS's vertical gain (x_dot = -k x) ...
    # ... and its horizontal one: faster, so the hand lines up over a grasp or a place before it
    # comes down (a 2.5 cm offset left by the reach, closed as fast as the descent, put the
    # fingers on the cup's rim: 7 mm of slack per side)
    final_lateral_gain: float = 7.5
    place_clearance: float = 0.12     # m a chosen place spot keeps from other objects
    # After a release, until the tool is ``release_radius`` (m) away horizontally, motions that
    # target anything else do not take the tool below the release point + ``release_clearance``
    # (0: off): an approach starting over a cup just set down came down into it with open
    # fingers and dragged it along (3 of the failures over 80 bench episodes)
    release_clearance: float = 0.04
    release_radius: float = 0.07
    wrist_margin: float = 0.3         # rad: grasp variants keep joint 7 this far inside its range
    cabinet_front_x: float | None = None  # the cabinet opening's plane (x); None: no cabinet
    home_q: tuple[float, ...] = HOME_Q  # where '#' takes the arm (e.g. the world's rest pose)
    #: the arm's URDF, which the kinematics is built from; None: the simulated Panda's
    #: (kinematics.default_urdf_path). A real arm names its own description.
    urdf_path: str | None = None
    ik: IKConfig = IKConfig()

    def __post_init__(self) -> None:
        for name in ("rate_hz", "pos_tol", "rot_tol", "settle_rot_tol", "no_progress_s", "progress_eps",
                     "max_pose_age_s", "max_joint_age_s", "max_hold_s", "open_width",
                     "gripper_settle_s", "gripper_settle_eps", "gripper_timeout_s",
                     "lost_distance", "max_tool_speed", "place_clearance", "final_gain",
                     "final_lateral_gain",
                     "wrist_margin"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and np.isfinite(v) and v > 0):
                raise ValueError(f"ControllerConfig.{name} must be a finite number > 0, got {v!r}")
        for name in ("rot_weight", "close_width", "min_grasp_width", "final_radius",
                     "release_clearance", "release_radius"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and np.isfinite(v) and v >= 0):
                raise ValueError(f"ControllerConfig.{name} must be a finite number >= 0, got {v!r}")
        if not self.close_width < self.min_grasp_width < self.open_width:
            raise ValueError("ControllerConfig: need close_width < min_grasp_width < open_width, "
                             f"got {self.close_width}, {self.min_grasp_width}, {self.open_width}")
        if self.cabinet_front_x is not None and not np.isfinite(self.cabinet_front_x):
            raise ValueError(f"ControllerConfig.cabinet_front_x must be finite or None, got "
                             f"{self.cabinet_front_x!r}")
        home = np.asarray(self.home_q, dtype=float)
        if home.shape != (N_ARM,) or not np.all(np.isfinite(home)):
            raise ValueError(f"ControllerConfig.home_q must be {N_ARM} finite angles, got "
                             f"{self.home_q!r}")
        if self.urdf_path is not None and not (isinstance(self.urdf_path, str) and self.urdf_path):
            raise ValueError(f"ControllerConfig.urdf_path must be a file name or None, got "
                             f"{self.urdf_path!r}")
        if not isinstance(self.ik, IKConfig):
            raise ValueError(f"ControllerConfig.ik must be an IKConfig, got {self.ik!r}")

    @property
    def dt(self) -> float:
        return 1.0 / self.rate_hz


@dataclass
class ControlOutput:
    status: Status
    q_target: np.ndarray | None = None     # 7 arm joint targets; None: send nothing
    gripper: float | None = None           # a gripper width command (event), or None
    symbol: str | None = None
    phase: str | None = None
    message: str = ""
    goal_pos: np.ndarray | None = None     # the current attractor in the base frame
    error: float = float("nan")            # distance to it (m)


@dataclass
class _PhaseState:
    spec: Phase
    t0: float | None = None
    frame: tuple | None = None              # latched target frame (pos, R_f)
    last_frame: tuple | None = None         # the frame of the latest tick
    goal_R: np.ndarray | None = None
    attractor: np.ndarray | None = None
    gripper_since: float | None = None      # the end event fired at this time
    widths: list = field(default_factory=list)
    best: float = np.inf
    best_t: float = 0.0
    final: bool = False                     # switched to the final linear DS (latched)


#: Targets that need no ``places`` entry: perceived objects and the special frames.
TARGETS = contract.MANIP_OBJECTS + contract.BLOCK_OBJECTS + SPECIAL_TARGETS


_CLOCK_SKEW = 0.1   # s an observation's stamp may lead the controller's clock
_ON_TOP_XY = 0.045  # m between block centres for one to rest on another (1.5 block units)
_KEEP_VARIANT_RAD = 0.35   # a grasp variant the tool is this near (rad) is kept (_grasp_variant)
_NOT_ON_TABLE = ("handle",)   # perceived, but never in the way of a place spot


def _finite(a, shape) -> bool:
    a = np.asarray(a, dtype=float)
    return a.shape == shape and bool(np.all(np.isfinite(a)))


class Controller:
    """Runs primitives from ``library.LIBRARY`` with the given learned DS models.

    ``primitives``: DS name -> Primitive (see ``library.load_primitives``). ``places``: fixed
    scene frames that the library's targets name (e.g. ``place_cup_front``), each a base-frame
    position or (N, 3) candidate spots in order of preference: when the phase starts the first
    spot clear of the objects seen is taken. Object targets are looked up in the observations.
    """

    def __init__(self, primitives: Mapping[str, Primitive], places: Mapping[str, np.ndarray],
                 config: ControllerConfig = ControllerConfig(),
                 table: str = contract.MANIP_TABLE.name,
                 kinematics: PandaKinematics | None = None,
                 orientation: RotationPolicy | None = None):
        if table not in LIBRARY:
            raise ValueError(f"unknown symbol table {table!r}")
        bad = [k for k, v in primitives.items() if not isinstance(v, Primitive)]
        if bad:
            raise ValueError(f"primitives {bad} lack velocity(x)/step(x, dt)")
        self.places = {}
        for k, v in places.items():
            a = np.atleast_2d(np.asarray(v, dtype=float))
            if a.ndim != 2 or a.shape[1] != 3 or len(a) == 0 or not np.all(np.isfinite(a)):
                raise ValueError(f"place {k!r} must be a 3-D position or (N, 3) candidates, got "
                                 f"{v!r}")
            self.places[k] = a
        self.primitives = dict(primitives)
        self.config = config
        self.table = table
        self.kin = kinematics or PandaKinematics(config.urdf_path)
        # The null-space posture is the IK config's (the ready pose) except on the way home,
        # where it is the home posture itself, so '#' ends in that joint configuration.
        self._ik_home = replace(config.ik, home=tuple(config.home_q))
        if orientation is None:
            from .ds import OrientationDS     # the one orientation DS (docs/ds.md)
            orientation = OrientationDS()
        self.orientation = orientation
        self._final_ds = LinearDS((config.final_lateral_gain,) * 2 + (config.final_gain,),
                                  config.max_tool_speed)
        self.home_pos, self.home_R = self.kin.fk(np.asarray(config.home_q))
        self.spec: PrimitiveSpec | None = None
        self.status = Status.IDLE
        self.holding: str | None = None
        self._phases: list[_PhaseState] = []
        self._seen: dict[str, ObjectObs] = {}
        self._hold_since: float | None = None
        self._last_cmd: np.ndarray | None = None
        self._held_offset = np.zeros(3)
        self._held_since = -np.inf                          # when the grasp was made
        self._held_rel = None            # the held object's frame in the tool frame (p, R)
        self._let_go: str | None = None                     # what the last "open" released
        self._release: tuple[str, np.ndarray] | None = None  # (object, tool position there)
        # Recent tool positions: a held object's perceived pose is compared with where the tool
        # was when that image was taken, not where it is now. At carrying speed (~0.4 m/s) the
        # camera-to-controller delay alone (0.1-0.2 s) would otherwise read as a lost grasp.
        self._tool_track: deque[tuple[float, np.ndarray]] = deque(maxlen=64)

    # -- lifecycle ----------------------------------------------------------------------------
    def start(self, symbol: str) -> PrimitiveSpec:
        """Begin a symbol's primitive (the previous one, if any, is abandoned)."""
        spec = primitive_spec(symbol, self.table)
        for phase in spec.phases:
            if phase.ds not in self.primitives:
                raise ValueError(f"symbol {symbol!r} phase {phase.name!r} needs DS {phase.ds!r}, "
                                 f"which is not loaded (have: {sorted(self.primitives)})")
            if phase.target not in self.places and phase.target not in TARGETS:
                raise ValueError(f"symbol {symbol!r} phase {phase.name!r}: target "
                                 f"{phase.target!r} is neither an object nor a known place")
        self.spec = spec
        self._phases = [_PhaseState(p) for p in spec.phases]
        self.status = Status.RUNNING if spec.phases else Status.DONE
        self._hold_since = None
        return spec

    def cancel(self) -> None:
        self.spec, self._phases, self.status = None, [], Status.IDLE

    @property
    def phase(self) -> str | None:
        return self._phases[0].spec.name if self._phases else None

    # -- inputs -------------------------------------------------------------------------------
    def reset(self) -> None:
        """Forget everything (a new episode): the primitive, the object memory, the grasp."""
        self.cancel()
        self._seen.clear()
        self._tool_track.clear()
        self.holding, self._last_cmd = None, None
        self._let_go, self._release, self._held_since, self._held_rel = None, None, -np.inf, None

    def _observe(self, objects: Mapping[str, ObjectObs], now: float) -> None:
        for name, ob in objects.items():
            if ob.visible and _finite(ob.pos, (3,)) and _finite(ob.quat, (4,)) \
                    and np.isfinite(ob.stamp):
                prev = self._seen.get(name)
                # A remembered sighting from the future means the clock was reset: drop it.
                if prev is None or ob.stamp >= prev.stamp or prev.stamp > now + _CLOCK_SKEW:
                    self._seen[name] = ob

    def _object(self, name: str, now: float) -> ObjectObs | None:
        ob = self._seen.get(name)
        if ob is None or not -_CLOCK_SKEW <= now - ob.stamp <= self.config.max_pose_age_s:
            return None
        return ob

    def _target_frame(self, ps: _PhaseState, now: float, tool_pos):
        """(position, rotation R_f) of the phase's target frame, or None when not known."""
        if ps.frame is not None:
            return ps.frame
        t, R_f = ps.spec.target, np.eye(3)
        if t == "tool":
            pos = tool_pos.copy()
        elif t == "home":
            pos = self.home_pos
        elif t in self.places:
            pos = self._choose_place(self.places[t], now)
        else:
            ob = self._object(t, now)
            if ob is None:
                return None
            pos, R_f = np.asarray(ob.pos, dtype=float), ps.spec.frame_rotation(ob.quat)
        frame = (pos, R_f)
        if ps.spec.latch or t == "tool" or t in self.places:
            ps.frame = frame
        return frame

    def _stacked_on(self, now: float) -> tuple[str, str] | None:
        """(block this primitive grasps, a block seen resting on it), or None. P executed before
        R stacks pink on red where red stands, which is the goal's stack; an R after it took red
        from under pink (or pink instead) and broke it (closed-loop BLOCKS 008, 015, 017)."""
        grasped = [p.target for p in self.spec.phases if p.on_end == "close"]
        if not grasped or grasped[0] not in contract.BLOCK_OBJECTS or \
                (under := self._object(grasped[0], now)) is None:
            return None
        for name in contract.BLOCK_OBJECTS:
            if name in (grasped[0], self.holding) or (top := self._object(name, now)) is None:
                continue
            d = np.asarray(top.pos, dtype=float) - np.asarray(under.pos, dtype=float)
            if np.hypot(d[0], d[1]) < _ON_TOP_XY and 0.5 * BLOCK_HEIGHT < d[2] < 1.5 * BLOCK_HEIGHT:
                return grasped[0], name
        return None

    def _choose_place(self, candidates: np.ndarray, now: float) -> np.ndarray:
        """The first candidate spot with ``place_clearance`` to every object seen on the table
        (the held one aside), else the one with the most clearance."""
        others = [np.asarray(ob.pos)[:2] for n, ob in self._seen.items()
                  if n != self.holding and n not in _NOT_ON_TABLE and self._object(n, now)]
        if len(candidates) == 1 or not others:
            return candidates[0]
        d = np.linalg.norm(candidates[:, None, :2] - np.array(others)[None], axis=2).min(axis=1)
        return candidates[int(np.argmax(np.minimum(d, self.config.place_clearance)))]

    # -- the tick -----------------------------------------------------------------------------
    def step(self, now: float, joint_positions, objects: Mapping[str, ObjectObs] | None = None,
             joint_stamp: float | None = None) -> ControlOutput:
        """One control tick at time ``now`` (s); see the module docstring for the outcomes."""
        sym = self.spec.symbol if self.spec else None
        self._observe(objects or {}, now)
        if self.status is not Status.RUNNING and self.status is not Status.HOLD:
            return ControlOutput(self.status, symbol=sym)
        q = np.asarray(joint_positions, dtype=float).ravel()
        if q.shape != (N_ARM + 2,) or not np.all(np.isfinite(q)):
            return self._hold(now, f"bad joint state {q.tolist()}")
        if joint_stamp is not None and not (now - joint_stamp <= self.config.max_joint_age_s):
            return self._hold(now, f"joint state is {now - joint_stamp:.3f} s old")
        ps = self._phases[0]
        if ps.t0 is None and len(self._phases) == len(self.spec.phases) and \
                (on := self._stacked_on(now)) is not None:
            return self._finish(Status.FAILED_PRECONDITION, f"{on[1]!r} rests on {on[0]!r}: "
                                f"picking {on[0]!r} up would tear the stack down")
        tool_pos, tool_R = self.kin.fk(q)
        if self._tool_track and self._tool_track[-1][0] > now:   # the clock went back
            self._tool_track.clear()
        self._tool_track.append((now, tool_pos))
        if self._release is not None and \
                np.linalg.norm(tool_pos[:2] - self._release[1][:2]) > self.config.release_radius:
            self._release = None
        width = float(q[N_ARM] + q[N_ARM + 1])
        gripper = None
        frame = self._target_frame(ps, now, tool_pos)
        while frame is not None and ps.t0 is None and self._skipped(ps.spec, frame[0]):
            self._phases.pop(0)               # an only-inside phase for a target outside
            ps = self._phases[0]              # (never the last phase of a primitive)
            frame = self._target_frame(ps, now, tool_pos)
        if frame is None:
            return self._hold(now, f"no recent pose of {ps.spec.target!r}")
        if ps.t0 is None:                     # the phase begins
            self._begin_phase(ps, now, frame, q, tool_pos, tool_R)
            if ps.spec.on_start:
                gripper = self._gripper_event(ps.spec.on_start)
        self._hold_since, self.status = None, Status.RUNNING
        if (lost := self._grasp_lost(width, tool_pos, now)) is not None:
            return self._finish(Status.FAILED_GRASP_LOST, lost)
        p_f, R_f = ps.last_frame = frame
        goal = p_f + R_f @ ps.attractor
        x = ps.spec.ds_state(tool_pos, p_f, R_f, ps.goal_R)
        err = float(np.linalg.norm(x))
        out = dict(symbol=sym, phase=ps.spec.name, goal_pos=goal, error=err, gripper=gripper)
        if ps.gripper_since is not None:       # waiting for the fingers, still converging
            if (failed := self._command(ps, q, x, tool_R, R_f, goal, out)) is not None:
                return failed
            return self._gripper_wait(ps, now, width, out, tool_pos, tool_R)
        ang = float(np.linalg.norm(self.orientation_error(tool_R, ps.goal_R)))
        tol = ps.spec.tol or self.config.pos_tol
        measure = err + self.config.rot_weight * ang
        if measure < ps.best - self.config.progress_eps:
            ps.best, ps.best_t = measure, now
        stalled = now - ps.best_t > self.config.no_progress_s
        # Blocked near the goal by contact (the object set down on its support): that ends it.
        settled = stalled and ps.spec.settle_tol is not None and err <= ps.spec.settle_tol
        if (err <= tol and ang <= self.config.rot_tol) or (settled and ang <= self.config.settle_rot_tol):
            if ps.spec.on_end:
                ps.gripper_since, ps.widths = now, [(now, width)]
                if ps.spec.on_end == "open" and ps.spec.settle_tol is not None:
                    self._set_down(now, tool_pos, tool_R)    # set down on a support, not dropped
                out["gripper"] = self._gripper_event(ps.spec.on_end)
                return self._command(ps, q, x, tool_R, R_f, goal, out) or \
                    ControlOutput(Status.RUNNING, self._last_cmd, **out)
            return self._next_phase(out)
        if stalled:
            return self._finish(Status.FAILED_NO_PROGRESS, f"phase {ps.spec.name!r}: error "
                                f"{err:.3f} m / {ang:.2f} rad, no progress for "
                                f"{self.config.no_progress_s} s", **out)
        if now - ps.t0 > ps.spec.timeout_s:
            return self._finish(Status.FAILED_TIMEOUT, f"phase {ps.spec.name!r} took longer "
                                f"than {ps.spec.timeout_s} s", **out)
        return self._command(ps, q, x, tool_R, R_f, goal, out) or \
            ControlOutput(Status.RUNNING, self._last_cmd, **out)

    # -- pieces of the tick -------------------------------------------------------------------
    def _command(self, ps, q, x, tool_R, R_f, goal, out) -> ControlOutput | None:
        """The DS and orientation step -> joint targets in ``self._last_cmd``; a failure
        output if the model misbehaves, else None."""
        dt = self.config.dt
        try:
            x_next = np.asarray(self._ds(ps, x).step(x, dt), dtype=float)
            R_next = np.asarray(self.orientation.step(tool_R, ps.goal_R, dt), dtype=float)
        except (ValueError, FloatingPointError) as e:
            return self._finish(Status.FAILED_BAD_INPUT, f"DS {ps.spec.ds!r} failed: {e}", **out)
        if not (_finite(x_next, (3,)) and _finite(R_next, (3, 3))):
            return self._finish(Status.FAILED_BAD_INPUT, f"DS {ps.spec.ds!r} returned "
                                f"{x_next.tolist()} (not 3 finite numbers)", **out)
        # Whatever the model does, the commanded tool motion per tick stays within the cap.
        dx = x_next - x
        n = float(np.linalg.norm(dx))
        if n > self.config.max_tool_speed * dt:
            x_next = x + dx * (self.config.max_tool_speed * dt / n)
        p_cmd = goal + R_f @ x_next
        rel = self._release
        r = self.config.release_radius
        # only for a goal away from the release point (F lets the handle go beside the cup G
        # then reaches for: clamped, that reach stalled 6.5 cm short)
        if rel is not None and self.config.release_clearance > 0 and ps.spec.target != rel[0] and \
                np.linalg.norm(p_cmd[:2] - rel[1][:2]) < r and np.linalg.norm(goal[:2] - rel[1][:2]) >= r:
            # no descent below the clearance plane; never a command above the tool (no jump)
            tool_z = (goal + R_f @ x)[2]
            p_cmd[2] = max(p_cmd[2], min(tool_z, rel[1][2] + self.config.release_clearance))
        ik = self._ik_home if ps.spec.style == "home" else self.config.ik
        self._last_cmd = self.kin.diff_ik_step(q, p_cmd, R_next, dt, ik)
        return None

    @staticmethod
    def orientation_error(R, R_goal) -> np.ndarray:
        from pinocchio import log3
        return log3(np.asarray(R_goal).T @ R)

    def _skipped(self, spec: Phase, target_pos) -> bool:
        front = self.config.cabinet_front_x
        return spec.only_inside and (front is None or target_pos[0] < front)

    def _ds(self, ps: _PhaseState, x: np.ndarray) -> Primitive:
        """The phase's learned DS, until the state first enters ``final_radius``; from then on
        (latched) the linear DS. A hybrid switch, not a blend: see docs/controller.md."""
        if not ps.final and float(np.linalg.norm(x)) <= self.config.final_radius:
            ps.final = True
        return self._final_ds if ps.final else self.primitives[ps.spec.ds]

    def _begin_phase(self, ps: _PhaseState, now: float, frame, q, tool_pos, tool_R) -> None:
        spec, R_f = ps.spec, frame[1]
        goal_R = spec.goal_rotation(R_f)
        if goal_R is not None:
            goal_R = self._grasp_variant(goal_R, spec.attractor(goal_R, R_f), frame, q, tool_pos,
                                         tool_R)
        elif spec.style == "home":
            goal_R = self.home_R
        else:
            goal_R = tool_R.copy()
        ps.goal_R = goal_R
        ps.attractor = spec.attractor(goal_R, R_f)
        ps.t0, ps.best, ps.best_t = now, np.inf, now

    def _grasp_variant(self, goal_R, attractor, frame, q, tool_pos, tool_R) -> np.ndarray:
        """Of the two equivalent grasps of the symmetric gripper (turned by pi about the tool
        axis), the nearer one whose wrist angle stays in range. Joint 7 turns the tool about its
        axis, so at the goal it ends near q7 + (the turn about the tool axis) + (the change of
        azimuth about the base, which the wrist undoes); a variant that would drive joint 7 into
        its limit stalls the whole reach (the IK saturates it and the arm twists round it)."""
        from pinocchio import log3
        goal = frame[0] + frame[1] @ attractor
        swing = np.arctan2(goal[1], goal[0]) - np.arctan2(tool_pos[1], tool_pos[0])
        lo = self.kin.lower[N_ARM - 1] + self.config.wrist_margin
        hi = self.kin.upper[N_ARM - 1] - self.config.wrist_margin

        def wrist(G):
            return q[N_ARM - 1] + log3(tool_R.T @ G)[2] + swing

        def cost(G):
            return max(lo - wrist(G), wrist(G) - hi, 0.0), -np.trace(G.T @ tool_R)

        variants = (goal_R, goal_R @ np.diag([-1.0, -1.0, 1.0]))
        # Within a primitive, the hand already holds one variant (the reach before this grasp
        # ended there): keep it if joint 7 stays within its limits, whatever the wrist margin
        # says (the margin is for the first phase's choice, which the whole motion follows).
        # The reach had left joint 7 inside the margin, the grasp flipped to the other variant
        # and turned the open hand by 176 degrees 3 cm above the block (joint 7 stuck, the arm
        # twisting round it), which shoved the block and took it across its long side
        # (closed-loop BLOCKS 017: green fell off the stack).
        edge = self.config.ik.limit_margin
        for G in variants if len(self._phases) < len(self.spec.phases) else ():
            if np.linalg.norm(log3(tool_R.T @ G)) <= _KEEP_VARIANT_RAD and \
                    self.kin.lower[N_ARM - 1] + edge <= wrist(G) <= self.kin.upper[N_ARM - 1] - edge:
                return G
        return min(variants, key=cost)

    def _set_down(self, now: float, tool_pos, tool_R) -> None:
        """Remember the held object where the hand sets it down (rigid in the hand since the
        grasp): the camera rarely sees a block just placed (the hand above it, later the arm in
        front of it), and its last sighting, from before it was moved, made P stack the pink
        block on the red one's old spot (closed-loop BLOCKS, 1 of 20 episodes)."""
        if self.holding is None or self._held_rel is None:
            return
        rel_p, rel_R = self._held_rel
        R = tool_R @ rel_R
        yaw = float(np.arctan2(R[1, 0], R[0, 0]))    # targets use position and yaw only
        self._seen[self.holding] = ObjectObs(tool_pos + tool_R @ rel_p,
                                             np.array([0.0, 0.0, np.sin(yaw / 2), np.cos(yaw / 2)]),
                                             now, True)

    def _gripper_event(self, event: str) -> float:
        if event == "open":
            self._let_go, self.holding = self.holding, None
            return self.config.open_width
        return self.config.close_width

    def _grasp_lost(self, width: float, tool_pos, now: float) -> str | None:
        if self.holding is None:
            return None
        if width < self.config.min_grasp_width:
            return f"the fingers closed ({width * 1000:.1f} mm): {self.holding!r} slipped out"
        ob = self._object(self.holding, now)
        # Only a sighting taken while held, at a time the tool track covers, says where the
        # hand holds it. The block's last sighting is often the one from before the grasp (the
        # hand hides it from then on); compared with the tool's oldest tracked position (the
        # track spans 3.2 s) it read as 15 cm away: 6 false "grasp lost" in 4 of 20 closed-loop
        # BLOCKS episodes, each aborting a carry and dropping the block where it was.
        if ob is not None and ob.stamp >= self._held_since and self._tool_track \
                and ob.stamp >= self._tool_track[0][0] - _CLOCK_SKEW:
            d = float(np.linalg.norm(np.asarray(ob.pos) - self._tool_at(ob.stamp, tool_pos)
                                     - self._held_offset))
            if d > self.config.lost_distance:
                return f"{self.holding!r} seen {d:.3f} m from where the hand holds it"
        return None

    def _tool_at(self, t: float, fallback: np.ndarray) -> np.ndarray:
        """The tool position at time ``t``, interpolated from the recent track."""
        if not self._tool_track:
            return fallback
        ts = np.array([k for k, _ in self._tool_track])
        ps = np.array([p for _, p in self._tool_track])
        return np.array([np.interp(t, ts, ps[:, i]) for i in range(3)])

    def _gripper_wait(self, ps: _PhaseState, now: float, width: float, out: dict, tool_pos,
                      tool_R) -> ControlOutput:
        c = self.config
        ps.widths.append((now, width))
        recent = [w for t, w in ps.widths if t >= now - c.gripper_settle_s]
        settled = (now - ps.gripper_since >= c.gripper_settle_s
                   and max(recent) - min(recent) <= c.gripper_settle_eps)
        closing = ps.spec.on_end == "close"
        if closing and settled:
            if width < c.min_grasp_width:
                return self._finish(Status.FAILED_GRASP_MISSED, f"phase {ps.spec.name!r}: the "
                                    f"fingers closed on nothing ({width * 1000:.1f} mm)", **out)
            # Where the object's frame sits relative to the tool while held: the grasp point.
            self.holding, self._held_offset = ps.spec.target, -(ps.last_frame[1] @ ps.attractor)
            self._held_since = now
            p_f, R_f = ps.last_frame
            self._held_rel = (tool_R.T @ (p_f - tool_pos), tool_R.T @ R_f)
            return self._next_phase(out)
        if not closing and (settled or width >= c.open_width - c.gripper_settle_eps):
            return self._next_phase(out)
        if now - ps.gripper_since > c.gripper_timeout_s:
            return self._finish(Status.FAILED_TIMEOUT, f"phase {ps.spec.name!r}: gripper did "
                                f"not settle in {c.gripper_timeout_s} s", **out)
        return ControlOutput(Status.RUNNING, self._last_cmd, **out)

    def _next_phase(self, out: dict) -> ControlOutput:
        done = self._phases.pop(0)
        if done.spec.on_end == "open" and self._let_go is not None and self._tool_track:
            self._release = (self._let_go, self._tool_track[-1][1].copy())
        if self._phases:
            if self._phases[0].spec.follow:
                self._phases[0].frame = done.last_frame
            return ControlOutput(Status.RUNNING, self._last_cmd, **out)
        return self._finish(Status.DONE, "all phases done", **out)

    def _finish(self, status: Status, message: str, **out) -> ControlOutput:
        self.status = status
        out.setdefault("symbol", self.spec.symbol if self.spec else None)
        return ControlOutput(status, None, message=message, **out)

    def _hold(self, now: float, why: str) -> ControlOutput:
        if self._hold_since is None:
            self._hold_since = now
        sym = self.spec.symbol if self.spec else None
        if now - self._hold_since > self.config.max_hold_s:
            return self._finish(Status.FAILED_BAD_INPUT, f"held {now - self._hold_since:.1f} s: "
                                f"{why}", symbol=sym)
        self.status = Status.HOLD
        return ControlOutput(Status.HOLD, None, symbol=sym, phase=self.phase, message=why)

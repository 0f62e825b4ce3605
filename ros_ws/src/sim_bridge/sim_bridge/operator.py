"""Scripted operator: a stand-in for a person at a teleoperation device (ROS-free core).

It performs a task's plan the way the scripted demonstrator (``sim_bridge.demonstrator``) does
(same plan, approach / grasp / carry / release / retreat geometry, via points, grasp poses,
gripper events), but it cannot command joints: it only moves a tool-point twist (base frame,
m/s and rad/s, saturated at the teleop node's caps) and a gripper open/close, like a person with
a SpaceMouse. Each action becomes a list of ``Step``s (tool-pose waypoints, gripper commands,
waits, label changes) planned when the action starts, from what a person at the cell knows: the
scene as it was set up, where the operator itself put things, and what perception reports. The
steps run closed loop on the measured joint state (forward kinematics): a proportional twist
toward the next waypoint; a grasp counts once the finger width has settled on an object.

Contact: the forearm's wrist housing reaches about 0.13 m to +y of the tool point, so deep in
the cabinet a hand at y > ~-0.02 m touches the open door's edge or the +y wall (the scenes'
"inside" region reaches y = 0.03). The demonstrator pushes on there unaware (its check is on the
commanded pose); the operator, which sees the measured one, counts a waypoint the arm stalls
short of (within ``blocked_tol``) as reached, as a person accepts "as far as it goes", puts the
cup back inside only where the arm fits, and reads the door's opening off the handle perception
reports (a push opens the door further than the operator left it).

``label`` is the operator's own notion of the action in progress, with the demonstrator's
labelling rules; it is written per camera frame for scoring an automatic labeller, never into a
recording.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from sil_common import contract, task_model
from sil_common.scene_layout import (BALL_RADIUS, BLOCK_HEIGHT, BLOCK_SHAPES, CAB_FRONT,
                                     CUP_HEIGHT, DOOR_TRAVEL, DOOR_Y_CLOSED, HANDLE_DY,
                                     HANDLE_GRASP_X, HANDLE_Z, REST_Z)

from . import scenario as scen
from .demonstrator import BLOCK_Z, ENTER_Z, PRE_GRASP, SAFE_Z, top_rotation
from .driver import scene_for

#: Finger width (m) above which a closed gripper holds something (an empty close reaches ~0).
HOLD_WIDTH = 0.004
#: Deep in the cabinet, a top-down hand at y above this (m) brings the forearm's wrist housing
#: within ~5 mm of the open door's edge or the +y wall (measured on the simulated Panda's
#: collision meshes over the "inside" region): where the operator puts the cup back inside.
INSIDE_Y_CLEAR = -0.02
#: Free-space via points stay this far (m) in front of the cabinet face: a jittered midpoint
#: beyond it brought the wrist within 1 cm of the face or the open door's handle.
VIA_X_MAX = CAB_FRONT - 0.10


def _range(name: str, value) -> None:
    lo, hi = value
    if not 0 <= lo <= hi:
        raise ValueError(f"OperatorConfig.{name} must be a range 0 <= lo <= hi, got {value!r}")


@dataclass(frozen=True)
class OperatorConfig:
    task: str = "C"
    seed: int = 0
    scenario: str = ""                   # scenario file; empty: sampled from seed (as the bridge)
    rate_hz: float = 20.0                # twist publication rate
    max_linear_speed: float = 0.25       # m/s: the teleop node's cap
    max_angular_speed: float = 1.0       # rad/s
    travel_speed: tuple[float, float] = (0.18, 0.25)   # m/s drawn per free-space motion
    pos_gain: float = 4.0                # 1/s: twist = gain x remaining error (then capped)
    rot_gain: float = 3.0
    #: how fast the twist may change (m/s^2, rad/s^2), as a hand on the device moves: a turn of
    #: the wrist started at full rate wedged a held block's fingers (they could not open)
    max_linear_accel: float = 1.5
    max_angular_accel: float = 3.0
    stop_tol: float = 0.005              # m: a stopping waypoint is reached
    pass_tol: float = 0.015              # m: a pass-through waypoint (route via point)
    rot_tol: float = 0.05                # rad
    waypoint_timeout_s: float = 10.0     # a waypoint not reached by then fails the episode
    #: a waypoint the tool has stalled short of (moved under stall_m in stall_s) counts as
    #: reached within this distance: the arm is held back by contact (module docstring)
    blocked_tol: float = 0.025
    stall_s: float = 0.5
    stall_m: float = 0.002
    grasp_timeout_s: float = 1.5
    grasp_retries: int = 2
    #: an opened gripper still this much short of fully open after open_timeout_s has jammed on
    #: the object it let go (fingers wedged): close once and open again, up to unjam_tries times
    open_slack: float = 0.01
    open_timeout_s: float = 0.5
    unjam_tries: int = 2
    pause: tuple[float, float] = (0.0, 0.5)          # s of stillness before each later action
    start_idle: tuple[float, float] = (0.7, 1.4)     # s of '_' first
    tail: tuple[float, float] = (1.0, 1.8)           # s of rest once the plan is done
    via_jitter: float = 0.025
    #: perception corrects the operator's memory of an object only when it saw it moved this
    #: much (m) and not more than the far bound (a far-off estimate is a misdetection)
    moved_min: float = 0.01
    moved_max: float = 0.08
    operator_labels_path: str = ""       # where the per-frame labels go (node only)

    def __post_init__(self) -> None:
        contract.task_spec(self.task)
        if not (math.isfinite(self.rate_hz) and 1.0 <= self.rate_hz <= 200.0):
            raise ValueError(f"OperatorConfig.rate_hz must be in 1..200, got {self.rate_hz!r}")
        for k in ("max_linear_speed", "max_angular_speed", "pos_gain", "rot_gain",
                  "max_linear_accel", "max_angular_accel", "stop_tol",
                  "pass_tol", "rot_tol", "waypoint_timeout_s", "grasp_timeout_s",
                  "blocked_tol", "stall_s", "stall_m", "open_slack", "open_timeout_s"):
            v = getattr(self, k)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
                raise ValueError(f"OperatorConfig.{k} must be > 0, got {v!r}")
        for k in ("travel_speed", "pause", "start_idle", "tail"):
            _range(k, getattr(self, k))
        if self.travel_speed[0] <= 0 or self.travel_speed[1] > self.max_linear_speed:
            raise ValueError(f"OperatorConfig.travel_speed {self.travel_speed!r} must lie in "
                             f"(0, max_linear_speed={self.max_linear_speed}]")
        if self.blocked_tol < max(self.stop_tol, self.pass_tol):
            raise ValueError(f"OperatorConfig.blocked_tol ({self.blocked_tol!r}) must be >= "
                             f"stop_tol and pass_tol")
        if self.grasp_retries < 0 or self.unjam_tries < 0 or self.via_jitter < 0 or \
                not 0 <= self.moved_min < \
                self.moved_max:
            raise ValueError("OperatorConfig: grasp_retries >= 0, unjam_tries >= 0, "
                             "via_jitter >= 0 and 0 <= moved_min < moved_max needed")


# ----------------------------------------------------------------------------------------------
# Steps
# ----------------------------------------------------------------------------------------------

@dataclass(frozen=True)
class Move:
    """Drive the tool point to ``pos`` with rotation ``R``; ``stop`` waypoints are reached to
    ``stop_tol`` and held for ``settle`` s, others are passed at ``pass_tol``."""
    pos: np.ndarray
    R: np.ndarray
    speed: float
    stop: bool = True
    settle: float = 0.0


@dataclass(frozen=True)
class Grip:
    """Close (and wait for a grasp of ``obj`` to settle) or open (and wait ``settle`` s)."""
    close: bool
    obj: str | None = None
    settle: float = 0.0


@dataclass(frozen=True)
class Wait:
    seconds: float


@dataclass(frozen=True)
class Label:
    symbol: str


@dataclass(frozen=True)
class Note:
    """Update the operator's memory once the steps before it are done: ``obj`` is now at
    ``pos``/``yaw``; ``door`` the door joint."""
    obj: str | None = None
    pos: np.ndarray | None = None
    yaw: float | None = None
    door: float | None = None
    carried: tuple[str, ...] = ()      # objects that move with ``obj`` (the ball in the cup)


Step = Move | Grip | Wait | Label | Note


@dataclass
class Belief:
    """Where the operator believes things are: object name -> (position, yaw); door joint."""
    objects: dict = field(default_factory=dict)
    door: float = 0.0

    @classmethod
    def from_scenario(cls, sc: scen.Scenario) -> "Belief":
        objs = {n: (np.array([pl.x, pl.y, REST_Z[n]]), float(pl.yaw))
                for n, pl in sc.objects.items()}
        return cls(objs, DOOR_TRAVEL if sc.door == "open" else 0.0)

    def handle(self) -> np.ndarray:
        return np.array([HANDLE_GRASP_X, DOOR_Y_CLOSED + HANDLE_DY + self.door, HANDLE_Z])


def episode_plan(task: str, seed: int, scenario_file: str = "") -> tuple[scen.Scenario, list]:
    """The scene the sim bridge builds for (task, seed, scenario) and the plan for it. The
    sampled scene comes from ``default_rng(seed)`` exactly as ``driver.scene_for`` draws it; the
    plan is drawn from the same generator afterwards (as datagen draws scene and plan)."""
    sc = scene_for(task, seed, scenario_file)
    rng = np.random.default_rng(seed)
    if not scenario_file:
        scen.sample_scenario(task, rng)          # advance past the scene's draws
    return sc, task_model.plan(task, task_model.state_from_scenario(sc.to_dict()), rng)


def _inside(pt) -> bool:
    return pt[0] > CAB_FRONT - 0.03


class Planner:
    """Turns each action into steps from the current tool pose and the belief, mirroring the
    demonstrator's motions (``Demonstrator.route``, ``approach``, ``pick``, ``carry_to``...)."""

    def __init__(self, cfg: OperatorConfig, belief: Belief, rng: np.random.Generator):
        self.cfg, self.b, self.rng = cfg, belief, rng

    def speed(self) -> float:
        return float(self.rng.uniform(*self.cfg.travel_speed))

    def via(self, point) -> np.ndarray:
        j = self.cfg.via_jitter
        return np.asarray(point, float) + self.rng.uniform(-j, j, 3) * (1, 1, 0.5)

    def grasp_pose(self, name: str) -> tuple[np.ndarray, np.ndarray]:
        if name == "handle":
            return self.b.handle(), top_rotation(np.pi / 2)
        pos, yaw = self.b.objects[name]
        if name == "cup":
            k = np.round((np.pi / 2 - yaw) / (np.pi / 2))
            return pos + (0, 0, CUP_HEIGHT - 0.02), top_rotation(yaw + k * np.pi / 2)
        if name == "ball":
            return pos.copy(), top_rotation(np.pi / 2 + self.rng.uniform(-0.2, 0.2))
        shape = BLOCK_SHAPES[name.removeprefix("block_")]
        c, s = np.cos(yaw), np.sin(yaw)
        off = shape.grasp_offset() + pad_clearance(shape)
        g = pos + (c * off[0] - s * off[1], s * off[0] + c * off[1], BLOCK_HEIGHT / 2 - BLOCK_GRIP)
        return g, top_rotation(yaw + (np.pi / 2 if shape.grasp_axis == "y" else 0.0))

    # -- routes ------------------------------------------------------------------------------
    def route(self, cur, goal, R, z_in: float = ENTER_Z, z_out: float = SAFE_Z,
              speed: float | None = None, settle: float = 0.15) -> list[Step]:
        """Up, over the table at z_out (bent through a jittered midpoint), through the cabinet
        opening at z_in, then to ``goal`` (``Demonstrator.route``)."""
        cur, goal = np.asarray(cur, float), np.asarray(goal, float)
        sp = speed or self.speed()
        out: list[Step] = []
        if _inside(cur):
            for pt in ((cur[0], cur[1], z_in), (CAB_FRONT - 0.10, cur[1], z_in)):
                out.append(Move(np.array(pt), R, 0.15))
            cur = out[-1].pos
        hz = z_out if _inside(goal) else max(z_out, goal[2])
        stage = np.array((CAB_FRONT - 0.10, goal[1], hz) if _inside(goal) else
                         (goal[0], goal[1], hz))
        if cur[2] < hz - 0.02:
            cur = np.array((cur[0], cur[1], hz))
            out.append(Move(cur, R, sp, stop=False))
        stage = self.via(stage) if _inside(goal) else stage
        mid = self.via((cur + stage) / 2)
        mid[0] = min(mid[0], max(VIA_X_MAX, cur[0], stage[0]))
        out.append(Move(mid, R, sp, stop=False))
        out.append(Move(stage, R, sp, stop=_inside(goal)))
        if _inside(goal):
            out += [Move(np.array(pt), R, sp) for pt in
                    ((CAB_FRONT - 0.10, goal[1], z_in), (goal[0], goal[1], z_in))]
        out.append(Move(goal, R, sp, settle=settle))
        return out

    def retreat(self, cur, R, up: float = 0.06) -> list[Step]:
        cur = np.asarray(cur, float)
        out = [Move(cur + (0, 0, up), R, 0.15)]
        if _inside(cur):
            out.append(Move(np.array((CAB_FRONT - 0.10, cur[1], max(cur[2] + up, ENTER_Z))),
                            R, 0.15))
        return out

    # -- actions -----------------------------------------------------------------------------
    def approach(self, cur, name: str) -> tuple[list[Step], np.ndarray, np.ndarray]:
        g, R = self.grasp_pose(name)
        steps = [Grip(False)] + self.route(cur, g + (0, 0, PRE_GRASP), R,
                                           z_out=max(SAFE_Z, g[2] + 0.1))
        return steps, g, R

    def pick(self, name: str, g, R) -> list[Step]:
        return [Move(g, R, 0.07, settle=0.2), Grip(True, name, settle=0.15)]

    def free_spot(self, name: str, region: str) -> scen.Placement:
        taken = {n: scen.Spot(_region_of(n, p), float(p[0]), float(p[1]))
                 for n, (p, _) in self.b.objects.items() if n != name}
        if name == "cup":
            taken.pop("ball", None) if self._ball_in_cup() else None
        for _ in range(50):
            pl = scen.sample_placements([name], {name: region}, self.rng, taken=taken)[name]
            if region != "inside" or pl.y <= INSIDE_Y_CLEAR:
                return pl
        return pl           # nowhere clear: as far as the arm goes (blocked_tol)

    def _ball_in_cup(self) -> bool:
        if "ball" not in self.b.objects or "cup" not in self.b.objects:
            return False
        return float(np.hypot(*(self.b.objects["ball"][0][:2] - self.b.objects["cup"][0][:2]))) \
            < 0.02

    def action(self, a: str, cur) -> list[Step]:
        """Every step of manipulation action ``a`` from tool position ``cur``: the approach
        under APPROACH_OF[a], then the action's own symbol until release and retreat."""
        if a in "ABD":
            return self._move(cur, "cup" if a in "AD" else "ball",
                              "inside" if a == "D" else "front", a)
        if a == "C":
            g_steps, g, R = self.approach(cur, "ball")
            cup, _ = self.b.objects["cup"]
            above = np.array([cup[0], cup[1], CUP_HEIGHT + BALL_RADIUS + 0.03])
            lift = g + (0, 0, 0.04)
            return g_steps + [Label(a)] + self.pick("ball", g, R) + [
                Move(lift, R, 0.1, settle=0.05)] + self.route(
                lift, above + (0, 0, 0.03), R, z_in=g[2] + 0.06, settle=0.15) + [
                Move(above, R, 0.06, settle=0.2), Grip(False, settle=0.5),
                Note("ball", np.array([cup[0], cup[1], 0.025]), 0.0)] + \
                self.retreat(above, R) + [Label(contract.NO_ACTION)]
        g_steps, g, R = self.approach(cur, "handle")
        target = DOOR_TRAVEL if a == "E" else 0.0
        dq = target - self.b.door
        pulled = g + (0, dq, 0)
        return g_steps + [Label(a)] + self.pick("handle", g, R) + [
            Move(pulled, R, 0.12, settle=0.25), Grip(False, settle=0.2), Note(door=target)] + \
            self.retreat(pulled, R, up=0.08) + [Label(contract.NO_ACTION)]

    def _move(self, cur, name: str, region: str, a: str) -> list[Step]:
        target = self.free_spot(name, region)
        g_steps, g, R = self.approach(cur, name)
        pos, yaw = self.b.objects[name]
        goal_g = np.array([target.x, target.y, REST_Z[name] + 0.003]) + (g - pos)
        lift = g + (0, 0, 0.04)
        carried = ("ball",) if name == "cup" and self._ball_in_cup() else ()
        return g_steps + [Label(a)] + self.pick(name, g, R) + [
            Move(lift, R, 0.1, settle=0.05)] + self.route(
            lift, goal_g + (0, 0, 0.03), R, z_in=goal_g[2] + 0.045) + [
            Move(goal_g, R, 0.06, settle=0.2), Grip(False, settle=0.3),
            Note(name, np.array([target.x, target.y, REST_Z[name]]), yaw, carried=carried)] + \
            self.retreat(goal_g, R) + [Label(contract.NO_ACTION)]

    def block(self, letter: str, cur, target) -> list[Step]:
        """``Demonstrator.act_block``: `_` while the hand goes to the block, the letter while
        the block moves, `_` again once it is let go. ``target``: (x, y, z, yaw) of the block."""
        name = f"block_{contract.BLOCK_COLOURS[letter]}"
        g, R = self.grasp_pose(name)
        pos, yaw = self.b.objects[name]
        tx, ty, tz, tyaw = target
        R_goal = top_rotation(tyaw + (np.pi / 2 if BLOCK_SHAPES[name.removeprefix("block_")]
                                      .grasp_axis == "y" else 0.0))
        # The block turns with the hand, and top_rotation folds the hand's yaw modulo pi: the
        # turn is the hand's own (tyaw - yaw, or that plus pi), and so is the block's final yaw.
        # An off-centre grasp (the T's) turned by the unfolded angle would land the block a
        # grasp offset or two beside its target.
        turn = float(np.arctan2(*(R_goal @ R.T)[[1, 0], 0]))
        d = g - pos
        c, s = np.cos(turn), np.sin(turn)
        goal_g = np.array([tx, ty, tz + 0.003]) + (c * d[0] - s * d[1], s * d[0] + c * d[1], d[2])
        end_yaw = float(np.angle(np.exp(1j * (yaw + turn))))
        return [Label(contract.NO_ACTION), Grip(False)] + self.route(
            cur, g + (0, 0, 0.05), R, z_out=BLOCK_Z) + self.pick(name, g, R) + [
            Label(letter), Move(g + (0, 0, 0.05), R, 0.12, settle=0.05)] + self.route(
            g + (0, 0, 0.05), goal_g + (0, 0, 0.05), R_goal, z_out=BLOCK_Z, settle=0.0) + [
            Move(goal_g, R_goal, 0.06, settle=0.2), Grip(False, settle=0.25),
            Note(name, np.array([tx, ty, tz]), end_yaw), Label(contract.NO_ACTION),
            Move(goal_g + (0, 0, 0.05), R_goal, 0.15, stop=False)]

    def block_target(self, letter: str) -> tuple[float, float, float, float]:
        """Yellow, red and blue at fresh table spots; green and pink on their base where the
        operator believes it stands (``Demonstrator._block_targets``)."""
        base = {"G": "Y", "P": "R"}.get(letter)
        if base:
            pos, yaw = self.b.objects[f"block_{contract.BLOCK_COLOURS[base]}"]
            return float(pos[0]), float(pos[1]), float(pos[2] + BLOCK_HEIGHT), yaw
        name = f"block_{contract.BLOCK_COLOURS[letter]}"
        taken = {n: scen.Spot("table", float(p[0]), float(p[1]))
                 for n, (p, _) in self.b.objects.items() if n != name}
        pl = scen.sample_placements([name], {name: "table"}, self.rng, taken=taken)[name]
        return pl.x, pl.y, BLOCK_HEIGHT / 2, pl.yaw


#: How deep (m) below a block's top the tool point grips it: 3 mm deeper than the demonstrator's
#: 15 mm. A block that rides a millimetre up between the fingers (a wrist turn while carried)
#: meets the fingers' inward bulge above the pads and wedges there, so the hand cannot open.
BLOCK_GRIP = 0.018
#: How far (m) the grasp point moves along the fingers' width, away from block cells that lie
#: diagonally beside the grasped one. A Panda finger is ~3.3 cm wide, over a 3 cm cell: on the
#: T's stem its side rubbed the bar's face and wedged there, so the hand could not open.
PAD_CLEARANCE = 0.004


def pad_clearance(shape) -> np.ndarray:
    """Shift (m, block frame) of the grasp point along the fingers' width, away from cells that
    lie diagonally beside the grasped one (where a finger's side overlaps them), or zero."""
    cells = set(shape.cells)
    g = np.asarray(shape.grasp_cell, float)
    # The fingers close along grasp_axis and stand one cell away on that axis; their width
    # runs along the other axis and spills a little past the cell at both ends.
    along = np.array((0, 1) if shape.grasp_axis == "x" else (1, 0))
    across = np.array((1, 0) if shape.grasp_axis == "x" else (0, 1))
    shift = 0
    for side in (-1, 1):
        for end in (-1, 1):
            c = g + side * across + end * along
            if np.all(c == np.round(c)) and (int(c[0]), int(c[1])) in cells:
                shift -= end
    return PAD_CLEARANCE * np.sign(shift) * along


def _region_of(name: str, pos) -> str:
    if name.startswith("block_"):
        return "table"
    return "inside" if _inside(pos) else "front"


# ----------------------------------------------------------------------------------------------
# Closed loop
# ----------------------------------------------------------------------------------------------

def rotvec(R_err: np.ndarray) -> np.ndarray:
    """The rotation vector of a rotation matrix (axis x angle)."""
    c = np.clip((np.trace(R_err) - 1) / 2, -1.0, 1.0)
    angle = math.acos(c)
    w = np.array([R_err[2, 1] - R_err[1, 2], R_err[0, 2] - R_err[2, 0], R_err[1, 0] - R_err[0, 1]])
    if angle < 1e-9:
        return 0.5 * w
    if math.pi - angle < 1e-4:       # near a half turn: the axis from the symmetric part
        M = (R_err + np.eye(3)) / 2
        axis = M[:, int(np.argmax(np.diag(M)))]
        return angle * axis / np.linalg.norm(axis)
    return angle / (2 * math.sin(angle)) * w


def saturate(v: np.ndarray, cap: float) -> np.ndarray:
    n = float(np.linalg.norm(v))
    return v * (cap / n) if n > cap else v


def twist_toward(pos, R, move: Move, cfg: OperatorConfig) -> tuple[np.ndarray, np.ndarray]:
    """Proportional tool twist (linear, angular; base frame) toward ``move``'s pose, capped by
    the waypoint's speed (itself within the teleop cap) and the angular cap."""
    lin = saturate(cfg.pos_gain * (np.asarray(move.pos) - pos),
                   min(move.speed, cfg.max_linear_speed))
    # Faster than the position gain near the goal would still leave the orientation to finish
    # alone; the rotation has its own gain and cap.
    ang = saturate(cfg.rot_gain * rotvec(np.asarray(move.R) @ np.asarray(R).T),
                   cfg.max_angular_speed)
    return lin, ang


@dataclass(frozen=True)
class Command:
    linear: np.ndarray
    angular: np.ndarray
    gripper_close: bool | None = None      # None: no change this tick


ZERO = np.zeros(3)


class Operator:
    """The operator's loop: ``step(now, tool_pos, tool_R, width, poses)`` once per tick returns
    the twist to publish (and a gripper command when it changes); ``label`` and ``done``."""

    def __init__(self, cfg: OperatorConfig, kin=None):
        from dsp_primitives.kinematics import HOME_Q as READY_Q
        from dsp_primitives.kinematics import PandaKinematics
        self.cfg = cfg
        self.kin = kin or PandaKinematics()
        self.scenario, self.plan = episode_plan(cfg.task, cfg.seed, cfg.scenario)
        self.blocks = scen.scene_family(cfg.task) == "blocks"
        self.belief = Belief.from_scenario(self.scenario)
        # The operator's own variation (speeds, via points, pauses) from a stream of its own.
        self.rng = np.random.default_rng([cfg.seed, 7])
        self.planner = Planner(cfg, self.belief, self.rng)
        self.ready = self.kin.fk(READY_Q)
        self.label = contract.NO_ACTION
        self.done = False
        self.error: str | None = None
        self.action_index = -1
        self._steps: list[Step] = [Wait(float(self.rng.uniform(*cfg.start_idle)))]
        self._step_t0: float | None = None
        self._settle_t0: float | None = None
        self._grip_cmd: bool | None = None
        self._sent_grip: bool | None = None
        self._width_hist: list[tuple[float, float]] = []
        self._retries = 0
        self._unjams = 0
        self._unjam_t0: float | None = None
        self._pick: tuple | None = None         # (name, g, R) of the grasp in progress
        self._pos = self._R = None
        self._pos_hist: list[tuple[float, np.ndarray]] = []
        self._twist = (ZERO, ZERO, None)            # last twist sent and its time
        #: waypoints counted as reached while the arm was held back short of them
        self.blocked = 0
        #: gripper openings that jammed and were closed and opened again
        self.unjammed = 0

    # -- helpers -----------------------------------------------------------------------------
    def _fail(self, why: str) -> Command:
        self.error, self.done = why, True
        self._steps = []
        return Command(ZERO, ZERO)

    def observe_poses(self, poses: dict) -> None:
        """Perception (name -> (pos, yaw) of visible objects) corrects the belief about an
        object only where it clearly moved, as a person trusts memory unless seeing otherwise."""
        for name, (pos, yaw) in poses.items():
            if self._pick and self._pick[0] == name:
                continue
            if name == "handle":
                door = float(pos[1]) - (DOOR_Y_CLOSED + HANDLE_DY)
                if self.cfg.moved_min < abs(door - self.belief.door) < self.cfg.moved_max:
                    self.belief.door = door
                continue
            if name not in self.belief.objects:
                continue
            old, old_yaw = self.belief.objects[name]
            d = float(np.linalg.norm(np.asarray(pos[:2]) - old[:2]))
            if self.cfg.moved_min < d < self.cfg.moved_max:
                self.belief.objects[name] = (np.array([pos[0], pos[1], old[2]]),
                                             old_yaw if name == "ball" else float(yaw))

    def _next_action(self) -> None:
        self.action_index += 1
        i = self.action_index
        if i >= len(self.plan):
            # The plan is done and every grasp held: the goal as the operator sees it.
            self.label = contract.NO_ACTION if self.blocks else contract.TERMINAL
            self._steps = [Move(self.ready[0], self.ready[1], self.planner.speed()),
                           Wait(float(self.rng.uniform(*self.cfg.tail)))]
            return
        a = self.plan[i]
        self.label = contract.NO_ACTION if self.blocks else contract.APPROACH_OF[a]
        steps: list[Step] = []
        cur = self._pos
        if i == 0:       # from the tucked rest pose to the ready pose first
            steps.append(Move(self.ready[0], self.ready[1], self.planner.speed()))
            cur = self.ready[0]
        else:
            steps.append(Wait(float(self.rng.uniform(*self.cfg.pause))))
        if self.blocks:
            steps += self.planner.block(a, cur, self.planner.block_target(a))
        else:
            steps += self.planner.action(a, cur)
        self._steps = steps

    def _width_settled(self, now: float) -> bool:
        h = [w for t, w in self._width_hist if now - t <= 0.15]
        return len(h) >= 3 and max(h) - min(h) < 0.0005

    # -- the loop ----------------------------------------------------------------------------
    def step(self, now: float, pos, R, width: float, poses: dict | None = None) -> Command:
        """One tick at time ``now`` (s) with the measured tool pose, finger width (m) and the
        visible objects' perceived (pos, yaw)."""
        if self.done:
            return Command(ZERO, ZERO)
        self._pos, self._R = np.asarray(pos, float), np.asarray(R, float)
        self._width_hist = [(t, w) for t, w in self._width_hist if now - t <= 0.5] + \
            [(now, float(width))]
        self._pos_hist = [(t, p) for t, p in self._pos_hist
                          if now - t <= 2 * self.cfg.stall_s] + [(now, self._pos)]
        if poses:
            self.observe_poses(poses)
        for _ in range(100):            # instantaneous steps (labels, notes) do not take a tick
            if not self._steps:
                if self.action_index >= len(self.plan):
                    self.done = True
                    return Command(ZERO, ZERO)
                self._next_action()
                continue
            st = self._steps[0]
            if self._step_t0 is None:
                self._step_t0 = now
            out = self._run(st, now, width)
            if out is not None:
                return self._with_gripper(self._slew(out, now))
            self._steps.pop(0)
            self._step_t0 = self._settle_t0 = self._unjam_t0 = None
            self._unjams = 0
        return self._with_gripper(self._slew(Command(ZERO, ZERO), now))

    def _slew(self, cmd: Command, now: float) -> Command:
        """``cmd``'s twist moved from the last one sent by no more than the accelerations
        allow over the time since."""
        lin0, ang0, t0 = self._twist
        dt = min(max(now - t0, 0.0), 1.0 / self.cfg.rate_hz) if t0 is not None else 0.0
        lin = lin0 + saturate(cmd.linear - lin0, self.cfg.max_linear_accel * dt)
        ang = ang0 + saturate(cmd.angular - ang0, self.cfg.max_angular_accel * dt)
        self._twist = (lin, ang, now)
        return Command(lin, ang, cmd.gripper_close)

    def _with_gripper(self, cmd: Command) -> Command:
        if self._grip_cmd is not None and self._grip_cmd != self._sent_grip:
            self._sent_grip = self._grip_cmd
            return Command(cmd.linear, cmd.angular, self._grip_cmd)
        return cmd

    def _run(self, st: Step, now: float, width: float) -> Command | None:
        """The command for this tick, or None when ``st`` is complete."""
        elapsed = now - self._step_t0
        if isinstance(st, Label):
            self.label = st.symbol
            return None
        if isinstance(st, Note):
            if st.obj is not None:
                old = self.belief.objects[st.obj]
                shift = st.pos - old[0]
                self.belief.objects[st.obj] = (st.pos, old[1] if st.yaw is None else st.yaw)
                for c in st.carried:
                    p, y = self.belief.objects[c]
                    self.belief.objects[c] = (p + (shift[0], shift[1], 0.0), y)
            if st.door is not None:
                self.belief.door = st.door
            self._pick = None
            return None
        if isinstance(st, Wait):
            return None if elapsed >= st.seconds else Command(ZERO, ZERO)
        if isinstance(st, Grip):
            return self._grip(st, now, elapsed, width)
        return self._move(st, now, elapsed, width)

    def _grip(self, st: Grip, now: float, elapsed: float, width: float) -> Command | None:
        cfg = self.cfg
        if not st.close:
            if self._unjam_t0 is not None:          # closed for a moment, then open afresh
                if now - self._unjam_t0 < 0.3:
                    return Command(ZERO, ZERO)
                self._unjam_t0, self._step_t0, elapsed = None, now, 0.0
            self._grip_cmd = False
            opened = width >= contract.GRIPPER_MAX_WIDTH - cfg.open_slack
            if self._sent_grip is False and elapsed >= st.settle:
                if opened or self._unjams >= cfg.unjam_tries:
                    return None
                if elapsed >= st.settle + cfg.open_timeout_s:
                    self._unjams += 1
                    self.unjammed += 1
                    self._unjam_t0, self._grip_cmd = now, True
            return Command(ZERO, ZERO)
        self._grip_cmd = True
        if self._settle_t0 is None:
            if elapsed > 0.2 and self._width_settled(now) and width > HOLD_WIDTH:
                self._settle_t0 = now
            elif elapsed > self.cfg.grasp_timeout_s or (elapsed > 0.3 and width <= HOLD_WIDTH):
                return self._regrasp(st.obj)
            return Command(ZERO, ZERO)
        return None if now - self._settle_t0 >= st.settle else Command(ZERO, ZERO)

    def _regrasp(self, name: str) -> Command | None:
        """A missed grasp: open, back up above the object, look again, and go down again."""
        if self._retries >= self.cfg.grasp_retries or self._pick is None:
            return self._fail(f"grasp of {name!r} did not hold after {self._retries} retries")
        self._retries += 1
        _, g, R = self._pick
        self._grip_cmd = False
        up = Move(g + (0, 0, PRE_GRASP), R, 0.1)
        g2, R2 = self.planner.grasp_pose(name)
        if name == "ball":
            R2 = R
        self._pick = (name, g2, R2)
        self._steps[0:1] = [Grip(False, settle=0.3), up, Move(g2 + (0, 0, PRE_GRASP), R2, 0.1),
                            Move(g2, R2, 0.07, settle=0.2), Grip(True, name, settle=0.15)]
        self._step_t0 = self._settle_t0 = None
        return Command(ZERO, ZERO)

    def _move(self, st: Move, now: float, elapsed: float, width: float) -> Command | None:
        if self._sent_grip is True and self._pick is not None and width <= HOLD_WIDTH:
            return self._fail(f"lost {self._pick[0]!r} while carrying it")
        if self._pick is None and self._steps[1:2] and isinstance(self._steps[1], Grip) and \
                self._steps[1].close:
            self._pick = (self._steps[1].obj, st.pos, st.R)
        err = float(np.linalg.norm(st.pos - self._pos))
        rerr = float(np.linalg.norm(rotvec(st.R @ self._R.T)))
        tol = self.cfg.stop_tol if st.stop else self.cfg.pass_tol
        rtol = self.cfg.rot_tol if st.stop else 3 * self.cfg.rot_tol
        if self._settle_t0 is None and err <= tol and rerr <= rtol:
            self._settle_t0 = now
        elif self._settle_t0 is None and err <= self.cfg.blocked_tol and rerr <= rtol and \
                self._stalled(now, elapsed):
            self._settle_t0 = now
            self.blocked += 1
        if self._settle_t0 is not None and now - self._settle_t0 >= st.settle:
            return None
        if elapsed > self.cfg.waypoint_timeout_s:
            return self._fail(f"tool could not reach {np.round(st.pos, 3).tolist()} in "
                              f"{self.cfg.waypoint_timeout_s} s (off by {err:.3f} m, "
                              f"{rerr:.2f} rad)")
        lin, ang = twist_toward(self._pos, self._R, st, self.cfg)
        return Command(lin, ang)

    def _stalled(self, now: float, elapsed: float) -> bool:
        """The tool has moved less than ``stall_m`` over the last ``stall_s`` of this step."""
        cfg = self.cfg
        if elapsed < cfg.stall_s or now - self._pos_hist[0][0] < cfg.stall_s - 1e-6:
            return False
        pts = np.array([p for t, p in self._pos_hist if now - t <= cfg.stall_s + 1e-6])
        return float(np.linalg.norm(pts - pts[-1], axis=1).max()) < cfg.stall_m

    def waypoints(self) -> list[Step]:
        """The steps still to run in the current action (for inspection and tests)."""
        return list(self._steps)


# ----------------------------------------------------------------------------------------------
# The operator's labels file
# ----------------------------------------------------------------------------------------------

OPERATOR_FORMAT = "sil-operator-labels"


def operator_record(op: Operator, stamps_ns, symbols) -> dict:
    """The ``<id>.operator.json`` content: one symbol per camera frame stamp, and the outcome
    as the operator sees it (it never knows the simulator's goal check)."""
    if len(stamps_ns) != len(symbols):
        raise ValueError(f"{len(stamps_ns)} stamps but {len(symbols)} symbols")
    return {"format": OPERATOR_FORMAT, "task": op.cfg.task, "seed": op.cfg.seed,
            "plan": list(op.plan), "done": bool(op.done), "error": op.error,
            "blocked_waypoints": int(op.blocked), "unjammed_releases": int(op.unjammed),
            "frame_stamps_ns": [int(s) for s in stamps_ns], "symbols": "".join(symbols)}


def write_json_atomic(path: str, obj: dict) -> None:
    """Write ``obj`` whole: a temp file beside ``path``, then a rename onto it."""
    import json
    import os
    import tempfile
    d = os.path.dirname(os.path.abspath(path))
    os.makedirs(d, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=".tmp-", suffix=".json", dir=d)
    try:
        with os.fdopen(fd, "w") as f:
            json.dump(obj, f)
            f.write("\n")
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise


def load_operator_record(path) -> dict:
    """A ``<id>.operator.json`` file, checked; ValueError naming the file and the field."""
    import json
    try:
        d = json.loads(open(path).read())
    except (OSError, ValueError) as e:
        raise ValueError(f"operator labels {path}: cannot read ({e})") from None
    if not isinstance(d, dict) or d.get("format") != OPERATOR_FORMAT:
        raise ValueError(f"operator labels {path}: format is not {OPERATOR_FORMAT!r}")
    st, sy = d.get("frame_stamps_ns"), d.get("symbols")
    if not isinstance(st, list) or not isinstance(sy, str) or len(st) != len(sy):
        raise ValueError(f"operator labels {path}: frame_stamps_ns and symbols must have one "
                         f"entry per frame")
    return d

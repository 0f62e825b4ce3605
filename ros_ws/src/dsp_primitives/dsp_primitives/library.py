"""The primitive library: what the controller runs for each action symbol, in one table.

A symbol's primitive is a short sequence of phases. Each phase runs ONE stable DS in ONE target
frame and may fire a gripper event at its start or end (``Phase`` below).

- ``target``: an object that perception reports (``cup``, ``ball``, ``handle``, ``block_*``), a
  fixed frame of the scene given to the controller (``place_*``, ``handle_open`` ...), ``tool``
  (the tool position when the phase starts) or ``home`` (the tool pose of the home posture).
- Target frame: at the target's position, with the base's axes (``frame="position"``; the cup,
  ball and handle do not turn) or turned by the object's yaw (``frame="yaw"``, blocks). With R_f
  that frame's rotation, the DS state is ``x = R_f^T (p_tool - p_target) - attractor``: the DS
  converges to x = 0, the attractor, which is ``offset`` (backed off by ``PREGRASP`` along the
  approach axis for a pre-grasp). An object target is tracked every tick (a moved object moves
  the attractor, no re-planning) unless ``latch`` freezes it when the phase starts; ``follow``
  keeps the frame the previous phase ended with (lowering onto the spot the carry chose).
- ``only_inside``: the phase runs only for a target beyond ``ControllerConfig.cabinet_front_x``
  (reaching into the cabinet goes through the opening, not through its walls).
- ``style``: the tool orientation at the goal: ``top`` (tool z down, turned by ``yaw`` in the
  target frame), ``keep`` (the orientation when the phase starts: carry what you hold as you
  grasped it) or ``home``. A parallel gripper is symmetric, so a grasp may be taken turned by
  180 deg about the tool axis: the controller takes whichever is nearer the current tool.
- ``on_end``: ``close`` ends the phase when the grasp is made (fingers settled on an object),
  ``open`` when released; without an event the phase ends when the DS has converged.

Grasp points and orientations follow the scripted demonstrator (sim_bridge.demonstrator), so
demonstrations expressed in these target frames train the DS named by ``ds``; the learned models
are models/primitives/<ds>.npz (``load_primitives``).
"""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from types import MappingProxyType

import numpy as np

from sil_common import contract
from sil_common import scene_layout as layout

GRIPPER_EVENTS = (None, "open", "close")
STYLES = ("top", "keep", "home")
FRAMES = ("position", "yaw")


def tool_rotation(approach, fingers) -> np.ndarray:
    """Tool rotation whose z axis is ``approach`` and whose y axis (the fingers' travel) is
    ``fingers`` made orthogonal to it. Columns: tool x, y, z in the base frame."""
    z = np.asarray(approach, float) / np.linalg.norm(approach)
    y = np.asarray(fingers, float) - z * (np.asarray(fingers, float) @ z)
    y /= np.linalg.norm(y)
    return np.column_stack([np.cross(y, z), y, z])


#: Grasp orientations (before the phase's ``yaw``). Every grasp is top-down, as the
#: demonstrator's: the Panda cannot hold its hand horizontal near table height. At yaw 0 the
#: fingers travel along the base y axis, as in the ready posture (joint 7 mid-range).
STYLE_ROTATION = MappingProxyType({
    "top": tool_rotation((0, 0, -1), (0, -1, 0)),
})
#: How far the pre-grasp pose stands back from the grasp pose, along the tool's approach axis.
PREGRASP = 0.06
SPECIAL_TARGETS = ("tool", "home")


def quat_yaw(quat_xyzw) -> float:
    """Rotation about the base z axis of a quaternion (x, y, z, w)."""
    x, y, z, w = np.asarray(quat_xyzw, dtype=float)
    return float(np.arctan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z)))


def yaw_rotation(yaw: float) -> np.ndarray:
    c, s = np.cos(yaw), np.sin(yaw)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


@dataclass(frozen=True)
class Phase:
    name: str
    ds: str
    target: str
    offset: tuple[float, float, float] = (0.0, 0.0, 0.0)
    style: str = "keep"
    frame: str = "position"           # target-frame axes: base axes, or the object's yaw
    yaw: float = 0.0                  # finger-axis yaw of the grasp in the target frame (rad)
    pregrasp: bool = False            # stop PREGRASP short of offset along the approach axis
    latch: bool = False               # freeze the target frame when the phase starts
    follow: bool = False              # keep the previous phase's (final) target frame
    only_inside: bool = False         # skipped unless the target stands in the cabinet
    on_start: str | None = None       # gripper event: "open" | "close" | None
    on_end: str | None = None
    tol: float | None = None          # convergence radius (m); None: the controller's default
    settle_tol: float | None = None   # stalled (no progress) within this radius also ends it
    timeout_s: float = 20.0

    def __post_init__(self) -> None:
        if not self.name or not self.ds or not self.target:
            raise ValueError(f"Phase needs a name, a ds and a target, got {self!r}")
        off = np.asarray(self.offset, dtype=float)
        if off.shape != (3,) or not np.all(np.isfinite(off)):
            raise ValueError(f"Phase {self.name!r}: offset must be 3 finite numbers, got "
                             f"{self.offset!r}")
        if self.style not in STYLES:
            raise ValueError(f"Phase {self.name!r}: style {self.style!r} not in {STYLES}")
        if self.frame not in FRAMES:
            raise ValueError(f"Phase {self.name!r}: frame {self.frame!r} not in {FRAMES}")
        if self.pregrasp and self.style not in STYLE_ROTATION:
            raise ValueError(f"Phase {self.name!r}: pregrasp needs a grasp style, got "
                             f"{self.style!r}")
        if not np.isfinite(self.yaw):
            raise ValueError(f"Phase {self.name!r}: yaw must be finite, got {self.yaw!r}")
        for k in ("on_start", "on_end"):
            if getattr(self, k) not in GRIPPER_EVENTS:
                raise ValueError(f"Phase {self.name!r}: {k} {getattr(self, k)!r} not in "
                                 f"{GRIPPER_EVENTS}")
        if self.only_inside and self.on_end:
            raise ValueError(f"Phase {self.name!r}: a phase that may be skipped cannot end with "
                             f"a gripper event")
        if self.tol is not None and not (np.isfinite(self.tol) and self.tol > 0):
            raise ValueError(f"Phase {self.name!r}: tol must be > 0, got {self.tol!r}")
        if self.settle_tol is not None and not (np.isfinite(self.settle_tol)
                                                and self.settle_tol >= (self.tol or 0.0)):
            raise ValueError(f"Phase {self.name!r}: settle_tol must be finite and >= tol, got "
                             f"{self.settle_tol!r}")
        if not (np.isfinite(self.timeout_s) and self.timeout_s > 0):
            raise ValueError(f"Phase {self.name!r}: timeout_s must be > 0, got {self.timeout_s!r}")

    def frame_rotation(self, quat_xyzw) -> np.ndarray:
        """R_f of this phase's target frame for an object with orientation ``quat_xyzw``."""
        return yaw_rotation(quat_yaw(quat_xyzw)) if self.frame == "yaw" else np.eye(3)

    def ds_state(self, tool_pos, target_pos, frame_R, goal_R) -> np.ndarray:
        """The DS state x of a tool position (the attractor is x = 0). Record demonstrations
        with this, so they train the DS exactly as the controller will run it."""
        return (np.asarray(frame_R).T @ (np.asarray(tool_pos) - np.asarray(target_pos))
                - self.attractor(goal_R, frame_R))

    def goal_rotation(self, frame_R: np.ndarray) -> np.ndarray | None:
        """Tool orientation at the goal for a grasp style (None for keep/home)."""
        if self.style not in STYLE_ROTATION:
            return None
        return frame_R @ yaw_rotation(self.yaw) @ STYLE_ROTATION[self.style]

    def attractor(self, goal_R: np.ndarray | None, frame_R: np.ndarray) -> np.ndarray:
        """The attractor in the target frame: ``offset``, backed off for a pre-grasp."""
        off = np.asarray(self.offset, dtype=float)
        if self.pregrasp:
            off = off - PREGRASP * (frame_R.T @ goal_R[:, 2])
        return off


@dataclass(frozen=True)
class PrimitiveSpec:
    symbol: str
    meaning: str
    phases: tuple[Phase, ...]

    def __post_init__(self) -> None:
        if self.phases and self.phases[-1].only_inside:
            raise ValueError(f"primitive {self.symbol!r}: its last phase cannot be skippable")

    def ds_names(self) -> set[str]:
        return {p.ds for p in self.phases}


# ----------------------------------------------------------------------------------------------
# The table
# ----------------------------------------------------------------------------------------------
# Grasp points in the target frames (metres), as the demonstrator grasps. The cup frame sits at
# its bottom centre (grasped across two walls, 2 cm below the rim); the ball's at its centre; the
# handle's at the centre of its bar, which stands 8.5 cm out of the door toward the robot (x) and
# is grasped 1.75 cm nearer the robot than its centre, fingers across it (along y).
CUP_GRASP = (0.0, 0.0, 0.06)
BALL_GRASP = (0.0, 0.0, 0.0)
HANDLE_GRASP = (-0.0175, 0.0, 0.0)
LIFT = 0.10          # straight up after a grasp, before carrying
ABOVE_CUP = 0.15     # ball release height above the cup's bottom
PLACE_ABOVE = 0.08   # a carry ends this far above the place, then lowers the object onto it
CABINET_EXIT = 0.20  # after placing in the cabinet, back the hand out through the opening (-x)
GRASP_TOL = 0.015    # convergence radius of a grasp (m)
CABINET_ENTRY = 0.25  # reaching into the cabinet: first this far in front of the pre-grasp (-x)
DOOR_RETREAT = (-0.20, 0.0, 0.06)  # off the handle: up and back, clear of the cabinet's side
BLOCK_HEIGHT = layout.BLOCK_HEIGHT
#: Per block: grasp point in the block frame and finger-axis yaw there (scene_layout.
#: BLOCK_SHAPES: grasp cell, closing axis y -> 0, x -> pi/2; tests check they agree).
BLOCK_GRASPS = MappingProxyType({
    "blue": ((0.0, 0.0, 0.0025), 0.0),
    "red": ((-0.0075, -0.0075, 0.0025), 0.0),
    "yellow": ((0.0, 0.0, 0.0025), 0.0),
    "green": ((0.0, 0.0225, 0.0025), np.pi / 2),
    "pink": ((0.0, 0.0, 0.0025), 0.0),
})


def _approach(target, grasp, frame="position", yaw=0.0, cabinet=False):
    """Open the hand and reach the pre-grasp. For an object that may stand in the cabinet, first
    come level with it in front of the opening (a phase skipped for objects outside), as the
    demonstrator enters."""
    # A pre-grasp needs no precision (the grasp phase has its own), and reaching deep into the
    # cabinet the elbow may meet the roof's edge a centimetre short of it.
    reach = Phase("reach", f"approach_{target.split('_')[0]}", target, grasp, "top", frame, yaw,
                  pregrasp=True, on_start="open", tol=0.025)
    if not cabinet:
        return (reach,)
    front = (grasp[0] - CABINET_ENTRY, grasp[1], grasp[2])
    return (Phase("enter", "enter", target, front, "top", frame, yaw, pregrasp=True,
                  on_start="open", tol=0.03, only_inside=True), reach)


def _pick(target, grasp, frame="position", yaw=0.0, lift=LIFT):
    """From the pre-grasp pose: down to the grasp, close, lift straight up."""
    # The open fingers leave ~2 cm of slack around the ball and the cup's walls, so 1.5 cm is
    # precise enough, and deep in the cabinet the elbow may stop the hand ~1 cm short.
    grasp_phase = Phase("grasp", "grasp", target, grasp, "top", frame, yaw, on_end="close",
                        tol=GRASP_TOL)
    if not lift:
        return (grasp_phase,)
    return grasp_phase, Phase("lift", "lift", "tool", (0.0, 0.0, lift), latch=True, tol=0.015)


def _place(target, offset, retreat=(0.0, 0.0, 0.08), frame="position", lower=True):
    """Carry what is held over ``offset`` in the target frame, lower it there, release, back off
    (in base axes). Without ``lower`` it is released where the carry ends (a drop)."""
    over = (offset[0], offset[1], offset[2] + PLACE_ABOVE) if lower else offset
    carry = Phase("carry", "carry", target, over, frame=frame,
                  on_end=None if lower else "open", tol=0.015 if lower else 0.01)
    # What is lowered stops on its support, however the grasp sat in the hand: a stall within
    # 2.5 cm of the place is the object set down, so it is released there.
    put = (Phase("lower", "lower", target, offset, frame=frame, follow=True, on_end="open",
                 tol=0.01, settle_tol=0.025),) if lower else ()
    # Backing off after a release only has to clear the object: blocked (an arm link on the
    # cabinet) half way up is clear enough.
    return (carry,) + put + (Phase("retreat", "retreat", "tool", retreat, latch=True, tol=0.02,
                                   settle_tol=0.04),)


def _door(handle_goal):
    """Grasp the handle, drag it (and the door) to where the handle belongs, let go, back off."""
    # A door that stops within 2 cm of the goal is at its end stop: E on a door already open
    # (or F on one already shut) pushed against it, no progress, failed, and the model chose
    # I E again after every recovery home (ABCDEF scenes 1000, 1018).
    return _pick("handle", HANDLE_GRASP, lift=0.0) + (
        Phase("slide", "slide", handle_goal, HANDLE_GRASP, on_end="open", tol=0.01,
              settle_tol=0.02),
        Phase("retreat", "retreat", "tool", DOOR_RETREAT, latch=True, tol=0.02))


_HOME = (Phase("home", "home", "home", style="home", on_start="open", tol=0.01),)

_MANIP = (
    PrimitiveSpec("A", "move cup", _pick("cup", CUP_GRASP)
                  + _place("place_cup_front", CUP_GRASP)),
    PrimitiveSpec("B", "move ball", _pick("ball", BALL_GRASP)
                  + _place("place_ball_front", BALL_GRASP)),
    PrimitiveSpec("C", "move ball into cup", _pick("ball", BALL_GRASP)
                  + _place("cup", (0.0, 0.0, ABOVE_CUP), lower=False)),
    PrimitiveSpec("D", "move ball and cup", _pick("cup", CUP_GRASP)
                  + _place("place_cup_inside", CUP_GRASP)
                  + (Phase("exit", "retreat", "tool", (-CABINET_EXIT, 0.0, 0.0), latch=True,
                           tol=0.02),)),
    PrimitiveSpec("E", "open door", _door("handle_open")),
    PrimitiveSpec("F", "close door", _door("handle_closed")),
    PrimitiveSpec("G", "approach cup", _approach("cup", CUP_GRASP, cabinet=True)),
    PrimitiveSpec("H", "approach ball", _approach("ball", BALL_GRASP, cabinet=True)),
    PrimitiveSpec("I", "approach to open", _approach("handle", HANDLE_GRASP)),
    PrimitiveSpec("J", "approach to close", _approach("handle", HANDLE_GRASP)),
    PrimitiveSpec("_", "no action", ()),
    PrimitiveSpec("#", "terminal / done", _HOME),
)
# Blocks: top grasps in the block's yaw frame; yellow, red and blue go to fixed spots, green onto
# yellow and pink onto red (targets are the lower block: stacking follows where it landed).
_BLOCK_ON = {"G": "block_yellow", "P": "block_red"}
_BLOCK_SPOT = {"Y": "place_stack_yellow", "R": "place_stack_red", "B": "place_blue"}


def _block(sym: str) -> PrimitiveSpec:
    colour = contract.BLOCK_COLOURS[sym]
    name = f"block_{colour}"
    grasp, yaw = BLOCK_GRASPS[colour]
    on = _BLOCK_ON.get(sym)
    lift = BLOCK_HEIGHT if on else 0.0
    # Carry so the held block's frame lands on its target (the grasp point rides along).
    place = (grasp[0], grasp[1], grasp[2] + lift + 0.004)
    return PrimitiveSpec(sym, contract.BLOCK_MEANING[sym],
                         _approach(name, grasp, "yaw", yaw) + _pick(name, grasp, "yaw", yaw)
                         + _place(on or _BLOCK_SPOT[sym], place, (0.0, 0.0, 0.08)))


_BLOCKS = tuple(_block(s) for s in contract.BLOCK_SYMBOLS if s != contract.NO_ACTION) + (
    PrimitiveSpec("_", "no action", ()), PrimitiveSpec("#", "terminal / done", _HOME))

#: symbol table name -> symbol -> PrimitiveSpec. Block symbols reuse letters of the
#: manipulation table (B = move ball / move blue), hence one table per symbol table.
LIBRARY = MappingProxyType({
    contract.MANIP_TABLE.name: MappingProxyType({s.symbol: s for s in _MANIP}),
    contract.BLOCK_TABLE.name: MappingProxyType({s.symbol: s for s in _BLOCKS}),
})


def primitive_spec(symbol: str, table: str = contract.MANIP_TABLE.name) -> PrimitiveSpec:
    if table not in LIBRARY:
        raise ValueError(f"unknown symbol table {table!r}; expected one of {', '.join(LIBRARY)}")
    try:
        return LIBRARY[table][symbol]
    except KeyError:
        raise ValueError(f"no primitive for symbol {symbol!r} in table {table!r}; expected one "
                         f"of {''.join(LIBRARY[table])}") from None


def all_ds_names() -> list[str]:
    return sorted(set().union(*(s.ds_names() for t in LIBRARY.values() for s in t.values())))


# ----------------------------------------------------------------------------------------------
# Learned primitives
# ----------------------------------------------------------------------------------------------


def load_primitives(directory, names=None) -> dict:
    """Load models/primitives/<name>.npz (a 3-D ``ds.StableDS``) for every DS name.

    Missing or corrupt files raise errors that name the file (nothing is silently replaced).
    """
    from .ds import load_ds   # the learner module is heavy (torch); load it only when needed

    directory = Path(directory)
    out = {}
    for name in names or all_ds_names():
        ds = load_ds(directory / f"{name}.npz")
        if ds.dim != 3:
            raise ValueError(f"{directory / (name + '.npz')}: a {ds.dim}-D DS, expected 3-D")
        out[name] = ds
    return out


def places_from_layout() -> dict[str, np.ndarray]:
    """The fixed frames of the scene, from ``sil_common.scene_layout`` (its one layout).

    A real cell would calibrate these; in simulation the layout the world is built from is the
    truth.
    Place frames say where the carried object's frame ends up; ``handle_*`` where the handle's.
    Places on the table are (N, 3) candidate spots, most preferred first (the controller takes
    the first one clear of the objects it sees).
    """
    def spots(box, z, fx, fy, margin=0.0):
        """Grid spots of a region, ordered by distance from the preferred point (fx, fy)."""
        xs = np.linspace(box.x[0] + margin, box.x[1] - margin, 3)
        ys = np.linspace(box.y[0] + margin, box.y[1] - margin, 5)
        g = np.array([(x, y, z) for x in xs for y in ys])
        pref = np.array([box.x[0] + fx * (box.x[1] - box.x[0]), box.y[0] + fy * (box.y[1] - box.y[0])])
        return g[np.argsort(np.linalg.norm(g[:, :2] - pref, axis=1), kind="stable")]

    front, inside, table = layout.REGIONS["front"], layout.REGIONS["inside"], layout.REGIONS["table"]
    handle = np.array([0.5 * sum(layout.HANDLE_X), layout.DOOR_Y_CLOSED + layout.HANDLE_DY, layout.HANDLE_Z])
    bz = layout.BLOCK_HEIGHT / 2
    return {
        "place_cup_front": spots(front, 0.0, 0.5, 0.25),
        "place_ball_front": spots(front, layout.BALL_RADIUS, 0.5, 0.8),
        "place_cup_inside": spots(inside, 0.0, 0.5, 0.5),
        "handle_closed": handle,
        "handle_open": handle + [0.0, layout.DOOR_TRAVEL, 0.0],
        "place_stack_yellow": spots(table, bz, 0.4, 0.15),
        "place_stack_red": spots(table, bz, 0.4, 0.85),
        "place_blue": spots(table, bz, 0.7, 0.5),
    }

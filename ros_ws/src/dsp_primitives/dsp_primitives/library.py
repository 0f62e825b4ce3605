"""The primitive library: what the controller runs for each action symbol, in one table.

A symbol's primitive is a short sequence of phases. Each phase runs ONE stable DS in ONE target
frame and may fire a gripper event at its start or end:

    Phase(name, ds, target, offset, style, pregrasp, latch, on_start, on_end, tol, timeout_s)

- ``target``: an object that perception reports (``cup``, ``ball``, ``handle``, ``block_*``), a
  fixed frame of the scene given to the controller (``place_*``, ``handle_open`` ...), ``tool``
  (the tool pose when the phase starts) or ``home`` (the tool pose of the home posture).
- Target frames have the robot base's axes at the target's position: the DS state is
  ``x = p_tool - (p_target + offset)``, so the attractor (x = 0) sits at ``offset`` from the
  target. The objects here are round or square, so their own orientation is not needed. An
  object target is tracked every tick (a moved object moves the attractor, no re-planning)
  unless ``latch`` freezes it when the phase starts.
- ``style``: the tool orientation at the goal: ``top`` (tool z down), ``side`` (tool z along
  +x, into the cabinet, fingers closing along y), ``auto`` (``side`` for a target inside the
  cabinet, else ``top``), ``keep`` (the orientation when the phase starts: carry what you hold
  as you grasped it) or ``home``. ``{style}`` in a DS name is replaced by the resolved style,
  so top and side approaches are separate learned primitives.
- ``pregrasp``: the attractor stands ``PREGRASP`` back from ``offset`` along the approach axis
  of the resolved style (above it for ``top``, before it in -x for ``side``).
- ``on_end``: ``close`` ends the phase when the grasp is made (fingers settled on an object),
  ``open`` when released; without an event the phase ends when the DS has converged.

``offset`` and the style rotation are defaults: a learned primitive that carries
``goal_offset`` / ``goal_rotation`` (the mean demonstration end point and tool orientation in
the target frame) overrides them. The DS parameters themselves come from
models/primitives/<ds>.npz (``load_primitives``).
"""
from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path
from types import MappingProxyType
from typing import Mapping

import numpy as np

from sil_common import contract

GRIPPER_EVENTS = (None, "open", "close")
STYLES = ("top", "side", "auto", "keep", "home")
#: Tool orientations (columns: tool x, y, z axes in the base frame).
STYLE_ROTATION = MappingProxyType({
    "top": np.diag([1.0, -1.0, -1.0]),
    "side": np.array([[0.0, 0.0, 1.0], [0.0, 1.0, 0.0], [-1.0, 0.0, 0.0]]),
})
#: How far the pre-grasp pose stands back from the grasp pose, along the tool's approach axis.
PREGRASP = 0.10
#: Frames that are not perceived objects; ``place_*``/``handle_*`` come from the scene layout.
SPECIAL_TARGETS = ("tool", "home")


def pregrasp_offset(style: str, grasp_offset=(0.0, 0.0, 0.0)) -> tuple[float, float, float]:
    """The pre-grasp point for a grasp at ``grasp_offset``: above it (top) or before it (side)."""
    back = {"top": (0.0, 0.0, PREGRASP), "side": (-PREGRASP, 0.0, 0.0)}[style]
    return tuple(float(a + b) for a, b in zip(grasp_offset, back))


@dataclass(frozen=True)
class Phase:
    name: str
    ds: str
    target: str
    offset: tuple[float, float, float] = (0.0, 0.0, 0.0)
    style: str = "keep"
    pregrasp: bool = False            # stop PREGRASP short of offset along the approach axis
    latch: bool = False
    on_start: str | None = None
    on_end: str | None = None
    tol: float | None = None          # convergence radius (m); None: the controller's default
    timeout_s: float = 20.0

    def __post_init__(self) -> None:
        if not self.name or not self.ds or not self.target:
            raise ValueError(f"Phase needs a name, a ds and a target, got {self!r}")
        off = np.asarray(self.offset, dtype=float)
        if off.shape != (3,) or not np.all(np.isfinite(off)):
            raise ValueError(f"Phase {self.name!r}: offset must be 3 finite numbers, got "
                             f"{self.offset!r}")
        if self.pregrasp and self.style not in ("top", "side", "auto"):
            raise ValueError(f"Phase {self.name!r}: pregrasp needs a grasp style, got "
                             f"{self.style!r}")
        if self.style not in STYLES:
            raise ValueError(f"Phase {self.name!r}: style {self.style!r} not in {STYLES}")
        for k in ("on_start", "on_end"):
            if getattr(self, k) not in GRIPPER_EVENTS:
                raise ValueError(f"Phase {self.name!r}: {k} {getattr(self, k)!r} not in "
                                 f"{GRIPPER_EVENTS}")
        if self.tol is not None and not (np.isfinite(self.tol) and self.tol > 0):
            raise ValueError(f"Phase {self.name!r}: tol must be > 0, got {self.tol!r}")
        if not (np.isfinite(self.timeout_s) and self.timeout_s > 0):
            raise ValueError(f"Phase {self.name!r}: timeout_s must be > 0, got {self.timeout_s!r}")


@dataclass(frozen=True)
class PrimitiveSpec:
    symbol: str
    meaning: str
    phases: tuple[Phase, ...]

    def ds_names(self) -> set[str]:
        """Every DS this symbol may need (``{style}`` expanded to the styles it may take)."""
        return {p.ds.format(style=s) for p in self.phases
                for s in (("top", "side") if p.style == "auto" else (p.style,))}


# ----------------------------------------------------------------------------------------------
# The table
# ----------------------------------------------------------------------------------------------
# Grasp points in the target frames (metres). The cup frame sits at its bottom centre, so the
# fingers close around its walls halfway up; the ball and handle frames at their centres.
CUP_GRASP = (0.0, 0.0, 0.045)
BALL_GRASP = (0.0, 0.0, 0.0)
HANDLE_GRASP = (0.0, 0.0, 0.0)
BLOCK_GRASP = (0.0, 0.0, 0.0)
LIFT = 0.06          # straight up after a grasp, before carrying
ABOVE_CUP = 0.15     # release height of the ball above the cup's bottom


def _approach(target, grasp, style):
    return Phase("reach", "approach_{style}", target, grasp, style, pregrasp=True,
                 on_start="open")


def _pick(target, grasp, style):
    """Grasp the target (from its pre-grasp pose) and lift it."""
    return (Phase("grasp", "grasp_{style}", target, grasp, style, on_end="close", tol=0.006),
            Phase("lift", "lift", "tool", (0.0, 0.0, LIFT), "keep", latch=True, tol=0.015))


def _place(target, offset=(0.0, 0.0, 0.0), retreat=(0.0, 0.0, PREGRASP)):
    """Carry to the target, release, and back off."""
    return (Phase("carry", "carry", target, offset, "keep", on_end="open", tol=0.01),
            Phase("retreat", "retreat", "tool", retreat, "keep", latch=True, tol=0.02))


def _slide(handle_goal):
    return (Phase("grasp", "grasp_side", "handle", HANDLE_GRASP, "side", on_end="close",
                  tol=0.006),
            Phase("slide", "slide", handle_goal, HANDLE_GRASP, "keep", on_end="open", tol=0.01),
            Phase("retreat", "retreat", "tool", (-PREGRASP, 0.0, 0.0), "keep", latch=True,
                  tol=0.02))


_HOME = (Phase("home", "home", "home", (0.0, 0.0, 0.0), "home", on_start="open", tol=0.01),)
_OUT_OF_CABINET = (-PREGRASP, 0.0, 0.0)    # back off a side grasp through the opening

_MANIP = (
    PrimitiveSpec("A", "move cup", _pick("cup", CUP_GRASP, "side")
                  + _place("place_cup_front", CUP_GRASP, _OUT_OF_CABINET)),
    PrimitiveSpec("B", "move ball", _pick("ball", BALL_GRASP, "auto")
                  + _place("place_ball_front", BALL_GRASP)),
    PrimitiveSpec("C", "move ball into cup", _pick("ball", BALL_GRASP, "auto")
                  + _place("cup", (0.0, 0.0, ABOVE_CUP))),
    PrimitiveSpec("D", "move ball and cup", _pick("cup", CUP_GRASP, "side")
                  + _place("place_cup_inside", CUP_GRASP, _OUT_OF_CABINET)),
    PrimitiveSpec("E", "open door", _slide("handle_open")),
    PrimitiveSpec("F", "close door", _slide("handle_closed")),
    PrimitiveSpec("G", "approach cup", (_approach("cup", CUP_GRASP, "side"),)),
    PrimitiveSpec("H", "approach ball", (_approach("ball", BALL_GRASP, "auto"),)),
    PrimitiveSpec("I", "approach to open", (_approach("handle", HANDLE_GRASP, "side"),)),
    PrimitiveSpec("J", "approach to close", (_approach("handle", HANDLE_GRASP, "side"),)),
    PrimitiveSpec("_", "no action", ()),
    PrimitiveSpec("#", "terminal / done", _HOME),
)
# Blocks: top grasps; yellow, red and blue go to their spots, green onto yellow, pink onto red.
_BLOCK_ON = {"G": ("block_yellow", 1), "P": ("block_red", 1)}
_BLOCK_SPOT = {"Y": "place_stack_yellow", "R": "place_stack_red", "B": "place_blue"}


def _block(sym: str) -> PrimitiveSpec:
    name = f"block_{contract.BLOCK_COLOURS[sym]}"
    target, levels = _BLOCK_ON.get(sym, (_BLOCK_SPOT.get(sym), 0))
    on_top = (0.0, 0.0, BLOCK_GRASP[2] + levels * 0.035 + 0.005)
    return PrimitiveSpec(sym, contract.BLOCK_MEANING[sym],
                         (_approach(name, BLOCK_GRASP, "top"),) + _pick(name, BLOCK_GRASP, "top")
                         + _place(target, on_top))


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


class LearnedPrimitive:
    """A learned DS (``velocity``/``step`` in the target frame) with its learned goal.

    ``goal.json`` beside the DS holds ``goal_offset`` (3) and, optionally, ``goal_rotation``
    (a 3x3 row-major list): the demonstrations' mean end point and end orientation in the target
    frame. They override the library's defaults for phases that use this DS.
    """

    def __init__(self, ds, goal_offset=None, goal_rotation=None):
        self.ds = ds
        self.goal_offset = None if goal_offset is None else np.asarray(goal_offset, float)
        self.goal_rotation = None if goal_rotation is None else np.asarray(goal_rotation, float)

    def velocity(self, x):
        return self.ds.velocity(x)

    def step(self, x, dt):
        return self.ds.step(x, dt)


def load_primitives(directory, names=None) -> dict[str, LearnedPrimitive]:
    """Load models/primitives/<name>.npz (+ optional <name>.goal.json) for every DS name.

    Missing or corrupt files raise errors that name the file (nothing is silently replaced).
    """
    from .ds import load_ds   # the learner module is heavy (torch); load it only when needed

    directory = Path(directory)
    out = {}
    for name in names or all_ds_names():
        ds = load_ds(directory / f"{name}.npz")
        if ds.dim != 3:
            raise ValueError(f"{directory / (name + '.npz')}: a {ds.dim}-D DS, expected 3-D")
        goal = {}
        gpath = directory / f"{name}.goal.json"
        if gpath.exists():
            try:
                goal = json.loads(gpath.read_text())
                off = np.asarray(goal["goal_offset"], float)
                rot = goal.get("goal_rotation")
                rot = None if rot is None else np.asarray(rot, float)
                if off.shape != (3,) or (rot is not None and rot.shape != (3, 3)):
                    raise ValueError("goal_offset must be 3 numbers, goal_rotation 3x3")
            except (KeyError, TypeError, ValueError, json.JSONDecodeError) as e:
                raise ValueError(f"primitive goal file {gpath} is malformed: {e}") from e
            goal = {"goal_offset": off, "goal_rotation": rot}
        out[name] = LearnedPrimitive(ds, **goal)
    return out


def places_from_layout() -> dict[str, np.ndarray]:
    """The fixed frames of the simulated scene, from ``sim_bridge.assets`` (its one layout).

    A real cell would calibrate these; in simulation the world's layout module is the truth.
    Place frames say where the carried object's frame ends up; ``handle_*`` where the handle's.
    """
    from sim_bridge import assets as a   # only the simulated scene needs the simulator's layout

    def mid(box, fx=0.5, fy=0.5):
        return box.x[0] + fx * (box.x[1] - box.x[0]), box.y[0] + fy * (box.y[1] - box.y[0])

    front, inside, table = a.REGIONS["front"], a.REGIONS["inside"], a.REGIONS["table"]
    handle = np.array([0.5 * sum(a.HANDLE_X), a.DOOR_Y_CLOSED + a.HANDLE_DY, a.HANDLE_Z])
    bz = a.BLOCK_HEIGHT / 2
    return {
        "place_cup_front": np.array([*mid(front, 0.5, 0.25), 0.0]),
        "place_ball_front": np.array([*mid(front, 0.5, 0.8), a.BALL_RADIUS]),
        "place_cup_inside": np.array([*mid(inside), 0.0]),
        "handle_closed": handle,
        "handle_open": handle + [0.0, a.DOOR_TRAVEL, 0.0],
        "place_stack_yellow": np.array([*mid(table, 0.4, 0.15), bz]),
        "place_stack_red": np.array([*mid(table, 0.4, 0.85), bz]),
        "place_blue": np.array([*mid(table, 0.7, 0.5), bz]),
    }

"""Scenarios as data: where each object starts, the door state, perturbation events (ROS-free).

A scenario file (YAML or JSON) looks like::

    task: ABCDEF
    door: closed
    seed: 3
    objects:
      cup:  {region: inside, x: 0.65, y: -0.12}
      ball: {region: front}            # x, y sampled from the seed
    events:
      - {on_action: C, move: ball, to: {region: inside, x: 0.64, y: 0.0}}
      - {at: 12.0, door: open}

Every check raises ValueError with a message that names the field and the bad value.
"""
from __future__ import annotations

import json
import math
from dataclasses import asdict, dataclass, field
from pathlib import Path
from types import MappingProxyType
from typing import Any, Mapping, NamedTuple

import numpy as np

from sil_common import contract

from . import assets

MANIP_PLACEABLE = ("cup", "ball")
DOOR_STATES = ("open", "closed")
#: Which regions each task's objects may start in (docs/design.md, "Tasks and symbols").
TASK_REGIONS = MappingProxyType({
    "C": ("front",), "ABC": ("inside",), "ABCD": ("inside",), "ABCDEF": ("front", "inside"),
    "BLOCKS": ("table",),
})
REACH = 0.80    # metres from the base axis; the regions lie well inside it


def scene_family(task: str) -> str:
    contract.task_spec(task)
    return "blocks" if task == "BLOCKS" else "manipulation"


def objects_of(task: str) -> tuple[str, ...]:
    return contract.BLOCK_OBJECTS if scene_family(task) == "blocks" else MANIP_PLACEABLE


def _check_names(task: str, names) -> tuple[str, ...]:
    need = objects_of(task)
    for name in names:
        if name not in need:
            raise ValueError(f"unknown object {name!r} for task {task}; expected "
                             f"{', '.join(need)}")
    return need


@dataclass(frozen=True)
class Placement:
    region: str
    x: float
    y: float
    yaw: float = 0.0

    def __post_init__(self) -> None:
        if self.region not in assets.REGIONS:
            raise ValueError(f"placement region {self.region!r} unknown; expected one of "
                             f"{', '.join(assets.REGIONS)}")
        for k in ("x", "y", "yaw"):
            v = getattr(self, k)
            if not isinstance(v, (int, float)) or not math.isfinite(v):
                raise ValueError(f"placement {k} must be a finite number, got {v!r}")
        box = assets.REGIONS[self.region]
        if not box.contains(self.x, self.y):
            raise ValueError(f"placement ({self.x:.3f}, {self.y:.3f}) lies outside region "
                             f"{self.region!r} (x in {box.x}, y in {box.y})")
        if math.hypot(self.x, self.y) > REACH:
            raise ValueError(f"placement ({self.x:.3f}, {self.y:.3f}) is out of the arm's reach "
                             f"({REACH} m)")


@dataclass(frozen=True)
class Event:
    """A perturbation: at sim time ``at`` or when action ``on_action`` starts (``"*"``: any
    symbol), either move ``move`` (an object name) to ``to``, or set the door to ``door``.
    With ``when_out`` an action start fires it only once those objects all lie outside the
    cabinet (else it waits for a later start): "after the arm has taken the objects out" is
    then a fact of the world, not a guess at which action comes after it."""

    at: float | None = None
    on_action: str | None = None
    move: str | None = None
    to: Placement | None = None
    door: str | None = None
    when_out: tuple[str, ...] = ()

    def __post_init__(self) -> None:
        if (self.at is None) == (self.on_action is None):
            raise ValueError(f"event needs exactly one trigger ('at' or 'on_action'), got "
                             f"at={self.at!r}, on_action={self.on_action!r}")
        if self.at is not None and not (isinstance(self.at, (int, float)) and self.at >= 0):
            raise ValueError(f"event 'at' must be a time >= 0 s, got {self.at!r}")
        if self.on_action is not None and self.on_action not in (
                contract.MANIP_SYMBOLS + contract.BLOCK_SYMBOLS + ("*",)):
            raise ValueError(f"event 'on_action' {self.on_action!r} is not a symbol or '*'")
        object.__setattr__(self, "when_out", tuple(self.when_out))
        if self.when_out and (self.on_action is None or not set(self.when_out) <= {"cup", "ball"}):
            raise ValueError(f"event 'when_out' needs an 'on_action' trigger and names only cup "
                             f"and ball, got when_out={self.when_out!r}, "
                             f"on_action={self.on_action!r}")
        if (self.move is None) == (self.door is None):
            raise ValueError("event needs exactly one effect ('move' + 'to', or 'door'), got "
                             f"move={self.move!r}, door={self.door!r}")
        if self.move is not None and self.to is None:
            raise ValueError(f"event moving {self.move!r} needs 'to'")
        if self.door is not None and self.door not in DOOR_STATES:
            raise ValueError(f"event door state {self.door!r} unknown; expected open or closed")


@dataclass(frozen=True)
class Scenario:
    task: str
    objects: Mapping[str, Placement]
    door: str = "open"
    seed: int = 0
    events: tuple[Event, ...] = field(default_factory=tuple)

    def __post_init__(self) -> None:
        contract.task_spec(self.task)
        object.__setattr__(self, "objects", MappingProxyType(dict(self.objects)))
        object.__setattr__(self, "events", tuple(self.events))
        if self.door not in DOOR_STATES:
            raise ValueError(f"scenario door {self.door!r} unknown; expected open or closed")
        if not isinstance(self.seed, int):
            raise ValueError(f"scenario seed must be an int, got {self.seed!r}")
        need = _check_names(self.task, self.objects)
        missing = [n for n in need if n not in self.objects]
        if missing:
            raise ValueError(f"scenario for task {self.task} lacks objects {missing}")
        allowed = TASK_REGIONS[self.task]
        for name, pl in self.objects.items():
            if pl.region not in allowed:
                raise ValueError(f"task {self.task} does not allow {name} in region "
                                 f"{pl.region!r}; allowed: {', '.join(allowed)}")
        if self.task in ("ABC", "ABCD") and self.door != "open":
            raise ValueError(f"task {self.task} starts with the door open, got door={self.door!r}")
        check_free(self.objects)
        for ev in self.events:
            if ev.move is not None:
                if ev.move not in need:
                    raise ValueError(f"event moves unknown object {ev.move!r}")
                if scene_family(self.task) == "blocks" and ev.to.region != "table" or \
                        scene_family(self.task) == "manipulation" and ev.to.region == "table":
                    raise ValueError(f"event region {ev.to.region!r} does not exist in the "
                                     f"{scene_family(self.task)} scene")
            elif scene_family(self.task) == "blocks":
                raise ValueError("door events need the cabinet; the blocks scene has none")

    def to_dict(self) -> dict[str, Any]:
        return {"task": self.task, "door": self.door, "seed": self.seed,
                "objects": {k: asdict(v) for k, v in self.objects.items()},
                "events": [{k: (asdict(v) if isinstance(v, Placement) else v)
                            for k, v in asdict(e).items() if v is not None}
                           for e in self.events]}


class Spot(NamedTuple):
    """Where something stands now (unvalidated, unlike a Placement)."""

    region: str
    x: float
    y: float
    yaw: float = 0.0


def _footprint(name: str) -> float:
    # "block_red@goal" (a reserved goal spot) takes the footprint of its block.
    return assets.FOOTPRINT[name.split("@")[0]]


def _overlap(a: str, pa, b: str, pb) -> str | None:
    d = math.hypot(pa.x - pb.x, pa.y - pb.y)
    need = _footprint(a) + _footprint(b)
    if pa.region == pb.region and d < need:
        return f"objects {a!r} and {b!r} overlap: {d:.3f} m apart, need >= {need:.3f} m"
    return None


def check_free(objects: Mapping[str, Placement | Spot]) -> None:
    """Raise ValueError if two placements in one region overlap (footprints incl. hand room)."""
    items = list(objects.items())
    for i, (a, pa) in enumerate(items):
        for b, pb in items[i + 1:]:
            msg = _overlap(a, pa, b, pb)
            if msg:
                raise ValueError(msg)


def _placement(name: str, raw: Any, rng: np.random.Generator) -> Placement:
    if isinstance(raw, Placement):
        return raw
    if not isinstance(raw, Mapping) or "region" not in raw:
        raise ValueError(f"placement of {name!r} must be a mapping with a 'region', got {raw!r}")
    extra = set(raw) - {"region", "x", "y", "yaw"}
    if extra:
        raise ValueError(f"placement of {name!r} has unknown keys {sorted(extra)}")
    region = raw["region"]
    if region not in assets.REGIONS:
        raise ValueError(f"placement of {name!r}: region {region!r} unknown; expected one of "
                         f"{', '.join(assets.REGIONS)}")
    sx, sy = assets.REGIONS[region].sample(rng)
    try:
        return Placement(region, float(raw.get("x", sx)), float(raw.get("y", sy)),
                         float(raw.get("yaw", rng.uniform(-0.3, 0.3))))
    except (TypeError, ValueError) as e:
        raise ValueError(f"placement of {name!r}: {e}") from None


def from_dict(d: Mapping[str, Any]) -> Scenario:
    """Build and validate a Scenario; unspecified x/y/yaw are drawn from the scenario's seed."""
    if not isinstance(d, Mapping):
        raise ValueError(f"a scenario must be a mapping, got {type(d).__name__}")
    extra = set(d) - {"task", "objects", "door", "seed", "events"}
    if extra:
        raise ValueError(f"scenario has unknown keys {sorted(extra)}")
    if "task" not in d:
        raise ValueError("scenario lacks 'task'")
    seed = d.get("seed", 0)
    if not isinstance(seed, int):
        raise ValueError(f"scenario seed must be an int, got {seed!r}")
    rng = np.random.default_rng(seed)
    objs = d.get("objects") or {}
    if not isinstance(objs, Mapping):
        raise ValueError(f"scenario 'objects' must be a mapping, got {objs!r}")
    raw_events = d.get("events") or []
    if not isinstance(raw_events, (list, tuple)):
        raise ValueError(f"scenario 'events' must be a list of events, got {raw_events!r}")
    events = []
    for i, e in enumerate(raw_events):
        if not isinstance(e, Mapping):
            raise ValueError(f"event {i} must be a mapping, got {e!r}")
        bad = set(e) - {"at", "on_action", "move", "to", "door", "when_out"}
        if bad:
            raise ValueError(f"event {i} has unknown keys {sorted(bad)}")
        e = dict(e)
        if "to" in e:
            e["to"] = _placement(str(e.get("move")), e["to"], rng)
        events.append(Event(**e))
    _check_names(d["task"], objs)
    given = {n: _placement(n, pl, rng) for n, pl in objs.items()
             if isinstance(pl, Placement) or not isinstance(pl, Mapping) or "x" in pl or "y" in pl}
    # Placements without x, y are drawn from the seed, clear of the given ones and each other.
    rest = [n for n in objs if n not in given]
    for n in rest:
        _placement(n, objs[n], rng)                    # validates the mapping itself
    rest = {n: objs[n]["region"] for n in rest}
    drawn = draw_free(rest, rng, taken=given) if rest else {}
    return Scenario(task=d["task"], objects={n: given.get(n) or drawn[n] for n in objs},
                    door=d.get("door", "open"), seed=seed, events=tuple(events))


def load(path: str | Path) -> Scenario:
    """A scenario file (YAML or JSON); every way it can be bad is one ValueError line that names
    the file (and the field)."""
    path = Path(path)
    if not path.is_file():
        raise ValueError(f"scenario file {path} does not exist")
    try:
        text = path.read_bytes().decode("utf-8")
    except OSError as e:
        raise ValueError(f"scenario file {path} cannot be read: {e.strerror or e}") from None
    except UnicodeDecodeError as e:
        raise ValueError(f"scenario file {path} is not UTF-8 text (byte {e.start}: {e.reason})"
                         ) from None
    try:
        if path.suffix.lower() in (".yaml", ".yml"):
            import yaml
            data = yaml.safe_load(text)
        else:
            data = json.loads(text)
    except Exception as e:  # noqa: BLE001 - any parse failure is the same user error
        raise ValueError(f"scenario file {path} is not valid {path.suffix[1:] or 'JSON'}: "
                         f"{' '.join(str(e).split())}") from None
    try:
        return from_dict(data)
    except ValueError as e:
        raise ValueError(f"scenario file {path}: {e}") from None
    except (TypeError, KeyError, AttributeError) as e:
        # A value of a type no check above expected (a list for a name, ...): still the file's
        # fault, so still one line that names it.
        raise ValueError(f"scenario file {path}: malformed ({type(e).__name__}: {e})") from None


def sample_placements(names, regions: Mapping[str, str], rng: np.random.Generator,
                      taken: Mapping[str, Placement | Spot] | None = None,
                      tries: int = 500) -> dict[str, Placement]:
    """Random non-overlapping placements of ``names`` in their ``regions`` (rejection sampling),
    also keeping clear of ``taken``."""
    out: dict[str, Placement] = {}
    for name in names:
        for _ in range(tries):
            x, y = assets.REGIONS[regions[name]].sample(rng)
            pl = Placement(regions[name], x, y, float(rng.uniform(-0.3, 0.3)))
            others = {**(taken or {}), **out}
            if not any(_overlap(name, pl, o, po) for o, po in others.items()):
                out[name] = pl
                break
        else:
            raise ValueError(f"could not find a free spot for {name!r} in region "
                             f"{regions[name]!r} after {tries} tries")
    return out


def sample_scenario(task: str, rng: np.random.Generator) -> Scenario:
    """A random valid scenario for ``task`` (docs/design.md, "Tasks and symbols")."""
    contract.task_spec(task)
    seed = int(rng.integers(0, 2**31 - 1))
    door = "open"
    if task == "C":
        regions = {"cup": "front", "ball": "front"}
    elif task in ("ABC", "ABCD"):
        regions = {"cup": "inside", "ball": "inside"}
    elif task == "ABCDEF":
        # The ball never starts in the cup, so the goal (ball in cup, ...) never holds at start.
        regions = {n: str(rng.choice(["front", "inside"])) for n in MANIP_PLACEABLE}
        door = str(rng.choice(DOOR_STATES))
    else:
        regions = {n: "table" for n in contract.BLOCK_OBJECTS}
    return Scenario(task=task, objects=draw_free(regions, rng), door=door, seed=seed)


def draw_free(regions: Mapping[str, str], rng: np.random.Generator,
              taken: Mapping[str, Placement | Spot] | None = None) -> dict[str, Placement]:
    """sample_placements for several objects; a crowded first pick can leave no room for the
    next, so the whole draw is repeated until all fit."""
    for _ in range(50):
        try:
            return sample_placements(list(regions), regions, rng, taken=taken, tries=100)
        except ValueError:
            continue
    raise ValueError(f"could not place {', '.join(regions)} without overlaps in 50 draws")

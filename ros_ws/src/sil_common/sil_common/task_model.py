"""Symbolic task model and planner: which action orders are valid for a task and a scene.

Manipulation (docs/design.md, "Tasks and symbols"). The state is the door (open|closed), the cup
(inside|outside the cabinet) and the ball (inside|outside|in_cup). Actions:

====  ==================  =================================================  ====================
sym   meaning             precondition                                       effect
====  ==================  =================================================  ====================
A     move cup (out)      cup inside, ball not in the cup, door open         cup outside
B     move ball (out)     ball inside, door open                             ball outside
C     ball into cup       ball outside, cup outside                          ball in_cup
D     ball and cup (in)   ball in_cup, cup outside, door open                cup inside
E     open door           door closed                                        door open
F     close door          door open                                          door closed
====  ==================  =================================================  ====================

The door precondition encodes "the door must be open before anything moves into or out of the
cabinet"; C needs both objects outside; D needs C because only C puts the ball in the cup. Each
task may use only its own actions (``contract.TASKS[task].actions``). The valid orders of a task
from a scene are all SHORTEST action sequences that reach its goal, so steps the scene already
satisfies are skipped and nothing is undone and redone; "F needs D (closes last)" follows,
because closing earlier would force a second E. Where the door is closed and both objects stand
outside, C may come before or after E: both are physically valid and both are sampled.

Blocks: the state is the set of placed blocks; a block can be placed once its precedence
(``contract.BLOCK_PRECEDENCE``) is placed; the goal is all placed. Valid orders are the
permutations of the unplaced blocks that respect the precedence (30 from an empty table).

``plan`` samples uniformly among the valid orders so that demonstrations of a task vary in
order as the paper's do.
"""
from __future__ import annotations

from dataclasses import dataclass, replace
from functools import lru_cache
from typing import Iterable, Mapping

import numpy as np

from sil_common import contract

DOOR_STATES = ("open", "closed")
CUP_STATES = ("inside", "outside")
BALL_STATES = ("inside", "outside", "in_cup")


@dataclass(frozen=True)
class ManipState:
    """Symbolic state of the cabinet scene."""

    door: str = "closed"
    cup: str = "inside"
    ball: str = "inside"

    def __post_init__(self) -> None:
        for field, allowed in (("door", DOOR_STATES), ("cup", CUP_STATES), ("ball", BALL_STATES)):
            value = getattr(self, field)
            if value not in allowed:
                raise ValueError(f"ManipState.{field}: {value!r} is not one of {allowed}")

    @classmethod
    def from_dict(cls, d: Mapping[str, str]) -> "ManipState":
        unknown = set(d) - {"door", "cup", "ball"}
        if unknown:
            raise ValueError(f"ManipState: unknown keys {sorted(unknown)}; expected door, cup, ball")
        return cls(**d)

    def to_dict(self) -> dict[str, str]:
        return {"door": self.door, "cup": self.cup, "ball": self.ball}


@dataclass(frozen=True)
class BlockState:
    """Which blocks (contract.BLOCK_SYMBOLS letters) are already placed in their goal spot."""

    placed: frozenset = frozenset()

    def __post_init__(self) -> None:
        object.__setattr__(self, "placed", frozenset(self.placed))
        bad = set(self.placed) - set(contract.BLOCK_PRECEDENCE)
        if bad:
            raise ValueError(f"BlockState.placed: unknown blocks {sorted(bad)}; expected letters "
                             f"from {''.join(contract.BLOCK_PRECEDENCE)}")
        for block in self.placed:
            missing = [p for p in contract.BLOCK_PRECEDENCE[block] if p not in self.placed]
            if missing:
                raise ValueError(f"BlockState.placed: {block!r} is placed but its base "
                                 f"{missing} is not")


State = ManipState | BlockState

#: Scenario regions (sim_bridge.scenario) as task-model places.
_REGION_PLACE = {"front": "outside", "inside": "inside", "in_cup": "in_cup"}


def state_from_scenario(scenario: Mapping) -> State:
    """The symbolic initial state of a scenario in its dict form (``Scenario.to_dict()``):
    door, and per object ``{"region": "front"|"inside"|...}``. Blocks start unplaced."""
    try:
        task = scenario["task"]
        if task == "BLOCKS":
            return BlockState()
        objs = scenario["objects"]
        place = {n: _REGION_PLACE[objs[n]["region"]] for n in ("cup", "ball")}
        return ManipState(door=scenario.get("door", "open"), **place)
    except (KeyError, TypeError) as e:
        raise ValueError(f"state_from_scenario: scenario lacks or mis-states {e} (expected "
                         f"task, door, objects.cup/ball.region in "
                         f"{sorted(_REGION_PLACE)})") from None


_MANIP_GOALS = {
    "C": lambda s: s.ball == "in_cup",
    "ABC": lambda s: s.ball == "in_cup" and s.cup == "outside",
    "ABCD": lambda s: s.ball == "in_cup" and s.cup == "inside",
    "ABCDEF": lambda s: s.ball == "in_cup" and s.cup == "inside" and s.door == "closed",
}


def apply(action: str, state: State) -> State | None:
    """The state after ``action``, or None when its precondition does not hold."""
    if isinstance(state, BlockState):
        if action not in contract.BLOCK_PRECEDENCE:
            raise ValueError(f"unknown block action {action!r}; expected one of "
                             f"{''.join(contract.BLOCK_PRECEDENCE)}")
        if action in state.placed or any(p not in state.placed
                                         for p in contract.BLOCK_PRECEDENCE[action]):
            return None
        return BlockState(state.placed | {action})
    s = state
    door_open = s.door == "open"
    if action == "A":
        ok = s.cup == "inside" and s.ball != "in_cup" and door_open
        return replace(s, cup="outside") if ok else None
    if action == "B":
        return replace(s, ball="outside") if s.ball == "inside" and door_open else None
    if action == "C":
        return replace(s, ball="in_cup") if s.ball == "outside" and s.cup == "outside" else None
    if action == "D":
        ok = s.ball == "in_cup" and s.cup == "outside" and door_open
        return replace(s, cup="inside") if ok else None
    if action == "E":
        return replace(s, door="open") if s.door == "closed" else None
    if action == "F":
        return replace(s, door="closed") if door_open else None
    raise ValueError(f"unknown manipulation action {action!r}; expected one of "
                     f"{''.join(contract.ACTIONS)}")


def goal_reached(task: str, state: State) -> bool:
    contract.task_spec(task)
    _check_state(task, state)
    if task == "BLOCKS":
        return state.placed == frozenset(contract.BLOCK_PRECEDENCE)
    return _MANIP_GOALS[task](state)


def _check_state(task: str, state) -> None:
    want = BlockState if task == "BLOCKS" else ManipState
    if not isinstance(state, want):
        raise ValueError(f"task {task!r} needs a {want.__name__} initial state, "
                         f"got {type(state).__name__}")


@lru_cache(maxsize=None)
def _valid_orders(task: str, initial: State) -> tuple[tuple[str, ...], ...]:
    actions = contract.task_spec(task).actions
    frontier: list[tuple[State, tuple[str, ...]]] = [(initial, ())]
    seen = {initial}
    # Breadth-first over whole levels: every shortest plan is found at the first level that
    # reaches the goal; a state seen at an earlier level can only lengthen a plan.
    for _ in range(len(actions) * 2 + 1):
        done = [p for s, p in frontier if goal_reached(task, s)]
        if done:
            return tuple(sorted(done))
        nxt = []
        level_seen = set()
        for s, p in frontier:
            for a in actions:
                t = apply(a, s)
                if t is not None and t not in seen:
                    nxt.append((t, p + (a,)))
                    level_seen.add(t)
        seen |= level_seen
        frontier = nxt
        if not frontier:
            break
    return ()


def valid_orders(task: str, initial_state: State) -> list[list[str]]:
    """All shortest valid action orders from ``initial_state`` to the goal of ``task``.

    Returns ``[[]]`` when the scene already satisfies the goal. Raises ValueError when the goal
    cannot be reached with the task's actions (e.g. task ABC with the door closed).
    """
    contract.task_spec(task)
    _check_state(task, initial_state)
    orders = _valid_orders(task, initial_state)
    if not orders:
        raise ValueError(f"task {task!r}: no action order reaches the goal "
                         f"({contract.task_spec(task).goal}) from {initial_state}")
    return [list(o) for o in orders]


def plan(task: str, initial_state: State, rng: np.random.Generator) -> list[str]:
    """One valid action order, drawn uniformly among ``valid_orders(task, initial_state)``."""
    if not isinstance(rng, np.random.Generator):
        raise ValueError(f"plan: rng must be a numpy.random.Generator, got {type(rng).__name__}")
    orders = valid_orders(task, initial_state)
    return orders[int(rng.integers(len(orders)))]


def _action_symbols(task: str) -> frozenset:
    spec = contract.task_spec(task)
    others = {contract.NO_ACTION, contract.TERMINAL}
    if spec.table is contract.MANIP_TABLE:
        others |= set(contract.APPROACHES)
    return frozenset(spec.table.symbols) - others


def actions_of(task: str, labels: Iterable[str]) -> list[str]:
    """The action symbols of a label sequence, runs collapsed; approach, `_` and `#` dropped.

    ``actions_of("ABC", "__GGGAAAHHBB_HCC#")`` -> ``["A", "B", "C"]``. The task decides the
    alphabet: `G` is "approach cup" in manipulation but "move green" in BLOCKS.
    """
    keep = _action_symbols(task)
    out: list[str] = []
    prev = None
    for s in labels:
        if s != prev and s in keep:
            out.append(s)
        prev = s
    return out


def is_plausible(task: str, initial_state: State, executed_actions: Iterable[str],
                 complete: bool = True) -> bool:
    """Whether ``executed_actions`` (action symbols in order) is a plausible execution.

    Plausible: every action is one of the task's and its precondition holds when it runs; with
    ``complete`` the last action also reaches the goal. Detours are allowed (closing and
    reopening the door is plausible, though not a minimal plan): this classifies what a robot
    did, not what the planner would sample. Unknown symbols raise ValueError.
    """
    spec = contract.task_spec(task)
    _check_state(task, initial_state)
    state = initial_state
    symbols = _action_symbols(task)
    for a in executed_actions:
        if a not in symbols:
            raise ValueError(f"is_plausible: {a!r} is not an action symbol of task {task!r} "
                             f"(expected one of {''.join(spec.actions)}); use actions_of(task, labels)")
        if a not in spec.actions:
            return False
        state = apply(a, state)
        if state is None:
            return False
    return goal_reached(task, state) if complete else True

"""Closed-loop episode classification as the paper's Table 2 counts it (ROS-free).

An episode is judged from what the robot did and what the world shows, never from the
predictor's opinion:

* **failure**: the goal (checked on the simulator's physical state) does not hold at the end of
  the episode, or was first reached after the time limit;
* **recovered**: the goal was reached in time, but something went wrong on the way: an executed
  action that is not one of the task's, or whose precondition did not hold in the (symbolic)
  scene at that moment; an approach that was not followed by its action (the arm went for the
  wrong object); the terminal `#` executed before more work was done; a motion primitive that
  failed (e.g. a missed grasp) and had to be repeated; a wrong symbol forced into the queue;
* **success**: the goal was reached in time and the executed sequence was plausible throughout
  (``task_model.is_plausible``, extended with the scene's perturbation events, see ``walk``).

Perturbation events (a person moving things) change the symbolic scene at the time they fired:
fetching the ball again after it was put back is plausible, not a recovery from a wrong action.

``episode_from_run(run_dir, ...)`` builds an ``Episode`` from a run's recording (``run.mcap``:
the controller's state, the simulator's goal status with its fired events) and ``classify``
returns a ``Verdict``. ``tally`` counts verdicts for a table cell.
"""
from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Iterable, Mapping, Sequence

from sil_common import contract, task_model

OUTCOMES = ("success", "recovered", "failure")
#: Paper Table 2 (20 runs per task): (#success, #recovered, #failure).
PAPER_TABLE2 = {"ABCDEF": (8, 8, 4), "ABCD": (13, 3, 4), "ABC": (12, 5, 3), "C": (17, 1, 2)}
_END_STATUSES = ("done",)       # plus every status starting with "failed"
#: Scenario regions as task-model places (an object moved by an event lands in one).
_PLACE = {"front": "outside", "inside": "inside"}


@dataclass(frozen=True)
class ExecutedAction:
    """One symbol the controller ran: when it started and ended (sim s), and how it ended
    (``done``, a ``failed_*`` status, or ``running`` when the episode ended first)."""

    symbol: str
    start: float
    end: float | None = None
    status: str = "done"

    @property
    def failed(self) -> bool:
        return self.status.startswith("failed")


@dataclass(frozen=True)
class SceneEvent:
    """A perturbation as it happened: sim time and its symbolic effect, e.g. {"ball": "inside"}."""

    t: float
    change: Mapping[str, str]
    label: str = ""


@dataclass(frozen=True)
class Episode:
    task: str
    initial: task_model.ManipState | task_model.BlockState
    actions: tuple[ExecutedAction, ...]
    goal_reached: bool              # the goal holds at the end of the episode
    goal_at: float | None           # sim time the final stretch of goal-holding began
    time_limit: float
    forced: tuple[tuple[float, str], ...] = ()     # (sim time, symbol) forced into the queue
    events: tuple[SceneEvent, ...] = ()

    def __post_init__(self) -> None:
        contract.task_spec(self.task)
        if not self.time_limit > 0:
            raise ValueError(f"Episode.time_limit must be > 0, got {self.time_limit!r}")
        if self.goal_reached and self.goal_at is None:
            raise ValueError("Episode.goal_at is needed when goal_reached is true")
        object.__setattr__(self, "actions", tuple(self.actions))
        object.__setattr__(self, "forced", tuple(self.forced))
        object.__setattr__(self, "events", tuple(sorted(self.events, key=lambda e: e.t)))
        table = contract.symbol_table_for(self.task)
        for a in self.actions:      # `#` (home) is the controller's in every task: the
            if a.symbol != contract.TERMINAL:   # queue's recovery home runs in BLOCKS too
                table.index(a.symbol)


@dataclass(frozen=True)
class Verdict:
    outcome: str                    # one of OUTCOMES
    reasons: tuple[str, ...]        # what went wrong (empty for a clean success)
    plausible: bool                 # the executed sequence was plausible up to the goal
    actions: tuple[str, ...]        # action symbols executed before the goal (approaches dropped)
    goal_at: float | None
    recovery_s: float | None = None  # goal time minus the first perturbation's time

    def to_dict(self) -> dict:
        return {"outcome": self.outcome, "reasons": list(self.reasons),
                "plausible": self.plausible, "actions": "".join(self.actions),
                "goal_at": self.goal_at, "recovery_s": self.recovery_s}


def walk(ep: Episode, until: float) -> tuple[list[str], bool]:
    """Check the actions started before ``until`` against the task model, applying scene events
    as they happened. Returns (problems, plausible): ``plausible`` is
    ``task_model.is_plausible(..., complete=False)`` of the successful actions, with the
    symbolic scene changed by each event that fired before an action started. Failed
    primitives change nothing symbolically (they are reported, not applied)."""
    spec = contract.task_spec(ep.task)
    approaches = set(contract.APPROACHES) if spec.table is contract.MANIP_TABLE else set()
    acts = [a for a in ep.actions if a.start < until]
    state, problems, plausible = ep.initial, [], True
    events = list(ep.events)
    for i, a in enumerate(acts):
        while events and events[0].t < a.start:
            ev = events.pop(0)
            if isinstance(state, task_model.ManipState):
                state = task_model.ManipState.from_dict({**state.to_dict(), **ev.change})
        s = a.symbol
        if s == contract.NO_ACTION:
            continue
        # acts is a prefix of ep.actions (both in start order), so i indexes both
        later = [b.symbol for b in ep.actions[i + 1:] if b.symbol != contract.NO_ACTION]
        if s == contract.TERMINAL:
            if any(b.symbol not in (contract.NO_ACTION, contract.TERMINAL) for b in acts[i + 1:]):
                problems.append(f"# (home) executed at {a.start:.1f} s before the task was done")
            continue
        if s in approaches:
            nxt = later[0] if later else None
            if nxt is not None and nxt != s and contract.APPROACH_OF.get(nxt) != s:
                problems.append(f"approach {s} at {a.start:.1f} s was followed by {nxt}, not "
                                f"by its action")
            if a.failed:
                problems.append(f"{s} failed at {a.end or a.start:.1f} s ({a.status})")
            continue
        if s not in spec.actions:
            problems.append(f"{s} at {a.start:.1f} s is not an action of task {ep.task}")
            plausible = False
            continue
        nxt_state = task_model.apply(s, state)
        if nxt_state is None:
            problems.append(f"{s} at {a.start:.1f} s: precondition fails in {_describe(state)}")
            plausible = False
            continue
        if a.failed:
            problems.append(f"{s} failed at {a.end or a.start:.1f} s ({a.status})")
            continue
        state = nxt_state
    return problems, plausible


def _describe(state) -> str:
    if isinstance(state, task_model.ManipState):
        return ", ".join(f"{k} {v}" for k, v in state.to_dict().items())
    return f"placed {''.join(sorted(state.placed)) or 'none'}"


def classify(ep: Episode) -> Verdict:
    in_time = ep.goal_reached and ep.goal_at is not None and ep.goal_at <= ep.time_limit
    until = ep.goal_at if in_time else float("inf")
    problems, plausible = walk(ep, until)
    problems += [f"wrong symbol {s} forced into the queue at {t:.1f} s" for t, s in ep.forced
                 if t < until]
    actions = tuple(task_model.actions_of(ep.task, [a.symbol for a in ep.actions
                                                    if a.start < until and not a.failed]))
    recovery = (round(ep.goal_at - ep.events[0].t, 2) if in_time and ep.events else None)
    if not in_time:
        why = ("goal not reached" if not ep.goal_reached else
               f"goal reached at {ep.goal_at:.1f} s, after the {ep.time_limit:.0f} s limit")
        return Verdict("failure", (why, *problems), plausible, actions, ep.goal_at, None)
    return Verdict("recovered" if problems else "success", tuple(problems), plausible,
                   actions, ep.goal_at, recovery)


# -- from a recorded run ------------------------------------------------------------------------

def trace_from_controller(states: Sequence[tuple[float, Mapping]]) -> list[ExecutedAction]:
    """Executed actions from the controller's state messages ``(sim time, state)``
    (docs/interfaces.md, /dsp_controller/state): an action starts when the ``executed`` list
    grows (or the state says ``started`` once that list is at its 50-entry cap) and ends at
    the first ``done`` / ``failed_*`` status after that."""
    out: list[ExecutedAction] = []
    cur: dict | None = None
    prev_n = 0
    for t, s in states:
        executed = s.get("executed") or []
        n = len(executed)
        started = n > prev_n or (n == prev_n == 50 and s.get("message") == "started")
        prev_n = n
        status = str(s.get("status", ""))
        if started:
            if cur is not None:
                out.append(ExecutedAction(cur["symbol"], cur["start"], t, "running"
                                          if cur["status"] == "running" else cur["status"]))
            cur = {"symbol": executed[-1] if executed else s.get("symbol"), "start": t,
                   "status": "running"}
            continue
        if cur is not None and (status in _END_STATUSES or status.startswith("failed")):
            out.append(ExecutedAction(cur["symbol"], cur["start"], t, status))
            cur = None
    if cur is not None:
        out.append(ExecutedAction(cur["symbol"], cur["start"], None, "running"))
    return out


def goal_from_status(statuses: Sequence[tuple[float, Mapping]]) -> tuple[bool, float | None]:
    """(goal holds at the end, sim time its final stretch began) from /sim/goal_status."""
    reached_at = None
    for t, s in statuses:
        if s.get("goal_reached"):
            if reached_at is None:
                reached_at = float(s.get("sim_time", t))
        else:
            reached_at = None
    return reached_at is not None, reached_at


def scene_events(fired: Iterable[Mapping]) -> list[SceneEvent]:
    """Symbolic effects of the events the simulator reports as fired (its goal status
    ``events``: ``{"t", "move", "to"}`` or ``{"t", "door"}``)."""
    out = []
    for e in fired:
        if e.get("door"):
            change, label = {"door": e["door"]}, f"door {e['door']}"
        elif e.get("move") in ("cup", "ball") and e.get("to") in _PLACE:
            change, label = {e["move"]: _PLACE[e["to"]]}, f"{e['move']} -> {e['to']}"
        else:                           # a block moved: no symbolic change tracked
            change, label = {}, f"{e.get('move')} -> {e.get('to')}"
        trig = f" (on {e['on_action']})" if e.get("on_action") else ""
        out.append(SceneEvent(float(e["t"]), change, label + trig))
    return out


def episode_from_run(run_dir: str | Path, scenario: Mapping, time_limit: float,
                     forced: Sequence[tuple[float, str]] = ()) -> Episode:
    """An Episode from ``run_dir/run.mcap`` and the scenario (``Scenario.to_dict()`` form) it
    ran. Raises FileNotFoundError for a missing recording, ValueError for a bad scenario."""
    from sil_tools.report import read_run

    log = read_run(Path(run_dir) / "run.mcap", images=False)
    reached, at = goal_from_status(log.goal)
    fired = log.goal[-1][1].get("events", []) if log.goal else []
    return Episode(task=scenario["task"], initial=task_model.state_from_scenario(scenario),
                   actions=tuple(trace_from_controller(log.controller)), goal_reached=reached,
                   goal_at=at, time_limit=time_limit, forced=tuple(forced),
                   events=tuple(scene_events(fired)))


# -- counting -----------------------------------------------------------------------------------

@dataclass
class Tally:
    """Counts behind one table cell; rates are over the episodes actually run."""

    counts: dict = field(default_factory=lambda: {o: 0 for o in OUTCOMES})

    def add(self, outcome: str) -> None:
        if outcome not in OUTCOMES:
            raise ValueError(f"outcome must be one of {OUTCOMES}, got {outcome!r}")
        self.counts[outcome] += 1

    @property
    def n(self) -> int:
        return sum(self.counts.values())

    @property
    def goal_rate(self) -> float | None:
        """Success including recovered, as the paper's 'Accuracy' column."""
        return (self.counts["success"] + self.counts["recovered"]) / self.n if self.n else None

    def to_dict(self) -> dict:
        return {**self.counts, "n": self.n, "goal_rate": self.goal_rate}


def tally(outcomes: Iterable[str]) -> Tally:
    t = Tally()
    for o in outcomes:
        t.add(o)
    return t


def load_json(path: str | Path) -> dict:
    """A JSON object from a file, with a clear error for a missing or corrupt one."""
    path = Path(path)
    try:
        d = json.loads(path.read_text())
    except FileNotFoundError:
        raise FileNotFoundError(f"{path} does not exist") from None
    except json.JSONDecodeError as e:
        raise ValueError(f"{path} is not valid JSON: {e}") from None
    if not isinstance(d, dict):
        raise ValueError(f"{path} must hold a JSON object, got {type(d).__name__}")
    return d

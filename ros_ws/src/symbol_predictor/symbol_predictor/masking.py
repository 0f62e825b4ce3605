"""Which symbols the closed-loop predictor may not name right now (no ROS).

The learned model chooses every action; these rules only take out symbols that the
controller's own reports (``/dsp_controller/state``: which symbol runs and how it ended) show to
be wrong at this moment. ``SymbolMasker`` follows those reports and gives, per camera frame, the
symbol indices to exclude from the argmax (``StreamingPredictor.step``'s ``exclude``). Each rule
is one ``MaskConfig`` field and one ablation row of the closed-loop evaluation
(docs/evaluation.md, "Closed-loop rules").
"""
from __future__ import annotations

from dataclasses import dataclass

from sil_common import contract
from sil_common.contract import SymbolTable


@dataclass(frozen=True)
class MaskConfig:
    # The robot waits for the next symbol once an action is done, and the scene then looks like
    # the action's last frames: the model may keep predicting it and the loop stalls. With this
    # on, an action the controller reports done is not predicted again until another starts.
    mask_completed: bool = True
    # ... and every action done so far in the episode, not only the last one: for BLOCKS, where
    # each block is placed once (run_episode turns it on there). The manipulation tasks keep it
    # off: a person may undo an action (ball put back), which must then be done again.
    mask_all_done: bool = False
    # The last completed action (not an approach) stays masked while approaches and the next
    # action run, until another action is done: after B (ball out), the approach H must lead
    # to C, and a B predicted while H ran was queued and ran again ("H B H B H C", every ABC
    # episode); one predicted while C ran would run after it.
    mask_through_approach: bool = True
    # From the start of an approach (G H I J) until another symbol starts, only the approach
    # and its own actions may be predicted (contract.APPROACH_OF: G -> A or D, H -> B or C,
    # I -> E, J -> F): an approach prepares one of those; the model still chooses among them.
    # Without it the models went "H G H" (to the cup, not the ball; 3 of 20 ABCDEF episodes).
    # Only for an approach the predictor itself published before it started: an approach
    # forced into the queue (the wrong-symbol evaluation) prepares nothing the model chose, and
    # holding the model to its action made it close the door after a forced J (ABC, ABCD).
    approach_grammar: bool = True
    # An action (A-F) may be predicted only while its approach runs or after it ran last (an
    # action that failed since is retried in place): the action primitives were learned from
    # their approach's end pose and start nowhere else. After the recovery home from a failed
    # J, the model chose F from home, which stalled 4 times (ABCDEF scene 1000): masked, it
    # chose J again.
    approach_first: bool = True
    # An approach whose every action is masked leads nowhere: it is masked too (not while it
    # runs). After a recovery (D blocked by a shut door, home, I E), E was masked as done and
    # the model chose I again, for good: door-shut scenes 1003, 1004 looped I E I E.
    mask_dead_approach: bool = True
    # A `#` that runs right after a failed primitive (the queue's recovery home, or a `#`
    # queued while the primitive failed) is not the end of the task: `#` is masked from its
    # start until the primitive that failed is done. (Masked only until another symbol
    # started, the model said `#` after D blocked by a shut door, home, I E, with the cup still
    # outside: door-shut scenes 1002, 1003. Masked only once home was reached, a `#` predicted
    # on the way pushed the retry `J` out of the queue, and `#` ran again: scene 1000.)
    # Unmasked, the models read a resting arm beside unfinished work as "done" and the robot
    # idled for the rest of the episode (both ABCDEF failures of a Table 2 run
    # without this rule).
    no_done_after_recovery: bool = True
    # > 0: once the arm has been at rest (no primitive running) this many sim seconds, `_` (no
    # action) is masked unless every other symbol is, or a `#` that was no recovery has
    # finished the task: a robot at rest with work left does not finish it by doing nothing.
    # BLOCKS, whose table has no `#` to say "done": the model predicted `_` for good after
    # two blocks (scene 1002). The manipulation tasks too: after
    # `GAHBHCGDD#IE` (D blocked by a shut door, home, door opened) the model said `_` to the
    # arm resting at the door for the last 250 s (door-shut scene 1002). 0: off.
    idle_no_action_s: float = 2.0

    def __post_init__(self) -> None:
        for f in ("mask_completed", "mask_all_done", "mask_through_approach",
                  "approach_grammar", "approach_first", "no_done_after_recovery",
                  "mask_dead_approach"):
            if not isinstance(getattr(self, f), bool):
                raise ValueError(f"MaskConfig.{f} must be a bool, got {getattr(self, f)!r}")
        if not 0.0 <= self.idle_no_action_s <= 600.0:
            raise ValueError(f"MaskConfig.idle_no_action_s must be in [0, 600] s, got "
                             f"{self.idle_no_action_s!r}")


class SymbolMasker:
    """Follows the controller's reports; ``mask(t)`` gives the indices excluded at sim time t."""

    def __init__(self, cfg: MaskConfig, table: SymbolTable):
        self.cfg, self.table = cfg, table
        # Approaches exist in the manipulation table only (BLOCKS' G is the green block).
        manip = table.name == contract.MANIP_TABLE.name
        self._approaches = {table.index(s) for s in contract.APPROACHES} if manip else set()
        # approach index -> the indices of its own actions
        self._actions_of = {table.index(a): {table.index(x) for x, ap in
                                             contract.APPROACH_OF.items() if ap == a}
                            for a in contract.APPROACHES} if manip else {}
        # approach index -> the symbol indices that are neither it nor one of its actions
        self._not_after = {a: set(range(len(table))) - {a} - acts
                           for a, acts in self._actions_of.items()}
        # approach index -> the action indices that need another approach (all: none prepared)
        every = set().union(*self._actions_of.values())
        self._unprepared = {a: every - self._actions_of.get(a, set())
                            for a in list(self._approaches) + [-1]}
        self._terminal = table.index(contract.TERMINAL) if contract.TERMINAL in table.symbols \
            else -1
        self._no_action = table.index(contract.NO_ACTION)
        self.reset()

    def reset(self) -> None:
        """A new episode."""
        self._completed = -1        # symbol index the controller last finished (-1: none)
        self._done: set[int] = set()  # every symbol index finished in this episode
        self._last_action = -1      # the last action finished that is not an approach
        self._approach_on = -1      # the approach last started, until another symbol starts
        self._own_approach = False  # ... and the predictor had published it (see on_published)
        self._running = -1          # the symbol index running (-1: none)
        self._published: set[int] = set()       # published since the last primitive started
        self._published_before: set[int] = set()  # ... during the one before
        self._prepared = -1         # the approach done last, until an action is done or `#` runs
        self._failed = -1           # the symbol index of the last primitive, if it failed
        self._recovery_for = -1     # a recovery `#` ran for this failed symbol, not yet done
        self._busy = False          # a primitive runs
        self._rest_since: float | None = None  # sim s the arm came to rest (set by mask())
        self._finished = False      # a `#` that was no recovery is done, nothing started since

    def on_published(self, symbol: str) -> None:
        """The predictor published ``symbol`` (what the queue hears). A symbol not in the
        table raises ValueError."""
        self._published.add(self.table.index(symbol))

    def on_controller(self, symbol: str | None, status: str) -> None:
        """One controller report (it repeats at 20 Hz): ``status`` is ``running``, ``done``,
        ``failed_*`` or anything else (idle). A symbol not in the table raises ValueError."""
        index = self.table.index(symbol) if symbol else -1
        running, failed = status == "running", status.startswith("failed")
        if running and (not self._busy or index != self._running):     # a primitive starts
            self._own_approach = index in self._published | self._published_before
            self._published_before, self._published = self._published, set()
        self._running = index if running else -1
        if status == "done" and index in self._approaches:
            self._prepared = index
        elif (status == "done" and symbol not in (contract.TERMINAL, None)) or (
                running and symbol == contract.TERMINAL):
            self._prepared = -1
        if status == "done" and symbol not in (contract.TERMINAL, None):
            self._completed = index
            self._done.add(index)
            if index not in self._approaches:
                self._last_action = index
        elif running and index != self._completed:
            self._completed = -1
        if running:
            self._approach_on = index if index in self._approaches else -1
            if symbol == contract.TERMINAL and self._failed >= 0:   # (set once: reports repeat)
                self._recovery_for = self._failed
            self._failed = -1
        elif failed:
            self._failed = index
        if status == "done" and index == self._recovery_for:
            self._recovery_for = -1
        if status == "done" and symbol == contract.TERMINAL:
            self._finished = self._recovery_for < 0
        elif running and symbol != contract.TERMINAL:
            self._finished = False
        if running != self._busy:
            self._busy, self._rest_since = running, None

    def mask(self, t_s: float) -> list[int]:
        """The symbol indices not to predict for the frame at sim time ``t_s``, sorted."""
        c = self.cfg
        masked = {self._completed} if c.mask_completed else set()
        if c.mask_completed and c.mask_through_approach:
            masked.add(self._last_action)
        if c.mask_all_done:
            masked |= self._done
        if c.mask_dead_approach:        # (judged on the masks of what is done, not on the
            masked |= {a for a, acts in self._actions_of.items()   # approach rules below)
                       if acts <= masked and a != self._approach_on}
        if c.approach_grammar and self._approach_on >= 0 and self._own_approach:
            masked |= self._not_after[self._approach_on]
        if c.approach_first:
            masked |= self._unprepared[self._approach_on if self._approach_on >= 0
                                       else self._prepared]
        if c.no_done_after_recovery and self._recovery_for >= 0:
            masked.add(self._terminal)
        if not self._busy and self._rest_since is None:
            self._rest_since = t_s
        if (c.idle_no_action_s and not self._busy and not self._finished
                and t_s - self._rest_since >= c.idle_no_action_s
                and len(masked - {-1, self._no_action}) < len(self.table) - 1):
            masked.add(self._no_action)
        masked.discard(-1)
        return sorted(masked)

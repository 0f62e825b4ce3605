"""The action queue between the 2 Hz symbol loop and the 20 Hz control loop (paper, section 5.2).

The predictor offers a symbol every 0.5 s; the queue keeps the actions still to run; the controller
takes the next one when its current primitive ends.

Push rules (``QueueConfig.rule``):

* ``paper``: push a predicted symbol when it differs from the last symbol pushed (the paper's
  "different from the previous symbol in the queue"). We compare with the last symbol *pushed*,
  not the tail of the queue: once the controller has taken the only queued action the queue is
  empty, and comparing with an empty tail would push the action being executed a second time.
* ``debounce``: as ``paper``, but a symbol must be predicted ``min_repeats`` times in a row before
  it counts, which keeps one-off flicker from reaching the robot at the price of
  ``(min_repeats - 1) / 2 Hz`` seconds of delay.

After a failed primitive (``QueueConfig.retry_failed``, on by default; the paper does not say
what happens then) the queue forgets the last symbol pushed, so the predictor's current symbol is
queued again: a missed grasp is retried as soon as the images still ask for it, instead of
waiting for the prediction to change. Off, the queue is the paper's rule exactly. Two rules
shape that retry:

* ``recover_home``: after a failed APPROACH (G, H, I, J) the retry starts from home. Whatever
  was pending is dropped and ``#`` runs first: a reach that stalled left the arm where it could
  not go on (an elbow against the cabinet), and starting the same DS from there stalls the same
  way. Home is a known-clear posture with the scene in full view, and what to do next is
  predicted again from there. A failed action (a grasp that missed, fingers that did not
  settle) is retried where it stopped, next to its object: sent home after those, the models
  saw a resting arm beside objects moved and predicted ``#`` (done) for good (2 of 13 episodes
  of a first main run, docs/evaluation.md).
  ``home_after_failures``: an action that has failed this many times since it last succeeded
  is retried from home too, since in place it fails the same way: the ball put back into the
  cabinet while H ran (perturbation), B's grasp then stalled beside the cabinet 4 times and the
  queue gave up. From home the predictor must name the approach again (``approach_first``),
  which reaches the object where it now is. (The `#` for good after home is masked since:
  ``no_done_after_recovery``.)
* ``max_retries``: after this many failures of one symbol since it last succeeded (counted by
  the controller's own outcomes; other symbols failing in between, such as a recovery ``#``
  stalled beside a trapped arm, do not reset it) that symbol is no longer retried: the
  queue logs that it gave up and waits for the prediction to change, instead of cycling a
  primitive that cannot succeed until the episode's time runs out.

``max_length`` bounds what is pending; beyond it the OLDEST entries are dropped. With 1 (the
shipped config/action_queue.yaml) the queue holds only the newest change of prediction: while a
long primitive runs, the predictor's changes of mind do not pile up to be executed later, out of
date, one after another (ablation row ``no_one_slot_queue``: the paper's unbounded first-in
first-out).

``drop_done_pending``: when the controller reports an action done, copies of it still pending
are dropped. They were predicted while it ran (the model names the running action, and a
flicker such as ``H C H C`` pushes it again), and running an action just completed a second
time is wrong: ``C C`` in 4 of 20 ABC episodes, and in ABCDEF-001 the second C grasped at a
ball already in the cup, failed, and the episode ended in ``#``. The
predictor's ``mask_completed`` keeps it from being predicted again until another action starts;
a person undoing it later (ball knocked out) gets it predicted, and queued, afresh.

``requeue_standing``: a controller idle with nothing pending does not wait for the prediction
to change. When the same symbol has been predicted this many times in a row (at 2 Hz) while
the controller was idle and nothing was pending, and it is the symbol pushed last, it is queued
again: the scene still asks for it and nothing runs. After a forced wrong ``J`` had run, the
model kept predicting ``H``, pushed (and run) before ``J``, and the robot idled for the rest of
the episode (7 of 20 episodes of the forced-``J`` suite). ``#`` and ``_`` are not
queued again this way (an arm that is home stays there), nor a symbol the queue gave up on
(``max_retries``). A holding controller (status ``hold`` or ``hold_stale_input``,
``BUSY_STATUSES``) is not idle: its primitive resumes when the hold ends, so a copy queued
meanwhile would run the same action a second time (``H`` queued again while the joint states
had stopped for 3 s). A hold resets the count as a running primitive does.

``_`` (no action) is never queued: it resets nothing and asks the controller for nothing, but it
does count as a change, so ``H _ H`` pushes ``H`` twice (the scene asked for it again).
"""
from __future__ import annotations

from collections import deque
from dataclasses import dataclass, field

from sil_common.contract import APPROACHES, MANIP_TABLE, NO_ACTION, TERMINAL, SymbolTable

RULES = ("paper", "debounce")
#: Controller statuses (/dsp_controller/state) under which a primitive is under way or only
#: paused: the controller is busy, not idle. ``hold_stale_input`` is the node's own hold.
BUSY_STATUSES = ("running", "hold", "hold_stale_input")


@dataclass(frozen=True)
class QueueConfig:
    rule: str = "paper"
    min_repeats: int = 2       # used by the debounce rule only
    max_length: int = 16       # oldest entries are dropped beyond this (and counted)
    retry_failed: bool = True  # a failed primitive lets the current prediction be queued again
    recover_home: bool = True  # ... after `#` has taken the arm home, for a failed approach
    max_retries: int = 3       # failures of one symbol (since it succeeded) that are retried
    drop_done_pending: bool = True  # an action reported done drops its pending copies
    home_after_failures: int = 2    # an action failed this often is retried from home (0: never)
    requeue_standing: int = 6  # predictions in a row of the last symbol pushed, controller idle
    #                            and nothing pending, that queue it again (0: never)

    def __post_init__(self) -> None:
        if self.rule not in RULES:
            raise ValueError(f"QueueConfig.rule must be one of {RULES}, got {self.rule!r}")
        if self.min_repeats < 1:
            raise ValueError(f"QueueConfig.min_repeats must be >= 1, got {self.min_repeats}")
        if self.max_length < 1:
            raise ValueError(f"QueueConfig.max_length must be >= 1, got {self.max_length}")
        if self.home_after_failures < 0:
            raise ValueError(f"QueueConfig.home_after_failures must be >= 0, got "
                             f"{self.home_after_failures}")
        if self.max_retries < 0:
            raise ValueError(f"QueueConfig.max_retries must be >= 0, got {self.max_retries}")
        if self.requeue_standing < 0:
            raise ValueError(f"QueueConfig.requeue_standing must be >= 0, got "
                             f"{self.requeue_standing}")


@dataclass
class ActionQueue:
    config: QueueConfig = field(default_factory=QueueConfig)
    table: SymbolTable = MANIP_TABLE

    def __post_init__(self) -> None:
        self._queue: deque[str] = deque()
        self._forced: deque[str] = deque()     # force()d symbols: served first
        self._last_pushed: str | None = None   # last symbol that counted (incl. `_`)
        self._candidate: str | None = None
        self._repeats = 0
        self.pushed: list[str] = []            # history of queued symbols, for summaries
        self.dropped = 0
        self.retries = 0
        self.recoveries = 0
        self.gave_up: list[str] = []           # symbols no longer retried
        self._fails: dict[str | None, int] = {}   # failures per symbol since its last success
        self._idle = False                     # the controller runs nothing (controller_idle)
        self._standing = 0                     # offers of the last pushed symbol while idle
        self.requeued = 0

    def offer(self, symbol: str) -> bool:
        """Offer one prediction; returns True when it was queued. Unknown symbols raise."""
        self.table.index(symbol)
        if symbol == self._candidate:
            self._repeats += 1
        else:
            self._candidate, self._repeats = symbol, 1
        needed = self.config.min_repeats if self.config.rule == "debounce" else 1
        if symbol != self._last_pushed:
            self._standing = 0
        elif self._stands(symbol):
            self._last_pushed = None
            self.requeued += 1
        if self._repeats < needed or symbol == self._last_pushed:
            return False
        self._last_pushed = symbol
        if symbol == NO_ACTION:
            return False
        if len(self._queue) >= self.config.max_length:
            self._queue.popleft()
            self.dropped += 1
        self._queue.append(symbol)
        self.pushed.append(symbol)
        return True

    def _stands(self, symbol: str) -> bool:
        """Counts ``symbol`` (the last pushed) offered while nothing runs or waits; True once
        it has stood ``requeue_standing`` times in a row (then the count starts again)."""
        n = self.config.requeue_standing
        if not n or not self._idle or len(self) or symbol in (NO_ACTION, TERMINAL) or \
                symbol in self.gave_up:
            self._standing = 0
            return False
        self._standing += 1
        if self._standing < n:
            return False
        self._standing = 0
        return True

    def controller_idle(self, idle: bool) -> None:
        """The controller's latest report: ``idle`` when no primitive runs (done, failed or
        not started). A primitive starting resets ``requeue_standing``'s count."""
        if not idle:
            self._standing = 0
        self._idle = idle

    def controller_status(self, status: str) -> None:
        """The controller's reported status: busy (``BUSY_STATUSES``) or idle (anything else:
        idle, done, failed_*)."""
        self.controller_idle(status not in BUSY_STATUSES)

    def force(self, symbol: str) -> None:
        """Queue a symbol regardless of the rule (used to inject a wrong action in evaluation).
        It runs next: neither ``max_length`` nor a newer prediction can push it out."""
        self.table.index(symbol)
        self._forced.append(symbol)
        self.pushed.append(symbol)
        self._last_pushed = symbol

    def primitive_failed(self, symbol: str | None = None) -> bool:
        """The controller's action ``symbol`` failed: with ``retry_failed`` the next prediction
        counts as new even if it repeats the last one pushed, after ``#`` when
        ``recover_home`` (module docstring). Returns whether a retry was allowed."""
        if not self.config.retry_failed:
            return False
        n = self._fails[symbol] = self._fails.get(symbol, 0) + 1
        if symbol is not None and n > self.config.max_retries:
            if symbol not in self.gave_up:
                self.gave_up.append(symbol)
            return False
        self._last_pushed = self._candidate = None
        self._repeats = 0
        self.retries += 1
        h = self.config.home_after_failures
        # approaches exist in the manipulation table only (BLOCKS' G is the green block)
        approach = symbol in APPROACHES and self.table.name == MANIP_TABLE.name
        if self.config.recover_home and (approach or (
                h and n >= h and symbol not in (TERMINAL, None))):
            # in the forced lane: a prediction arriving next must not push it out
            self._queue.clear()
            self._forced.append(TERMINAL)
            self.pushed.append(TERMINAL)
            self.recoveries += 1
        return True

    def primitive_done(self, symbol: str | None) -> None:
        """The controller finished ``symbol``: its failure count starts again, and with
        ``drop_done_pending`` its copies still pending (not forced ones) are dropped."""
        self._fails.pop(symbol, None)
        if self.config.drop_done_pending and symbol in self._queue:
            self.dropped += self._queue.count(symbol)
            self._queue = deque(s for s in self._queue if s != symbol)

    def pop(self) -> str | None:
        """The next action for the controller, or None when nothing is queued."""
        for q in (self._forced, self._queue):
            if q:
                return q.popleft()
        return None

    def clear(self) -> None:
        self._queue.clear()
        self._forced.clear()
        self._last_pushed = self._candidate = None
        self._repeats = self._standing = 0

    @property
    def pending(self) -> tuple[str, ...]:
        return tuple(self._forced) + tuple(self._queue)

    def __len__(self) -> int:
        return len(self._forced) + len(self._queue)


class ActionEnds:
    """Which of the controller's states tell that an action ended, once per action.

    The controller republishes its state on every change of phase or status, and a state may
    arrive again (a late joiner's latched copy): an action's end is acted on the first time it
    is seen. An action is told apart by its symbol and the controller's count of actions
    started, so the same symbol run again ends again.
    """

    def __init__(self) -> None:
        self._done = self._failed = None       # (symbol, #started) of the last end of each kind

    def ended(self, symbol: str | None, status: str, executed: int) -> str | None:
        """``"done"`` or ``"failed"`` the first time an action's state says it ended so, else
        None."""
        key = (symbol, executed)
        if status == "done" and key != self._done:
            self._done = key
            return "done"
        if status.startswith("failed") and key != self._failed:
            self._failed = key
            return "failed"
        return None

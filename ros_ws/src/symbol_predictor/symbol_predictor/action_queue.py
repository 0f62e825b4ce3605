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
waiting for the prediction to change. Off, the queue is the paper's rule exactly.

``_`` (no action) is never queued: it resets nothing and asks the controller for nothing, but it
does count as a change, so ``H _ H`` pushes ``H`` twice (the scene asked for it again).
"""
from __future__ import annotations

from collections import deque
from dataclasses import dataclass, field

from sil_common.contract import MANIP_TABLE, NO_ACTION, SymbolTable

RULES = ("paper", "debounce")


@dataclass(frozen=True)
class QueueConfig:
    rule: str = "paper"
    min_repeats: int = 2       # used by the debounce rule only
    max_length: int = 16       # oldest entries are dropped beyond this (and counted)
    retry_failed: bool = True  # a failed primitive lets the current prediction be queued again

    def __post_init__(self) -> None:
        if self.rule not in RULES:
            raise ValueError(f"QueueConfig.rule must be one of {RULES}, got {self.rule!r}")
        if self.min_repeats < 1:
            raise ValueError(f"QueueConfig.min_repeats must be >= 1, got {self.min_repeats}")
        if self.max_length < 1:
            raise ValueError(f"QueueConfig.max_length must be >= 1, got {self.max_length}")


@dataclass
class ActionQueue:
    config: QueueConfig = field(default_factory=QueueConfig)
    table: SymbolTable = MANIP_TABLE

    def __post_init__(self) -> None:
        self._queue: deque[str] = deque()
        self._last_pushed: str | None = None   # last symbol that counted (incl. `_`)
        self._candidate: str | None = None
        self._repeats = 0
        self.pushed: list[str] = []            # history of queued symbols, for summaries
        self.dropped = 0
        self.retries = 0

    def offer(self, symbol: str) -> bool:
        """Offer one prediction; returns True when it was queued. Unknown symbols raise."""
        self.table.index(symbol)
        if symbol == self._candidate:
            self._repeats += 1
        else:
            self._candidate, self._repeats = symbol, 1
        needed = self.config.min_repeats if self.config.rule == "debounce" else 1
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

    def force(self, symbol: str) -> None:
        """Queue a symbol regardless of the rule (used to inject a wrong action in evaluation)."""
        self.table.index(symbol)
        self._queue.append(symbol)
        self.pushed.append(symbol)
        self._last_pushed = symbol

    def primitive_failed(self) -> bool:
        """The controller's current action failed: with ``retry_failed`` the next prediction
        counts as new even if it repeats the last one pushed. Returns whether it applied."""
        if not self.config.retry_failed:
            return False
        self._last_pushed = self._candidate = None
        self._repeats = 0
        self.retries += 1
        return True

    def pop(self) -> str | None:
        """The next action for the controller, or None when nothing is queued."""
        return self._queue.popleft() if self._queue else None

    def clear(self) -> None:
        self._queue.clear()
        self._last_pushed = self._candidate = None
        self._repeats = 0

    @property
    def pending(self) -> tuple[str, ...]:
        return tuple(self._queue)

    def __len__(self) -> int:
        return len(self._queue)

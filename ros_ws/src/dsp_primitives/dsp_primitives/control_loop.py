"""The control loop's bookkeeping around the controller core (ROS-free), which the 20 Hz node
runs each tick: whether the inputs are fresh enough to control, when to ask the action queue for
the next symbol, and whether the executed-action state changed.

Kept apart from the node so each rule is tested without ROS: the node only converts messages,
calls these and publishes what they decide.
"""
from __future__ import annotations

import math
import time
from typing import Callable, Hashable, Mapping

from sil_common import contract


def stale_input(stamps_ns: Mapping[str, int | None], now_ns: int,
                max_age_s: float) -> str | None:
    """Why the newest inputs (name -> stamp in ns, None: never came) must not be controlled on,
    or None when all are fresh. A stamp ahead of the clock means the clock was reset under a
    running node; an old one, that its source stopped."""
    for what, ns in stamps_ns.items():
        if ns is None:
            return f"no {what} yet"
        if (ns - now_ns) * 1e-9 > contract.STAMP_FUTURE_TOLERANCE_S:
            return f"{what} stamped in the future (clock reset?)"
        if (now_ns - ns) * 1e-9 > max_age_s:
            return f"{what} is {(now_ns - ns) * 1e-9:.2f} s old > {max_age_s} s"
    return None


class Hold:
    """Whether the arm is held for stale inputs, told once per change rather than every tick.

    ``update(why)`` returns what changed: ``"hold"`` when a hold begins, ``"control"`` at the
    first fresh inputs since the start, ``"resume"`` when fresh inputs end a hold, else None.
    """

    def __init__(self) -> None:
        self.holding: bool | None = None      # None: no fresh inputs yet since the start

    def update(self, why: str | None) -> str | None:
        if why:
            change = "hold" if self.holding is not True else None
            self.holding = True
            return change
        if self.holding is False:
            return None
        change = "control" if self.holding is None else "resume"
        self.holding = False
        return change


class NextActionPolling:
    """When an idle controller asks the action queue for its next symbol.

    At most one call is outstanding. Calls are ``poll_period_s`` (the caller's clock) apart
    while nothing is queued, and the next one goes out at once after an action starts (it is
    not asked before that action ends). A call left unanswered for ``call_timeout_s`` of wall
    time is given up: a request that reached a queue as it died is never answered, and without
    the timeout the controller would wait on it forever and never ask the respawned queue.
    """

    def __init__(self, poll_period_s: float, call_timeout_s: float,
                 wall: Callable[[], float] = time.monotonic):
        self.poll_period_s, self.call_timeout_s, self._wall = poll_period_s, call_timeout_s, wall
        self.pending = None                 # the outstanding call (the caller's handle)
        self._pending_since = 0.0
        self._last_poll = -math.inf

    def overdue(self):
        """The outstanding call, forgotten, when it has gone unanswered too long; else None."""
        if self.pending is None or self._wall() - self._pending_since < self.call_timeout_s:
            return None
        call, self.pending = self.pending, None
        return call

    def due(self, now: float) -> bool:
        """True when a call should go out at ``now``: none outstanding, the period passed."""
        return self.pending is None and now - self._last_poll >= self.poll_period_s

    def asked(self, now: float, call) -> None:
        self.pending, self._pending_since, self._last_poll = call, self._wall(), now

    def answered(self, started: bool) -> None:
        """The call came back; ``started``: it gave an action, which the controller started."""
        self.pending = None
        if started:
            self._last_poll = -math.inf


class Changed:
    """True for a key the first time it differs from the one before: a state repeated every
    tick is sent once per change."""

    def __init__(self) -> None:
        self._last: Hashable = object()

    def __call__(self, key: Hashable) -> bool:
        if key == self._last:
            return False
        self._last = key
        return True

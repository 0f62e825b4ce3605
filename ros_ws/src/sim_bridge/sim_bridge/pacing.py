"""How fast the simulated world runs against the wall clock, and the lockstep with the
controller (ROS-free): the rules the sim bridge node applies on each timer wake.

- ``Pacer``: sim time follows ``rtf`` x the wall time since the last (re)base, advanced in whole
  units of physics steps. A run that fell behind (a loaded machine) is rebased rather than
  rushed: catching up would run sim time in bursts no real robot sees.
- ``Lockstep``: sim time does not pass a control tick until the controller announced it, as if
  the controller ran on a real-time kernel, and gives up waiting after a wall timeout so a dead
  controller does not stop the world.
"""
from __future__ import annotations

import time
from typing import Callable

#: Sim seconds one wake advances at most; a target further ahead than this rebases the pace.
MAX_ADVANCE_S = 0.1

WAIT, GO, TIMED_OUT = "wait", "go", "timed_out"


def pace_period_s(clock_steps: int, physics_hz: float, rtf: float) -> float:
    """The wake period: one sim clock period at the target rtf, within 1 ms .. 0.1 s (more wakes
    would be executor overhead: nothing can observe sim time between clock messages)."""
    return max(1e-3, min(MAX_ADVANCE_S, clock_steps / physics_hz / rtf))


class Pacer:
    """Sim time against wall time at ``rtf``, stepped ``unit_s`` of sim time at a time."""

    def __init__(self, rtf: float, unit_s: float, wall: Callable[[], float] = time.monotonic):
        self.rtf, self.unit_s, self._wall = rtf, unit_s, wall
        self.restart(0.0)

    def restart(self, sim_time: float) -> None:
        """Pace (and measure the achieved rtf) from now and ``sim_time`` on."""
        now = self._wall()
        self._sim0, self._wall0 = sim_time, now
        self._sim_base, self._wall_base = sim_time, now

    def advance(self, sim_time: Callable[[], float], step: Callable[[], None],
                wait: Callable[[], bool]) -> bool:
        """Call ``step`` (one unit) until sim time reaches the pace target, at most
        ``MAX_ADVANCE_S`` of sim time; ``wait()`` true (lockstep) stops early. Returns whether
        it stopped to wait."""
        target = self._sim_base + self.rtf * (self._wall() - self._wall_base)
        waiting = False
        for _ in range(max(1, int(MAX_ADVANCE_S / self.unit_s))):
            waiting = wait()
            if waiting or sim_time() + self.unit_s > target + 1e-9:
                break
            step()
        if target - sim_time() > MAX_ADVANCE_S:
            self._sim_base, self._wall_base = sim_time(), self._wall()
        return waiting

    def achieved_rtf(self, sim_time: float) -> float | None:
        """Sim seconds per wall second since the last restart; None in its first wall second."""
        wall = self._wall() - self._wall0
        return (sim_time - self._sim0) / wall if wall > 1.0 else None


class Lockstep:
    """Whether sim time must wait for the controller's next tick (``period_ns`` after the last
    one it announced). Before its first tick, and when not ``enabled``, nothing is awaited."""

    def __init__(self, enabled: bool, period_ns: int, timeout_s: float,
                 wall: Callable[[], float] = time.monotonic):
        self.enabled, self.period_ns, self.timeout_s, self._wall = (enabled, period_ns,
                                                                    timeout_s, wall)
        self.waits = 0                  # how many times sim time stopped for a tick
        self.reset()

    def reset(self) -> None:
        self.tick_ns = -1               # the last control tick the controller announced
        self._waiting_since = None

    @property
    def waiting(self) -> bool:
        return self._waiting_since is not None

    def announced(self, stamp_ns: int) -> bool:
        """The controller announced the tick at ``stamp_ns``; True when sim time was waiting
        for it (then stepping should go on now, not at the next wake)."""
        self.tick_ns = max(self.tick_ns, stamp_ns)
        return self.waiting

    def check(self, now_ns: int) -> str:
        """At sim time ``now_ns``: ``WAIT`` for the next tick, ``GO`` on, or ``TIMED_OUT``
        (waited ``timeout_s`` of wall time: go on, counting the tick as given)."""
        if not self.enabled or self.tick_ns < 0:
            return GO
        if now_ns < self.tick_ns + self.period_ns - 1000:
            self._waiting_since = None
            return GO
        if self._waiting_since is None:
            self._waiting_since = self._wall()
            self.waits += 1
        if self._wall() - self._waiting_since > self.timeout_s:
            self._waiting_since = None
            self.tick_ns = now_ns
            return TIMED_OUT
        return WAIT

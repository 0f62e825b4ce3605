"""Rate and jitter over a sliding window of event times (ROS-free; used by the topic tool's
`hz` and by the diagnostics helper)."""
from __future__ import annotations

from collections import deque
from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class RateStats:
    rate_hz: float
    period_mean_s: float
    period_std_s: float
    period_min_s: float
    period_max_s: float
    samples: int

    def line(self) -> str:
        return (f"average rate: {self.rate_hz:.3f} Hz  period min: {self.period_min_s * 1e3:.2f} ms"
                f"  max: {self.period_max_s * 1e3:.2f} ms  std dev: "
                f"{self.period_std_s * 1e3:.2f} ms  window: {self.samples}")


class RateMeter:
    """Keeps the last ``window`` event times (seconds, any monotonic clock)."""

    def __init__(self, window: int = 100):
        if int(window) < 2:
            raise ValueError(f"window must be >= 2 events, got {window}")
        self._times: deque[float] = deque(maxlen=int(window))
        self.count = 0

    def tick(self, t_s: float) -> None:
        self._times.append(float(t_s))
        self.count += 1

    def last(self) -> float | None:
        return self._times[-1] if self._times else None

    def stats(self, now_s: float | None = None, stale_after_s: float | None = None
              ) -> RateStats | None:
        """None until two events; with ``now_s`` and ``stale_after_s``, also None when the
        latest event is older than that (a stopped stream has no rate)."""
        if len(self._times) < 2:
            return None
        if None not in (now_s, stale_after_s) and now_s - self._times[-1] > stale_after_s:
            return None
        periods = np.diff(np.asarray(self._times))
        mean = float(periods.mean())
        return RateStats(1.0 / mean if mean > 0 else float("inf"), mean, float(periods.std()),
                         float(periods.min()), float(periods.max()), len(periods))

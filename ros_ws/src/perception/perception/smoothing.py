"""Optional temporal smoothing of per-frame estimates (kept out of the stateless detector).

An exponential moving average per object, restarted whenever the object jumps farther than a
real motion between frames would take it (a person moved it: follow at once, do not drag) or
was unseen for longer than ``max_gap_s``. Unseen frames pass through unchanged: smoothing never
invents a pose for an object the camera does not see.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np

from .detector import ObjectEstimate


@dataclass(frozen=True)
class SmoothingConfig:
    alpha: float = 0.5          # weight of the new estimate (1 = no smoothing)
    #: m between consecutive estimates beyond which we restart. Small on purpose: an EMA lags a
    #: moving object by (1 - alpha) / alpha of its per-frame motion, so only near-still objects
    #: (sensor jitter, not motion: 1 cm per 0.1 s frame) are smoothed.
    max_jump: float = 0.01
    max_gap_s: float = 0.5      # s without a sighting after which we restart
    #: Orientation change (deg) beyond which we restart: also where a symmetric block's yaw,
    #: reported modulo its symmetry, wraps, and averaging the two ends would be wrong.
    max_turn_deg: float = 30.0

    def __post_init__(self) -> None:
        if not (isinstance(self.alpha, (int, float)) and 0 < self.alpha <= 1):
            raise ValueError(f"SmoothingConfig.alpha must be in (0, 1], got {self.alpha!r}")
        for k in ("max_jump", "max_gap_s", "max_turn_deg"):
            v = getattr(self, k)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
                raise ValueError(f"SmoothingConfig.{k} must be a positive number, got {v!r}")


class PoseSmoother:
    def __init__(self, config: SmoothingConfig | None = None):
        self.config = config or SmoothingConfig()
        self._state: dict[str, ObjectEstimate] = {}

    def reset(self) -> None:
        self._state.clear()

    def update(self, estimates: dict[str, ObjectEstimate]) -> dict[str, ObjectEstimate]:
        c = self.config
        out = {}
        for name, e in estimates.items():
            prev = self._state.get(name)
            if not e.visible:
                out[name] = e
                continue
            if (prev is None or e.stamp - prev.stamp > c.max_gap_s or e.stamp < prev.stamp
                    or np.linalg.norm(e.pos - prev.pos) > c.max_jump
                    or 2 * math.degrees(math.acos(min(1.0, abs(float(np.dot(prev.quat, e.quat))))))
                    > c.max_turn_deg):
                smoothed = e
            else:
                q_prev = prev.quat if np.dot(prev.quat, e.quat) >= 0 else -prev.quat
                q = (1 - c.alpha) * q_prev + c.alpha * e.quat
                smoothed = replace(e, pos=(1 - c.alpha) * prev.pos + c.alpha * e.pos,
                                   quat=q / np.linalg.norm(q))
            self._state[name] = smoothed
            out[name] = smoothed
        return out

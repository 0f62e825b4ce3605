"""Causal flicker suppression for streamed symbol predictions (usable online).

A new symbol replaces the emitted one only after it has been the arg-max with probability
>= ``threshold`` for ``min_len`` consecutive frames. This costs min_len - 1 frames of delay at
every true switch and removes isolated wrong frames, which the structure error punishes hardest
(one stray frame changes the compact form). Optionally a switch back to the symbol just left is
refused for ``return_window`` frames after leaving it, which costs no delay at forward switches.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class FlickerConfig:
    threshold: float = 0.5
    # 0: no filter. Every arg-max is then emitted as it comes and the other fields change
    # nothing (``enabled``), which is how the predictor node runs by default.
    min_len: int = 3
    # The seq2seq decoder reads the emitted (filtered) symbol instead of its raw arg-max
    # (streaming.StreamingPredictor.step). Why: the decoder copies its own history, so a raw first guess
    # (the demonstrator draws the first action at random) locks in for ~3 s while the images
    # show the other action; holding the previous symbol until the model is sure keeps the
    # guess out of the decoder, too.
    feed_decoder: bool = False
    # Threshold for the first switch after ``reset`` only (None: ``threshold``). Why: the first
    # action is the one the images cannot tell until the arm is well on its way (the
    # demonstrator draws it at random), while later switches follow from what was done; a
    # strict gate there and a lenient one elsewhere keeps the guess out without delaying
    # every later switch.
    start_threshold: float | None = None
    # Frames after a switch X -> Y during which a switch back to X is refused (0: off). Why: the
    # model's flicker at a boundary is mostly X Y X Y (A H A H A H around one true A -> H), and
    # a manipulation action is never resumed a moment after it ended: in full-seed0's training
    # labels the shortest Y of an X Y X is 104 frames (ABCDEF) and 72 (BLOCKS). Unlike min_len
    # it delays no switch to a new symbol.
    return_window: int = 0

    def __post_init__(self) -> None:
        if not isinstance(self.feed_decoder, bool):
            raise ValueError(f"FlickerConfig.feed_decoder must be a bool, got "
                             f"{self.feed_decoder!r}")
        if not 0.0 <= self.threshold <= 1.0:
            raise ValueError(f"FlickerConfig.threshold must be in [0, 1], got {self.threshold!r}")
        if self.start_threshold is not None and not 0.0 <= self.start_threshold <= 1.0:
            raise ValueError(f"FlickerConfig.start_threshold must be None or in [0, 1], got "
                             f"{self.start_threshold!r}")
        if not isinstance(self.min_len, int) or self.min_len < 0:
            raise ValueError(f"FlickerConfig.min_len must be an int >= 0 (0: no filter), got "
                             f"{self.min_len!r}")
        if not isinstance(self.return_window, int) or self.return_window < 0:
            raise ValueError(f"FlickerConfig.return_window must be an int >= 0 (frames), got "
                             f"{self.return_window!r}")

    @property
    def enabled(self) -> bool:
        return self.min_len > 0


class FlickerFilter:
    """Streams of B predictions at once; ``step`` takes (B, K) probabilities per frame."""

    def __init__(self, cfg: FlickerConfig = FlickerConfig(), batch: int = 1):
        self.cfg, self.batch = cfg, batch
        self.reset()

    def reset(self) -> None:
        self.current = np.full(self.batch, -1)      # -1: nothing emitted yet
        self.pending = np.full(self.batch, -1)
        self.count = np.zeros(self.batch, dtype=int)
        self.started = np.zeros(self.batch, dtype=bool)   # switched since the first emission
        self.left = np.full(self.batch, -1)         # the symbol emitted before ``current``
        self.since = np.zeros(self.batch, dtype=int)      # frames since ``current`` began

    def keep(self, n: int) -> None:
        """Go on with the first ``n`` streams only (their state as it is)."""
        if not 0 < n <= self.batch:
            raise ValueError(f"keep: need 0 < n <= {self.batch} streams, got {n}")
        self.batch = n
        for k in ("current", "pending", "count", "started", "left", "since"):
            setattr(self, k, getattr(self, k)[:n])

    def step(self, probs: np.ndarray) -> np.ndarray:
        probs = np.atleast_2d(np.asarray(probs, dtype=np.float64))
        if probs.shape[0] != self.batch:
            raise ValueError(f"expected probabilities for {self.batch} streams, got {probs.shape}")
        cand = probs.argmax(1)
        first = self.current < 0
        thr = self.cfg.threshold
        if self.cfg.start_threshold is not None:
            thr = np.where(self.started, thr, self.cfg.start_threshold)
        sure = probs[np.arange(self.batch), cand] >= thr
        # A refused return counts as staying: it neither switches nor builds up a pending run.
        same = (cand == self.current) | ((cand == self.left)
                                         & (self.since < self.cfg.return_window))
        self.count = np.where(sure & ~same & (cand == self.pending), self.count + 1,
                              np.where(sure & ~same, 1, 0))
        self.pending = np.where(sure & ~same, cand, -1)
        switch = first | (self.count >= self.cfg.min_len)
        self.started |= switch & ~first
        self.left = np.where(switch, self.current, self.left)
        self.since = np.where(switch, 0, self.since) + 1
        self.current = np.where(switch, cand, self.current)
        self.count[switch] = 0
        self.pending[switch] = -1
        return self.current.copy()

    def apply(self, probs: np.ndarray) -> np.ndarray:
        """(T, K) probabilities of one stream -> (T,) filtered symbol indices (fresh state)."""
        f = FlickerFilter(self.cfg, 1)
        return np.array([f.step(p[None])[0] for p in np.asarray(probs)], dtype=int)

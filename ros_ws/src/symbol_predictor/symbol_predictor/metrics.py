"""Sequence-prediction metrics, defined once (docs/metrics.md).

Every function takes predicted and true label sequences as strings (one symbol per frame) or as
lists of such strings (one per test sequence). All results are fractions in [0, 1] (the paper's
tables print them as percentages); switch delay is in frames.

Which frames are scored (the first SL-1 frames, frame 0) is decided by the caller, the streaming
evaluation in ``symbol_predictor.streaming``; docs/metrics.md states the convention.
"""
from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from sil_common.contract import NO_ACTION

#: MS-TCN's overlap thresholds for F1@k.
F1_THRESHOLDS: tuple[float, ...] = (0.10, 0.25, 0.50)


def _check_pair(pred: str, true: str) -> None:
    if len(pred) != len(true):
        raise ValueError(f"predicted and true sequences differ in length: "
                         f"{len(pred)} != {len(true)}")
    if not true:
        raise ValueError("empty true sequence: nothing to score")


def _check_lists(preds: Sequence[str], trues: Sequence[str]) -> None:
    if isinstance(preds, str) or isinstance(trues, str):
        raise ValueError("expected lists of sequences, got a single string; wrap it in a list")
    if len(preds) != len(trues) or not trues:
        raise ValueError(f"need equally many (>= 1) predicted and true sequences, got "
                         f"{len(preds)} and {len(trues)}")
    for p, t in zip(preds, trues):
        _check_pair(p, t)


def compact(seq: str) -> str:
    """Runs of one symbol collapsed to one symbol: 'EEBBBA' -> 'EBA' (the paper's compact form)."""
    return "".join(s for i, s in enumerate(seq) if i == 0 or s != seq[i - 1])


def segments(seq: str) -> list[tuple[str, int, int]]:
    """(symbol, start, end) runs, end exclusive."""
    out, start = [], 0
    for i in range(1, len(seq) + 1):
        if i == len(seq) or seq[i] != seq[start]:
            out.append((seq[start], start, i))
            start = i
    return out


def levenshtein(a: Sequence, b: Sequence) -> int:
    """Unit-cost edit distance. Row-vectorised: the insertion chain inside a row is a running
    minimum of (cost - j) + j, so long raw-frame strings (hundreds of frames) stay fast."""
    if len(a) < len(b):
        a, b = b, a
    if not b:
        return len(a)
    bb = np.asarray(list(b))
    j = np.arange(len(b) + 1)
    row = j.copy()
    for i, ca in enumerate(a, start=1):
        sub = row[:-1] + (bb != ca)
        cand = np.empty_like(row)
        cand[0] = i
        cand[1:] = np.minimum(row[1:] + 1, sub)
        row = np.minimum.accumulate(cand - j) + j
    return int(row[-1])


def symbol_error(preds: Sequence[str], trues: Sequence[str]) -> float:
    """Fraction of all scored frames (pooled over sequences) whose symbol is wrong."""
    _check_lists(preds, trues)
    wrong = sum(sum(p != t for p, t in zip(ps, ts)) for ps, ts in zip(preds, trues))
    return wrong / sum(len(t) for t in trues)


def structure_error(preds: Sequence[str], trues: Sequence[str]) -> float:
    """Fraction of sequences whose compact form differs in any way from the true compact form."""
    _check_lists(preds, trues)
    return float(np.mean([compact(p) != compact(t) for p, t in zip(preds, trues)]))


def edit_distance(preds: Sequence[str], trues: Sequence[str], raw: bool = False) -> float:
    """Mean over sequences of Levenshtein(compact pred, compact true) / len(compact true).

    ``raw=True`` is the raw-frame variant: Levenshtein over the frame strings / frame count."""
    _check_lists(preds, trues)
    f = (lambda s: s) if raw else compact
    return float(np.mean([levenshtein(f(p), f(t)) / len(f(t)) for p, t in zip(preds, trues)]))


def _fg_segments(seq: str, background: Sequence[str]) -> list[tuple[str, int, int]]:
    return [s for s in segments(seq) if s[0] not in background]


def edit_score(preds: Sequence[str], trues: Sequence[str],
               background: Sequence[str] = (NO_ACTION,)) -> float:
    """MS-TCN's segmental edit score: mean of 1 - Lev(segments) / max(#segments), background
    segments removed first. 1.0 when both have no foreground segment."""
    _check_lists(preds, trues)
    scores = []
    for p, t in zip(preds, trues):
        sp = [s[0] for s in _fg_segments(p, background)]
        st = [s[0] for s in _fg_segments(t, background)]
        n = max(len(sp), len(st))
        scores.append(1.0 if n == 0 else 1.0 - levenshtein(sp, st) / n)
    return float(np.mean(scores))


def f1_at(preds: Sequence[str], trues: Sequence[str], threshold: float,
          background: Sequence[str] = (NO_ACTION,)) -> float:
    """MS-TCN's segmental F1@threshold: a predicted segment is a true positive when its IoU with a
    not-yet-matched true segment of the same symbol (the best-overlapping one) reaches the
    threshold; TP/FP/FN are pooled over all sequences before precision and recall."""
    if not 0.0 < threshold <= 1.0:
        raise ValueError(f"threshold must be in (0, 1], got {threshold}")
    _check_lists(preds, trues)
    tp = fp = fn = 0
    for p, t in zip(preds, trues):
        ps, ts = _fg_segments(p, background), _fg_segments(t, background)
        hit = [False] * len(ts)
        for sym, a, b in ps:
            ious = [(min(b, tb) - max(a, ta)) / (max(b, tb) - min(a, ta)) if s == sym else 0.0
                    for s, ta, tb in ts]
            k = int(np.argmax(ious)) if ious else -1
            if k >= 0 and ious[k] >= threshold and not hit[k]:
                tp, hit[k] = tp + 1, True
            else:
                fp += 1
        fn += hit.count(False)
    prec = tp / (tp + fp) if tp + fp else 0.0
    rec = tp / (tp + fn) if tp + fn else 0.0
    return 2 * prec * rec / (prec + rec) if prec + rec else 0.0


def over_segmentation(preds: Sequence[str], trues: Sequence[str]) -> float:
    """Predicted segments per true segment, pooled (1.0 ideal; above 1 means flicker)."""
    _check_lists(preds, trues)
    return sum(len(compact(p)) for p in preds) / sum(len(compact(t)) for t in trues)


def switch_delay(preds: Sequence[str], trues: Sequence[str], stable: int = 3
                 ) -> tuple[float, float]:
    """(mean delay in frames, fraction of true switches missed).

    For every true boundary at frame b (symbol changes to s), the search runs from the start of the
    previous true segment to the end of the new one; the first frame from which the prediction is
    s for ``stable`` consecutive frames (fewer where the segment is shorter) is the predicted
    switch. Delay = that frame - b (negative when predicted early). No such frame: missed."""
    if stable < 1:
        raise ValueError(f"stable must be >= 1, got {stable}")
    _check_lists(preds, trues)
    delays, missed = [], 0
    for p, t in zip(preds, trues):
        segs = segments(t)
        for k in range(1, len(segs)):
            s, b, e = segs[k]
            need = min(stable, e - b)
            found = next((i for i in range(segs[k - 1][1], e - need + 1)
                          if p[i:i + need] == s * need), None)
            if found is None:
                missed += 1
            else:
                delays.append(found - b)
    n = len(delays) + missed
    return (float(np.mean(delays)) if delays else float("nan"), missed / n if n else 0.0)


def first_action_error(preds: Sequence[str], trues: Sequence[str],
                       background: Sequence[str] = (NO_ACTION,)) -> float:
    """Fraction of sequences whose first foreground (non-background) predicted symbol is not the
    true first action (None when a side has none). A diagnostic of the structure error: each
    such sequence is a structure error, and structure_error - first_action_error is the share
    that fails later (wrong, extra or split segments)."""
    _check_lists(preds, trues)

    def first(seq: str):
        return next((s for s, _, _ in _fg_segments(seq, background)), None)
    return float(np.mean([first(p) != first(t) for p, t in zip(preds, trues)]))


def boundary_distance(labels: Sequence) -> np.ndarray:
    """Per frame, how far the nearest label change is: 1 for the two frames beside a change (the
    last of one segment and the first of the next), 2 for the next ones out, ...; ``len + 1``
    everywhere in a sequence without a change. Where exactly a label changes (the frame a grasp
    begins) is ambiguous by about a frame, so per-frame errors are told apart by this."""
    y = np.asarray(list(labels) if isinstance(labels, str) else labels)
    if y.ndim != 1:
        raise ValueError(f"boundary_distance: labels must be 1-D, got shape {y.shape}")
    t = np.arange(len(y))[:, None]
    change = (np.flatnonzero(y[1:] != y[:-1]) + 1)[None]    # between frames c-1 and c
    if not change.size:
        return np.full(len(y), len(y) + 1)
    return np.where(t >= change, t - change + 1, change - t).min(1)


def frame_errors(preds: Sequence[str], trues: Sequence[str], symbols: Sequence[str],
                 near: Sequence[int] = (1, 2, 5)) -> dict:
    """Errors of a per-frame classifier (every frame scored, no k-step shift), pooled over
    sequences: per true symbol and overall, how many frames and errors there are and how many
    of each lie within ``near`` frames of a label change (``boundary_distance``), plus the
    confusion matrix (rows true, columns predicted, in ``symbols`` order)."""
    _check_lists(preds, trues)
    index = {s: i for i, s in enumerate(symbols)}
    bad = sorted({s for seq in (*preds, *trues) for s in seq} - set(index))
    if bad:
        raise ValueError(f"frame_errors: symbols {bad} are not in the table {list(symbols)}")
    conf = np.zeros((len(symbols), len(symbols)), np.int64)
    rows = {s: {"frames": 0, "errors": 0, **{f"frames_near_{k}": 0 for k in near},
                **{f"errors_near_{k}": 0 for k in near}} for s in (*symbols, "all")}
    for p, t in zip(preds, trues):
        y = np.array([index[s] for s in t])
        q = np.array([index[s] for s in p])
        np.add.at(conf, (y, q), 1)
        d, wrong = boundary_distance(y), q != y
        masks = {s: y == i for i, s in enumerate(symbols)} | {"all": np.ones(len(y), bool)}
        for key, m in masks.items():
            r = rows[key]
            r["frames"] += int(m.sum())
            r["errors"] += int((m & wrong).sum())
            for k in near:
                r[f"frames_near_{k}"] += int((m & (d <= k)).sum())
                r[f"errors_near_{k}"] += int((m & wrong & (d <= k)).sum())
    allr = rows["all"]
    return {"frames": allr["frames"], "errors": allr["errors"],
            "accuracy": 1 - allr["errors"] / allr["frames"], "near": list(near),
            "rows": rows, "symbols": list(symbols), "confusion": conf.tolist()}


def evaluate(preds: Sequence[str], trues: Sequence[str]) -> dict[str, float]:
    """Every metric at once, keyed as in the results tables."""
    delay, miss = switch_delay(preds, trues)
    out = {
        "symbol_error": symbol_error(preds, trues),
        "structure_error": structure_error(preds, trues),
        "first_action_error": first_action_error(preds, trues),
        "edit_distance": edit_distance(preds, trues),
        "edit_distance_raw": edit_distance(preds, trues, raw=True),
        "edit_score": edit_score(preds, trues),
        "over_segmentation": over_segmentation(preds, trues),
        "switch_delay": delay,
        "switch_missed": miss,
    }
    for th in F1_THRESHOLDS:
        out[f"f1@{int(round(th * 100))}"] = f1_at(preds, trues, th)
    return out

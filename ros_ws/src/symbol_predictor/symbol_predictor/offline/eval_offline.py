"""Offline evaluation of the trained models in the paper's Table 1 layout.

    python -m symbol_predictor.offline.eval_offline --data DIR --models models/ \
        [--out results/offline]

Every frame of each test episode is predicted by streaming (symbol_predictor.streaming), as the
closed loop does; metrics are those of symbol_predictor.metrics. Writes
OUT/<data set name>/table1.md and table1.json with the paper's numbers beside ours, prints the
tables, and ends with ONE JSON line of headline figures (fractions).
"""
from __future__ import annotations

import argparse
import json
import re
import sys
import time
from collections.abc import Mapping
from dataclasses import asdict, replace
from pathlib import Path
from types import MappingProxyType

import numpy as np
import torch
from tqdm import tqdm

from sil_common.contract import ALL_TASKS, MANIP_TASKS, symbol_table_for

from .. import metrics
from ..checkpoint import load_checkpoint
from ..data import DOMAINS, domain_of, embed_episodes, episodes_of, frame_accuracy, save_json
from .malloc import keep_freed_memory
from ..models import SEQ_KINDS
from ..postprocess import FlickerConfig
from ..streaming import StreamingPredictor
from .train import DEFER_SUFFIX, HEADLINE, JOINTS_SUFFIX, MULTI, stream_metrics

PAPER_METRICS = ("symbol_error", "structure_error", "edit_distance")
EXTRA_METRICS = ("edit_distance_raw", "edit_score", "f1@10", "f1@25", "f1@50",
                 "over_segmentation", "switch_delay")
ROW_NAME = {"ABCDEF": "Manipulation - ABCDEF", "ABCD": "Manipulation - ABCD",
            "ABC": "Manipulation - ABC", "C": "Manipulation - C", "BLOCKS": "Blocks"}
TABLE_TASKS = ("ABCDEF", "ABCD", "ABC", "C", "BLOCKS")


def _paper(rows: dict[str, str]) -> dict:
    """'7.84 6.62 6.23 | 21.42 ... | ...' per task -> {task: {metric: {sl: fraction}}}."""
    out = {}
    for task, text in rows.items():
        groups = [[float(v) / 100 for v in g.split()] for g in text.split("|")]
        out[task] = {m: dict(zip((10, 20, 30), g)) for m, g in zip(PAPER_METRICS, groups)}
    return out


#: The paper's Table 1 (Pirk et al. 2020): symbol | structure | edit distance, SL 10/20/30.
PAPER = {
    "seq2seq": _paper({
        "ABCDEF": "7.84 6.62 6.23 | 21.42 18.02 28.14 | 6.52 5.82 6.62",
        "ABCD": "7.33 5.98 6.71 | 20.02 14.26 15.38 | 5.85 5.21 5.26",
        "ABC": "5.46 5.38 5.23 | 16.01 11.53 10.14 | 5.46 4.86 5.74",
        "C": "3.23 4.01 4.57 | 15.38 5.03 5.08 | 4.79 4.02 5.12",
        "BLOCKS": "8.82 7.65 8.15 | 29.28 13.03 26.54 | 7.15 8.46 9.03"}),
    "attn_lstm": _paper({
        "ABCDEF": "11.06 9.41 7.90 | 57.69 45.23 34.61 | 10.48 8.29 7.37",
        "ABCD": "10.56 8.70 7.85 | 47.26 44.76 28.98 | 9.38 7.81 6.99",
        "ABC": "10.03 7.82 7.69 | 35.01 40.58 27.19 | 9.05 6.90 6.27",
        "C": "8.80 7.39 6.92 | 25.92 29.62 25.93 | 7.27 6.81 5.92",
        "BLOCKS": "12.44 10.31 10.85 | 38.57 51.14 44.28 | 10.48 9.03 9.37"}),
}
MODEL_LABEL = {"seq2seq": "Seq2seq (paper's model)",
               "seq2seq" + JOINTS_SUFFIX: "Seq2seq + joint states (ours)",
               "seq2seq" + DEFER_SUFFIX: "Seq2seq, deferred first action (ours)",
               "attn_lstm": "LSTM + attention (paper's baseline)", "tcn": "Causal TCN (ours)",
               "multitask": "Multi-task seq2seq (ours)"}
#: Table rows in order; a family is a model kind, the kind reading joint states too
#: (train.JOINTS_SUFFIX), the kind trained to defer its first action (train.DEFER_SUFFIX), or
#: the multi-task model.
FAMILIES = tuple(MODEL_LABEL)
#: The paper's row each of our families is counted against in ``compare``.
PAPER_ROW = {"seq2seq": "seq2seq", "seq2seq" + JOINTS_SUFFIX: "seq2seq",
             "seq2seq" + DEFER_SUFFIX: "seq2seq",
             "attn_lstm": "attn_lstm"}
#: Families without `+filter` rows: the deferring model's wait is the learned form of the filter's
#: first-action gate, and the filter's settings were tuned on models that commit at once.
UNFILTERED = ("seq2seq" + DEFER_SUFFIX,)


def _model_files(models: Path) -> list[tuple[str, str, int, int, Path]]:
    """-> (group, family, window, seed, path) for every sequence checkpoint under models/."""
    out = []
    for group in TABLE_TASKS + (MULTI,):
        for p in sorted((models / group).glob("*.pt")):
            # <kind>[_joints|_defer]_sl<SL>[_seed<N>] only: other files (e.g. train.NEXT_SUFFIX
            # models, trained on other targets) are no Table 1 cell.
            m = re.fullmatch(rf"(\w+?)({JOINTS_SUFFIX}|{DEFER_SUFFIX})?_sl(\d+)(?:_seed(\d+))?",
                             p.stem)
            if not m or m[1] not in SEQ_KINDS:
                continue
            family = "multitask" if group == MULTI else m[1] + (m[2] or "")
            # The file without a seed suffix is the shipped model (seed None in the tables).
            out.append((group, family, int(m[3]), int(m[4]) if m[4] else None, p))
    return out


def _embed_ms(cnn, frames: np.ndarray, n: int = 30) -> float:
    """Wall ms per camera frame at batch 1, resize included (what the embedding node runs)."""
    with torch.no_grad():
        x = cnn.preprocess(frames[:1])
        for _ in range(3):
            cnn.embedding(x)
        t = time.perf_counter()
        for i in range(n):
            cnn.embedding(cnn.preprocess(frames[i % len(frames):i % len(frames) + 1]))
        return (time.perf_counter() - t) / n * 1000


def _timing(cnn, seq_model, frames: np.ndarray) -> dict:
    """Per-frame embedding and per-prediction-step latency at batch 1 (what the nodes run)."""
    emb_ms, n = _embed_ms(cnn, frames), 30
    with torch.no_grad():
        # a goal-conditioned model (the only file of a MULTI-only folder) needs a task index
        sp = StreamingPredictor(seq_model, 1, 0 if seq_model.cfg.n_tasks else None)
        e = np.zeros((1, seq_model.cfg.input_dim), np.float32)
        for _ in range(3):
            sp.step(e)
        t = time.perf_counter()
        for _ in range(n):
            sp.step(e)
        step_ms = (time.perf_counter() - t) / n * 1000
    return {"embedding_ms_per_frame": emb_ms, "predict_ms_per_step": step_ms}


def evaluate_all(dataset, models: Path, flicker: FlickerConfig | Mapping[str, FlickerConfig],
                 cache: Path | None, splits: tuple[str, ...] = ("test",),
                 flicker_multitask: FlickerConfig | Mapping[str, FlickerConfig] | None = None
                 ) -> dict:
    """``flicker``: the `+filter` rows' setting, one for all tasks or one per task (a task
    missing from the mapping gets TUNED_FILTER); ``flicker_multitask``: the same for the
    multi-task model's rows (None: ``flicker``). ``splits``: which splits of ``dataset`` are
    scored (all of them for a data set the models never saw, see ``splits_for``)."""
    def filter_for(task: str, family: str = "seq2seq") -> FlickerConfig:
        f = flicker_multitask if family == "multitask" and flicker_multitask else flicker
        return f.get(task, TUNED_FILTER) if isinstance(f, Mapping) else f

    models = Path(models)
    files = _model_files(models)
    if not files:
        raise FileNotFoundError(f"no sequence model files under {models}/<TASK>/*.pt (run "
                                f"`make train` first)")
    res: dict = {"cells": {}, "embedding": {}, "seeds": {}}
    test_eps: dict[str, list] = {}
    cnns, timing_ref = {}, None
    for dom in sorted({domain_of(g if g != MULTI else "C") for g, *_ in files}):
        cnn, meta = load_checkpoint(models / f"embedding_{dom}.pt", "embedding")
        cnns[dom] = cnn
        table = DOMAINS[dom]
        tasks = [t for t in ALL_TASKS if domain_of(t) == dom]
        refs = [r for sp in splits for r in episodes_of(dataset, sp, tasks)]
        eps = embed_episodes(cnn, refs, table, cache, f"embed {dom}/{'+'.join(splits)}")
        res["embedding"][dom] = {"test_frame_accuracy": frame_accuracy(cnn, eps),
                                 "test_frames": int(sum(len(e.labels) for e in eps)),
                                 "at_training": meta.get("metrics", {})}
        for e in eps:
            test_eps.setdefault(e.task, []).append(e)
        timing_ref = timing_ref or (refs[0] if refs else None)
    for group, family, w, seed, path in tqdm(files, desc="score models", unit="model"):
        model, meta = load_checkpoint(path, SEQ_KINDS)
        w = model.cfg.window            # the model's own SL, whatever the file is called
        tasks = meta.get("tasks") or [group]
        task_index = meta.get("task_index") or None
        for task in tasks:
            eps = test_eps.get(task, [])
            if not eps:
                continue
            table = symbol_table_for(task)
            runs = (("raw", None),) if family in UNFILTERED else (
                ("raw", None), ("filtered", filter_for(task, family)))
            for filt, fc in runs:
                m = stream_metrics(model, eps, table, task_index, fc)
                if seed is None:
                    res["cells"].setdefault(task, {}).setdefault(family, {}).setdefault(
                        filt, {})[w] = m
                if (task, w) == HEADLINE and family == "seq2seq" and filt == "raw":
                    res["seeds"][meta.get("fit", {}).get("seed", seed)] = m
    # Latency at batch 1 on real test frames (headline model, or whichever exists).
    head = next((p for g, f, w, s, p in files if (g, w) == HEADLINE and f == "seq2seq" and
                 s is None),
                files[0][4])
    if timing_ref is not None:
        res["timing"] = _timing(cnns[domain_of(timing_ref.task)], load_checkpoint(head)[0],
                                timing_ref.load_rgb()[:30])
    res["flicker"] = ({t: asdict(filter_for(t)) for t in test_eps}
                      if isinstance(flicker, Mapping) else asdict(flicker))
    if flicker_multitask:
        res["flicker_multitask"] = {t: asdict(filter_for(t, "multitask")) for t in test_eps
                                    if t in MANIP_TASKS}
    res["test_episodes"] = {t: len(e) for t, e in test_eps.items()}
    res["splits"] = list(splits)
    return res


#: Flicker-filter settings tried by ``tune_filter`` (FlickerConfig's defaults come from it); the
#: last ones gate only the first action strictly (FlickerConfig.start_threshold).
TUNE_GRID = (FlickerConfig(0.5, 3),) + tuple(FlickerConfig(t, n, True) for n in (1, 3)
                                             for t in (0.5, 0.8, 0.9, 0.95, 0.98)) + tuple(
    FlickerConfig(t, 1, True, s) for s in (0.95, 0.98) for t in (0.5, 0.8, 0.9)) + tuple(
    # Refused returns: alone (thr 0: every arg-max is sure) and with the gates.
    FlickerConfig(t, 1, True, s, w) for w in (15, 30)
    for t, s in ((0.0, None), (0.5, None), (0.8, None), (0.9, None), (0.5, 0.95), (0.8, 0.95)))


#: One setting for every task (`--no-flicker-per-task`): the best of TUNE_GRID on the validation
#: split of full-seed0 (`eval_offline --data data/full-seed0 --models <folder> --tune-filter`,
#: results/offline/full-seed0/filter_tuning.md), each task scored by the mean over its seq2seq
#: SL 10/20/30 models, those trained with the last position's share (the
#: shipped SL20 files and their SL10/30 siblings, same CNNs): mean score 0.115 against 0.357 raw.
TUNED_FILTER = FlickerConfig(threshold=0.8, min_len=1, feed_decoder=True, return_window=30)

#: The `+filter` rows' settings per task (the default): each task's best of TUNE_GRID on the
#: same validation runs (filter_tuning.md, "best per task"; mean 0.098 against 0.357 raw;
#: settings tuned on equal-weight models score 0.240 on these: their ABCDEF
#: thr 0.95 scores 0.731, its first action wrong in 8 of 20 test episodes against 4 raw).
#: The robot runs one task at a time, so a per-task setting is a fair choice; a task's first
#: action is a coin flip in some tasks (ABC, ABCD: a strict first switch) and not in others
#: (C: no gate needed); ABC and BLOCKS flicker back and forth at boundaries (refused returns;
#: BLOCKS wants nothing else, thr 0).
TUNED_FILTERS: Mapping[str, FlickerConfig] = MappingProxyType({
    "ABCDEF": FlickerConfig(0.8, 1, True),
    "ABCD": FlickerConfig(0.5, 1, True, start_threshold=0.95),
    "ABC": FlickerConfig(0.5, 1, True, start_threshold=0.95, return_window=30),
    "C": FlickerConfig(0.5, 1, True),
    "BLOCKS": FlickerConfig(0.0, 1, True, return_window=30),
})


#: The multi-task model's `+filter` rows (the default): its own best of TUNE_GRID per task on the
#: validation runs (filter_tuning.md, "best per task, multi-task model"; its SL 10/20/30 files
#: trained with the share: mean 0.160 against 0.457 raw). Its confidence is not the one-task
#: models': on ABCDEF thr 0.8 scores 0.607 against 0.419 for the pick (raw 0.498; its SL30 file
#: fails half the episodes).
TUNED_FILTERS_MULTITASK: Mapping[str, FlickerConfig] = MappingProxyType({
    "ABCDEF": FlickerConfig(0.5, 1, True, return_window=30),
    "ABCD": FlickerConfig(0.5, 1, True, start_threshold=0.95, return_window=30),
    "ABC": FlickerConfig(0.5, 1, True, start_threshold=0.95, return_window=30),
    "C": FlickerConfig(0.5, 1, True),
})


def filter_name(f: dict | None) -> str:
    """asdict(FlickerConfig) -> 'thr 0.9, min 1, feed, start 0.98'; None or min_len 0 (no
    filter) -> 'raw'."""
    if f is None or not f["min_len"]:
        return "raw"
    return (f"thr {f['threshold']}, min {f['min_len']}" + (", feed" if f["feed_decoder"] else "")
            + (f", start {f['start_threshold']}" if f.get("start_threshold") is not None
               else "") + (f", return {f['return_window']}" if f.get("return_window") else ""))


def tune_filter(dataset, models: Path, cache: Path | None, grid=TUNE_GRID,
                windows: tuple[int, ...] = (HEADLINE[1],), jobs: int = 1) -> dict:
    """Score each flicker-filter setting on the VALIDATION split with every task's seq2seq model
    of each SL in ``windows`` found in ``models`` (and the multi-task model MULTI's, on each
    of its tasks); a task's score for a setting is the mean over its models of symbol error +
    structure error + edit distance. The best is the one with the lowest mean over tasks
    (``best``; ``best_per_task``: the seq2seq models; ``best_per_task_multitask``: the
    multi-task model's own per-task choice, since its confidence differs from the one-task
    models'). Why several windows: the `+filter` rows apply a task's setting to its SL 10 and
    30 models too, and a threshold tuned on one model can sit right at another's confidence
    on its first guess (ABC thr 0.8 kept a fresh SL20 model's guesses: structure error
    70 %). The test split is never read."""
    models = Path(models)
    jobs_in, cnns, val = [], {}, {}
    for task in TABLE_TASKS:
        paths = [(w, models / task / f"seq2seq_sl{w}.pt") for w in windows]
        paths = [(w, p) for w, p in paths if p.is_file()]
        if not paths:
            continue
        dom = domain_of(task)
        if dom not in cnns:
            cnns[dom] = load_checkpoint(models / f"embedding_{dom}.pt", "embedding")[0]
        val[task] = embed_episodes(cnns[dom], episodes_of(dataset, "val", [task]), DOMAINS[dom],
                                   cache, f"embed {task}/val")
        jobs_in += [(p, "seq2seq", w, (task,)) for w, p in paths]
    if not jobs_in:
        raise FileNotFoundError(f"no {models}/<TASK>/seq2seq_sl{{{','.join(map(str, windows))}}}"
                                ".pt to tune on")
    jobs_in += [(models / MULTI / f"seq2seq_sl{w}.pt", "multitask", w, None) for w in windows
                if (models / MULTI / f"seq2seq_sl{w}.pt").is_file()]
    _TUNE_STATE.update(val=val, grid=tuple(grid))
    try:
        bar = dict(desc="tune", unit="model", total=len(jobs_in))
        if jobs > 1:
            from .train import _pool
            with _pool(jobs) as pool:
                rows = [r for rs in tqdm(pool.imap(_tune_job, jobs_in), **bar) for r in rs]
        else:
            rows = [r for j in tqdm(jobs_in, **bar) for r in _tune_job(j)]
    finally:
        _TUNE_STATE.clear()
    keys = [None] + [asdict(fc) for fc in grid]
    score = _task_scores(rows)                      # (family, task, filter json) -> mean
    own = sorted({t for f, t, _ in score if f == "seq2seq"}, key=TABLE_TASKS.index)
    mean = [float(np.mean([score["seq2seq", t, json.dumps(k)] for t in own])) for k in keys]
    best = int(np.argmin(mean[1:])) + 1
    out = {"rows": rows, "windows": list(windows), "task_scores": {
               f"{f}/{t}/{k}": v for (f, t, k), v in score.items()},
           "mean_score": dict(zip(map(json.dumps, keys), mean)),
           "best": keys[best], "best_mean_score": mean[best], "raw_mean_score": mean[0],
           "split": "val"}
    for family, suffix in (("seq2seq", ""), ("multitask", "_multitask")):
        tasks = sorted({t for f, t, _ in score if f == family}, key=TABLE_TASKS.index)
        if not tasks:
            continue
        # The first of equal scores, in grid order.
        per_task = {t: min(keys[1:], key=lambda k: score[family, t, json.dumps(k)])
                    for t in tasks}
        out[f"best_per_task{suffix}"] = per_task
        out[f"best_per_task{suffix}_mean_score"] = float(np.mean(
            [score[family, t, json.dumps(k)] for t, k in per_task.items()]))
        out[f"raw_per_task{suffix}_mean_score"] = float(np.mean(
            [score[family, t, json.dumps(None)] for t in tasks]))
    return out


_TUNE_STATE: dict = {}      # the embedded episodes and grid, inherited by forked workers


def _tune_job(job) -> list[dict]:
    path, family, window, tasks = job       # tasks None: the multi-task model's own tasks
    model, meta = load_checkpoint(path, "seq2seq")
    val = _TUNE_STATE["val"]
    if tasks is None:
        tasks = [t for t in meta.get("tasks", []) if t in val]
    return [dict(r, window=window) for r in _tune_rows(
        model, family, {t: val[t] for t in tasks}, meta.get("task_index"),
        _TUNE_STATE["grid"])]


def _task_scores(rows: list[dict]) -> dict:
    """Tuning rows -> {(family, task, json filter): mean score over that task's models}."""
    acc: dict = {}
    for r in rows:
        acc.setdefault((r["model"], r["task"], json.dumps(r["filter"])), []).append(r["score"])
    return {k: float(np.mean(v)) for k, v in acc.items()}


def _tune_rows(model, family: str, eps_by_task: dict, task_index, grid) -> list[dict]:
    """One row per (task, setting) of ``grid`` (and raw) for one model on validation episodes."""
    rows = []
    for task, eps in eps_by_task.items():
        for fc in (None,) + tuple(grid):
            m = stream_metrics(model, eps, symbol_table_for(task), task_index, fc)
            rows.append({"model": family, "task": task,
                         "filter": None if fc is None else asdict(fc),
                         **{k: m[k] for k in PAPER_METRICS},
                         "score": sum(m[k] for k in PAPER_METRICS)})
    return rows


def embedding_errors(dataset, models: Path, cache: Path | None, splits: tuple[str, ...]
                     ) -> dict:
    """Per-frame errors of the embedding CNN(s) in ``models`` (``metrics.frame_errors``: by
    symbol, by distance to a label change, confusion matrix) on ``splits`` of ``dataset``, with
    the CPU seconds the CNN took to train and its batch-1 latency."""
    res = {}
    for dom in DOMAINS:
        path = Path(models) / f"embedding_{dom}.pt"
        if not path.is_file():
            continue
        cnn, meta = load_checkpoint(path, "embedding")
        table = DOMAINS[dom]
        refs = [r for sp in splits for r in episodes_of(dataset, sp, MANIP_TASKS if dom ==
                                                         "manip" else ("BLOCKS",))]
        if not refs:
            continue
        eps = embed_episodes(cnn, refs, table, cache, f"embed {dom}/{'+'.join(splits)}")
        with torch.no_grad():
            preds = [table.decode(cnn.head(torch.from_numpy(e.emb)).argmax(1).tolist())
                     for e in eps]
        res[dom] = {**metrics.frame_errors(preds, [table.decode(e.labels) for e in eps],
                                           table.symbols),
                    "per_task": {t: frame_accuracy(cnn, [e for e in eps if e.task == t])
                                 for t in sorted({e.task for e in eps})},
                    "config": asdict(cnn.cfg), "fit": meta.get("fit"),
                    "cpu_s": meta.get("cpu_s"), "at_training": meta.get("metrics"),
                    "ms_per_frame_batch1": _embed_ms(cnn, refs[0].load_rgb()[:30])}
    if not res:
        raise FileNotFoundError(f"no embedding_manip.pt / embedding_blocks.pt in {models}")
    return res


def render_embedding_errors(res: dict, title: str) -> str:
    L = [f"# Embedding CNN per-frame errors: {title}", "",
         "Every frame of the scored episodes, classified on its own by the CNN's head. `near k`: "
         "errors on frames within k frames of a label change (1 = the two frames beside it). "
         "`acc if near-k forgiven`: the accuracy if those errors were right.", ""]
    for dom, r in res.items():
        near = r["near"]
        L += [f"## {dom}: accuracy {100 * r['accuracy']:.2f} % ({r['frames']} frames, "
              f"{r['errors']} errors; CNN `{r['config']['input_size']}px "
              f"{r['config']['channels']}`, batch-1 {r['ms_per_frame_batch1']:.2f} ms/frame)",
              "", "Per task: " + ", ".join(f"{t} {100 * a:.2f} %"
                                           for t, a in r["per_task"].items()), "",
              "| true symbol | frames | errors | error % | " + " | ".join(
                  f"errors near {k} (% of errors)" for k in near) + " | inside (> "
              f"{near[-1]}) |", "|" + "---|" * (5 + len(near))]
        for sym in r["symbols"] + ["all"]:
            x = r["rows"][sym]
            if not x["frames"]:
                continue
            e = max(1, x["errors"])
            L.append(f"| {'**all**' if sym == 'all' else f'`{sym}`'} | {x['frames']} | "
                     f"{x['errors']} | {100 * x['errors'] / x['frames']:.1f} | " + " | ".join(
                         f"{x[f'errors_near_{k}']} ({100 * x[f'errors_near_{k}'] / e:.0f})"
                         for k in near) + f" | {x['errors'] - x[f'errors_near_{near[-1]}']} |")
        a = r["rows"]["all"]
        L += ["", "Frames within k of a change: " + ", ".join(
            f"k={k}: {100 * a[f'frames_near_{k}'] / a['frames']:.1f} % of frames, error "
            f"{100 * a[f'errors_near_{k}'] / max(1, a[f'frames_near_{k}']):.1f} %, acc if "
            f"forgiven {100 * (1 - (a['errors'] - a[f'errors_near_{k}']) / a['frames']):.2f} %"
            for k in near), "", "Most frequent confusions (true -> predicted: frames): "
            + ", ".join(f"`{r['symbols'][i]}`->`{r['symbols'][j]}` {n}" for n, i, j in sorted(
                ((n, i, j) for i, row in enumerate(r["confusion"]) for j, n in enumerate(row)
                 if i != j and n), reverse=True)[:10]), ""]
    return "\n".join(L)


def plot_confusion(res: dict, path: Path) -> None:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, len(res), figsize=(5.2 * len(res), 4.6), dpi=110,
                             squeeze=False)
    for ax, (dom, r) in zip(axes[0], res.items()):
        c = np.array(r["confusion"], float)
        norm = c / np.maximum(1, c.sum(1, keepdims=True))
        ax.imshow(norm, cmap="Blues", vmin=0, vmax=1)
        for i, j in zip(*np.nonzero(c)):
            ax.text(j, i, int(c[i, j]), ha="center", va="center", fontsize=6,
                    color="white" if norm[i, j] > 0.5 else "black")
        ax.set_xticks(range(len(c)), r["symbols"])
        ax.set_yticks(range(len(c)), r["symbols"])
        ax.set_xlabel("predicted")
        ax.set_ylabel("true")
        ax.set_title(f"{dom}: {100 * r['accuracy']:.2f} % (row-normalised colour, counts)",
                     fontsize=8)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path)
    plt.close(fig)


def splits_for(dataset, models: Path, choice: str) -> tuple[str, ...]:
    """``auto``: the test split of the models' own training data set, every split of any other
    (a fresh-seed data set: none of its episodes was trained or tuned on)."""
    if choice != "auto":
        return tuple(choice.split(","))
    trained = _training_data_meta(models)
    same = all(trained.get(k) == dataset.meta.get(k) for k in ("seed", "scale"))
    return ("test",) if same else ("train", "val", "test")


def _training_data_meta(models: Path) -> dict:
    """The data set meta recorded in the models' embedding CNN checkpoint."""
    cnn = next((p for p in (Path(models) / f"embedding_{d}.pt" for d in DOMAINS) if p.is_file()),
               Path(models) / "embedding_manip.pt")
    return load_checkpoint(cnn, "embedding")[1].get("data", {})


def data_provenance(dataset, models: Path) -> dict:
    """Which generator code wrote ``dataset`` and the models' training data (the data sets'
    ``code_commit``): the CNN's and, where any differ from it, the scored sequence models'
    (shipped files may be retrained on newer data with the same CNN). The same seed from other
    simulator code can give other episodes (the world's physics changed, say), so the scores
    need not be the committed table's."""
    trained = _training_data_meta(models).get("code_commit")
    seq = sorted({c for c in (load_checkpoint(p)[1].get("data", {}).get("code_commit")
                              for *_, p in _model_files(Path(models))) if c and c != trained})
    here = dataset.meta.get("code_commit")
    every = [c for c in [trained, *seq] if c]
    return {"code_commit": here, "models_trained_on": trained,
            **({"sequence_models_trained_on": seq} if seq else {}),
            "same_generator": None if not (here and every) else all(c == here for c in every)}


def _provenance_text(prov: dict) -> str:
    seq = prov.get("sequence_models_trained_on", [])
    whose = "the CNNs' training data" if seq else "the models' training data"
    also = f", the sequence models' at {' and '.join(c[:7] for c in seq)}" if seq else ""
    return (f"Data generated by code at {(prov['code_commit'] or '?')[:7]}, {whose} at "
            f"{(prov['models_trained_on'] or '?')[:7]}{also}: where these differ, episodes of "
            f"the same seed may differ from those the models were trained and scored on "
            f"(models/README.md)")


def _fmt(v) -> str:
    return "-" if v is None or (isinstance(v, float) and np.isnan(v)) else f"{100 * v:.2f}"


def compare(res: dict, filt: str = "raw") -> dict:
    """Cells (task, SL, metric) where our model (``filt``: raw or filtered) is strictly better
    than the paper's (its own row, or for a model beyond the paper the row of ``PAPER_ROW``),
    per family that has cells."""
    out = {}
    for family, row in PAPER_ROW.items():
        n = beat = 0
        for task, per in PAPER[row].items():
            ours = res["cells"].get(task, {}).get(family, {}).get(filt, {})
            for metric, by_sl in per.items():
                for sl, p in by_sl.items():
                    if sl in ours:
                        n += 1
                        beat += ours[sl][metric] < p
        if n or family in PAPER:
            out[family] = (beat, n)
    return out


def _filters_text(per_task: dict) -> str:
    """{task: asdict(FlickerConfig)} -> 'ABCDEF thr 0.9, min 1, feed; ...' in table order."""
    return "; ".join(f"{t} {filter_name(per_task[t])}" for t in sorted(
        per_task, key=lambda t: TABLE_TASKS.index(t) if t in TABLE_TASKS else 99))


def _md_notes(res: dict) -> list[str]:
    """The bullets above Table 1: embedding accuracy, data provenance, episodes, filters."""
    L = []
    for dom, e in res["embedding"].items():
        L.append(f"- Embedding CNN ({dom}): per-frame test accuracy "
                 f"{100 * e['test_frame_accuracy']:.2f}% over {e['test_frames']} frames")
    # Latency is left out on purpose: re-running the evaluation must reproduce this file
    # exactly; timings go to table1.json and the printed JSON line.
    prov = res.get("data", {})
    if prov.get("same_generator") is False:
        L.append(f"- {_provenance_text(prov)}")
    L.append(f"- Episodes scored (splits {'+'.join(res.get('splits', ['test']))}): " + ", ".join(
        f"{ROW_NAME[t]} {n}" for t, n in res.get("test_episodes", {}).items()))
    f = res["flicker"]
    if "threshold" in f:
        L += [f"- `+filter`: flicker filter, threshold {f['threshold']}, min segment "
              f"{f['min_len']} frames (causal)" + (
                  f", first action at {f['start_threshold']}"
                  if f.get("start_threshold") is not None else "") + (
                  "; the seq2seq decoder reads the filtered symbols" if f.get("feed_decoder")
                  else "") + ("; chosen on the validation split (filter_tuning.md)"
                              if f == asdict(TUNED_FILTER) else ""), ""]
    else:
        tuned = all(FlickerConfig(**v) == TUNED_FILTERS.get(t) for t, v in f.items())
        L += ["- `+filter`: causal flicker filter per task (`thr`: switch threshold, `min`: "
              "frames, `feed`: the seq2seq decoder reads the filtered symbols, `start`: "
              "threshold of the first switch, `return`: frames a switch back to the symbol "
              "just left is refused)" + (", each chosen on the validation split "
                                                   "(filter_tuning.md)" if tuned else "") + ": "
              + _filters_text(f), ""]
    fm = res.get("flicker_multitask")
    if fm:
        tuned = all(FlickerConfig(**v) == TUNED_FILTERS_MULTITASK.get(t) for t, v in fm.items())
        L[-1:-1] = ["- `+filter` of the multi-task model: its own setting per task" + (
            ", chosen on the validation split (filter_tuning.md)" if tuned else "") + ": " +
            _filters_text(fm)]
    return L


def _md_table1(res: dict) -> list[str]:
    """Table 1 proper: symbol, structure and edit error per SL, the paper's value beside ours."""
    head = ("| Method | Task | " + " | ".join(f"{m} SL{sl}" for m in ("Symbol", "Structure", "Edit")
                                            for sl in (10, 20, 30)) + " |")
    L = [head, "|" + "---|" * 11]
    for family in FAMILIES:
        for filt in ("raw", "filtered"):
            for task in TABLE_TASKS:
                ours = res["cells"].get(task, {}).get(family, {}).get(filt)
                if not ours:
                    continue
                paper = (PAPER.get(PAPER_ROW.get(family), {}).get(task) if filt == "raw"
                         else None)
                cells = []
                for metric in PAPER_METRICS:
                    for sl in (10, 20, 30):
                        v = _fmt(ours[sl][metric]) if sl in ours else "-"
                        if paper:
                            v += f" ({_fmt(paper[metric][sl])})"
                        cells.append(v)
                name = MODEL_LABEL[family] + (" +filter" if filt == "filtered" else "")
                L.append(f"| {name} | {ROW_NAME[task]} | " + " | ".join(cells) + " |")
    return L


def _md_segmentation(res: dict) -> list[str]:
    L = ["", "## Segmentation metrics (MS-TCN style), SL20", "",
         "| Method | Task | Edit dist raw % | Edit score % | F1@10 % | F1@25 % | F1@50 % | "
         "Over-seg (x) | Switch delay (frames) |", "|" + "---|" * 9]
    for family in FAMILIES:
        for filt in ("raw", "filtered"):
            for task in TABLE_TASKS:
                m = res["cells"].get(task, {}).get(family, {}).get(filt, {}).get(20)
                if not m:
                    continue
                name = MODEL_LABEL[family] + (" +filter" if filt == "filtered" else "")
                vals = [_fmt(m[k]) for k in EXTRA_METRICS[:5]]
                d = m["switch_delay"]
                vals += [f"{m['over_segmentation']:.2f}", "-" if d is None or np.isnan(d)
                         else f"{d:.1f}"]
                L.append(f"| {name} | {ROW_NAME[task]} | " + " | ".join(vals) + " |")
    return L


def _md_structure(res: dict) -> list[str]:
    L = ["", "## Structure errors: first action or later (seq2seq, SL20)", "",
         "The demonstrator draws the first action at random among the valid ones; a model "
         "that starts with the other one fails the structure metric. `first` counts test "
         "sequences whose first predicted action is wrong, `later` the other structure errors "
         "(extra, split or wrong segments). Percent of sequences.", "",
         "| Task | raw structure | raw first | raw later | +filter structure | "
         "+filter first | +filter later |", "|" + "---|" * 7]
    for family in ("seq2seq", "seq2seq" + DEFER_SUFFIX):
        for task in TABLE_TASKS:
            per = res["cells"].get(task, {}).get(family, {})
            if 20 not in per.get("raw", {}):
                continue
            vals = []
            for filt in ("raw", "filtered"):
                m = per.get(filt, {}).get(20, {})
                first = m.get("first_action_error")
                vals += [_fmt(m.get("structure_error")), _fmt(first), _fmt(
                    None if first is None else m["structure_error"] - first)]
            name = ROW_NAME[task] + ("" if family == "seq2seq" else ", deferred first action")
            L.append(f"| {name} | " + " | ".join(vals) + " |")
    return L


def _md_seeds(res: dict) -> list[str]:
    if not res["seeds"]:
        return []
    L = ["", "## Headline model over training seeds (seq2seq, ABCDEF, SL20)", "",
         "| metric | " + " | ".join(f"seed {s}" for s in sorted(res["seeds"])) +
         " | mean | std |", "|" + "---|" * (len(res["seeds"]) + 3)]
    for metric in PAPER_METRICS:
        v = [res["seeds"][s][metric] for s in sorted(res["seeds"])]
        L.append(f"| {metric} | " + " | ".join(_fmt(x) for x in v) +
                 f" | {_fmt(float(np.mean(v)))} | {_fmt(float(np.std(v)))} |")
    return L


def render_markdown(res: dict, title: str) -> str:
    L = [f"# Table 1 on {title}", "",
         "Errors in % (lower is better), every frame of every test episode predicted by "
         "streaming; `ours (paper)`. Metric definitions: docs/metrics.md.", ""]
    L += _md_notes(res) + _md_table1(res) + _md_segmentation(res) + _md_structure(res)
    L += _md_seeds(res)
    L += [""] + [f"Cells better than the paper{' (+filter)' if filt == 'filtered' else ''}: "
                 + ", ".join(f"{MODEL_LABEL[f]} {b}/{n}" for f, (b, n) in
                             compare(res, filt).items()) for filt in ("raw", "filtered")] + [""]
    return "\n".join(L)


def headline(res: dict) -> dict:
    cell = res["cells"].get("ABCDEF", {}).get("seq2seq", {}).get("raw", {}).get(20, {})
    beat = compare(res)
    line = {f"abcdef_sl20_{m}": cell.get(m) for m in PAPER_METRICS}
    line["cells_beating_paper"], line["cells_total"] = beat["seq2seq"]
    line["lstm_cells_beating_paper"], line["lstm_cells_total"] = beat["attn_lstm"]
    line["cells_beating_paper_filtered"] = compare(res, "filtered")["seq2seq"][0]
    # The models beyond the paper: reading the joint state too; deferring the first action.
    for name, family, tasks in (("joints", "seq2seq" + JOINTS_SUFFIX, ("ABCDEF", "BLOCKS")),
                                ("defer", "seq2seq" + DEFER_SUFFIX, ("ABCDEF", "ABCD", "ABC"))):
        if family not in beat:
            continue
        line[f"{name}_cells_beating_paper"], line[f"{name}_cells_total"] = beat[family]
        for task in tasks:
            c = res["cells"].get(task, {}).get(family, {}).get("raw", {}).get(20)
            if c:
                line.update({f"{task.lower()}_sl20_{name}_{m}": c[m] for m in PAPER_METRICS})
    filt = res["cells"].get("ABCDEF", {}).get("seq2seq", {}).get("filtered", {}).get(20, {})
    line.update({f"abcdef_sl20_{m}_filtered": filt.get(m) for m in PAPER_METRICS})
    if len(res["seeds"]) > 1:
        for m in PAPER_METRICS:
            v = [s[m] for s in res["seeds"].values()]
            line[f"abcdef_sl20_{m}_seed_mean"] = float(np.mean(v))
            line[f"abcdef_sl20_{m}_seed_std"] = float(np.std(v))
        line["seeds"] = len(res["seeds"])
    for dom, e in res["embedding"].items():
        line[f"embedding_{dom}_accuracy"] = e["test_frame_accuracy"]
    line.update(res.get("timing", {}))
    return line


def _print_tuning(tune: dict, out: Path) -> int:
    win = "/".join(map(str, tune["windows"]))
    L = [f"# Flicker-filter tuning on the validation split (SL{win})", "",
         "Score = symbol error + structure error + edit distance (fractions); per task the mean "
         f"over its models (SL {win}), then the mean over tasks. `feed`: the decoder reads the "
         "emitted symbol.", ""]
    score = {tuple(k.split("/", 2)): v for k, v in tune["task_scores"].items()}
    for family, title in (("seq2seq", "Seq2seq, one model per task"),
                          ("multitask", "Multi-task seq2seq (MULTI)")):
        rows = [r for r in tune["rows"] if r["model"] == family]
        if not rows:
            continue
        tasks = [t for t in TABLE_TASKS if any(r["task"] == t for r in rows)]
        L += [f"## {title}", "", "| filter | " + " | ".join(tasks) + " | mean |",
              "|" + "---|" * (len(tasks) + 2)]
        for key in tune["mean_score"]:
            per = {t: score[family, t, key] for t in tasks if (family, t, key) in score}
            L.append(f"| {filter_name(json.loads(key))} | " + " | ".join(
                f"{per[t]:.3f}" if t in per else "-" for t in tasks) +
                f" | {np.mean(list(per.values())):.3f} |")
        L.append("")
    L += [f"Best for every seq2seq model: {tune['best']} (mean {tune['best_mean_score']:.3f}; "
          f"raw {tune['raw_mean_score']:.3f})", ""]
    for suffix, who in (("", "seq2seq"), ("_multitask", "multi-task model")):
        if f"best_per_task{suffix}" in tune:
            L += [f"Best per task, {who} (mean {tune[f'best_per_task{suffix}_mean_score']:.3f}; "
                  f"raw {tune[f'raw_per_task{suffix}_mean_score']:.3f}): " + "; ".join(
                      f"{t} {filter_name(f)}" for t, f in tune[f"best_per_task{suffix}"].items()),
                  ""]
    out.mkdir(parents=True, exist_ok=True)
    (out / "filter_tuning.md").write_text("\n".join(L))
    save_json(out / "filter_tuning.json", tune)
    print("\n".join(L))
    print(json.dumps({"best_filter": tune["best"]} | {k: tune[k] for k in (
        "best_mean_score", "raw_mean_score", "best_per_task", "best_per_task_mean_score",
        "best_per_task_multitask", "best_per_task_multitask_mean_score") if k in tune}))
    return 0


def _print_embedding_errors(ds, a) -> int:
    splits = splits_for(ds, Path(a.models), a.splits)
    res = embedding_errors(ds, Path(a.models), Path(a.cache) if a.cache else None, splits)
    models = Path(a.models).resolve()
    tag = "" if models == Path("models").resolve() else f"_{models.name}"
    out = Path(a.out) / Path(a.data).resolve().name
    out.mkdir(parents=True, exist_ok=True)
    md = render_embedding_errors(res, f"`{a.models}` on `{Path(a.data).resolve().name}` "
                                 f"splits {'+'.join(splits)}")
    (out / f"embedding_errors{tag}.md").write_text(md)
    save_json(out / f"embedding_errors{tag}.json", {"splits": list(splits), **res})
    plot_confusion(res, out / f"embedding_errors{tag}.png")
    print(md)
    print(json.dumps({f"{dom}_frame_accuracy": r["accuracy"] for dom, r in res.items()} |
                     {f"{dom}_ms_per_frame": round(r["ms_per_frame_batch1"], 2)
                      for dom, r in res.items()} | {"splits": "+".join(splits)}))
    return 0


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--data", required=True)
    ap.add_argument("--models", default="models")
    ap.add_argument("--out", default="results/offline")
    ap.add_argument("--cache", default="runs/cache/embeddings")
    ap.add_argument("--flicker-per-task", action=argparse.BooleanOptionalAction, default=None,
                    help="the `+filter` rows use TUNED_FILTERS, one tuned setting per task (the "
                         "default unless a --flicker-* setting is given, which then applies to "
                         "every task, filled in from TUNED_FILTER)")
    ap.add_argument("--flicker-threshold", type=float, default=None)
    ap.add_argument("--flicker-min-len", type=int, default=None)
    ap.add_argument("--flicker-start", type=float, default=None,
                    help="threshold of the first switch (FlickerConfig.start_threshold)")
    ap.add_argument("--flicker-feed", action=argparse.BooleanOptionalAction, default=None,
                    help="the seq2seq decoder reads the filtered symbols (FlickerConfig)")
    ap.add_argument("--flicker-return", type=int, default=None,
                    help="frames a switch back to the symbol just left is refused "
                         "(FlickerConfig.return_window)")
    ap.add_argument("--tune-filter", action="store_true",
                    help="score the flicker-filter grid on the val split of --data (the "
                         "models' training data set) and print the best setting")
    ap.add_argument("--tune-windows", default="10,20,30",
                    help="--tune-filter: the SLs whose seq2seq models are scored (those of "
                         "them found in --models; the shipped folder has SL20 only)")
    ap.add_argument("--jobs", type=int, default=1,
                    help="--tune-filter: models scored in parallel processes")
    ap.add_argument("--embedding-errors", action="store_true",
                    help="only the per-frame errors of the embedding CNN(s) in --models: "
                         "OUT/<data set>/embedding_errors[_<models folder>].{md,json,png}")
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--splits", default="auto",
                    help="comma-separated splits to score, or auto: the test split of the "
                         "training data set, every split of a data set the models never saw")
    a = ap.parse_args(argv)
    keep_freed_memory()      # before the first big tensor: see malloc.py
    given = {k: v for k, v in (("threshold", a.flicker_threshold), ("min_len", a.flicker_min_len),
                               ("feed_decoder", a.flicker_feed),
                               ("start_threshold", a.flicker_start),
                               ("return_window", a.flicker_return)) if v is not None}
    per_task = a.flicker_per_task if a.flicker_per_task is not None else not given
    if per_task and given:
        ap.error("--flicker-per-task uses TUNED_FILTERS; drop the --flicker-* settings or pass "
                 "--no-flicker-per-task")
    torch.set_num_threads(a.threads)
    from sil_common.dataset import Dataset
    try:
        ds = Dataset(a.data)
        if a.embedding_errors:
            return _print_embedding_errors(ds, a)
        if a.tune_filter:
            return _print_tuning(tune_filter(
                ds, Path(a.models), Path(a.cache) if a.cache else None,
                windows=tuple(int(w) for w in a.tune_windows.split(",")), jobs=a.jobs),
                Path(a.out) / Path(a.data).resolve().name)
        res = evaluate_all(ds, Path(a.models), TUNED_FILTERS if per_task else
                           replace(TUNED_FILTER, **given),
                           Path(a.cache) if a.cache else None,
                           splits_for(ds, Path(a.models), a.splits),
                           TUNED_FILTERS_MULTITASK if per_task else None)
    except (ValueError, FileNotFoundError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    name = Path(a.data).resolve().name
    res["data"] = {"root": str(a.data), **{k: ds.meta.get(k) for k in ("seed", "scale", "version")},
                   **data_provenance(ds, Path(a.models))}
    if res["data"]["same_generator"] is False:
        print(f"note: {a.data}: {_provenance_text(res['data'])}", file=sys.stderr)
    md = render_markdown(res, f"`{name}` (seed {ds.meta.get('seed')})")
    out = Path(a.out) / name
    out.mkdir(parents=True, exist_ok=True)
    (out / "table1.md").write_text(md)
    res["headline"] = headline(res)
    save_json(out / "table1.json", res)
    print(md)
    if "timing" in res:
        t = res["timing"]
        print(f"latency at batch 1: embedding {t['embedding_ms_per_frame']:.2f} ms/frame, "
              f"seq2seq SL20 prediction {t['predict_ms_per_step']:.2f} ms/step")
    print(json.dumps(res["headline"]))
    return 0


if __name__ == "__main__":
    sys.exit(main())

"""Train everything from a data set: embedding CNNs, then per task and SL the seq2seq (paper),
the attention LSTM (paper's baseline) and the causal TCN, plus the goal-conditioned multi-task
seq2seq; extra seeds for the headline model (ABCDEF, SL20).

    python -m symbol_predictor.offline.train --data DIR --out models/ [--tasks ABCDEF C] \
        [--windows 20]

Progress with tqdm; a loss-curve PNG per model under OUT/curves/; checkpoints carry config,
data set seed and version, code commit, validation and test metrics. Ends with one JSON line.
"""
from __future__ import annotations

import argparse
import json
import re
import sys
import time
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path

import numpy as np
import torch
import torch.nn.functional as F
from tqdm import tqdm

from sil_common.contract import ALL_TASKS, MANIP_TASKS, NO_ACTION, symbol_table_for

from .. import metrics
from ..checkpoint import load_checkpoint, save_checkpoint
from ..data import DOMAINS, Episode, Windows, defer_first_action, domain_of, embed_episodes, \
    episodes_of, frame_accuracy, frame_samples, model_inputs, next_action_targets, save_json
from .malloc import keep_freed_memory
from ..joints import JOINT_FEATURES
from ..models import SEQ_KINDS, EmbeddingConfig, EmbeddingNet, build, resize_frames
from ..streaming import StreamingPredictor, predict_episodes

HEADLINE = ("ABCDEF", 20)
#: Per (kind, SL) budgets (epochs, max_steps_per_epoch) of TrainConfig.seq_budget; the others use
#: FitConfig's (8 x 40: what the shipped SL20 models had). Only the attention LSTM at SL30 is cut
#: (27 batches/epoch): its step costs 1.8x SL20's (attention is quadratic in SL), it is the
#: paper's weakest baseline, and the cut keeps `make train` under 120 CPU-min with a margin
#: (`train --estimate`; docs/models.md). Seq2seq SL30 at 27 batches/epoch was measured and
#: rejected: still converging at epoch 8, ABCDEF test 5.87 / 35.0 / 6.82 % (sym/struct/edit).
SEQ_BUDGET: dict[str, tuple[int, int]] = {"attn_lstm_sl30": (8, 27)}
#: FitConfig overrides per kind of TrainConfig.kind_fit, on top of `seq` and its budget. The
#: seq2seq's last position carries half of each window's loss (FitConfig.last_share): its encoder
#: reads the whole window, so every earlier position's target is a frame it has already seen,
#: and with equal weights the one prediction used at run time carried 1/SL of the loss. Chosen on
#: validation (docs/models.md, "The last position's share"). The attention LSTM and the TCN are
#: causal at every position: each position is already a run-time prediction.
KIND_FIT: dict[str, dict] = {"seq2seq": {"last_share": 0.5}}
MULTI = "MULTI"
NEXT_SUFFIX = "_next"
#: After the kind in the file name of a model that also reads the joint state (joints.py):
#: "<kind>_joints_sl<SL>.pt".
JOINTS_SUFFIX = "_joints"
#: ... of a model trained to defer the first action (data.defer_first_action):
#: "<kind>_defer_sl<SL>.pt".
DEFER_SUFFIX = "_defer"
#: A sequence job's variant (its 7th field) -> the suffix after the kind in its file name.
VARIANT_SUFFIX = {"": "", "joints": JOINTS_SUFFIX, "defer": DEFER_SUFFIX}


@dataclass(frozen=True)
class FitConfig:
    """Optimisation of one model (shared by the CNN and the sequence models)."""

    epochs: int = 8
    batch: int = 256
    lr: float = 2e-3
    weight_decay: float = 1e-4
    seed: int = 0
    max_steps_per_epoch: int = 40   # 0: whole epoch (the default keeps `make train` ~1 h)
    # Sequence models: window stride; decoder-input lag range and corruption (exposure bias:
    # at run time the decoder reads its own, late and sometimes wrong, predictions).
    window_stride: int = 2
    sym_lag: tuple[int, int] = (1, 3)
    sym_noise: float = 0.05
    sym_span: float = 0.3       # windows ending in a run of one wrong decoder input (data.Windows)
    # Fraction of windows whose decoder inputs are the model's OWN streamed predictions on the
    # training episodes (scheduled sampling), refreshed at the start of every epoch from
    # epoch `own_from` on. Why: the decoder is trained on (corrupted) labels but runs on its
    # own output; it learns to copy its history, and a wrong guess then holds for seconds.
    own_history: float = 0.0
    own_from: int = 2
    own_episodes: int = 48      # episodes streamed per refresh, a random subset (0: all)
    # Frames at the start of the first action that train as `_` in episodes whose scene allows
    # several first actions (data.defer_first_action; 0: the labels as they are).
    defer_first: int = 0
    # Share of each window's loss carried by its last position (0: every position weighs the
    # same, so the last carries 1/SL). Why: only the last position's output is used at run time
    # (the symbol of the frame after the window); in the seq2seq every earlier position's
    # target is a frame the encoder has already read.
    last_share: float = 0.0
    # CNN: every n-th frame, random shift (pixels) augmentation, label smoothing.
    frame_stride: int = 3
    shift: int = 3
    label_smoothing: float = 0.0

    def __post_init__(self) -> None:
        for n in ("epochs", "batch", "window_stride", "frame_stride", "own_from"):
            if not isinstance(getattr(self, n), int) or getattr(self, n) < 1:
                raise ValueError(f"FitConfig.{n} must be an int >= 1, got {getattr(self, n)!r}")
        for n in ("max_steps_per_epoch", "shift", "seed", "own_episodes", "defer_first"):
            if not isinstance(getattr(self, n), int) or getattr(self, n) < 0:
                raise ValueError(f"FitConfig.{n} must be an int >= 0, got {getattr(self, n)!r}")
        if not self.lr > 0 or self.weight_decay < 0:
            raise ValueError(f"FitConfig needs lr > 0 and weight_decay >= 0, got lr={self.lr}, "
                             f"weight_decay={self.weight_decay}")
        object.__setattr__(self, "sym_lag", tuple(int(v) for v in self.sym_lag))
        if len(self.sym_lag) != 2 or not 0 <= self.sym_lag[0] <= self.sym_lag[1]:
            raise ValueError(f"FitConfig.sym_lag must be (min, max) with 0 <= min <= max, got "
                             f"{self.sym_lag}")
        for n in ("sym_noise", "sym_span", "label_smoothing", "own_history"):
            if not 0 <= getattr(self, n) < 1:
                raise ValueError(f"FitConfig.{n} must be in [0, 1), got {getattr(self, n)}")
        if (isinstance(self.last_share, bool) or not isinstance(self.last_share, (int, float))
                or not 0 <= self.last_share < 1):
            raise ValueError(f"FitConfig.last_share must be a number in [0, 1), got "
                             f"{self.last_share!r}")


@dataclass(frozen=True)
class TrainConfig:
    tasks: tuple[str, ...] = ALL_TASKS
    windows: tuple[int, ...] = (10, 20, 30)
    kinds: tuple[str, ...] = SEQ_KINDS
    multitask: bool = True
    headline_seeds: tuple[int, ...] = (0, 1, 2)
    cnn: FitConfig = FitConfig(epochs=5, batch=128, lr=3e-3, max_steps_per_epoch=0,
                               frame_stride=4)
    # Own history for the decoder models (seq2seq, MULTI), chosen on validation: summed over the
    # 20 Table 1 seq2seq models 1.755 against 1.842 without (docs/models.md, "Own-history").
    seq: FitConfig = FitConfig(own_history=0.5)
    embedding: dict = field(default_factory=dict)      # EmbeddingConfig overrides
    seq_model: dict = field(default_factory=dict)      # SeqConfig overrides (e.g. hidden)
    # Sequence models learn the next action to run (data.next_action_targets) instead of the
    # labels; their files and the summary get NEXT_SUFFIX, so they never replace the Table 1
    # models. For robots driven by IMU-labelled tasks (BLOCKS).
    next_action_targets: bool = False
    # (task, kind, SL) models trained with next-action targets besides the Table 1 models (all
    # in one run: the robot-driving BLOCKS predictor), when that task, kind and SL are trained.
    next_action_models: tuple = (("BLOCKS", "seq2seq", 20),)
    # FitConfig overrides of the next-action models on top of `seq`. Why no own history: it
    # made the BLOCKS next-action model worse on validation (1.462 against 1.285).
    next_action_fit: dict = field(default_factory=lambda: {"own_history": 0.0})
    # (task, kind, SL) models that also read the arm's joint state (joints.py), trained besides
    # the image-only models when that task, kind and SL are trained: Table 1's "+ joint
    # states" rows. The headline task and BLOCKS only: each costs as much as its image-only
    # twin, and `make train` has a 60-minute budget.
    joint_models: tuple = (("ABCDEF", "seq2seq", 20), ("BLOCKS", "seq2seq", 20))
    # (task, kind, SL, frames) models trained to defer the first action that many frames
    # (FitConfig.defer_first) besides the Table 1 models: the "deferred first action" rows.
    # Frames chosen per task on validation (symbol + structure + edit; docs/models.md): the
    # tasks whose scenes allow a choice of first action.
    defer_models: tuple = (("ABC", "seq2seq", 20, 30), ("ABCD", "seq2seq", 20, 25),
                           ("ABCDEF", "seq2seq", 20, 15))
    # Optimisation budget per sequence model: "<kind>_sl<SL>" -> (epochs, max_steps_per_epoch)
    # replacing those of `seq`; models without an entry use `seq`. See SEQ_BUDGET.
    seq_budget: dict = field(default_factory=lambda: dict(SEQ_BUDGET))
    # FitConfig overrides per kind ("seq2seq" -> {"last_share": 0.5}), after the budget and
    # before next_action_fit. See KIND_FIT.
    kind_fit: dict = field(default_factory=lambda: {k: dict(v) for k, v in KIND_FIT.items()})

    def defer_frames(self, task: str, kind: str, window: int) -> int:
        """The deferral (frames) of that model in ``defer_models``; 0: no deferring model."""
        return next((m[3] for m in self.defer_models if m[:3] == (task, kind, window)), 0)

    def fit_for(self, kind: str, window: int, next_action: bool = False) -> FitConfig:
        """The FitConfig a sequence model of this kind and SL is trained with."""
        budget = self.seq_budget.get(f"{kind}_sl{window}")
        fit = replace(self.seq, epochs=budget[0], max_steps_per_epoch=budget[1]) if budget \
            else self.seq
        fit = replace(fit, **self.kind_fit.get(kind, {}))
        return replace(fit, **self.next_action_fit) if next_action else fit

    def __post_init__(self) -> None:
        for key, val in self.seq_budget.items():
            ok = re.fullmatch(r"(\w+?)_sl(\d+)", str(key))
            if not ok or ok[1] not in SEQ_KINDS:
                raise ValueError(f"TrainConfig.seq_budget: key {key!r} is not '<kind>_sl<SL>' "
                                 f"with kind in {SEQ_KINDS}")
            if (len(val) != 2 or not all(isinstance(v, int) for v in val) or val[0] < 1
                    or val[1] < 0):
                raise ValueError(f"TrainConfig.seq_budget[{key!r}] must be (epochs >= 1, "
                                 f"max_steps_per_epoch >= 0), got {val!r}")
        object.__setattr__(self, "tasks", tuple(self.tasks))
        for name in ("next_action_models", "joint_models"):
            object.__setattr__(self, name, tuple(tuple(m) for m in getattr(self, name)))
            for m in getattr(self, name):
                if len(m) != 3 or m[0] not in ALL_TASKS or m[1] not in SEQ_KINDS:
                    raise ValueError(f"TrainConfig.{name}: {m!r} is not (task, kind, SL) with "
                                     f"task in {ALL_TASKS} and kind in {SEQ_KINDS}")
        object.__setattr__(self, "defer_models", tuple(tuple(m) for m in self.defer_models))
        for m in self.defer_models:
            if (len(m) != 4 or m[0] not in ALL_TASKS or m[1] not in SEQ_KINDS
                    or not isinstance(m[3], int) or m[3] < 1):
                raise ValueError(f"TrainConfig.defer_models: {m!r} is not (task, kind, SL, "
                                 f"frames >= 1) with task in {ALL_TASKS} and kind in "
                                 f"{SEQ_KINDS}")
        object.__setattr__(self, "windows", tuple(int(w) for w in self.windows))
        try:        # a bad override fails here, not when the first next-action model starts
            replace(self.seq, **self.next_action_fit)
        except TypeError as e:
            raise ValueError(f"TrainConfig.next_action_fit: {e}") from None
        for kind, over in self.kind_fit.items():
            if kind not in SEQ_KINDS:
                raise ValueError(f"TrainConfig.kind_fit: {kind!r} is not one of {SEQ_KINDS}")
            try:
                replace(self.seq, **over)
            except TypeError as e:
                raise ValueError(f"TrainConfig.kind_fit[{kind!r}]: {e}") from None
        object.__setattr__(self, "kinds", tuple(self.kinds))
        bad = [t for t in self.tasks if t not in ALL_TASKS]
        if bad or not self.tasks:
            raise ValueError(f"TrainConfig.tasks: unknown or empty {bad or self.tasks}; "
                             f"expected from {ALL_TASKS}")
        bad = [k for k in self.kinds if k not in SEQ_KINDS]
        if bad:
            raise ValueError(f"TrainConfig.kinds: unknown {bad}; expected from {SEQ_KINDS}")
        if not self.windows or min(self.windows) < 1:
            raise ValueError(f"TrainConfig.windows must be positive, got {self.windows}")
        if not self.headline_seeds:
            raise ValueError("TrainConfig.headline_seeds must name at least one seed")


def plot_curves(path: Path, title: str, history: dict,
                val_label: str = "val error (streaming)") -> None:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(5, 3.2), dpi=110)
    ep = np.arange(1, len(history["loss"]) + 1)
    ax.plot(ep, history["loss"], "o-", label="train loss")
    ax.set_xlabel("epoch")
    ax.set_ylabel("cross-entropy")
    ax2 = ax.twinx()
    ax2.plot(ep, history["val_score"], "s--", color="tab:red", label="val error")
    ax2.set_xlim(ax.get_xlim())
    ax2.set_ylabel(val_label, color="tab:red")
    ax.set_title(title, fontsize=9)
    fig.legend(loc="upper right", bbox_to_anchor=(0.8, 0.85), fontsize=7)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path)
    plt.close(fig)


def train_loop(model, n: int, loss_fn, val_fn, cfg: FitConfig, desc: str, val_from: int = 1,
               epoch_fn=None) -> dict:
    """Mini-batch AdamW with a one-cycle schedule over all epochs; keeps the weights of the
    epoch with the lowest validation error, validating from epoch ``val_from`` on (streaming
    validation is serial in time, and early epochs are never the best).
    loss_fn(rows, gen) -> scalar loss; val_fn() -> error; epoch_fn(epoch), if given, runs before
    each epoch's first step (its CPU time counts as fitting)."""
    gen = torch.Generator().manual_seed(cfg.seed)
    torch.manual_seed(cfg.seed)
    steps = -(-n // cfg.batch)
    if cfg.max_steps_per_epoch:
        steps = min(steps, cfg.max_steps_per_epoch)
    opt = torch.optim.AdamW(model.parameters(), lr=cfg.lr, weight_decay=cfg.weight_decay)
    sched = torch.optim.lr_scheduler.OneCycleLR(opt, cfg.lr, total_steps=steps * cfg.epochs,
                                                pct_start=0.15)
    # CPU seconds of this process (load-independent, unlike wall time on shared cores).
    hist = {"loss": [], "val_score": [], "fit_cpu_s": 0.0, "val_cpu_s": 0.0}
    best, best_state = float("inf"), None
    bar = tqdm(total=cfg.epochs, desc=desc, unit="ep", leave=False)
    for epoch in range(1, cfg.epochs + 1):
        c0 = time.process_time()
        if epoch_fn is not None:
            epoch_fn(epoch)
        model.train()
        perm = torch.randperm(n, generator=gen)
        total = 0.0
        for s in range(steps):
            loss = loss_fn(perm[s * cfg.batch:(s + 1) * cfg.batch], gen)
            opt.zero_grad(set_to_none=True)
            loss.backward()
            torch.nn.utils.clip_grad_norm_(model.parameters(), 1.0)
            opt.step()
            sched.step()
            total += float(loss.detach())
        model.eval()
        c1 = time.process_time()
        score = float(val_fn()) if epoch >= min(val_from, cfg.epochs) else float("nan")
        hist["fit_cpu_s"] += c1 - c0
        hist["val_cpu_s"] += time.process_time() - c1
        hist["loss"].append(total / steps)
        hist["val_score"].append(score)
        bar.update()
        bar.set_postfix(loss=f"{total / steps:.3f}", val=f"{score:.3f}")
        if score < best:
            best, best_state = score, {k: v.clone() for k, v in model.state_dict().items()}
    bar.close()
    model.load_state_dict(best_state)
    model.eval()
    hist["best_epoch"] = int(np.nanargmin(hist["val_score"])) + 1
    return hist


def fit_cnn(cnn: EmbeddingNet, train_xy, val_xy, cfg: FitConfig, desc: str = "cnn") -> dict:
    x, y = (torch.from_numpy(a) for a in train_xy)
    vx, vy = (torch.from_numpy(a) for a in val_xy)

    def loss_fn(rows, gen):
        xb = x[rows].float()
        if cfg.shift:
            # One random translation per batch (cheap) and a per-frame brightness gain.
            dy, dx = (int(v) for v in torch.randint(-cfg.shift, cfg.shift + 1, (2,), generator=gen))
            xb = torch.roll(xb, (dy, dx), dims=(1, 2))
            xb = (xb * (0.85 + 0.3 * torch.rand(len(rows), 1, 1, 1, generator=gen))).clamp(0, 255)
        return F.cross_entropy(cnn(xb), y[rows], label_smoothing=cfg.label_smoothing)

    def val_fn():
        with torch.no_grad():
            pred = torch.cat([cnn(vx[i:i + 512]).argmax(1) for i in range(0, len(vx), 512)])
        return float((pred != vy).float().mean())

    return train_loop(cnn, len(x), loss_fn, val_fn, cfg, desc)


def stream_metrics(model, episodes: list[Episode], table, task_index=None, flicker=None) -> dict:
    """Streaming predictions over whole episodes, scored on frames 1..T-1 (docs/metrics.md)."""
    tasks = None if task_index is None else [task_index[e.task] for e in episodes]
    preds = predict_episodes(model, [model_inputs(model.cfg, e) for e in episodes], tasks,
                             flicker)
    return metrics.evaluate([table.decode(p) for p in preds],
                            [table.decode(e.labels[1:]) for e in episodes])


VAL_EPISODES = 64      # streaming validation is serial in time: a bounded subset
# Added to the joint features' spread: a joint that never moves in training (std 0) stays 0
# after standardising instead of blowing up a tiny difference seen at run time.
JOINT_STD_FLOOR = 1e-3


def sequence_loss(logits: torch.Tensor, target: torch.Tensor, last_share: float = 0.0
                  ) -> torch.Tensor:
    """Cross-entropy over every window position, logits (B, L, K), target (B, L) with
    Windows.IGNORE on padding. ``last_share`` > 0 (FitConfig.last_share): the last position
    weighs ``last_share (L - 1) / (1 - last_share)``, the others 1, so that it carries that share
    of a whole window's loss; normalised by the weights of the positions scored."""
    flat, tgt = logits.reshape(-1, logits.shape[-1]), target.reshape(-1)
    L = target.shape[1]
    if last_share == 0 or L == 1:   # the plain mean, as every model before last_share
        return F.cross_entropy(flat, tgt, ignore_index=Windows.IGNORE)
    ce = F.cross_entropy(flat, tgt, ignore_index=Windows.IGNORE, reduction="none")
    w = torch.ones(target.shape, dtype=ce.dtype)
    w[:, -1] = last_share * (L - 1) / (1 - last_share)
    w = w.reshape(-1) * (tgt != Windows.IGNORE)
    return (ce * w).sum() / w.sum()


def val_subset(eps: list, n: int = VAL_EPISODES) -> list:
    """At most ``n`` of ``eps``, evenly spread (all of them when there are no more than n).
    Why spread: a multi-task model's episodes come task by task, and the first 64 of its 80
    held only 4 of ABCDEF's 20, so its checkpoint was chosen almost blind to that task."""
    if len(eps) <= n:
        return list(eps)
    return [eps[i] for i in np.linspace(0, len(eps) - 1, n).round().astype(int)]


def fit_sequence(model, train_eps: list[Episode], val_eps: list[Episode], cfg: FitConfig,
                 table, task_index=None, desc: str = "seq") -> dict:
    mc = model.cfg
    train_eps = [replace(e, emb=model_inputs(mc, e), joints=None) for e in train_eps]
    if cfg.defer_first:     # validation keeps the labels: it scores what is evaluated
        no_action = table.index(NO_ACTION)
        train_eps = [replace(e, labels=defer_first_action(e.labels, no_action, cfg.defer_first))
                     if e.first_choices > 1 else e for e in train_eps]
    if mc.joint_dim:    # the joint features join the embeddings, standardised on this split
        joints = np.concatenate([e.emb[:, mc.embed_dim:] for e in train_eps])
        model.task_in.set_joint_norm(joints.mean(0), joints.std(0) + JOINT_STD_FLOOR)
    win = Windows(train_eps, mc.window, cfg.window_stride, task_index)
    val_sub = val_subset(val_eps)

    def loss_fn(rows, gen):
        x, sym, tgt, task = win.batch(rows, mc.bos, cfg.sym_noise, cfg.sym_lag, mc.n_symbols, gen,
                                      cfg.sym_span, cfg.own_history if win.own is not None else 0)
        logits = model(x, sym, task if mc.n_tasks else None)
        return sequence_loss(logits, tgt, cfg.last_share)

    def val_fn():
        m = stream_metrics(model, val_sub, table, task_index)
        return m["symbol_error"] + m["edit_distance"]

    def own_fn(epoch):
        # Streaming is serial in time and costs about an epoch's training over all episodes:
        # a random subset per refresh; windows of episodes not yet streamed read labels.
        if epoch < cfg.own_from:
            return
        n = len(train_eps)
        pick = torch.randperm(n, generator=torch.Generator().manual_seed(
            cfg.seed * 1009 + epoch))[:cfg.own_episodes or n].sort().values.tolist()
        tasks = None if task_index is None else [task_index[train_eps[i].task] for i in pick]
        win.set_own(predict_episodes(model, [train_eps[i].emb for i in pick], tasks), mc.bos,
                    pick)

    own = cfg.own_history > 0 and getattr(model, "uses_symbols", False)
    return train_loop(model, len(win), loss_fn, val_fn, cfg, desc, val_from=cfg.epochs // 2 + 1,
                      epoch_fn=own_fn if own else None)


def dataset_meta(dataset) -> dict:
    meta = getattr(dataset, "meta", None)
    meta = meta() if callable(meta) else (meta or {})
    return {k: meta.get(k) for k in ("seed", "version", "format_version", "scale", "root",
                                      "code_commit") if k in meta}


def _fit_embedding(dataset, dom: str, out: Path, cfg: TrainConfig, cache: Path | None,
                   dmeta: dict, keep: bool = True, embed: bool = True) -> dict | None:
    """Train and save the CNN of one domain and embed all its episodes (into the cache);
    -> split -> embedded episodes if ``keep`` (a worker process hands them over by the cache).
    ``embed=False`` (`train --cnn-only`: CNN experiments) saves the CNN with its validation
    accuracy only; `eval_offline --embedding-errors` scores it."""
    table = DOMAINS[dom]
    refs = _cnn_refs(dataset, dom)
    ecfg = EmbeddingConfig(n_classes=len(table), **cfg.embedding)
    torch.manual_seed(cfg.cnn.seed)
    cnn = EmbeddingNet(ecfg)
    t0, c0 = time.time(), time.process_time()
    resize = lambda f: resize_frames(f, ecfg.input_size)  # noqa: E731
    lag = ecfg.motion_lag
    tr = frame_samples(refs["train"], table, resize, cfg.cnn.frame_stride, f"frames {dom}/train",
                       lag)
    # At least every 4th validation frame: a sparse training sample (experiments) is still
    # ranked on the same, large enough validation set.
    va = frame_samples(refs["val"], table, resize, min(cfg.cnn.frame_stride, 4),
                       f"frames {dom}/val", lag)
    hist = fit_cnn(cnn, tr, va, cfg.cnn, f"cnn {dom}")
    n_train = len(tr[0])
    del tr, va
    train_s, cpu = round(time.time() - t0, 1), {"cnn_cpu_s": time.process_time() - c0}
    c0 = time.process_time()
    embedded = {sp: embed_episodes(cnn, rs, table, cache, f"embed {dom}/{sp}")
                for sp, rs in refs.items()} if embed else {}
    cpu["embed_cpu_s"] = time.process_time() - c0
    scores = {"val_frame_accuracy": 1 - float(np.nanmin(hist["val_score"]))}
    if embed:
        scores["test_frame_accuracy"] = frame_accuracy(cnn, embedded["test"])
    meta = {"data": dmeta, "domain": dom, "symbols": "".join(table.symbols),
            "fit": asdict(cfg.cnn), "history": hist, "train_frames": n_train,
            "train_s": train_s, "cpu_s": {k: round(v, 1) for k, v in cpu.items()},
            "metrics": scores}
    save_checkpoint(out / f"embedding_{dom}.pt", cnn, meta)
    plot_curves(out / "curves" / f"embedding_{dom}.png", f"embedding CNN ({dom})", hist,
                "val per-frame error")
    tqdm.write(f"embedding {dom}: val acc {scores['val_frame_accuracy']:.4f} "
               f"({cpu['cnn_cpu_s']:.0f} CPU-s, {n_train} frames)")
    return embedded if keep else None


def _cnn_refs(dataset, dom: str) -> dict:
    # The manipulation CNN sees all manipulation tasks, whatever subset is trained: the robot
    # runs one CNN.
    tasks = MANIP_TASKS if dom == "manip" else ("BLOCKS",)
    refs = {sp: episodes_of(dataset, sp, tasks) for sp in ("train", "val", "test")}
    if not refs["train"] or not refs["val"]:
        raise ValueError(f"data set has no train/val episodes for {dom} tasks {tasks}")
    return refs


#: Embedded episodes (task -> split -> episodes) handed to forked sequence-model workers.
_SPLIT_EPS: dict[str, dict[str, list[Episode]]] = {}
_LOADED: set[str] = set()       # domains whose episodes are in _SPLIT_EPS


def _fit_sequence_job(args) -> tuple[str, dict, str]:
    """Train, test and save one sequence model; -> (summary key, test metrics, log line)."""
    job, out, cfg, dmeta, dataset, cache = args
    group, kind, w, seed, tasks, next_action, variant = job
    joints = variant == "joints"
    if dataset is not None:     # a pipelined worker loads what it needs from the cache
        for dom in sorted({domain_of(t) for t in tasks} - _LOADED):
            _load_domain(dataset, out, dom, cache)
    table = symbol_table_for(tasks[0])
    task_index = {t: i for i, t in enumerate(MANIP_TASKS)} if group == MULTI else None
    eps = {sp: [e for t in tasks for e in _SPLIT_EPS.get(t, {}).get(sp, [])]
           for sp in ("train", "val", "test")}
    if next_action:     # validation and test are scored on the same targets
        no_action = table.index(NO_ACTION)
        eps = {sp: [replace(e, labels=next_action_targets(e.labels, no_action)) for e in es]
               for sp, es in eps.items()}
    if not eps["train"] or not eps["val"]:
        raise ValueError(f"no train/val episodes for {group}")
    name = _job_name(job, cfg)
    torch.manual_seed(seed)
    model = build(kind, n_symbols=len(table), window=w,
                  n_tasks=len(MANIP_TASKS) if group == MULTI else 0,
                  joint_dim=JOINT_FEATURES if joints else 0, **cfg.seq_model)
    fcfg = replace(cfg.fit_for(kind, w, next_action), seed=seed)
    if variant == "defer":
        fcfg = replace(fcfg, defer_first=cfg.defer_frames(group, kind, w))
    t0, c0 = time.time(), time.process_time()
    hist = fit_sequence(model, eps["train"], eps["val"], fcfg, table, task_index,
                        f"{group}/{name}")
    c1 = time.process_time()
    test = {t: stream_metrics(model, [e for e in eps["test"] if e.task == t], table, task_index)
            for t in tasks if any(e.task == t for e in eps["test"])}
    cpu = {"fit_cpu_s": hist["fit_cpu_s"], "val_cpu_s": hist["val_cpu_s"],
           "test_cpu_s": time.process_time() - c1, "total_cpu_s": time.process_time() - c0}
    meta = {"data": dmeta, "task": group, "tasks": list(tasks), "symbols":
            "".join(table.symbols), "task_index": task_index, "fit": asdict(fcfg),
            "history": hist, "train_s": round(time.time() - t0, 1), "metrics": test,
            "cpu_s": {k: round(v, 1) for k, v in cpu.items()},
            "targets": "next_action" if next_action else (
                f"labels, first action deferred {fcfg.defer_first} frames"
                if fcfg.defer_first else "labels"),
            "inputs": "embedding+joints" if joints else "embedding"}
    save_checkpoint(out / group / f"{name}.pt", model, meta)
    plot_curves(out / "curves" / f"{group}_{name}.png", f"{group} {name}", hist)
    first = next(iter(test.values()), {})
    line = (f"{group}/{name}: test symbol {first.get('symbol_error', float('nan')):.4f} "
            f"structure {first.get('structure_error', float('nan')):.4f} "
            f"edit {first.get('edit_distance', float('nan')):.4f} ({meta['train_s']} s, "
            f"{meta['cpu_s']['total_cpu_s']} CPU-s)")
    return f"{group}/{name}", test, line


def _job_name(job, cfg: TrainConfig) -> str:
    _, kind, w, seed, _, next_action, variant = job
    return f"{kind}{VARIANT_SUFFIX[variant]}_sl{w}" + (
        f"_seed{seed}" if seed != cfg.headline_seeds[0] else "") + (
        NEXT_SUFFIX if next_action else "")


def _worker_init() -> None:
    # Forked workers share 2 cores with each other: one intra-op thread each.
    torch.set_num_threads(1)


def _pool(jobs: int):
    import multiprocessing as mp
    # fork: workers inherit the embedded episodes instead of pickling them per job.
    return mp.get_context("fork").Pool(jobs, initializer=_worker_init, maxtasksperchild=4)


def plan_jobs(cfg: TrainConfig) -> list[tuple]:
    """Every sequence model of ``cfg`` as (group, kind, window, seed, tasks, next_action,
    variant), variant one of VARIANT_SUFFIX ("": the image-only Table 1 model), in training
    order: the shipped defaults (seq2seq SL20 per task and the next-action models:
    what the graph runs) first, then the other headline seeds, then the rest longest first
    (multi-task, long windows, long tasks), so a run cut short leaves usable models and parallel
    workers finish together."""
    nxt = cfg.next_action_targets
    todo = []
    for task in cfg.tasks:
        for w in cfg.windows:
            for kind in cfg.kinds:
                seeds = cfg.headline_seeds if (task, w) == HEADLINE and kind == "seq2seq" \
                    else cfg.headline_seeds[:1]
                todo += [(task, kind, w, s, (task,), nxt, "") for s in seeds]
                if nxt:
                    continue
                one = (task, kind, w, cfg.headline_seeds[0], (task,))
                if (task, kind, w) in cfg.next_action_models:
                    todo.append(one + (True, ""))
                if (task, kind, w) in cfg.joint_models:
                    todo.append(one + (False, "joints"))
                if cfg.defer_frames(task, kind, w):
                    todo.append(one + (False, "defer"))
    manip = tuple(t for t in cfg.tasks if t in MANIP_TASKS)
    if cfg.multitask and len(manip) > 1:
        todo += [(MULTI, "seq2seq", w, cfg.headline_seeds[0], MANIP_TASKS, nxt, "")
                 for w in cfg.windows]

    def priority(j):
        group, kind, w, seed, tasks, next_action, variant = j
        shipped = (kind == "seq2seq" and w == HEADLINE[1] and seed == cfg.headline_seeds[0]
                   and not variant) or next_action
        headline = kind == "seq2seq" and w == HEADLINE[1]
        return (not shipped, not headline, -(len(tasks) * 4 + w / 10 + len(group)))
    return sorted(todo, key=priority)


def _load_embedded(dataset, out: Path, domains, cache: Path | None, embedded: dict | None = None
                   ) -> dict:
    """Fill _SPLIT_EPS with every episode's embeddings (from ``embedded``, else the cache, else
    computed) by the CNNs saved in ``out``; -> domain -> CNN checkpoint meta."""
    _SPLIT_EPS.clear()
    _LOADED.clear()
    return {dom: _load_domain(dataset, out, dom, cache, (embedded or {}).get(dom))
            for dom in domains}


def _load_domain(dataset, out: Path, dom: str, cache: Path | None, embedded: dict | None = None
                 ) -> dict:
    cnn, meta = load_checkpoint(out / f"embedding_{dom}.pt", "embedding")
    eps = embedded or {sp: embed_episodes(cnn, rs, DOMAINS[dom], cache, f"embed {dom}/{sp}")
                       for sp, rs in _cnn_refs(dataset, dom).items()}
    for sp, es in eps.items():
        for e in es:
            _SPLIT_EPS.setdefault(e.task, {}).setdefault(sp, []).append(e)
    _LOADED.add(dom)
    return meta


def train_all(dataset, out: Path, cfg: TrainConfig = TrainConfig(), cache: Path | None = None,
              resume: bool = False, jobs: int = 1) -> dict:
    """Train every model of ``cfg`` into ``out``; ``resume`` keeps model files already there
    (a killed run picks up where it stopped). ``jobs`` > 1 trains the CNNs of both domains side
    by side and each domain's sequence models, once its CNN is saved, over that many forked
    worker processes (each model is seeded on its own, so the result does not depend on
    ``jobs``)."""
    if jobs < 1:
        raise ValueError(f"train_all: jobs must be >= 1, got {jobs}")
    if jobs > 1 and cache is None:
        raise ValueError("train_all: jobs > 1 needs an embedding cache folder (workers hand "
                         "their embeddings over through it)")
    out = Path(out)
    t_start = time.time()
    dmeta = dataset_meta(dataset)
    summary = {"models": {}, "data": dmeta, "config": asdict(cfg)}
    domains = sorted({domain_of(t) for t in cfg.tasks})
    fresh = [d for d in domains if not (resume and (out / f"embedding_{d}.pt").is_file())]
    todo = plan_jobs(cfg)
    for job in list(todo):
        path = out / job[0] / f"{_job_name(job, cfg)}.pt"
        if resume and path.is_file():
            summary["models"][f"{job[0]}/{path.stem}"] = load_checkpoint(path, job[1])[1][
                "metrics"]
            todo.remove(job)
    bar = tqdm(total=len(todo), desc="sequence models", unit="model")

    def record(kind, result):
        if kind == "cnn":       # result: (domain, CNN checkpoint meta)
            dom, meta = result
            summary["models"][f"embedding_{dom}"] = meta["metrics"]
            tqdm.write(f"embedding {dom}: val acc "
                       f"{meta['metrics']['val_frame_accuracy']:.4f} test acc "
                       f"{meta['metrics'].get('test_frame_accuracy', float('nan')):.4f} "
                       f"({meta['train_s']} s, {meta['train_frames']} frames)")
        else:
            key, test, line = result
            summary["models"][key] = test
            tqdm.write(line)
            bar.update()

    if jobs > 1:
        _train_pipelined(dataset, out, cfg, cache, dmeta, fresh, domains, todo, jobs, record)
    else:
        embedded = {d: _fit_embedding(dataset, d, out, cfg, cache, dmeta) for d in fresh}
        for dom, meta in _load_embedded(dataset, out, domains, cache, embedded).items():
            record("cnn", (dom, meta))
        for job in todo:
            record("seq", _fit_sequence_job((job, out, cfg, dmeta, None, None)))
    bar.close()
    summary["train_s"] = round(time.time() - t_start, 1)
    save_json(out / f"train_summary{NEXT_SUFFIX if cfg.next_action_targets else ''}.json",
              summary)
    return summary


def _cnn_meta(out: Path, dom: str) -> dict:
    return load_checkpoint(out / f"embedding_{dom}.pt", "embedding")[1]


def _train_pipelined(dataset, out: Path, cfg: TrainConfig, cache: Path, dmeta: dict, fresh,
                     domains, todo, jobs: int, record) -> None:
    """The CNNs of the ``fresh`` domains, then the sequence models over ``jobs`` forked workers.
    A domain's sequence models are queued as soon as its CNN is saved: the blocks CNN takes about
    half the manipulation one, and a worker waiting for the other CNN idled a core for ~4 min of
    a 60 min `make train`."""
    import queue
    done: queue.Queue = queue.Queue()
    by_dom: dict[str, list] = {}
    _SPLIT_EPS.clear()          # forked workers must not inherit another run's episodes
    _LOADED.clear()
    for job in todo:
        by_dom.setdefault(domain_of(job[4][0]), []).append(job)
    with _pool(jobs) as pool:
        def submit(dom):
            for job in by_dom.pop(dom, []):
                pool.apply_async(_fit_sequence_job, ((job, out, cfg, dmeta, dataset, cache),),
                                 callback=lambda r: done.put(("seq", r)),
                                 error_callback=lambda e: done.put(("error", e)))
        # Longest CNN first (manipulation: about twice the frames).
        for dom in sorted(fresh, key=lambda d: d != "manip"):
            pool.apply_async(_fit_embedding, (dataset, dom, out, cfg, cache, dmeta, False),
                             callback=lambda _, dom=dom: done.put(("cnn", dom)),
                             error_callback=lambda e: done.put(("error", e)))
        for dom in domains:
            if dom not in fresh:
                record("cnn", (dom, _cnn_meta(out, dom)))
                submit(dom)
        for _ in range(len(fresh) + len(todo)):
            kind, result = done.get()
            if kind == "error":
                pool.terminate()
                raise result
            if kind == "cnn":
                record(kind, (result, _cnn_meta(out, result)))
                submit(result)
            else:
                record(kind, result)


def _cpu(fn, *args) -> float:
    c0 = time.process_time()
    fn(*args)
    return time.process_time() - c0


def estimate_cost(dataset, out: Path, cfg: TrainConfig = TrainConfig(), cache: Path | None = None,
                  probe: int = 3) -> dict:
    """Projected CPU seconds of a fresh ``train_all(dataset, out, cfg)`` (one process, one torch
    thread), per stage and per sequence model, from short probes on this machine: ``probe``
    CNN batches (of the CNN ``cfg`` configures) and episode decodes, and per (kind, SL)
    ``probe`` training steps and 30 streaming steps at the batch sizes validation and test
    use. The sequence probes read the CNNs in ``out`` and their cached embeddings (their cost
    does not depend on the CNN); nothing is written."""
    out = Path(out)
    domains = sorted({domain_of(t) for t in cfg.tasks})
    _load_embedded(dataset, out, domains, cache)
    res: dict = {"stages": {}, "models": {}}
    for dom in domains:
        # The CNN a fresh run would train (cfg.embedding), not the one in ``out``.
        cnn = EmbeddingNet(EmbeddingConfig(n_classes=len(DOMAINS[dom]), **cfg.embedding))
        refs = _cnn_refs(dataset, dom)
        frames = {sp: sum(r.length for r in rs) for sp, rs in refs.items()}
        some = refs["train"][:probe]
        decode = sum(_cpu(r.load_rgb) for r in some) / sum(r.length for r in some)
        rgb = some[0].load_rgb()[:256]
        embed = _cpu(cnn.embed_frames, rgb) / len(rgb)
        x = cnn.preprocess(rgb[:cfg.cnn.batch])
        y = torch.zeros(len(x), dtype=torch.long)
        opt = torch.optim.AdamW(cnn.parameters(), lr=1e-9)
        cnn.train()

        def cnn_step():
            opt.zero_grad()
            F.cross_entropy(cnn(x.float()), y).backward()
            opt.step()
        cnn_step()
        step = sum(_cpu(cnn_step) for _ in range(probe)) / probe
        n_train = frames["train"] / cfg.cnn.frame_stride
        n_steps = -(-int(n_train) // cfg.cnn.batch)
        if cfg.cnn.max_steps_per_epoch:
            n_steps = min(n_steps, cfg.cnn.max_steps_per_epoch)
        res["stages"][f"cnn_{dom}"] = (decode * (frames["train"] + frames["val"])
                                       + cfg.cnn.epochs * n_steps * step
                                       + cfg.cnn.epochs * frames["val"] / cfg.cnn.frame_stride
                                       * embed)
        res["stages"][f"embed_{dom}"] = sum(frames.values()) * (decode + embed)
    probes: dict = {}
    ref_task, ref_eps = next(iter(_SPLIT_EPS.items()))
    for job in plan_jobs(cfg):
        group, kind, w, seed, tasks, next_action, _ = job
        fcfg = cfg.fit_for(kind, w, next_action)
        eps = {sp: [e for t in tasks for e in _SPLIT_EPS.get(t, {}).get(sp, [])]
               for sp in ("train", "val", "test")}
        n_win = sum((len(e.labels) - 1 + fcfg.window_stride - 1) // fcfg.window_stride
                    for e in eps["train"])
        n_tasks = len(MANIP_TASKS) if group == MULTI else 0
        if (kind, w, n_tasks) not in probes:
            probes[(kind, w, n_tasks)] = _probe_sequence(
                kind, w, n_tasks, ref_eps, len(symbol_table_for(ref_task)), fcfg, probe, cfg.seq_model)
        p = probes[(kind, w, n_tasks)]
        steps = min(-(-n_win // fcfg.batch), fcfg.max_steps_per_epoch or n_win)
        val = val_subset(eps["val"])
        # predict_episodes: each frame step costs a + b * (episodes not yet ended)
        stream = lambda es: (p["stream_a"] * max(len(e.labels) for e in es)  # noqa: E731
                             + p["stream_b"] * sum(len(e.labels) for e in es))
        passes = fcfg.epochs - min(fcfg.epochs // 2 + 1, fcfg.epochs) + 1
        cost = {"fit": fcfg.epochs * steps * p["step"], "val": passes * stream(val),
                "test": sum(stream(es) for t in tasks
                            if (es := [e for e in eps["test"] if e.task == t]))}
        if fcfg.own_history > 0 and p["uses_symbols"]:     # fit_sequence's own-history refreshes
            own = val_subset(eps["train"], fcfg.own_episodes or len(eps["train"]))
            cost["own"] = max(0, fcfg.epochs - fcfg.own_from + 1) * stream(own)
        res["models"][f"{group}/{_job_name(job, cfg)}"] = cost
    res["stages"]["sequence_models"] = sum(sum(c.values()) for c in res["models"].values())
    res["total_cpu_s"] = sum(res["stages"].values())
    return res


def _probe_sequence(kind: str, w: int, n_tasks: int, ref_eps: dict, table_n: int,
                    fcfg: FitConfig, probe: int, seq_model: dict) -> dict:
    """CPU seconds of one training step, and of one streaming step as a + b * streams."""
    model = build(kind, n_symbols=table_n, window=w, n_tasks=n_tasks, **seq_model)
    win = Windows(ref_eps["train"], w, fcfg.window_stride, None)
    opt = torch.optim.AdamW(model.parameters(), lr=1e-9)
    gen = torch.Generator().manual_seed(0)
    task = torch.zeros(fcfg.batch, dtype=torch.long) if n_tasks else None

    def step():
        x, sym, tgt, _ = win.batch(torch.randint(0, len(win), (fcfg.batch,), generator=gen),
                                   model.cfg.bos, fcfg.sym_noise, fcfg.sym_lag, table_n, gen,
                                   fcfg.sym_span)
        loss = sequence_loss(model(x, sym, task), tgt)
        opt.zero_grad()
        loss.backward()
        opt.step()
    model.train()
    step()
    out = {"step": sum(_cpu(step) for _ in range(probe)) / probe}
    model.eval()
    cost = {}
    for b in (16, 64):
        sp = StreamingPredictor(model, b, 0 if n_tasks else None)
        e = np.zeros((b, model.cfg.input_dim), np.float32)
        sp.step(e)
        cost[b] = sum(_cpu(sp.step, e) for _ in range(30)) / 30
    out["stream_b"] = (cost[64] - cost[16]) / 48
    out["stream_a"] = cost[16] - 16 * out["stream_b"]
    out["uses_symbols"] = bool(getattr(model, "uses_symbols", False))
    return out


def _overrides(items: list[str], flag: str) -> dict:
    """['input_size=96', 'channels=[8,16]'] -> {'input_size': 96, 'channels': [8, 16]}."""
    out = {}
    for item in items:
        key, sep, val = item.partition("=")
        if not sep or not key:
            raise ValueError(f"{flag}: expected KEY=VALUE, got {item!r}")
        try:
            out[key] = json.loads(val)
        except json.JSONDecodeError:
            raise ValueError(f"{flag} {key}: value {val!r} is not JSON (e.g. 96, 0.1, "
                             f"[16,32])") from None
    return out


def kind_fit_under(seq_over: dict) -> dict:
    """KIND_FIT without the keys given for every sequence model (``--seq KEY=VALUE``): an
    explicit override applies to every kind, the seq2seq included."""
    return {k: {n: v for n, v in over.items() if n not in seq_over}
            for k, over in KIND_FIT.items()}


def parse(argv) -> argparse.Namespace:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--data", required=True, help="data set root (sil_common.dataset format)")
    ap.add_argument("--out", default="models", help="output folder for checkpoints")
    ap.add_argument("--cache", default="runs/cache/embeddings", help="embedding cache folder")
    ap.add_argument("--tasks", nargs="+", default=list(ALL_TASKS))
    ap.add_argument("--windows", nargs="+", type=int, default=[10, 20, 30])
    ap.add_argument("--kinds", nargs="+", default=list(SEQ_KINDS))
    ap.add_argument("--seeds", nargs="+", type=int, default=[0, 1, 2],
                    help="training seeds of the headline model (ABCDEF SL20 seq2seq)")
    ap.add_argument("--no-multitask", action="store_true")
    ap.add_argument("--next-action-targets", action="store_true",
                    help="train on the next action to run instead of the labels (a robot-driving "
                    "BLOCKS predictor); files are named <kind>_sl<SL>_next.pt")
    ap.add_argument("--resume", action="store_true", help="keep model files already in --out")
    ap.add_argument("--epochs", type=int, default=None,
                    help="epochs of every sequence model (default: FitConfig, SEQ_BUDGET)")
    ap.add_argument("--steps", type=int, default=None,
                    help="at most this many mini-batches per sequence-model epoch, every model "
                         "(0: all; default: FitConfig, SEQ_BUDGET)")
    ap.add_argument("--estimate", action="store_true",
                    help="print the projected CPU cost of a fresh run (short probes; needs the "
                         "CNNs in --out) instead of training")
    ap.add_argument("--cnn-epochs", type=int, default=TrainConfig.cnn.epochs)
    ap.add_argument("--cnn", nargs="+", action="extend", default=[], metavar="KEY=VALUE",
                    help="FitConfig overrides of the CNN training, e.g. frame_stride=8 "
                         "label_smoothing=0.1 (values are JSON)")
    ap.add_argument("--seq", nargs="+", action="extend", default=[], metavar="KEY=VALUE",
                    help="FitConfig overrides of every sequence model, e.g. own_history=0 "
                         "last_share=0 (values are JSON; they replace KIND_FIT's of the same "
                         "key; next-action models then apply TrainConfig.next_action_fit)")
    ap.add_argument("--embedding", nargs="+", action="extend", default=[], metavar="KEY=VALUE",
                    help="EmbeddingConfig overrides, e.g. input_size=96 "
                         "channels=[16,32,64,128] (values are JSON)")
    ap.add_argument("--defer", nargs="+", action="extend", default=None, metavar="TASK=FRAMES",
                    help="the deferring models (TrainConfig.defer_models) instead of the "
                         "default: a seq2seq SL20 model per TASK whose first action waits "
                         "FRAMES frames, e.g. ABC=25 (FRAMES 0: none for that task)")
    ap.add_argument("--cnn-only", action="store_true",
                    help="train only the embedding CNN(s) of --tasks' domains into --out, "
                         "without embedding the data set (CNN experiments; score them with "
                         "eval_offline --embedding-errors)")
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--jobs", type=int, default=1,
                    help="worker processes (CNNs of both domains, then sequence models)")
    a = ap.parse_args(argv)
    if a.jobs < 1:
        ap.error(f"--jobs must be >= 1, got {a.jobs}")
    return a


def config_from_args(a: argparse.Namespace) -> TrainConfig:
    """The TrainConfig the command line asks for; ValueError / TypeError for a bad override."""
    seq_over = _overrides(a.seq, "--seq")
    cfg = TrainConfig(tasks=tuple(a.tasks), windows=tuple(a.windows), kinds=tuple(a.kinds),
                      multitask=not a.no_multitask, headline_seeds=tuple(a.seeds),
                      next_action_targets=a.next_action_targets,
                      cnn=replace(TrainConfig.cnn, epochs=a.cnn_epochs,
                                  **_overrides(a.cnn, "--cnn")),
                      embedding=_overrides(a.embedding, "--embedding"),
                      # An explicit --epochs/--steps applies to every model.
                      seq=replace(TrainConfig.seq, **{k: v for k, v in (
                          ("epochs", a.epochs), ("max_steps_per_epoch", a.steps))
                          if v is not None}, **seq_over),
                      kind_fit=kind_fit_under(seq_over),
                      seq_budget={} if (a.epochs, a.steps) != (None, None) else SEQ_BUDGET,
                      **({} if a.defer is None else {"defer_models": tuple(
                          (t, "seq2seq", HEADLINE[1], n) for t, n in
                          _overrides(a.defer, "--defer").items() if n)}))
    EmbeddingConfig(**cfg.embedding)       # a bad override fails here, before any work
    return cfg


def print_estimate(est: dict) -> None:
    for name, c in est["models"].items():
        print(f"{name:32s} " + " ".join(f"{k} {v:6.0f}" for k, v in c.items()) +
              f"  = {sum(c.values()):6.0f} CPU-s")
    for name, v in est["stages"].items():
        print(f"{name:32s} {v / 60:7.1f} CPU-min")
    print(json.dumps({"projected_cpu_min": round(est["total_cpu_s"] / 60, 1),
                      **{f"{k}_cpu_min": round(v / 60, 1) for k, v in est["stages"].items()},
                      "models": len(est["models"])}))


def summary_line(s: dict, jobs: int) -> dict:
    """The one JSON line a training run ends with: time, model count, peak memory, CNN accuracy."""
    import resource
    # ru_maxrss is in KiB on Linux; workers are reaped children, so RUSAGE_CHILDREN is their max.
    peak = max(resource.getrusage(who).ru_maxrss for who in (resource.RUSAGE_SELF,
                                                              resource.RUSAGE_CHILDREN))
    line = {"train_s": s["train_s"], "models": len(s["models"]),
            "peak_rss_mb_per_process": round(peak / 1024, 1), "jobs": jobs}
    for dom in DOMAINS:
        if f"embedding_{dom}" in s["models"]:
            line[f"embedding_{dom}_test_accuracy"] = s["models"][f"embedding_{dom}"][
                "test_frame_accuracy"]
    return line


def main(argv=None) -> int:
    a = parse(argv)
    keep_freed_memory()      # before the first big tensor: see malloc.py
    # Forking after multi-threaded torch work can deadlock the workers: one thread with jobs.
    torch.set_num_threads(1 if a.jobs > 1 else a.threads)
    from sil_common.dataset import Dataset       # lazily: tests use the synthetic stand-in
    try:
        ds = Dataset(a.data)
        cfg = config_from_args(a)
        if a.estimate:
            est = estimate_cost(ds, Path(a.out), cfg, Path(a.cache) if a.cache else None)
        elif a.cnn_only:
            for dom in sorted({domain_of(t) for t in cfg.tasks}):
                _fit_embedding(ds, dom, Path(a.out), cfg, None, dataset_meta(ds), False, False)
            return 0
    except (ValueError, FileNotFoundError, TypeError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    if a.estimate:
        print_estimate(est)
        return 0
    s = train_all(ds, Path(a.out), cfg, Path(a.cache) if a.cache else None, a.resume, a.jobs)
    print(json.dumps(summary_line(s, a.jobs)))
    return 0


if __name__ == "__main__":
    sys.exit(main())

"""How well can ANY per-frame classifier do on these labels? An upper-bound probe for the embedding
CNN's per-frame accuracy, not a model of the product.

The embedding CNN classifies one camera frame. Its errors could be the CNN's fault (too little
capacity or resolution) or the labels' (two frames that look the same carry different symbols,
because the symbol depends on what happened before or what comes next). This probe separates the
two: it trains the same kind of per-frame classifier on the simulator's exact state instead of
pixels, so nothing is hidden by the camera, and reports its test accuracy with

- ``state``: the state of frame t alone (what one perfect frame shows),
- ``state+vel``: plus the change since frame t-1 (what two frames show),
- ``state+hist``: plus the states at t-5, t-10 and t-20 (a short history).

It reads ground truth (``object_poses``, ``block_states``) on purpose: that is the point of an
oracle, and nothing here reaches a model or a controller that is evaluated.

    python -m symbol_predictor.offline.label_ceiling --data data/full-seed0 \
        --out results/offline/full-seed0
"""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np
import torch
from torch import nn
from tqdm import tqdm

from sil_common.contract import MANIP_TASKS
from sil_common.dataset import Dataset

from ..data import DOMAINS, episodes_of, first_actions
from .malloc import keep_freed_memory

FEATURE_SETS = ("state", "state+vel", "state+hist")
HIST_LAGS = (5, 10, 20)


def state_features(states: dict, length: int) -> np.ndarray:
    """(T, F) float32: joints, tool pose and every object's (or block's) pose at each frame."""
    cols = [np.asarray(states["joint_positions"], np.float32),
            np.asarray(states["ee_pose"], np.float32)]
    for name in sorted(states.get("object_poses") or {}):
        cols.append(np.asarray(states["object_poses"][name], np.float32))
    blocks = states.get("block_states") or {}
    if blocks:
        hz, t0 = float(states["imu_hz"]), float(states["block_t0"])
        stamps = np.asarray(states["stamps"], np.float64)
        for name in sorted(blocks):
            b = np.asarray(blocks[name], np.float32)
            idx = np.clip(np.rint((stamps - t0) * hz).astype(int), 0, len(b) - 1)
            cols.append(b[idx, :7])          # pose only: velocities are not in a frame
    x = np.concatenate(cols, axis=1)
    if len(x) != length:
        raise ValueError(f"states hold {len(x)} frames, the labels {length}")
    return x


def with_context(x: np.ndarray, kind: str) -> np.ndarray:
    """Append what the feature set may see of the past (causal: lags clamp at frame 0)."""
    if kind == "state":
        return x
    idx = np.arange(len(x))
    if kind == "state+vel":
        return np.concatenate([x, x - x[np.maximum(idx - 1, 0)]], axis=1)
    if kind == "state+hist":
        return np.concatenate([x] + [x - x[np.maximum(idx - k, 0)] for k in (1,) + HIST_LAGS],
                              axis=1)
    raise ValueError(f"unknown feature set {kind!r}; expected one of {FEATURE_SETS}")


def load_split(ds, split: str, tasks, table) -> tuple[list[np.ndarray], list[np.ndarray]]:
    feats, labels = [], []
    for ref in tqdm(episodes_of(ds, split, tasks), desc=f"states {split}", leave=False):
        feats.append(state_features(ref.load_states(), ref.length))
        labels.append(np.array(table.encode(ref.labels), np.int64))
    if not feats:
        raise ValueError(f"no {split} episodes of {sorted(tasks)} in {ds.root}")
    return feats, labels


def fit_and_score(train, test, n_classes: int, epochs: int, seed: int) -> dict:
    """An MLP on standardised features; returns test accuracy and train accuracy."""
    torch.manual_seed(seed)
    xtr, ytr = (torch.from_numpy(np.concatenate(a)) for a in train)
    xte, yte = (torch.from_numpy(np.concatenate(a)) for a in test)
    mu, sd = xtr.mean(0), xtr.std(0).clamp_min(1e-6)
    xtr, xte = (xtr - mu) / sd, (xte - mu) / sd
    net = nn.Sequential(nn.Linear(xtr.shape[1], 256), nn.ReLU(), nn.Linear(256, 256), nn.ReLU(),
                        nn.Linear(256, 256), nn.ReLU(), nn.Linear(256, n_classes))
    opt = torch.optim.AdamW(net.parameters(), lr=2e-3, weight_decay=1e-4)
    steps = epochs * (len(xtr) // 512 + 1)
    sched = torch.optim.lr_scheduler.OneCycleLR(opt, max_lr=2e-3, total_steps=steps)
    gen = torch.Generator().manual_seed(seed)
    for _ in tqdm(range(epochs), desc="fit", leave=False):
        perm = torch.randperm(len(xtr), generator=gen)
        for i in range(0, len(xtr), 512):
            rows = perm[i:i + 512]
            loss = nn.functional.cross_entropy(net(xtr[rows]), ytr[rows])
            opt.zero_grad()
            loss.backward()
            opt.step()
            sched.step()
    with torch.no_grad():
        acc = lambda x, y: float((net(x).argmax(1) == y).float().mean())  # noqa: E731
        return {"test_accuracy": acc(xte, yte), "train_accuracy": acc(xtr, ytr),
                "train_frames": len(xtr), "test_frames": len(xte)}


def ceiling(data: Path, epochs: int = 20, seed: int = 0, kinds=FEATURE_SETS) -> dict:
    ds = Dataset(data)
    out = {}
    for domain, tasks in (("manip", set(MANIP_TASKS)), ("blocks", {"BLOCKS"})):
        table = DOMAINS[domain]
        train = load_split(ds, "train", tasks, table)
        test = load_split(ds, "test", tasks, table)
        for kind in kinds:
            tr = ([with_context(x, kind) for x in train[0]], train[1])
            te = ([with_context(x, kind) for x in test[0]], test[1])
            res = out[f"{domain}/{kind}"] = fit_and_score(tr, te, len(table), epochs, seed)
            print(f"{domain:6s} {kind:10s} test {res['test_accuracy']:.4f} "
                  f"train {res['train_accuracy']:.4f}", file=sys.stderr)
    return out


def first_action_floor(refs) -> dict:
    """The first-action error no predictor that commits to an action can beat on these episodes.

    The demonstrator draws its plan uniformly over the valid orders of the scene
    (``task_model.valid_orders``), and every first approach starts with the same joint motion
    from home towards a common ready pose (12 of full-seed0's 20 ABCDEF test episodes stop
    there, ~1.3 s in), whatever the arm goes for next: nothing seen that early tells two valid
    first actions apart. A predictor that commits (names an approach) in that time is at
    best right with the probability of the scene's likeliest first action; only waiting (the
    flicker filter's gate) avoids the guess. Reads each scene's initial state (ground truth),
    for this bound only."""
    floors, choice = [], 0
    for r in refs:
        firsts = first_actions(r)
        choice += len(firsts) > 1
        floors.append(1.0 - max(firsts.values()) / sum(firsts.values()))
    return {"episodes": len(floors), "choice_scenes": choice,
            "expected_first_action_error": float(np.mean(floors)) if floors else float("nan")}


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--data", type=Path, required=True)
    p.add_argument("--out", type=Path, default=None, help="writes label_ceiling.json here")
    p.add_argument("--epochs", type=int, default=20)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--threads", type=int, default=2)
    p.add_argument("--first-action", action="store_true",
                   help="only the first-action floor (first_action_floor) per manipulation task "
                        "and split: seconds, no training")
    a = p.parse_args(argv)
    if a.first_action:
        ds = Dataset(a.data)
        res = {f"{t}/{sp}": first_action_floor(episodes_of(ds, sp, {t}))
               for t in MANIP_TASKS for sp in ("train", "val", "test")}
        if a.out is not None:
            a.out.mkdir(parents=True, exist_ok=True)
            (a.out / "first_action_floor.json").write_text(json.dumps(res, indent=1) + "\n")
        print(json.dumps({k: round(v["expected_first_action_error"], 4) for k, v in res.items()}))
        return 0
    if a.epochs < 1:
        p.error("--epochs must be >= 1")
    keep_freed_memory()
    torch.set_num_threads(a.threads)
    res = ceiling(a.data, a.epochs, a.seed)
    if a.out is not None:
        a.out.mkdir(parents=True, exist_ok=True)
        (a.out / "label_ceiling.json").write_text(json.dumps(res, indent=1) + "\n")
    print(json.dumps({k: round(v["test_accuracy"], 4) for k, v in res.items()}))
    return 0


if __name__ == "__main__":
    sys.exit(main())

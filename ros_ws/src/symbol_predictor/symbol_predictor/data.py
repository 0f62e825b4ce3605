"""Training data for the learning core: frame samples for the embedding CNN, the per-episode
embedding cache, and sliding windows for the sequence models.

Works on anything with the ``sil_common.dataset`` interface: ``dataset.episodes(split)`` returns
light refs with ``task``, ``length``, ``labels`` (str, one char per frame) and ``load_rgb()``
-> (T, H, W, 3) uint8. Nothing here holds a data set's full-resolution frames in memory.
"""
from __future__ import annotations

import hashlib
import json
import os
import zlib
from collections import Counter
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
from tqdm import tqdm

from sil_common import task_model
from sil_common.contract import BLOCK_TABLE, MANIP_TABLE, MANIP_TASKS, SymbolTable

from .joints import joint_features

DOMAINS = {"manip": MANIP_TABLE, "blocks": BLOCK_TABLE}


def domain_of(task: str) -> str:
    return "manip" if task in MANIP_TASKS else "blocks"


def episode_key(ref) -> str:
    """A stable id for an episode ref (its id, else its directory)."""
    for attr in ("id", "episode_id", "name"):
        v = getattr(ref, attr, None)
        if v:
            return str(v)
    path = getattr(ref, "path", None)
    if path is None:
        raise ValueError(f"episode ref {ref!r} has no id, name or path to key the cache by")
    return str(path)


def content_key(ref) -> str:
    """What the cached embeddings of an episode depend on: its frames. The format stores the
    sha256 of rgb.npz; without it, fall back to where it lives plus its labels."""
    files = getattr(ref, "info", {}).get("files", {}) if hasattr(ref, "info") else {}
    sha = files.get("rgb.npz", {}).get("sha256")
    if sha:
        return sha
    where = str(getattr(ref, "path", "")) or episode_key(ref)
    return hashlib.sha1(f"{where}|{ref.labels}|{getattr(ref, 'seed', '')}".encode()).hexdigest()


@dataclass
class Episode:
    """One episode as the sequence models see it."""

    key: str
    task: str
    emb: np.ndarray         # (T, E) float32
    labels: np.ndarray      # (T,) int64 symbol indices
    joints: np.ndarray | None = None    # (T, J) float32 joints.joint_features, where recorded
    first_choices: int = 1      # different first actions of the scene's valid plans


def model_inputs(cfg, episode: Episode) -> np.ndarray:
    """(T, cfg.input_dim) what a sequence model with config ``cfg`` reads per frame of
    ``episode``: the embeddings, then the joint features when the model reads them."""
    if not cfg.joint_dim:
        return episode.emb
    if episode.joints is None or episode.joints.shape != (len(episode.emb), cfg.joint_dim):
        got = None if episode.joints is None else episode.joints.shape
        raise ValueError(f"episode {episode.key}: the model reads {cfg.joint_dim} joint "
                         f"features per frame, the episode has {got} (no joint positions "
                         f"recorded?)")
    return np.concatenate([episode.emb, episode.joints], axis=1)


def episodes_of(dataset, split: str, tasks) -> list:
    refs = [r for r in dataset.episodes(split) if r.task in tasks]
    for r in refs:
        if len(r.labels) != r.length or r.length < 2:
            raise ValueError(f"episode {episode_key(r)}: {len(r.labels)} labels for "
                             f"{r.length} frames (need equal, >= 2)")
    return refs


def frame_samples(refs, table: SymbolTable, resize, stride: int, desc: str, lag: int = 0
                  ) -> tuple[np.ndarray, np.ndarray]:
    """Every ``stride``-th frame of each episode, resized: (N, S, S, 3) uint8 and (N,) labels;
    with ``lag`` > 0, (N, S, S, 6): each beside the frame ``lag`` before it (models.stack_lagged).
    Consecutive 10 Hz frames are near-duplicates, so striding loses little and saves memory."""
    xs, ys = [], []
    for r in tqdm(refs, desc=desc, unit="ep", leave=False):
        off = zlib.crc32(episode_key(r).encode()) % stride
        rgb = r.load_rgb()
        if len(rgb) != r.length:
            raise ValueError(f"episode {episode_key(r)}: {len(rgb)} frames, {r.length} expected")
        idx = np.arange(off, r.length, stride)
        x = resize(rgb[idx])
        # The lagged frames clamp at frame 0, as stack_lagged does at run time.
        xs.append(np.concatenate([x, resize(rgb[np.maximum(idx - lag, 0)])], axis=-1)
                  if lag else x)
        ys.append(np.array(table.encode(r.labels))[idx])
    return np.concatenate(xs), np.concatenate(ys)


def cnn_fingerprint(model) -> str:
    h = hashlib.sha1()
    for k, v in sorted(model.state_dict().items()):
        h.update(k.encode())
        h.update(v.detach().cpu().numpy().tobytes())
    return h.hexdigest()[:16]


def embed_episodes(cnn, refs, table: SymbolTable, cache: Path | None, desc: str = "embed"
                   ) -> list[Episode]:
    """Embeddings of every frame, computed once per (CNN weights, episode) and cached as npz,
    with the episode's joint features where the data records joint positions."""
    fp = cnn_fingerprint(cnn)
    out = []
    for r in tqdm(refs, desc=desc, unit="ep", leave=False):
        key = content_key(r)
        f = None if cache is None else cache / fp / (key[:24] + ".npz")
        emb = None
        if f is not None and f.is_file():
            try:
                with np.load(f) as z:
                    if str(z["key"]) == key and len(z["emb"]) == r.length:
                        emb = z["emb"]
            except (OSError, ValueError, KeyError):
                emb = None          # unreadable cache entry: recompute and overwrite
        if emb is None:
            emb = cnn.embed_frames(r.load_rgb()).astype(np.float32)
            if f is not None:
                f.parent.mkdir(parents=True, exist_ok=True)
                # One temporary name per process: forked training workers that both miss an
                # entry (`train --resume` on a partial cache) must not rename each other's file.
                tmp = f.with_suffix(f".{os.getpid()}.tmp.npz")
                np.savez(tmp, emb=emb, key=np.array(key))
                tmp.replace(f)
        labels = np.array(table.encode(r.labels), dtype=np.int64)
        joints = (joint_features(r.load_joint_positions())
                  if hasattr(r, "load_joint_positions") else None)
        out.append(Episode(episode_key(r), r.task, emb, labels, joints, first_choices(r)))
    return out


def first_actions(ref) -> Counter:
    """How many of the valid plans of the episode's scene (``task_model.valid_orders`` of its
    initial state) begin with each action; empty for a ref without a scenario. Reads the
    scene's ground truth: training supervision and bounds only, like the labels."""
    scenario = getattr(ref, "scenario", None)
    if not scenario:
        return Counter()
    orders = task_model.valid_orders(ref.task, task_model.state_from_scenario(scenario))
    return Counter(o[0] for o in orders)


def first_choices(ref) -> int:
    """How many different actions the scene's valid plans begin with (1 where unknown)."""
    return max(1, len(first_actions(ref)))


def defer_first_action(labels: np.ndarray, no_action: int, frames: int) -> np.ndarray:
    """The first ``frames`` frames of the first action relabelled ``no_action`` (its last
    frame always keeps the action, so no action vanishes from the sequence).

    Why: where a scene allows several first actions, the demonstrator's first reach looks the
    same whichever it goes for (label_ceiling.first_action_floor), so a model trained on the
    labels commits to the training majority and is wrong as often as the minority is drawn:
    a structure error the frames cannot prevent. Trained on these targets, the model waits
    (says ``_``) until the reach shows its target; the compact sequence is then right, at the
    cost of the waited frames' symbol error."""
    labels = np.asarray(labels)
    if labels.ndim != 1:
        raise ValueError(f"defer_first_action: labels must be 1-D, got shape {labels.shape}")
    if frames < 0:
        raise ValueError(f"defer_first_action: frames must be >= 0, got {frames}")
    out = labels.copy()
    act = np.nonzero(out != no_action)[0]
    if not len(act) or not frames:
        return out
    start = int(act[0])
    end = start + 1
    while end < len(out) and out[end] == out[start]:
        end += 1
    out[start:min(start + frames, end - 1)] = no_action
    return out


def next_action_targets(labels: np.ndarray, no_action: int) -> np.ndarray:
    """Each run of ``no_action`` that is followed by an action takes that action's symbol; the
    final run (nothing follows) stays ``no_action``.

    Why: BLOCKS labels come from IMUs, so a block's symbol starts only when the block moves and
    the arm's approach is labelled ``_``. A predictor trained on them says ``_`` to a robot at
    rest, and the closed loop never starts. With these targets it names the next action to run
    (what the queue needs), and ``_`` only once nothing is left to do (the robot stops: the queue
    never queues ``_``). Derived from the labels alone."""
    labels = np.asarray(labels)
    if labels.ndim != 1:
        raise ValueError(f"next_action_targets: labels must be 1-D, got shape {labels.shape}")
    out = labels.copy()
    nxt = no_action
    for t in range(len(out) - 1, -1, -1):       # backwards: carry the next action over `_` runs
        if out[t] == no_action:
            out[t] = nxt
        else:
            nxt = out[t]
    return out


class Windows:
    """All sliding windows over a list of episodes, kept as frame indices into one concatenated
    array (memory: N x L int32 instead of N x L x E floats).

    Window for frame t (t = 0 .. T-2) covers frames j = t-L+1 .. t, edge-padded at the start.
    Per position: input emb[j]; target labels[j + 1] (ignored on padding); decoder input BOS
    for j <= 0 (no prediction exists for frame 0), else labels[max(j - lag, 0)]. The lag
    (>= 1 frame, drawn per window) stands in for what the decoder reads at run time: its own
    predictions, which reach a new symbol a frame or more after the true switch. With lag 0 the
    decoder would learn to copy the current true label and never to switch on the images."""

    IGNORE = -100

    def __init__(self, episodes: list[Episode], window: int, stride: int = 1,
                 task_index: dict[str, int] | None = None):
        if not episodes:
            raise ValueError("no episodes to build windows from")
        self.window = window
        self.emb = torch.from_numpy(np.concatenate([e.emb for e in episodes]))
        self.labels = torch.from_numpy(np.concatenate([e.labels for e in episodes]))
        idx, start, task = [], [], []
        off = 0
        rel = np.arange(-window + 1, 1)
        for e in episodes:
            T = len(e.labels)
            ends = np.arange(0, T - 1, stride)
            idx.append(off + ends[:, None] + rel[None])
            start.append(np.full(len(ends), off))
            task.append(np.full(len(ends), task_index[e.task] if task_index else 0))
            off += T
        self.idx = torch.from_numpy(np.concatenate(idx).astype(np.int64))
        self.start = torch.from_numpy(np.concatenate(start).astype(np.int64))
        self.task = torch.from_numpy(np.concatenate(task).astype(np.int64))
        self.offsets = np.cumsum([0] + [len(e.labels) for e in episodes])   # episode k's frames
        self.own = None     # (N,) the model's own streamed predictions, see set_own

    def set_own(self, preds: list[np.ndarray], bos: int, episodes: list[int] | None = None
                ) -> None:
        """preds: the (T-1,) streamed predictions for frames 1..T-1 (streaming.predict_episodes)
        of the episodes numbered ``episodes`` (default: all), stored so that ``own[frame j]`` is
        what the decoder reads at j at run time: the prediction for frame j made at frame j-1
        (BOS at frame 0). Episodes never given keep -1: their windows read labels."""
        lengths = np.diff(self.offsets)
        episodes = range(len(lengths)) if episodes is None else episodes
        if len(preds) != len(episodes) or any(
                len(p) + 1 != lengths[i] for p, i in zip(preds, episodes)):
            raise ValueError("set_own: predictions do not match the episodes' lengths")
        if self.own is None:
            self.own = torch.full((len(self.labels),), -1, dtype=torch.long)
        for p, i in zip(preds, episodes):
            self.own[self.offsets[i]:self.offsets[i + 1]] = torch.from_numpy(
                np.concatenate([[bos], np.asarray(p)]).astype(np.int64))

    def __len__(self) -> int:
        return len(self.idx)

    def batch(self, rows: torch.Tensor, bos: int, sym_noise: float = 0.0, lags=(1, 3),
              n_symbols: int = 0, gen: torch.Generator | None = None, sym_span: float = 0.0,
              own: float = 0.0):
        """-> x (B, L, E), sym_in (B, L), target (B, L), task (B,).

        ``sym_span``: the fraction of windows whose decoder inputs end in a run of one wrong
        symbol (from a random position to the window's end). That is what the decoder reads at
        run time after it committed to a wrong action (e.g. the other of two valid first
        actions): with only single-frame noise it learns to copy its own history, and once
        wrong stays wrong while the images show another action.

        ``own``: the fraction of windows whose decoder inputs are the model's own predictions
        (``set_own``) instead of lagged labels; the corruptions above apply to the rest only."""
        idx, start = self.idx[rows], self.start[rows, None]
        valid = idx >= start
        frame = idx.clamp_min(start)
        x = self.emb[frame]
        target = torch.where(valid, self.labels[frame + 1], torch.full_like(idx, self.IGNORE))
        lag = torch.randint(lags[0], lags[1] + 1, (len(rows), 1), generator=gen)
        known = idx > start
        sym = torch.where(known, self.labels[(idx - lag).clamp_min(start)],
                          torch.full_like(idx, bos))
        if sym_noise > 0:
            # Corrupted inputs teach the decoder to recover from its own wrong predictions.
            flip = (torch.rand(sym.shape, generator=gen) < sym_noise) & known
            sym = torch.where(flip, torch.randint(0, n_symbols, sym.shape, generator=gen), sym)
        if sym_span > 0:
            B, L = sym.shape
            use = torch.rand(B, 1, generator=gen) < sym_span
            first = torch.randint(0, L, (B, 1), generator=gen)
            run = use & (torch.arange(L)[None] >= first) & known
            wrong = torch.randint(0, n_symbols, (B, 1), generator=gen).expand(B, L)
            sym = torch.where(run, wrong, sym)
        if own > 0:
            if self.own is None:
                raise ValueError("Windows.batch(own > 0) needs set_own first")
            mine = self.own[idx.clamp_min(start)]
            use = (torch.rand(len(rows), 1, generator=gen) < own) & known & (mine >= 0)
            sym = torch.where(use, mine, sym)
        return x, sym, target, self.task[rows]


def frame_accuracy(cnn, episodes: list[Episode]) -> float:
    """Per-frame accuracy of the CNN's classifier head, read off the cached embeddings (the head
    sits on the 16-d layer, so no second pass over the frames is needed)."""
    with torch.no_grad():
        right = sum(int((cnn.head(torch.from_numpy(e.emb)).argmax(1).numpy() == e.labels).sum())
                    for e in episodes)
    return right / max(1, sum(len(e.labels) for e in episodes))


def _json_clean(obj):
    """NaN -> null (strict JSON), numpy scalars -> Python, keys -> str."""
    if isinstance(obj, dict):
        return {str(k): _json_clean(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_json_clean(v) for v in obj]
    if isinstance(obj, (np.floating, float)):
        return None if np.isnan(obj) else float(obj)
    if isinstance(obj, np.integer):
        return int(obj)
    return obj


def save_json(path: Path, obj) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(path.suffix + ".tmp")
    tmp.write_text(json.dumps(_json_clean(obj), indent=2, sort_keys=True) + "\n")
    tmp.replace(path)

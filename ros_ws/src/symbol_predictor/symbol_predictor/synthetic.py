"""A small synthetic stand-in with the ``sil_common.dataset`` interface, for tests and smoke runs.

Labels follow each task's grammar (approach symbol, then action, `_` gaps, `#` at the end, the
order of A/B and of the blocks varying as in the real demonstrations); frames are 128x128 images
where a coloured square per symbol moves with progress through its segment, plus noise. It is a
test fixture: the real data come from ``sim_bridge.offline.datagen``.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from sil_common.contract import APPROACH_OF, BLOCK_PRECEDENCE, MANIP_TASKS, NO_ACTION, TERMINAL

SPLITS = ("train", "val", "test")


def plan_for(task: str, rng: np.random.Generator) -> list[str]:
    if task == "BLOCKS":
        left, order = ["B", "R", "Y", "G", "P"], []
        while left:
            ok = [b for b in left if all(p in order for p in BLOCK_PRECEDENCE[b])]
            order.append(ok[rng.integers(len(ok))])
            left.remove(order[-1])
        return order
    ab = list(rng.permutation(["A", "B"]))
    return {"C": ["C"], "ABC": ab + ["C"], "ABCD": ab + ["C", "D"],
            "ABCDEF": ["E"] + ab + ["C", "D", "F"]}[task]


def labels_for(task: str, rng: np.random.Generator, run=(3, 8)) -> str:
    n = lambda: int(rng.integers(run[0], run[1] + 1))  # noqa: E731
    out = NO_ACTION * n()
    for a in plan_for(task, rng):
        out += (NO_ACTION * n() if task == "BLOCKS" else APPROACH_OF[a] * n()) + a * n()
    return out + (NO_ACTION * n() if task == "BLOCKS" else TERMINAL * n())


def render(labels: str, rng: np.random.Generator, size: int = 128) -> np.ndarray:
    T = len(labels)
    img = np.full((T, size, size, 3), 90, np.uint8)
    codes = {s: i for i, s in enumerate(sorted(set("ABCDEFGHIJ_#BRYGP")))}
    starts = [0] + [i for i in range(1, T) if labels[i] != labels[i - 1]]
    for t, s in enumerate(labels):
        k = codes[s]
        seg0 = max(st for st in starts if st <= t)
        prog = min(1.0, (t - seg0) / 8)
        colour = np.array([(k * 67) % 256, (k * 131 + 40) % 256, (k * 29 + 90) % 256], np.uint8)
        y = 10 + (k % 4) * 28
        x = int(10 + (k // 4) * 30 + prog * 12)
        img[t, y:y + 24, x:x + 24] = colour
    noise = rng.integers(-12, 13, img.shape)
    return np.clip(img.astype(np.int16) + noise, 0, 255).astype(np.uint8)


def joint_path(labels: str, rng: np.random.Generator, n_joints: int = 9) -> np.ndarray:
    """(T, n_joints) positions: each symbol drives the arm along its own direction, so the
    joint velocity tells the symbol (as reaching for one object or another does)."""
    codes = {s: i for i, s in enumerate(sorted(set("ABCDEFGHIJ_#BRYGP")))}
    dirs = np.random.default_rng(7).normal(size=(len(codes), n_joints))
    vel = np.stack([dirs[codes[s]] for s in labels]) * 0.05
    return np.cumsum(vel + rng.normal(scale=0.005, size=vel.shape), axis=0)


@dataclass(frozen=True)
class SyntheticEpisode:
    episode_id: str
    task: str
    labels: str
    seed: int

    @property
    def length(self) -> int:
        return len(self.labels)

    def load_rgb(self) -> np.ndarray:
        return render(self.labels, np.random.default_rng(self.seed))

    def load_joint_positions(self) -> np.ndarray:
        return joint_path(self.labels, np.random.default_rng(self.seed + 1))


class SyntheticDataset:
    """``per_task`` episodes per task and split (test and val get half as many)."""

    def __init__(self, tasks=MANIP_TASKS + ("BLOCKS",), per_task: int = 8, seed: int = 0,
                 run=(3, 8)):
        rng = np.random.default_rng(seed)
        self.meta = {"seed": seed, "version": "synthetic", "root": f"synthetic-seed{seed}",
                     "code_commit": "synthetic"}
        self._eps = {sp: [] for sp in SPLITS}
        for sp in SPLITS:
            for task in tasks:
                for i in range(per_task if sp == "train" else max(1, per_task // 2)):
                    self._eps[sp].append(SyntheticEpisode(
                        f"{sp}/{task}-{i:03d}", task, labels_for(task, rng, run),
                        int(rng.integers(2 ** 31))))

    def episodes(self, split: str) -> list[SyntheticEpisode]:
        if split not in self._eps:
            raise ValueError(f"unknown split {split!r}; expected one of {SPLITS}")
        return list(self._eps[split])

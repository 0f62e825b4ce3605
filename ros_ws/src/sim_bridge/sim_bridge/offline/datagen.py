"""Parallel, resumable generation of the demonstration data sets (``make data``).

    python -m sim_bridge.offline.datagen --scale tiny|small|full --seed N --out DIR --jobs 2

Each episode has a fixed id (``<task>-<index>``) and split, and its seeds derive from the data
set seed, so a killed run resumed with the same arguments skips what is on disk and makes the
same data as an uninterrupted run. A demonstration that fails its goal is discarded, counted,
and retried with the next derived seed. Workers (multiprocessing spawn, one simulator each)
write their episodes themselves (atomically, sil_common.dataset); the parent only collects
small summaries. Workers end with the parent, however it ends: a killed run leaves no worker
behind and no half-written episode (a temp dir at most, removed by the next run). At the end
the stats table and figures are written (sim_bridge.offline.dataset_stats) and ONE JSON line
of headline figures is printed.
"""
from __future__ import annotations

import argparse
import ctypes
import json
import multiprocessing as mp
import os
import signal
import subprocess
import sys
import threading
import time
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Any, Callable, Mapping

import numpy as np
from tqdm import tqdm

from sil_common import contract, task_model
from sil_common.dataset import Dataset, EpisodeRecord, assign_splits

from ..imu import ImuConfig, label_agreement, label_from_states

GENERATOR_VERSION = "1"

#: Episodes per task. full matches the paper's Table 3 (791 manipulation, 287 blocks sequences).
SCALES = {
    "tiny": {"C": 3, "ABC": 3, "ABCD": 3, "ABCDEF": 3, "BLOCKS": 3},
    "small": {"C": 20, "ABC": 20, "ABCD": 20, "ABCDEF": 20, "BLOCKS": 30},
    "full": {"C": 200, "ABC": 200, "ABCD": 200, "ABCDEF": 200, "BLOCKS": 290},
}


@dataclass(frozen=True)
class GenConfig:
    scale: str = "tiny"
    seed: int = 0
    jobs: int = 2
    max_attempts: int = 8        # per episode; each failed demonstration is discarded
    tasks: tuple[str, ...] = contract.ALL_TASKS
    imu: ImuConfig = field(default_factory=ImuConfig)

    def __post_init__(self) -> None:
        if self.scale not in SCALES:
            raise ValueError(f"GenConfig.scale: {self.scale!r} is not one of {sorted(SCALES)}")
        if not isinstance(self.seed, int) or self.seed < 0:
            raise ValueError(f"GenConfig.seed: must be an int >= 0, got {self.seed!r}")
        if not isinstance(self.jobs, int) or self.jobs < 1:
            raise ValueError(f"GenConfig.jobs: must be an int >= 1, got {self.jobs!r}")
        if not isinstance(self.max_attempts, int) or self.max_attempts < 1:
            raise ValueError(f"GenConfig.max_attempts: must be an int >= 1, "
                             f"got {self.max_attempts!r}")
        object.__setattr__(self, "tasks", tuple(self.tasks))
        for t in self.tasks:
            contract.task_spec(t)
        if not self.tasks:
            raise ValueError("GenConfig.tasks: empty")

    def counts(self) -> dict[str, int]:
        return {t: SCALES[self.scale][t] for t in self.tasks}

    def identity(self) -> dict[str, Any]:
        """What makes two runs produce the same data (a resume must match it)."""
        return {"counts": self.counts(), "max_attempts": self.max_attempts,
                "imu": asdict(self.imu), "generator_version": GENERATOR_VERSION}


@dataclass(frozen=True)
class Backend:
    """What makes one episode. ``record_episode(scenario, plan, seed, config)`` returns an
    EpisodeRecord or None (failed demonstration); ``sample_scenario(task, rng)`` returns a
    scenario (an object with ``to_dict()``, or a dict); ``make_config()`` the demonstrator
    config. Module-level functions only: spawn workers import them by name."""

    record_episode: Callable
    sample_scenario: Callable
    make_config: Callable[[], Any] = type(None)
    describe: Callable[[], dict] = dict


def sim_description() -> dict:
    """The simulator's configuration (camera included), stored in meta.json."""
    from ..demonstrator import DemoConfig
    from ..world import WorldConfig
    return {"world": asdict(WorldConfig()), "demonstrator": asdict(DemoConfig())}


def sim_backend() -> Backend:
    """The PyBullet world and scripted demonstrator (sim_bridge.demonstrator)."""
    from .. import demonstrator, scenario
    return Backend(demonstrator.record_episode, scenario.sample_scenario,
                   demonstrator.DemoConfig, sim_description)


def episode_id(task: str, index: int) -> str:
    return f"{task}-{index:04d}"


def episode_seed(seed: int, task: str, index: int, attempt: int) -> int:
    """Seed of one attempt; independent streams per (data set seed, task, index, attempt)."""
    ss = np.random.SeedSequence([seed, contract.ALL_TASKS.index(task), index, attempt])
    return int(ss.generate_state(1, np.uint32)[0])


def plan_jobs(cfg: GenConfig) -> list[dict]:
    jobs = []
    for task, n in cfg.counts().items():
        split_seed = int(np.random.SeedSequence([cfg.seed, contract.ALL_TASKS.index(task)])
                         .generate_state(1, np.uint32)[0])
        splits = assign_splits(n, seed=split_seed)
        jobs += [{"task": task, "index": i, "split": splits[i], "id": episode_id(task, i)}
                 for i in range(n)]
    return jobs


# ----------------------------------------------------------------------------------------------
# Worker side
# ----------------------------------------------------------------------------------------------

_W: dict[str, Any] = {}


PR_SET_PDEATHSIG = 1     # linux/prctl.h


def _exit_on_term(signum, frame) -> None:
    # SystemExit unwinds the episode being made: Dataset.write removes its temp dir on the way.
    raise SystemExit(128 + signum)


def _end_with_parent(parent_pid: int, poll_s: float = 0.5) -> None:
    """SIGTERM this worker when ``parent_pid`` (the datagen process) is gone. Without it a
    SIGKILLed parent leaves its workers making and writing episodes until they next report back.
    Linux delivers the signal at the parent's death (prctl PR_SET_PDEATHSIG); elsewhere a thread
    watches the parent pid."""
    signal.signal(signal.SIGTERM, _exit_on_term)
    armed = False
    if sys.platform.startswith("linux"):
        try:
            armed = ctypes.CDLL(None, use_errno=True).prctl(PR_SET_PDEATHSIG, signal.SIGTERM) == 0
        except (OSError, AttributeError):
            armed = False
    if os.getppid() != parent_pid:          # it died before the signal was armed
        os._exit(1)
    if armed:
        return

    def watch() -> None:
        while os.getppid() == parent_pid:
            time.sleep(poll_s)
        os.kill(os.getpid(), signal.SIGTERM)

    threading.Thread(target=watch, name="parent-watch", daemon=True).start()


def _init_worker(backend: Backend, root: str, cfg: GenConfig,
                 parent_pid: int | None = None) -> None:
    if parent_pid is not None:
        _end_with_parent(parent_pid)
    _W.update(backend=backend, ds=Dataset(root), cfg=cfg, demo_config=backend.make_config())


def _as_dict(scenario) -> dict:
    return scenario.to_dict() if hasattr(scenario, "to_dict") else dict(scenario)


def with_imu_labels(record: EpisodeRecord, imu: ImuConfig, seed
                    ) -> tuple[EpisodeRecord, float | None]:
    """BLOCKS: add the IMU labels and their agreement with the demonstrator's own."""
    if record.block_states is None:
        return record, None
    labels = label_from_states(record.block_states, record.imu_hz, record.stamps, imu,
                               np.random.default_rng(seed), t0=record.block_t0)
    return replace(record, imu_labels=labels), label_agreement(labels, record.labels)


def make_episode(job: Mapping, backend: Backend, ds: Dataset, cfg: GenConfig,
                 demo_config: Any = None) -> dict:
    """Make one episode (retrying failed demonstrations) and write it; returns a summary."""
    task, index = job["task"], job["index"]
    t_start = time.perf_counter()
    errors: list[str] = []
    for attempt in range(cfg.max_attempts):
        seed = episode_seed(cfg.seed, task, index, attempt)
        # independent streams for the scene and plan, the demonstrator, and the IMU noise
        scene_rng, demo_ss, imu_ss = np.random.SeedSequence(seed).spawn(3)
        rng = np.random.default_rng(scene_rng)
        scenario = backend.sample_scenario(task, rng)
        sc = _as_dict(scenario)
        plan = task_model.plan(task, task_model.state_from_scenario(sc), rng)
        try:
            record = backend.record_episode(scenario, plan,
                                            int(demo_ss.generate_state(1, np.uint32)[0]),
                                            demo_config)
        except Exception as e:  # noqa: BLE001 - a crashing demonstration is a failed one
            errors.append(f"{job['id']} attempt {attempt}: {type(e).__name__}: {e}")
            record = None
        if record is None:
            continue
        if not isinstance(record, EpisodeRecord):
            raise TypeError(f"record_episode returned {type(record).__name__}, "
                            f"expected EpisodeRecord or None")
        record, agreement = with_imu_labels(record, cfg.imu, imu_ss)
        gen_s = time.perf_counter() - t_start
        ds.write(job["split"], job["id"], record,
                 extra={"episode_seed": seed, "attempt": attempt, "discarded": attempt,
                        "gen_s": gen_s, "generator_version": GENERATOR_VERSION,
                        "imu_agreement": agreement})
        return {"id": job["id"], "task": task, "frames": record.length, "discarded": attempt,
                "agreement": agreement, "gen_s": gen_s, "errors": errors, "ok": True}
    return {"id": job["id"], "task": task, "frames": 0, "discarded": cfg.max_attempts,
            "agreement": None, "gen_s": time.perf_counter() - t_start, "errors": errors,
            "ok": False}


def _work(job: dict) -> dict:
    return make_episode(job, _W["backend"], _W["ds"], _W["cfg"], _W["demo_config"])


# ----------------------------------------------------------------------------------------------
# Driver
# ----------------------------------------------------------------------------------------------


def _git_commit() -> str | None:
    try:
        return subprocess.run(["git", "rev-parse", "HEAD"], capture_output=True, text=True,
                              cwd=Path(__file__).parent, timeout=10).stdout.strip() or None
    except (OSError, subprocess.SubprocessError):
        return None


def generate(out: str | Path, cfg: GenConfig, backend: Backend | None = None,
             figures: bool = True, progress: bool = True) -> dict:
    """Generate (or resume) the data set at ``out``; returns the headline figures."""
    backend = backend or sim_backend()
    ds = Dataset.create(out, {"seed": cfg.seed, "scale": cfg.scale, "config": cfg.identity(),
                              "code_commit": _git_commit(), "backend": backend.describe()})
    ds.clean_temp()
    jobs = plan_jobs(cfg)
    todo = [j for j in jobs if not ds.has(j["split"], j["id"])]
    results: list[dict] = []
    t0 = time.perf_counter()
    bar = tqdm(total=len(jobs), initial=len(jobs) - len(todo), desc=f"datagen {cfg.scale}",
               unit="ep", disable=not progress, file=sys.stderr)
    frames_new = 0

    def collect(r: dict) -> None:
        nonlocal frames_new
        results.append(r)
        frames_new += r["frames"]
        for e in r["errors"]:
            tqdm.write(f"demonstration error: {e}", file=sys.stderr)
        n_err = sum(len(x["errors"]) for x in results)
        n_try = sum(x["discarded"] + x["ok"] for x in results)
        if n_err >= 10 and n_err > 0.2 * n_try:
            # exceptions (not failed goals) on this scale mean a broken demonstrator, not bad luck
            raise RuntimeError(f"{n_err} of {n_try} demonstrations raised; stopping. First: "
                               f"{next(e for x in results for e in x['errors'])}")
        if not r["ok"]:
            tqdm.write(f"{r['id']}: all {cfg.max_attempts} attempts failed; left out",
                       file=sys.stderr)
        bar.update(1)
        bar.set_postfix(frames_s=f"{frames_new / max(time.perf_counter() - t0, 1e-9):.1f}",
                        discarded=sum(x["discarded"] for x in results))

    if cfg.jobs == 1 or len(todo) <= 1:
        _init_worker(backend, str(ds.root), cfg)
        for j in todo:
            collect(_work(j))
    else:
        ctx = mp.get_context("spawn")
        with ctx.Pool(cfg.jobs, _init_worker, (backend, str(ds.root), cfg, os.getpid())) as pool:
            for r in pool.imap_unordered(_work, todo):
                collect(r)
    bar.close()
    wall = time.perf_counter() - t0

    from .dataset_stats import compute_stats, write_figures, write_stats
    stats = compute_stats(ds)
    write_stats(ds, stats)
    if figures:
        write_figures(ds)
    left_out = [r["id"] for r in results if not r["ok"]]
    headline = {
        "sequences": stats["total"]["sequences"], "frames": stats["total"]["frames"],
        "discarded": stats["total"]["discarded"] + sum(r["discarded"] for r in results
                                                       if not r["ok"]),
        "left_out": len(left_out),
        "frames_per_s": round(frames_new / wall, 2) if frames_new else None,
        "new_frames": frames_new, "wall_s": round(wall, 1),
        "blocks_label_agreement": stats["total"]["blocks_label_agreement"],
        "errors": sum(len(r["errors"]) for r in results),
        "out": str(ds.root),
    }
    ds.update_meta(last_run=headline)
    return headline


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--scale", default="tiny", choices=sorted(SCALES))
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", required=True, help="data set root (created or resumed)")
    ap.add_argument("--jobs", type=int, default=2)
    ap.add_argument("--tasks", default=",".join(contract.ALL_TASKS),
                    help="comma-separated subset of " + ",".join(contract.ALL_TASKS))
    ap.add_argument("--no-figures", action="store_true")
    args = ap.parse_args(argv)
    try:
        cfg = GenConfig(scale=args.scale, seed=args.seed, jobs=args.jobs,
                        tasks=tuple(t for t in args.tasks.split(",") if t))
        headline = generate(args.out, cfg, figures=not args.no_figures)
    except (ValueError, RuntimeError) as e:
        print(f"datagen: {e}", file=sys.stderr)
        return 2
    stats_md = Path(args.out) / "stats.md"
    if stats_md.is_file():
        print(stats_md.read_text())
    print(json.dumps(headline))
    return 0


if __name__ == "__main__":
    sys.exit(main())

"""Benchmark of the scripted demonstrator: success rate per task and generation throughput.

    python -m sim_bridge.offline.bench_data --episodes 10 --jobs 2 [--tasks C ABC ...] [--seed 0]

Prints a per-task table and ends with ONE JSON line of headline figures. Throughput counts
everything an episode costs (physics, IK, rendering RGB-D at the default resolution, recording),
in wall time and in CPU time (the latter is what counts on cores shared with other work).
"""
from __future__ import annotations

import argparse
import json
import multiprocessing as mp
import time
from collections import Counter

import numpy as np
from tqdm import tqdm

from sil_common import contract, task_model


def _one(job: tuple[str, int]) -> dict:
    from .. import demonstrator
    from ..scenario import sample_scenario
    task, seed = job
    rng = np.random.default_rng(seed)
    sc = sample_scenario(task, rng)
    plan = task_model.plan(task, task_model.state_from_scenario(sc.to_dict()), rng)
    t0, c0 = time.perf_counter(), time.process_time()
    rec = demonstrator.record_episode(sc, plan, seed)
    wall, cpu = time.perf_counter() - t0, time.process_time() - c0
    d = next(iter(demonstrator._CACHE.values()))
    return {"task": task, "ok": rec is not None, "frames": rec.length if rec else len(d.rec),
            "wall_s": wall, "cpu_s": cpu, "error": None if rec else d.last_error,
            "plan": "".join(plan)}


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--episodes", type=int, default=10, help="episodes per task")
    ap.add_argument("--tasks", nargs="+", default=list(contract.ALL_TASKS))
    ap.add_argument("--jobs", type=int, default=2)
    ap.add_argument("--seed", type=int, default=0)
    a = ap.parse_args(argv)
    if a.episodes < 1 or a.jobs < 1:
        ap.error("--episodes and --jobs must be >= 1")
    for t in a.tasks:
        contract.task_spec(t)
    jobs = [(t, a.seed * 100_000 + i * 7919 + k) for k, t in enumerate(a.tasks)
            for i in range(a.episodes)]
    t0 = time.perf_counter()
    results = []
    with mp.get_context("spawn").Pool(a.jobs) as pool:
        for r in tqdm(pool.imap_unordered(_one, jobs), total=len(jobs), desc="episodes"):
            results.append(r)
    wall = time.perf_counter() - t0
    per_task = {}
    print(f"{'task':8s} {'success':>9s} {'frames':>8s} {'len range':>11s} {'fps/proc':>9s} "
          f"{'fps/cpu':>8s}")
    for t in a.tasks:
        rs = [r for r in results if r["task"] == t]
        ok = [r for r in rs if r["ok"]]
        lens = [r["frames"] for r in ok] or [0]
        fps = sum(r["frames"] for r in rs) / max(1e-9, sum(r["wall_s"] for r in rs))
        fps_cpu = sum(r["frames"] for r in rs) / max(1e-9, sum(r["cpu_s"] for r in rs))
        per_task[t] = {"success": len(ok) / len(rs), "n": len(rs), "min_len": min(lens),
                       "max_len": max(lens), "fps_per_process": round(fps, 1),
                       "fps_per_cpu_s": round(fps_cpu, 1)}
        print(f"{t:8s} {len(ok):4d}/{len(rs):<4d} {sum(lens):8d} {min(lens):5d}-{max(lens):<5d} "
              f"{fps:9.1f} {fps_cpu:8.1f}")
        for err, n in Counter(r["error"] for r in rs if not r["ok"]).most_common(3):
            print(f"           {n} x {err}")
    frames = sum(r["frames"] for r in results)
    head = {"episodes": len(results),
            "success_min": min(v["success"] for v in per_task.values()),
            "success": {t: v["success"] for t, v in per_task.items()},
            "frames": frames, "frames_per_s": round(frames / wall, 1),
            "frames_per_s_per_process": round(frames / sum(r["wall_s"] for r in results), 1),
            # CPU time does not depend on what else shares the cores: frames per CPU second
            # times the core count is the throughput the machine gives when it is ours alone.
            "frames_per_cpu_s": round(frames / sum(r["cpu_s"] for r in results), 1),
            "jobs": a.jobs}
    print(json.dumps(head))
    return head


if __name__ == "__main__":
    main()

#!/usr/bin/env python3
"""One task performed by the SCRIPTED DEMONSTRATOR in the PyBullet world.

The demonstrator is the stand-in for the paper's tele-operator that records the data sets; it
runs a planner-sampled action order from simulator ground truth. (`make run` is the learned
closed loop, scripts/run_episode.py.) Saves runs/<id>/demo.mp4, a PNG strip of frames with their
labels and a label bar, prints a summary and ends with ONE JSON line.

    python scripts/demo.py --task ABCDEF --seed 0 [--scenario file.yaml] [--out runs]
"""
from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import imageio.v2 as imageio  # noqa: E402
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from sil_common import contract, task_model  # noqa: E402
from sim_bridge import demonstrator, scenario  # noqa: E402


def label_strip(rec, path: Path, n: int = 10) -> None:
    table = contract.symbol_table_for(rec.task)
    idx = np.linspace(0, rec.length - 1, n).astype(int)
    fig = plt.figure(figsize=(2 * n, 2.9))
    for k, i in enumerate(idx):
        ax = fig.add_axes((k / n, 0.22, 1 / n - 0.004, 0.7))
        ax.imshow(rec.rgb[i])
        ax.set_title(f"t={rec.stamps[i]:.1f}s  '{rec.labels[i]}'", fontsize=9)
        ax.axis("off")
    bar = fig.add_axes((0.0, 0.04, 1.0, 0.12))
    codes = np.array(table.encode(rec.labels))[None]
    bar.imshow(codes, aspect="auto", cmap="tab20", vmin=0, vmax=19, interpolation="nearest")
    for s in sorted(set(rec.labels)):
        first = rec.labels.index(s)
        bar.text(first, 0, s, fontsize=9, va="center")
    bar.set_yticks([])
    bar.set_xlabel("frame (10 Hz)")
    fig.savefig(path, dpi=80)
    plt.close(fig)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--task", default="ABCDEF", choices=contract.ALL_TASKS)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--scenario", help="scenario YAML/JSON (default: sampled from the seed)")
    ap.add_argument("--out", default="runs")
    ap.add_argument("--attempts", type=int, default=3, help="seeds to try if one fails")
    a = ap.parse_args(argv)
    print("make run: SCRIPTED DEMONSTRATOR (sim_bridge.demonstrator), not the learned closed "
          "loop; it shows the world, the task and the labels the models learn from.")
    try:
        sc = scenario.load(a.scenario) if a.scenario else None
    except ValueError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    if sc is not None and sc.task != a.task:
        print(f"note: the scenario's task {sc.task} overrides --task {a.task}")
    t0 = time.perf_counter()
    rec, tried = None, 0
    for attempt in range(a.attempts):
        seed = a.seed + attempt
        rng = np.random.default_rng(seed)
        s = sc or scenario.sample_scenario(a.task, rng)
        plan = task_model.plan(s.task, task_model.state_from_scenario(s.to_dict()), rng)
        tried += 1
        print(f"attempt {attempt}: task {s.task}, door {s.door}, plan {''.join(plan)}, objects "
              + ", ".join(f"{n}@{pl.region}" for n, pl in s.objects.items()))
        rec = demonstrator.record_episode(s, plan, seed)
        if rec is not None:
            break
        d = next(iter(demonstrator._CACHE.values()))
        print(f"  demonstration failed ({d.last_error}); discarded")
    wall = time.perf_counter() - t0
    if rec is None:
        print(json.dumps({"ok": False, "task": a.task, "attempts": tried}))
        return 1
    out = Path(a.out) / f"demo-{rec.task}-seed{a.seed}-{time.strftime('%Y%m%d-%H%M%S')}"
    out.mkdir(parents=True, exist_ok=True)
    imageio.mimsave(out / "demo.mp4", list(rec.rgb), fps=int(contract.CAMERA_HZ))
    label_strip(rec, out / "strip.png")
    compact = "".join(c for i, c in enumerate(rec.labels) if i == 0 or rec.labels[i - 1] != c)
    print(f"success: goal '{contract.task_spec(rec.task).goal}' reached; {rec.length} frames "
          f"({rec.length / contract.CAMERA_HZ:.1f} s sim) in {wall:.1f} s wall")
    print(f"labels (compact): {compact}")
    print(f"saved {out}/demo.mp4 and {out}/strip.png")
    print(json.dumps({"ok": True, "mode": "scripted_demonstrator", "task": rec.task,
                      "plan": "".join(rec.plan), "frames": rec.length, "compact": compact,
                      "attempts": tried, "frames_per_s": round(rec.length / wall, 1),
                      "out": str(out)}))
    return 0


if __name__ == "__main__":
    sys.exit(main())

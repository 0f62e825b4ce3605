"""Scores the automatic labeller against the scripted demonstrator's own labels on a data set.

The labeller gets what a recording gives it: joint positions (so the tool point by forward
kinematics and the gripper width) and object poses that perception estimates from each frame's
colour and depth image with the data set's K and T_base_camera. The data set's ground-truth object
poses are never used. Perception is the slow part (~10 ms a frame), so its poses can be cached per
episode (``--cache DIR``); a cache entry is keyed by the episode's rgb checksum.

    python -m recordings.offline.score_labeller --data DIR [--tasks C,BLOCKS] [--cache DIR]

Prints per task and overall: per-frame agreement and the share of episodes whose compact symbol
sequence (runs collapsed) is identical, then one JSON line.
"""
from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np
from tqdm import tqdm

from sil_common import contract
from sil_common.dataset import Dataset

from .. import autolabel


def objects_for(task: str) -> tuple[str, ...]:
    return contract.BLOCK_OBJECTS if task == "BLOCKS" else contract.MANIP_OBJECTS


def perceive(rgb, depth, K, T_base_camera, objects, detector=None) -> dict[str, np.ndarray]:
    """Per-frame perceived poses ``name -> (T, 7)`` (pos + quat xyzw, NaN when not visible)."""
    from perception.detector import Detector, PerceptionConfig
    det = detector or Detector(PerceptionConfig(objects=tuple(objects)))
    out = {n: np.full((len(rgb), 7), np.nan, np.float32) for n in objects}
    for i in range(len(rgb)):
        est = det.detect(rgb[i], np.asarray(depth[i], np.float32), K, T_base_camera)
        for n in objects:
            e = est[n]
            if e.visible:
                out[n][i] = np.concatenate([e.pos, e.quat])
    return out


def episode_poses(ref, cache: Path | None) -> dict[str, np.ndarray]:
    objects = objects_for(ref.task)
    key = ref.info["files"]["rgb.npz"]["sha256"][:16]
    path = cache / f"{ref.id}-{key}.npz" if cache is not None else None
    if path is not None and path.exists():
        with np.load(path, allow_pickle=False) as z:
            return {n: z[n] for n in objects}
    states = ref.load_states()
    poses = perceive(ref.load_rgb(), ref.load_depth(), states["K"], states["T_base_camera"],
                     objects)
    if path is not None:
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = path.with_name(f".{path.name}.tmp.npz")
        np.savez_compressed(tmp, **poses)
        tmp.replace(path)
    return poses


def compact(symbols) -> str:
    out = []
    for s in symbols:
        if not out or out[-1] != s:
            out.append(s)
    return "".join(out)


def score_episode(ref, cache: Path | None) -> dict:
    states = ref.load_states()
    poses = episode_poses(ref, cache)
    truth = list(ref.demo_labels)
    got = autolabel.label_episode(ref.task, np.asarray(states["stamps"], float),
                                  np.asarray(states["joint_positions"], float),
                                  autolabel.gripper_width(states["joint_positions"]), poses)
    agree = sum(a == b for a, b in zip(got, truth))
    return {"id": ref.id, "task": ref.task, "frames": len(truth), "agree": agree,
            "structure": compact(got) == compact(truth),
            "truth": compact(truth), "got": compact(got)}


def summarise(rows: list[dict]) -> dict:
    out = {}
    for task in list(contract.ALL_TASKS) + ["overall"]:
        rs = rows if task == "overall" else [r for r in rows if r["task"] == task]
        if not rs:
            continue
        out[task] = {"episodes": len(rs),
                     "frame_agreement": round(sum(r["agree"] for r in rs)
                                              / sum(r["frames"] for r in rs), 4),
                     "structure_match": round(sum(r["structure"] for r in rs) / len(rs), 4)}
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", required=True, help="data set root (sil-demonstrations)")
    ap.add_argument("--tasks", default=",".join(contract.ALL_TASKS))
    ap.add_argument("--split", default=None, help="one split (default: all)")
    ap.add_argument("--cache", default=None, help="directory for perceived poses per episode")
    ap.add_argument("--show", action="store_true", help="print each mismatching episode")
    ap.add_argument("--out", default=None, help="also write the JSON line's result to this file")
    args = ap.parse_args(argv)
    tasks = [t for t in args.tasks.split(",") if t]
    for t in tasks:
        contract.task_spec(t)
    ds = Dataset(args.data)
    refs = [r for r in ds.episodes(args.split) if r.task in tasks]
    cache = Path(args.cache) if args.cache else None
    t0 = time.perf_counter()
    rows = [score_episode(r, cache) for r in tqdm(refs, desc="episodes", file=sys.stderr)]
    if args.show:
        for r in rows:
            if not r["structure"] or r["agree"] < r["frames"]:
                print(f"{r['id']}: {r['agree']}/{r['frames']}  truth {r['truth']}  "
                      f"got {r['got']}")
    summary = summarise(rows)
    for task, s in summary.items():
        print(f"{task:>8}: {s['episodes']:4d} episodes  frames {100 * s['frame_agreement']:6.2f} %"
              f"  structure {100 * s['structure_match']:6.2f} %")
    result = {"data": str(args.data), "per_task": summary,
              "wall_s": round(time.perf_counter() - t0, 1)}
    if args.out:
        out = Path(args.out)
        out.parent.mkdir(parents=True, exist_ok=True)
        out.write_text(json.dumps(result, indent=1) + "\n")
    print(json.dumps(result))
    return 0


if __name__ == "__main__":
    sys.exit(main())

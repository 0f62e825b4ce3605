"""Perception benchmark: random scenes, random arm postures, detector vs ground truth.

    python -m perception.offline.bench_perception [--scenes 150] [--seed 0] [--depth-noise 0.0]

Per object it reports the detection rate when truly visible, the false-visible rate when truly
hidden (e.g. behind the closed door), the same for partly occluded views, position error
(median, p90, max) and, where defined, yaw error; and the detector's compute time per frame.
Ground truth (segmentation, object poses) is used here only, to score. Writes a PNG of error
distributions and sample detections; the last line printed is one JSON object of headlines.

Visibility truth: an object's truly visible pixels (segmentation) are compared with the pixels
it shows with the arm moved out of view. "visible": at least 70 % of them and at least the
detector's minimum pixel count; "hidden": none; anything else is "partial" (the detector may
rightly call it either way; reported, not scored).
"""
from __future__ import annotations

import argparse
import json
import math
import time
from pathlib import Path

import numpy as np
from tqdm import tqdm

from sil_common import contract

from ..detector import ALL_OBJECTS, Detector, PerceptionConfig
from ..geometry import symmetry_period

TASKS = contract.MANIP_TASKS + ("BLOCKS",)
VISIBLE_FRACTION = 0.7


def _yaw(q) -> float:
    return 2.0 * math.atan2(q[2], q[3])


def _yaw_err_deg(est_q, true_q, period: float) -> float:
    d = (_yaw(est_q) - _yaw(true_q) + period / 2) % period - period / 2
    return abs(math.degrees(d))


def _unoccluded_counts(world, calibration) -> dict[str, int]:
    """Truth pixel counts with the arm folded out of view (joint states restored after), from
    a fresh render (the handle's truth mask is geometric, so it needs that render's depth)."""
    import pybullet as p

    from sim_bridge import assets

    from .truth import object_masks
    joints = list(world._arm)
    saved = [p.getJointState(world.robot, j, physicsClientId=world.cid)[:2] for j in joints]
    for j, q in zip(joints, assets.HOME_Q):
        p.resetJointState(world.robot, j, q, 0.0, physicsClientId=world.cid)
    counts = {n: int(m.sum()) for n, m in object_masks(world, world.render(),
                                                           calibration).items()}
    for j, (q, dq) in zip(joints, saved):
        p.resetJointState(world.robot, j, q, dq, physicsClientId=world.cid)
    return counts


def run(scenes: int, seed: int, depth_noise: float, arm_prob: float, png: Path | None):
    from sim_bridge.world import World

    from .truth import object_masks, random_arm_posture, sample_scene

    # The detector is told the sensor's noise level, as one would configure it for a real one.
    det = Detector(PerceptionConfig(depth_noise=depth_noise))
    cal, cfg = det.config.calibration, det.config
    rng = np.random.default_rng(seed)
    rows, ms, samples = [], [], []
    with World() as w:
        for i in tqdm(range(scenes), desc="perception scenes"):
            task = TASKS[i % len(TASKS)]
            w.reset(sample_scene(task, rng))
            if rng.random() < arm_prob:
                random_arm_posture(w, rng)
            else:
                w.step(24)
            f = w.render()
            depth = f.depth
            if depth_noise > 0:
                # Real RGB-D noise grows with the square of the range.
                depth = (depth + rng.normal(0, 1, depth.shape) * depth_noise * depth ** 2
                         ).astype(np.float32)
            # CPU time of this thread: on shared cores wall time measures the neighbours.
            t0, w0 = time.thread_time(), time.perf_counter()
            est = det.detect(f.rgb, depth, f.K, f.T_base_camera, f.stamp)
            ms.append(((time.thread_time() - t0) * 1e3, (time.perf_counter() - w0) * 1e3))
            seen = {n: int(m.sum()) for n, m in object_masks(w, f, cal).items()}
            free = _unoccluded_counts(w, cal)
            for n in ALL_OBJECTS:
                e = est[n]
                if n not in seen:          # not in this scene: must not be reported either
                    rows.append(dict(obj=n, cls="absent", visible=e.visible))
                    continue
                px, full = seen[n], max(free[n], seen[n])
                cls = ("hidden" if px == 0 else "visible"
                       if px >= cfg.min_pixels and px >= VISIBLE_FRACTION * full else "partial")
                pos, quat = w.object_pose(n)
                row = dict(obj=n, cls=cls, visible=e.visible, task=task)
                if e.visible:
                    row["err_cm"] = float(np.linalg.norm(e.pos - pos) * 100)
                    if n.startswith("block_"):
                        row["yaw_deg"] = _yaw_err_deg(e.quat, quat,
                                                      symmetry_period(cfg.block_cells[n]))
                    elif n == "cup":
                        row["yaw_deg"] = _yaw_err_deg(e.quat, quat, math.pi / 2)
                rows.append(row)
            if len(samples) < 4 and (i % len(TASKS) in (0, 3, 4) or i < 2):
                samples.append((f.rgb.copy(), f.K, f.T_base_camera, est, task))
    return rows, ms, samples


def _num(v):
    """JSON-safe: NaN (no sample of that kind) becomes null."""
    return None if isinstance(v, float) and not math.isfinite(v) else round(v, 4)


def run_demos(n: int, seed: int, det: Detector) -> tuple[list, list, int]:
    """The detector on every frame of scripted demonstrations (arm moving, objects grasped and
    carried, the door sliding; float16 depth as recorded). No segmentation there, so scored:
    the error of every visible report, and false visible where the object is certainly hidden
    (inside the cabinet with the door shut). Returns (rows, per-frame ms, failed demos)."""
    from sil_common import task_model
    from sim_bridge import assets
    from sim_bridge.demonstrator import record_episode

    from .truth import sample_scene
    rng = np.random.default_rng(seed + 7919)
    rows, ms, failed = [], [], 0
    closed_handle_y = assets.DOOR_Y_CLOSED + assets.HANDLE_DY
    for k in tqdm(range(n), desc="demonstrations"):
        task = contract.MANIP_TASKS[k % len(contract.MANIP_TASKS)]
        sc = sample_scene(task, rng)
        plan = task_model.plan(task, task_model.state_from_scenario(sc.to_dict()), rng)
        rec = record_episode(sc, plan, int(rng.integers(1 << 30)))
        if rec is None or rec.depth is None:
            failed += 1
            continue
        for i in range(len(rec.labels)):
            t0 = time.thread_time()
            est = det.detect(rec.rgb[i], rec.depth[i].astype(np.float32), rec.K,
                             rec.T_base_camera, float(rec.stamps[i]))
            ms.append(((time.thread_time() - t0) * 1e3, float("nan")))
            shut = abs(rec.object_poses["handle"][i][1] - closed_handle_y) < 0.01
            for name in contract.MANIP_OBJECTS:
                pose = rec.object_poses[name][i]
                e = est[name]
                inside = name != "handle" and pose[0] > assets.CAB_FRONT
                row = dict(obj=name, label=rec.labels[i], task=task, visible=e.visible,
                           cls="hidden" if inside and shut else "any", demo=k, frame=i)
                if e.visible:
                    row["err_cm"] = float(np.linalg.norm(e.pos - pose[:3]) * 100)
                rows.append(row)
    return rows, ms, failed


def plot_demos(rows, png: Path) -> None:
    """Per demonstration: the symbol bar and, per object, a strip over the frames: visible
    within 1 cm (green), visible but off by more (red), not visible (grey)."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.colors import ListedColormap

    demos = sorted({x["demo"] for x in rows})
    if not demos:
        return
    fig, axes = plt.subplots(len(demos), 1, figsize=(14, 1.6 * len(demos) + 0.6), squeeze=False)
    cmap = ListedColormap(["0.8", "tab:green", "tab:red"])
    for ax, k in zip(axes[:, 0], demos):
        r = [x for x in rows if x["demo"] == k]
        n = max(x["frame"] for x in r) + 1
        grid = np.zeros((len(contract.MANIP_OBJECTS), n))
        labels = [""] * n
        for x in r:
            grid[contract.MANIP_OBJECTS.index(x["obj"]), x["frame"]] = (
                0 if not x["visible"] else 1 if x["err_cm"] <= 1.0 else 2)
            labels[x["frame"]] = x["label"]
        ax.imshow(grid, aspect="auto", cmap=cmap, vmin=0, vmax=2, interpolation="nearest")
        ax.set_yticks(range(len(contract.MANIP_OBJECTS)), contract.MANIP_OBJECTS)
        start = 0
        for i in range(1, n + 1):       # symbol runs as text above the strips
            if i == n or labels[i] != labels[start]:
                ax.text((start + i) / 2, -0.7, labels[start], ha="center", fontsize=7)
                ax.axvline(start - 0.5, color="k", lw=0.3)
                start = i
        ax.set_ylim(len(contract.MANIP_OBJECTS) - 0.5, -1.0)
        ax.set_title(f"demonstration {k}: task {r[0]['task']}", fontsize=9, loc="left")
    axes[-1, 0].set_xlabel("frame (10 Hz); green: visible within 1 cm, red: visible > 1 cm "
                           "off, grey: not visible")
    fig.tight_layout()
    png.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(png, dpi=110)
    plt.close(fig)


def summarise_demos(rows) -> dict:
    out = {}
    for n in contract.MANIP_OBJECTS:
        r = [x for x in rows if x["obj"] == n]
        err = [x["err_cm"] for x in r if x["visible"]]
        hid = [x for x in r if x["cls"] == "hidden"]
        out[n] = dict(frames=len(r), reported_visible=len(err) / max(1, len(r)),
                      err_cm_median=_pct(err, 50), err_cm_p90=_pct(err, 90),
                      err_cm_p99=_pct(err, 99), within_1cm=(float(np.mean(np.array(err) <= 1))
                                                            if err else float("nan")),
                      n_hidden=len(hid), false_visible=(sum(x["visible"] for x in hid) / len(hid)
                                                        if hid else float("nan")))
    return out


def _pct(a, q):
    return float(np.percentile(a, q)) if len(a) else float("nan")


def summarise(rows, ms) -> tuple[dict, dict]:
    per = {}
    for n in ALL_OBJECTS:
        r = [x for x in rows if x["obj"] == n]
        vis = [x for x in r if x["cls"] == "visible"]
        hid = [x for x in r if x["cls"] in ("hidden", "absent")]
        par = [x for x in r if x["cls"] == "partial"]
        err = [x["err_cm"] for x in vis if x["visible"]]
        perr = [x["err_cm"] for x in par if x["visible"]]
        yaw = [x["yaw_deg"] for x in vis if x["visible"] and "yaw_deg" in x]
        per[n] = dict(
            n_visible=len(vis), detection_rate=(sum(x["visible"] for x in vis) / len(vis)
                                                if vis else float("nan")),
            n_hidden=len(hid), false_visible=(sum(x["visible"] for x in hid) / len(hid)
                                              if hid else float("nan")),
            n_partial=len(par), partial_detected=(sum(x["visible"] for x in par) / len(par)
                                                  if par else float("nan")),
            pos_err_cm_median=_pct(err, 50), pos_err_cm_p90=_pct(err, 90),
            pos_err_cm_max=max(err) if err else float("nan"),
            partial_err_cm_p90=_pct(perr, 90),
            yaw_err_deg_p90=_pct(yaw, 90))
    all_err = [x["err_cm"] for x in rows if x["cls"] == "visible" and x["visible"]]
    vis = [x for x in rows if x["cls"] == "visible"]
    hid = [x for x in rows if x["cls"] in ("hidden", "absent")]
    overall = dict(
        pos_err_cm_median=_pct(all_err, 50), pos_err_cm_p90=_pct(all_err, 90),
        pos_err_cm_max=max(all_err) if all_err else float("nan"),
        within_1cm=(float(np.mean(np.array(all_err) <= 1.0)) if all_err else float("nan")),
        detection_rate=sum(x["visible"] for x in vis) / max(1, len(vis)),
        false_visible=sum(x["visible"] for x in hid) / max(1, len(hid)),
        ms_per_frame=_pct([m[0] for m in ms], 50), ms_per_frame_p90=_pct([m[0] for m in ms], 90),
        wall_ms_per_frame=_pct([m[1] for m in ms], 50))
    return per, overall


def plot(rows, samples, png: Path) -> None:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig = plt.figure(figsize=(14, 7.5))
    ax = fig.add_subplot(2, 1, 1)
    data = [[x["err_cm"] for x in rows if x["obj"] == n and x["cls"] == "visible"
             and x["visible"]] for n in ALL_OBJECTS]
    ax.boxplot([d if d else [np.nan] for d in data], whis=(0, 100))
    ax.set_xticks(range(1, len(ALL_OBJECTS) + 1), ALL_OBJECTS)
    ax.axhline(1.0, color="r", ls="--", lw=1, label="1 cm target")
    ax.set_ylabel("position error (cm), truly visible")
    ax.set_yscale("symlog", linthresh=0.1)
    ax.legend(loc="upper right")
    for k, (rgb, K, T, est, task) in enumerate(samples[:4]):
        a = fig.add_subplot(2, 4, 5 + k)
        a.imshow(rgb)
        Tc = np.linalg.inv(T)
        for n, e in est.items():
            if not e.visible:
                continue
            pc = Tc[:3, :3] @ e.pos + Tc[:3, 3]
            u, v = K[0, 0] * pc[0] / pc[2] + K[0, 2], K[1, 1] * pc[1] / pc[2] + K[1, 2]
            a.plot(u, v, "+", color="w", ms=10, mew=1.5)
            a.text(u + 2, v - 2, n.replace("block_", ""), color="w", fontsize=7)
        unseen = [n for n, e in est.items() if not e.visible and
                  (task == "BLOCKS") == n.startswith("block_")]
        a.set_title(f"{task}; not visible: {', '.join(unseen) or '-'}", fontsize=8)
        a.axis("off")
    fig.suptitle("perception: error per object (top), sample detections (+ = estimate)")
    fig.tight_layout()
    png.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(png, dpi=110)
    plt.close(fig)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--scenes", type=int, default=150)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--depth-noise", type=float, default=0.0,
                    help="depth noise sd at 1 m (m), growing with range squared")
    ap.add_argument("--arm-prob", type=float, default=0.6,
                    help="fraction of scenes with the arm in a random working posture")
    ap.add_argument("--demos", type=int, default=4,
                    help="scripted demonstrations (one per manipulation task in turn) to run "
                         "the detector on every frame of")
    ap.add_argument("--png", default="results/perception/bench_perception.png",
                    help="figure path; the demonstrations' figure and the JSON line go beside it")
    a = ap.parse_args(argv)
    if a.scenes < 1 or a.demos < 0 or not 0 <= a.arm_prob <= 1 or not 0 <= a.depth_noise < 0.05:
        ap.error("need --scenes >= 1, --demos >= 0, --arm-prob in [0, 1], "
                 "--depth-noise in [0, 0.05)")
    rows, ms, samples = run(a.scenes, a.seed, a.depth_noise, a.arm_prob, Path(a.png))
    per, overall = summarise(rows, ms)
    print(f"{'object':13s} {'vis':>4s} {'det%':>6s} {'hid':>4s} {'falseV%':>7s} {'part':>4s} "
          f"{'partDet%':>8s} {'med cm':>7s} {'p90 cm':>7s} {'max cm':>7s} {'yaw p90':>7s}")
    for n, s in per.items():
        print(f"{n:13s} {s['n_visible']:4d} {100 * s['detection_rate']:6.1f} {s['n_hidden']:4d} "
              f"{100 * s['false_visible']:7.1f} {s['n_partial']:4d} "
              f"{100 * s['partial_detected']:8.1f} {s['pos_err_cm_median']:7.2f} "
              f"{s['pos_err_cm_p90']:7.2f} {s['pos_err_cm_max']:7.2f} {s['yaw_err_deg_p90']:7.1f}")
    print(f"overall: error median {overall['pos_err_cm_median']:.2f} cm, p90 "
          f"{overall['pos_err_cm_p90']:.2f} cm, max {overall['pos_err_cm_max']:.2f} cm, "
          f"{100 * overall['within_1cm']:.1f}% within 1 cm; detection "
          f"{100 * overall['detection_rate']:.1f}%, false visible "
          f"{100 * overall['false_visible']:.2f}%; {overall['ms_per_frame']:.1f} ms CPU/frame "
          f"(p90 {overall['ms_per_frame_p90']:.1f}; wall {overall['wall_ms_per_frame']:.1f})")
    demo = {}
    if a.demos:
        drows, dms, failed = run_demos(a.demos, a.seed, Detector(PerceptionConfig(
            objects=contract.MANIP_OBJECTS)))
        demo = summarise_demos(drows)
        demo_png = Path(a.png).with_name(Path(a.png).stem + "_demos.png")
        plot_demos(drows, demo_png)
        print(f"demonstrations: {a.demos - failed} run ({failed} failed), {len(dms)} frames, "
              f"{_pct([m[0] for m in dms], 50):.1f} ms CPU/frame (manipulation objects only)")
        print(f"{'object':8s} {'frames':>6s} {'visible%':>8s} {'med cm':>7s} {'p90 cm':>7s} "
              f"{'p99 cm':>7s} {'<=1cm%':>7s} {'shut in':>7s} {'falseV%':>7s}")
        for n, d in demo.items():
            print(f"{n:8s} {d['frames']:6d} {100 * d['reported_visible']:8.1f} "
                  f"{d['err_cm_median']:7.2f} {d['err_cm_p90']:7.2f} {d['err_cm_p99']:7.2f} "
                  f"{100 * d['within_1cm']:7.1f} {d['n_hidden']:7d} "
                  f"{100 * d['false_visible']:7.1f}")
        print(f"figure: {demo_png}")
    plot(rows, samples, Path(a.png))
    print(f"figure: {a.png}")
    headline = {"scenes": a.scenes, "depth_noise": a.depth_noise,
                **{k: _num(v) for k, v in overall.items()}}
    for n, s in per.items():
        for k in ("pos_err_cm_median", "pos_err_cm_p90", "detection_rate", "false_visible"):
            headline[f"{n}_{k}"] = _num(s[k])
    for n, d in demo.items():
        for k in ("err_cm_p90", "within_1cm", "reported_visible", "false_visible"):
            headline[f"demo_{n}_{k}"] = _num(d[k])
    line = json.dumps(headline)
    Path(a.png).with_suffix(".json").write_text(line + "\n")
    print(line)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

"""Learn every motion primitive from its demonstrations (recorded by ``sim_bridge.offline.teach``,
read with ``dsp_primitives.offline.demos``) with the main DS learner (CLF-DS, docs/ds.md) and
ship the models.

    python -m dsp_primitives.offline.fit_primitives --demos data/full-seed0/primitive_demos \
        --out models/primitives [--plots results/primitives]

Writes ``<out>/<name>.npz`` (``ds.StableDS.save``: parameters + config, no pickle), ``<out>/<name>
.json`` (learner config, where the demos came from, fit metrics) and ``<out>/README.md`` (the model
card), and a PNG of demos vs learned rollouts. The last line printed is one JSON object.

The controller ends a phase once the tool is within the phase's tolerance (1-3.5 cm), so a
recorded demo stops short of its attractor; before fitting, each is completed by a geometric
approach to the origin at the demo's final step length (the raw demos stay as recorded).
"""
from __future__ import annotations

import argparse
import json
import time
from dataclasses import asdict, replace
from pathlib import Path

import numpy as np

from .. import ds as dsmod
from .demos import load_demos

DT = 0.05   # the demos' sample period: one control tick
# The config the shipped models were fitted and closed-loop benchmarked with (docs/ds.md): the
# CLFDSConfig defaults moved on with the LASA tuning (kernel residual, margin 0.35, v_floor 0.5),
# which the robot primitives have not been re-benchmarked with yet.
PRIMITIVE_CONFIG = dsmod.CLFDSConfig(margin=0.2, v_floor=1.0, kernel_width=0.0)
# `--learner`: the shipped CLF-DS, or the Tube-DS (the LASA headline), which the
# closed-loop evaluation has not run with: fitted into another folder for bench_controller.
PRIMITIVE_LEARNERS = {"clf": PRIMITIVE_CONFIG, "tube": dsmod.TubeDSConfig()}
_LEARNER_NAMES = {"clf": "CLF-DS", "tube": "Tube-DS"}


def complete_demo(x: np.ndarray, min_ratio: float = 0.5, max_ratio: float = 0.9,
                  stop: float = 1e-3) -> np.ndarray:
    """``x`` (T, 3) continued by x_k = r^k x_T (r from the last step length) to within ``stop``
    of the origin, then the origin itself."""
    x = np.asarray(x, float)
    last, n = x[-1], float(np.linalg.norm(x[-1]))
    if n <= stop:
        return np.vstack([x, np.zeros((1, x.shape[1]))])
    r = float(np.clip(1.0 - np.linalg.norm(x[-1] - x[-2]) / n, min_ratio, max_ratio))
    k = np.arange(1, int(np.ceil(np.log(stop / n) / np.log(r))) + 1)
    return np.vstack([x, last * r ** k[:, None], np.zeros((1, x.shape[1]))])


def fit_metrics(model, demos) -> dict:
    """Training errors: velocity RMSE on the demo samples, and how far a 20 Hz rollout from each
    demo's start strays from that demo (mean over demo points of the distance to the nearest
    rollout point), plus the rollout's end distance from the target after 6 demo durations."""
    v_err, path_err, end = [], [], []
    for d in demos:
        v_err.append(np.linalg.norm(model.velocity(d.x) - d.v, axis=1))
        n = max(20, int(6 * len(d.t)))
        roll = model.rollout(d.x[0], DT, n)
        dist = np.linalg.norm(d.x[:, None] - roll[None], axis=2).min(axis=1)
        path_err.append(dist.mean())
        end.append(np.linalg.norm(roll[-1]))
    return {"vel_rmse_m_s": float(np.sqrt(np.mean(np.concatenate(v_err) ** 2))),
            "path_err_mm": 1e3 * float(np.mean(path_err)),
            "max_end_dist_mm": 1e3 * float(np.max(end))}


def fit_all(demo_dir, out_dir, config=PRIMITIVE_CONFIG, names=None, progress: bool = True) -> dict:
    """Fit, save and describe every DS with demos in ``demo_dir`` by the learner whose config
    ``config`` is (``ds.LEARNERS``); returns {name: record}."""
    from tqdm import tqdm
    demo_dir, out_dir = Path(demo_dir), Path(out_dir)
    demos = load_demos(demo_dir, names)
    index = json.loads((demo_dir / "index.json").read_text())
    out_dir.mkdir(parents=True, exist_ok=True)
    records = {}
    learner = next((cls for cls, cfg_type in dsmod.LEARNERS.values()
                    if type(config) is cfg_type), None)
    if learner is None:
        raise ValueError(f"fit_all: config {type(config).__name__} is no learner's config")
    # One throw-away fit first, so the reported fit times exclude torch's one-off warm-up.
    learner.fit([complete_demo(d.x) for d in next(iter(demos.values()))], DT, config)
    for name in tqdm(sorted(demos), desc="fitting primitives", disable=not progress):
        ds = demos[name]
        t0 = time.perf_counter()
        model = learner.fit([complete_demo(d.x) for d in ds], DT, config)
        fit_s = time.perf_counter() - t0
        model.save(out_dir / f"{name}.npz")
        rec = {"name": name, "learner": model.kind, "config": asdict(config),
               "demos": {"dir": str(demo_dir), "seed": index["config"]["seed"],
                         "count": len(ds), "sources": [d.meta for d in ds]},
               "metrics": {"fit_s": fit_s, "fit_cpu_s": float(model.fit_cpu_seconds),
                           **fit_metrics(model, ds)}}
        (out_dir / f"{name}.json").write_text(json.dumps(rec, indent=1))
        records[name] = rec
    _model_card(records, out_dir / "README.md")
    return records


def _model_card(records: dict, path: Path) -> None:
    rows = "\n".join(
        f"| {n} | {r['demos']['count']} | {', '.join(sorted({s['symbol'] for s in r['demos']['sources']}))} "
        f"| {r['metrics']['fit_s']:.2f} | {r['metrics']['vel_rmse_m_s'] * 1e3:.0f} "
        f"| {r['metrics']['path_err_mm']:.1f} | {r['metrics']['max_end_dist_mm']:.2f} |"
        for n, r in records.items())
    seed = next(iter(records.values()))["demos"]["seed"] if records else "-"
    kind = next(iter(records.values()))["learner"] if records else "clf"
    learner = f"{_LEARNER_NAMES.get(kind, kind)} (`dsp_primitives.ds.{dsmod.LEARNERS[kind][0].__name__}`"
    path.write_text(f"""# Motion primitives (learned stable DS)

One {learner}, docs/ds.md) per DS name of the primitive library
(`dsp_primitives.library`), in its phase's target frame (attractor at the origin), fitted from
5 demonstrations recorded in the PyBullet world by `sim_bridge.offline.teach` (seed {seed}; the
controller with a human-like teacher, the arm really moving, demos expressed with
`Phase.ds_state`). Globally asymptotically stable by construction; `StableDS.step` makes the
Lyapunov function decrease every 20 Hz tick, speed capped at 1.5x the fastest demo.

Rebuild: `make data` (demos, `<data set>/primitive_demos/`) then `make train-primitives`.
Load: `dsp_primitives.library.load_primitives("models/primitives")` (npz, no pickle; errors
name the file). Each `<name>.json` holds the learner config, the demos' sources and the metrics.

Training metrics (on the 5 demos): fit wall time (s, 2 shared cores); velocity RMSE (mm/s);
path error: mean distance (mm) of demo points to the 20 Hz rollout from the demo's start; end:
the rollout's distance to the target after 6 demo durations (mm).

| DS | demos | used by symbols | fit s | vel RMSE mm/s | path err mm | end mm |
|---|---|---|---|---|---|---|
{rows}

Closed loop (`make bench-primitives`: the controller core runs these models in the world from
random scenes, results/primitives/bench_controller.json): see the last run's JSON. The controller
runs each phase's last 15 cm with a linear DS (a latched hybrid switch, docs/controller.md says
why). Measured on these models, `--episodes 10 --seed 0` (40 episodes, tasks C, ABC, ABCDEF,
BLOCKS): symbol success 95.0 % (target 98 %; linear stand-in 96.1 %; 73 % over 20 episodes without
the switch); `--episodes 5 --seed 1`: 96.4 %; control step p99 2.5 ms wall / 2.5 ms thread CPU on
an otherwise idle machine (6.9 ms wall on 2 shared cores). Remaining failures are no-progress
stalls 1-3 cm short in grasp / lower / slide, the pink block's reach (the stand-in fails there too)
and J after D in ABCDEF; which 5 demos are drawn moves the per-symbol rates a lot.

Known limits: 5 demos cover a few start regions; far from them the DS is still stable (it
converges from anywhere) but its path is the Lyapunov correction's, not a demonstrated one.
""")


def plot_fits(records: dict, demo_dir, model_dir, path, names=None) -> Path:
    """Demos (black) vs rollouts from their starts (red) and from random starts (blue), in the
    plane of the demos' two main directions."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from ..library import load_primitives
    names = names or sorted(records)
    demos = load_demos(demo_dir, names)
    models = load_primitives(model_dir, names)
    cols = 4
    rows = int(np.ceil(len(names) / cols))
    fig, axs = plt.subplots(rows, cols, figsize=(3.6 * cols, 3.3 * rows), squeeze=False)
    rng = np.random.default_rng(0)
    for ax, name in zip(axs.flat, names):
        X = np.concatenate([d.x for d in demos[name]])
        _, _, Vt = np.linalg.svd(X - 0 * X.mean(0), full_matrices=False)
        B = Vt[:2].T                       # 3 x 2 projection
        ext = np.abs(X).max()
        for d in demos[name]:
            p = d.x @ B
            ax.plot(*p.T, "k-", lw=1.6, alpha=0.8)
            r = models[name].rollout(d.x[0], DT, 4 * len(d.t)) @ B
            ax.plot(*r.T, "r--", lw=1.2)
        for x0 in rng.uniform(-ext, ext, (8, 3)):
            r = models[name].rollout(x0, DT, 120) @ B
            ax.plot(*r.T, "-", color="tab:blue", lw=0.7, alpha=0.6)
            ax.plot(*r[0], ".", color="tab:blue", ms=3)
        ax.plot(0, 0, "g*", ms=10)
        m = records[name]["metrics"]
        ax.set_title(f"{name}: path err {m['path_err_mm']:.0f} mm", fontsize=9)
        ax.set_aspect("equal", "datalim")
        ax.tick_params(labelsize=7)
    for ax in list(axs.flat)[len(names):]:
        ax.axis("off")
    fig.suptitle("demos (black) vs learned DS rollouts from demo starts (red) and random starts "
                 "(blue); target frame, m, main plane of the demos", fontsize=10)
    fig.tight_layout()
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return path


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--demos", default="data/full-seed0/primitive_demos",
                    help="make data's demonstrations (make: $(DEMOS))")
    ap.add_argument("--out", default="models/primitives")
    ap.add_argument("--plots", default="results/primitives")
    ap.add_argument("--learner", choices=sorted(PRIMITIVE_LEARNERS), default="clf",
                    help="clf: the shipped CLF-DS config; tube: the Tube-DS defaults")
    ap.add_argument("--v-floor", type=float, default=None,
                    help="floor on the approach rate (the learner config's v_floor; default: "
                         "the learner's own)")
    args = ap.parse_args(argv)
    config = PRIMITIVE_LEARNERS[args.learner]
    if args.v_floor is not None:
        config = replace(config, v_floor=args.v_floor)
    records = fit_all(args.demos, args.out, config)
    print(f"{'DS':>16} {'fit s':>6} {'vel RMSE mm/s':>14} {'path err mm':>12} {'end mm':>7}")
    for n, r in records.items():
        m = r["metrics"]
        print(f"{n:>16} {m['fit_s']:>6.2f} {1e3 * m['vel_rmse_m_s']:>14.1f} "
              f"{m['path_err_mm']:>12.1f} {m['max_end_dist_mm']:>7.2f}")
    png = plot_fits(records, args.demos, args.out, Path(args.plots) / "fits.png")
    print(f"wrote {args.out}/ and {png}")
    ms = [r["metrics"] for r in records.values()]
    head = {"primitives": len(records), "fit_s_max": round(max(m["fit_s"] for m in ms), 3),
            "fit_s_mean": round(float(np.mean([m["fit_s"] for m in ms])), 3),
            "path_err_mm_mean": round(float(np.mean([m["path_err_mm"] for m in ms])), 2),
            "max_end_dist_mm": round(max(m["max_end_dist_mm"] for m in ms), 3)}
    print(json.dumps(head))
    return head


if __name__ == "__main__":
    main()

"""Data set statistics (the paper's Table 3) and sample-frame figures (its Fig. 5 and 9).

    python -m sim_bridge.offline.dataset_stats DATA_DIR      # rewrite stats.md/json and figures/

Reads only episode.json files for the table; a figure loads the RGB of two episodes per task.
Nothing here needs the simulator, so data sets made from recordings (recordings.to_dataset) get
the same table and figures; the IMU figure of BLOCKS, which re-runs the simulated IMU, is
sim_bridge.offline.dataset_stats' and comes in as ``block_figure``.
"""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

from sil_common import contract
from sil_common.dataset import Dataset, EpisodeRef, atomic_write_json

FAMILIES = (("Manipulation", contract.MANIP_TASKS), ("Blocks", ("BLOCKS",)))


def _row(refs: list[EpisodeRef], n_tasks: int) -> dict:
    lengths = [r.length for r in refs]
    symbols = sorted(set("".join(r.labels for r in refs)))
    return {
        "tasks": n_tasks, "sequences": len(refs), "symbols": len(symbols),
        "symbol_set": "".join(symbols), "frames": int(sum(lengths)),
        "length_min": min(lengths, default=0), "length_max": max(lengths, default=0),
        "splits": {s: sum(r.split == s for r in refs) for s in ("train", "val", "test")},
        "discarded": int(sum(r.meta.get("discarded", 0) for r in refs)),
    }


def blocks_agreement(refs: list[EpisodeRef]) -> float | None:
    """Fraction of BLOCKS frames whose IMU label equals the demonstrator's own label."""
    pairs = [(r.imu_labels, r.demo_labels) for r in refs if r.imu_labels]
    frames = sum(len(a) for a, _ in pairs)
    if not frames:
        return None
    return round(sum(x == y for a, b in pairs for x, y in zip(a, b)) / frames, 4)


def _worst_agreement(refs: list[EpisodeRef]) -> float | None:
    values = [r.meta.get("imu_agreement") for r in refs]
    values = [v for v in values if v is not None]
    return round(min(values), 4) if values else None


def compute_stats(ds: Dataset) -> dict:
    refs = ds.episodes()
    by_task = {t: [r for r in refs if r.task == t] for t in contract.ALL_TASKS}
    out = {"families": {}, "tasks": {}}
    for name, tasks in FAMILIES:
        fam = [r for t in tasks for r in by_task[t]]
        if fam:
            out["families"][name] = _row(fam, sum(bool(by_task[t]) for t in tasks))
    for t, rs in by_task.items():
        if rs:
            out["tasks"][t] = _row(rs, 1)
    out["total"] = {**_row(refs, sum(bool(v) for v in by_task.values())),
                    "blocks_label_agreement": blocks_agreement(by_task["BLOCKS"]),
                    "blocks_label_agreement_min": _worst_agreement(by_task["BLOCKS"])}
    return out


def stats_markdown(stats: dict) -> str:
    head = ("| Dataset | #Tasks | #Sequences | #Symbols | #Frames | Sequence Length | "
            "train/val/test | discarded |\n|---|---|---|---|---|---|---|---|\n")

    def line(name, r):
        sp = r["splits"]
        return (f"| {name} | {r['tasks']} | {r['sequences']} | {r['symbols']} "
                f"(`{r['symbol_set']}`) | {r['frames']} | {r['length_min']}-{r['length_max']} | "
                f"{sp['train']}/{sp['val']}/{sp['test']} | {r['discarded']} |\n")

    text = "# Data set statistics (paper Table 3 layout)\n\n" + head
    text += "".join(line(n, r) for n, r in stats["families"].items())
    text += "\nPer task:\n\n" + head + "".join(line(t, r) for t, r in stats["tasks"].items())
    agree = stats["total"]["blocks_label_agreement"]
    if agree is not None:
        text += (f"\nBLOCKS: IMU labels agree with the demonstrator's own on "
                 f"{100 * agree:.2f}% of frames (worst episode "
                 f"{100 * stats['total']['blocks_label_agreement_min']:.2f}%).\n")
    return text


def write_stats(ds: Dataset, stats: dict) -> None:
    atomic_write_json(ds.root / "stats.json", stats)
    (ds.root / "stats.md").write_text(stats_markdown(stats))


# ----------------------------------------------------------------------------------------------
# Figures
# ----------------------------------------------------------------------------------------------

_BLOCK_RGB = {"B": "#1f5fd6", "R": "#d62728", "Y": "#f2c80f", "G": "#2ca02c", "P": "#f07fc0"}


def symbol_colours(task: str) -> dict[str, str]:
    import matplotlib
    table = contract.symbol_table_for(task)
    if task == "BLOCKS":
        cols = dict(_BLOCK_RGB)
    else:
        cmap = matplotlib.colormaps["tab10"]
        cols = {s: matplotlib.colors.to_hex(cmap(i)) for i, s in enumerate(contract.ACTIONS)}
        # an approach is a lighter tint of its object's move (G~A cup, H~B ball, I~E, J~F), so
        # a bar reads as approach -> action
        for appr, act in (("G", "A"), ("H", "B"), ("I", "E"), ("J", "F")):
            rgb = np.array(matplotlib.colors.to_rgb(cols[act]))
            cols[appr] = matplotlib.colors.to_hex(0.45 * rgb + 0.55)
        cols[contract.TERMINAL] = "#404040"
    cols[contract.NO_ACTION] = "#e6e6e6"
    return {s: cols[s] for s in table.symbols}


def sample_frames(labels: str, n: int = 6) -> list[int]:
    """Frame indices to show, in time order: one per action run (the longest n when there are
    more), the rest spread over those runs by their length."""
    runs, start = [], 0
    for i in range(1, len(labels) + 1):
        if i == len(labels) or labels[i] != labels[start]:
            runs.append((start, i))
            start = i
    idle = (contract.NO_ACTION, contract.TERMINAL)
    runs = [r for r in runs if labels[r[0]] not in idle] or runs
    runs = sorted(sorted(runs, key=lambda r: r[0] - r[1])[:n])
    count = [1] * len(runs)
    for _ in range(n - len(runs)):   # give the next frame to the run with the most per frame
        k = max(range(len(runs)), key=lambda j: (runs[j][1] - runs[j][0]) / count[j])
        count[k] += 1
    return [s + int((e - s) * (j + 0.5) / c) for (s, e), c in zip(runs, count) for j in range(c)]


def label_bar(ax, labels: str, colours: dict[str, str], ticks=()) -> None:
    import matplotlib.colors as mcolors
    rgb = np.array([mcolors.to_rgb(colours[s]) for s in labels])[None]
    ax.imshow(rgb, aspect="auto", interpolation="nearest", extent=(0, len(labels), 0, 1))
    for t in ticks:
        ax.plot([t + 0.5, t + 0.5], [0, 1], color="black", lw=2)
    ax.set_yticks([])
    ax.set_xlim(0, len(labels))


def task_figure(refs: list[EpisodeRef], path: Path, n_frames: int = 6) -> None:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.patches import Patch

    task = refs[0].task
    colours = symbol_colours(task)
    meaning = contract.BLOCK_MEANING if task == "BLOCKS" else contract.MANIP_MEANING
    fig = plt.figure(figsize=(2.0 * n_frames, 2.75 * len(refs) + 0.6))
    grid = fig.add_gridspec(2 * len(refs), n_frames, height_ratios=[4, 1] * len(refs),
                            hspace=0.55, wspace=0.05)
    for row, ref in enumerate(refs):
        rgb = ref.load_rgb()
        idx = sample_frames(ref.labels, n_frames)
        for c, k in enumerate(idx):
            ax = fig.add_subplot(grid[2 * row, c])
            ax.imshow(rgb[k])
            ax.set_title(f"({chr(97 + row * n_frames + c)}) {ref.labels[k]}  {k / 10:.1f}s",
                         fontsize=9)
            ax.axis("off")
        bar = fig.add_subplot(grid[2 * row + 1, :])
        label_bar(bar, ref.labels, colours, idx)
        bar.set_title(f"{ref.id} ({ref.split}), plan {''.join(ref.plan)}; frames at 10 Hz",
                      fontsize=8, loc="left")
        bar.tick_params(labelsize=7)
    used = sorted(set("".join(r.labels for r in refs)), key=list(colours).index)
    fig.legend(handles=[Patch(color=colours[s], label=f"{s} {meaning[s]}") for s in used],
               loc="lower center", ncol=min(len(used), 6), fontsize=8, frameon=False)
    fig.suptitle(f"task {task}: sample frames and their symbol bars "
                 f"(black ticks: where the frames come from)", fontsize=10)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=80, bbox_inches="tight")
    plt.close(fig)


def write_figures(ds: Dataset, per_task: int = 2, block_figure=None) -> list[Path]:
    """Sample figures per task; ``block_figure(ref, path)`` draws the BLOCKS IMU figure of an
    episode with block states (None: no such figure)."""
    out = []
    for task in contract.ALL_TASKS:
        refs = ds.episodes(task=task)
        if not refs:
            continue
        # prefer test episodes: the figure shows what evaluation sees
        refs = sorted(refs, key=lambda r: (r.split != "test", r.id))[:per_task]
        path = ds.root / "figures" / f"samples_{task}.png"
        task_figure(refs, path)
        out.append(path)
        if task == "BLOCKS" and block_figure is not None and refs[0].info.get("blocks"):
            path = ds.root / "figures" / f"imu_{refs[0].id}.png"
            block_figure(refs[0], path)
            out.append(path)
    return out


def main(argv: list[str] | None = None, block_figure=None) -> int:
    ap = argparse.ArgumentParser(description="Rewrite a data set's stats table and figures.")
    ap.add_argument("data_dir")
    ap.add_argument("--no-figures", action="store_true")
    ap.add_argument("--verify", action="store_true", help="check every file's sha256 too")
    args = ap.parse_args(argv)
    try:
        ds = Dataset(args.data_dir)
        if args.verify:
            from tqdm import tqdm
            for ref in tqdm(ds.episodes(), desc="verify", unit="ep", file=sys.stderr):
                ref.verify()
    except ValueError as e:
        print(f"dataset_stats: {e}", file=sys.stderr)
        return 2
    stats = compute_stats(ds)
    write_stats(ds, stats)
    figs = [] if args.no_figures else write_figures(ds, block_figure=block_figure)
    print(stats_markdown(stats))
    for f in figs:
        print(f"figure: {f}")
    t = stats["total"]
    print(json.dumps({"sequences": t["sequences"], "frames": t["frames"],
                      "discarded": t["discarded"],
                      "blocks_label_agreement": t["blocks_label_agreement"]}))
    return 0


if __name__ == "__main__":
    sys.exit(main())

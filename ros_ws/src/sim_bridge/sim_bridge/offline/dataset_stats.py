"""Data set statistics and figures of simulated data sets: sil_common.dataset_stats (the table
and sample figures, shared with data sets made from recordings) plus the BLOCKS IMU figure,
which re-runs this package's simulated IMU.

    python -m sim_bridge.offline.dataset_stats DATA_DIR      # rewrite stats.md/json and figures/
"""
from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

from sil_common import contract
from sil_common import dataset_stats as _stats
from sil_common.dataset import Dataset, EpisodeRef
from sil_common.dataset_stats import (_BLOCK_RGB, FAMILIES, blocks_agreement,  # noqa: F401
                                      compute_stats, label_bar, sample_frames, stats_markdown,
                                      symbol_colours, task_figure, write_stats)


def imu_figure(ref: EpisodeRef, path: Path, config=None) -> None:
    """Paper Fig. 11(a) style: each block's fused, quantised quaternion with its motion flag,
    and the IMU labels against the demonstrator's own."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from ..imu import ImuConfig, imu_signals
    st = ref.load_states()
    cfg = config or ImuConfig(**Dataset(ref.path.parents[1]).meta["config"]["imu"])
    # the IMU noise stream datagen used for this episode's labels
    imu_ss = np.random.SeedSequence(ref.meta.get("episode_seed", 0)).spawn(3)[2]
    sig = imu_signals(st["block_states"], st["imu_hz"], cfg, np.random.default_rng(imu_ss),
                      st["block_t0"])
    names = list(sig["names"])
    fig, axes = plt.subplots(len(names) + 2, 1, figsize=(11, 1.3 * len(names) + 1.8),
                             sharex=True, gridspec_kw={"height_ratios": [3] * len(names) + [1, 1]})
    t = sig["t"]
    letters = {f"block_{c}": s for s, c in contract.BLOCK_COLOURS.items()}
    for ax, b in zip(axes, range(len(names))):
        col = _BLOCK_RGB[letters[names[b]]]
        ax.plot(t, sig["q_quantised"][b], lw=0.8, label=["x", "y", "z", "w"])
        ax.fill_between(t, -1, 1, where=sig["flags"][b], color=col, alpha=0.35, lw=0)
        ax.set_ylim(-1.05, 1.05)
        ax.set_ylabel(names[b].replace("block_", ""), fontsize=8)
        ax.tick_params(labelsize=7)
    axes[0].legend(loc="lower left", ncol=4, fontsize=7, frameon=False)
    colours = symbol_colours("BLOCKS")
    stamps = st["stamps"]
    for ax, labels, name in ((axes[-2], ref.demo_labels, "demonstrator"),
                             (axes[-1], ref.imu_labels or ref.labels, "IMU")):
        rgb = np.array([matplotlib.colors.to_rgb(colours[s]) for s in labels])[None]
        ax.imshow(rgb, aspect="auto", interpolation="nearest",
                  extent=(stamps[0] - 0.1, stamps[-1], 0, 1))
        ax.set_yticks([])
        ax.set_ylabel(name, fontsize=8, rotation=0, ha="right", va="center")
    axes[-1].set_xlabel("sim time (s)")
    agree = ref.meta.get("imu_agreement")
    fig.suptitle(f"{ref.id}: quantised quaternion (x,y,z,w) per block, shaded where the motion "
                 f"flag is set; agreement {agree if agree is None else f'{agree:.3f}'}",
                 fontsize=10)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=80, bbox_inches="tight")
    plt.close(fig)



def write_figures(ds: Dataset, per_task: int = 2) -> list[Path]:
    return _stats.write_figures(ds, per_task, block_figure=imu_figure)


def main(argv: list[str] | None = None) -> int:
    return _stats.main(argv, block_figure=imu_figure)


if __name__ == "__main__":
    sys.exit(main())

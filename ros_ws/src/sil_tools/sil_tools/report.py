"""Run outputs from a recorded run (ROS-free: reads the MCAP file only).

    python -m sil_tools.report runs/<id>       # -> camera.mp4, timeline.png, summary.json

From runs/<id>/run.mcap: the camera frames, the stamped predictions, the queue's and the
controller's state and the simulator's goal status. It writes

- ``camera.mp4``: the camera at 10 frames per sim second (so an RTF-4 run plays at real speed),
  upscaled, with the predicted symbol, the queue and the executed action overlaid;
- ``timeline.png``: predicted vs executed symbols as coloured bars over sim time (the paper's
  Fig. 5), the goal's first-reached time marked;
- ``summary.json``: goal, duration, executed and predicted symbols, counts.

Reading a recording is cheap and robust: a run that crashed still leaves what it recorded, and the
reporter can be re-run on any old run.
"""
from __future__ import annotations

import argparse
import json
import sys
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from sil_common import contract
from sil_common.msg_convert import MessageError, decode_json, image_to_array, stamp_to_ns

T = contract.TOPICS


@dataclass
class RunLog:
    frames: list            # (t, rgb)
    predictions: list       # (t, symbol)
    queue: list             # (t, state dict)
    controller: list        # (t, state dict)
    goal: list              # (t, state dict)
    run_info: dict


def read_run(mcap_path: str | Path, images: bool = True) -> RunLog:
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory

    path = Path(mcap_path)
    if not path.is_file():
        raise FileNotFoundError(f"no recording {path} (was the run started with --record?)")
    log = RunLog([], [], [], [], [], {})
    wanted = {T["symbol_stamped"].name, T["queue_state"].name, T["controller_state"].name,
              T["sim_goal_status"].name} | ({T["color_image"].name} if images else set())
    with path.open("rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        try:
            for md in reader.iter_metadata():
                if md.name == "run":
                    log.run_info = dict(md.metadata)
        except Exception:  # noqa: BLE001 -- metadata is optional; a truncated file has none
            pass
        f.seek(0)
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        try:
            for _, channel, message, msg in reader.iter_decoded_messages(topics=list(wanted)):
                t = message.log_time * 1e-9
                topic = channel.topic
                if topic == T["color_image"].name:
                    try:
                        log.frames.append((stamp_to_ns(msg.header.stamp) * 1e-9,
                                           image_to_array(msg, "rgb8").copy()))
                    except MessageError:
                        continue
                elif topic == T["symbol_stamped"].name:
                    log.predictions.append((stamp_to_ns(msg.stamp) * 1e-9, msg.frame_id))
                else:
                    try:
                        state = decode_json(msg.data, topic)
                    except MessageError:
                        continue
                    if not isinstance(state, dict):
                        continue
                    if topic == T["controller_state"].name and state.get("stamp_ns"):
                        t = state["stamp_ns"] * 1e-9
                    {T["queue_state"].name: log.queue, T["controller_state"].name: log.controller,
                     T["sim_goal_status"].name: log.goal}[topic].append((t, state))
        except Exception as e:  # noqa: BLE001 -- a run killed mid-write leaves a truncated file
            print(f"report: {path} ends early ({type(e).__name__}: {e}); using what was read",
                  file=sys.stderr)
    for seq in (log.frames, log.predictions, log.queue, log.controller, log.goal):
        seq.sort(key=lambda x: x[0])
    return log


def _latest(seq, t, default=None):
    """The value of the last (time, value) pair at or before t."""
    out = default
    for ti, v in seq:
        if ti > t:
            break
        out = v
    return out


def segments(events, t_end: float) -> list[tuple[float, float, str]]:
    """(start, end, label) runs from (time, label) change events."""
    out = []
    for i, (t, label) in enumerate(events):
        end = events[i + 1][0] if i + 1 < len(events) else t_end
        if label is not None and end > t:
            if out and out[-1][2] == label and abs(out[-1][1] - t) < 1e-9:
                out[-1] = (out[-1][0], end, label)
            else:
                out.append((t, end, label))
    return out


def executed_events(log: RunLog) -> list[tuple[float, str | None]]:
    """(time, symbol being executed or None) from the controller's state."""
    ev = []
    for t, s in log.controller:
        running = s.get("status") in ("running", "hold", "hold_stale_input")
        ev.append((t, s.get("symbol") if running else None))
    return ev


def summarize(log: RunLog) -> dict:
    t_end = max([x[0] for seq in (log.frames, log.predictions, log.controller, log.goal)
                 for x in seq] or [0.0])
    reached = [s for _, s in log.goal if s.get("goal_reached")]
    executed = log.controller[-1][1].get("executed", []) if log.controller else []
    preds = [s for _, s in log.predictions]
    compact = "".join(s for i, s in enumerate(preds) if i == 0 or s != preds[i - 1])
    return {
        "goal_reached": bool(reached),
        "goal_first_reached_s": reached[0].get("first_reached_at") if reached else None,
        "duration_s": round(t_end, 3),
        "symbols": "".join(executed),
        "predicted_compact": compact,
        "n_frames": len(log.frames),
        "n_predictions": len(preds),
        "task": log.goal[-1][1].get("task") if log.goal else log.run_info.get("task"),
        "run_info": log.run_info,
    }


def write_video(log: RunLog, path: Path, scale: int = 3) -> int:
    import cv2
    import imageio.v2 as imageio

    if not log.frames:
        return 0
    with imageio.get_writer(path, fps=contract.CAMERA_HZ, codec="libx264", quality=7,
                            macro_block_size=8) as w:
        for t, rgb in log.frames:
            img = cv2.resize(rgb, None, fx=scale, fy=scale, interpolation=cv2.INTER_NEAREST)
            q = _latest(log.queue, t, {})
            c = _latest(log.controller, t, {})
            lines = [f"t {t:6.1f} s   predicted {_latest(log.predictions, t, '-')}",
                     f"queue [{' '.join(q.get('pending', []))}]",
                     f"exec {c.get('symbol') or '-'} {c.get('phase') or ''} {c.get('status', '')}"]
            cv2.rectangle(img, (0, 0), (img.shape[1], 16 * len(lines) + 6), (0, 0, 0), -1)
            for i, line in enumerate(lines):
                cv2.putText(img, line, (4, 16 * i + 15), cv2.FONT_HERSHEY_SIMPLEX, 0.45,
                            (255, 255, 255), 1, cv2.LINE_AA)
            w.append_data(img)
    return len(log.frames)


def write_timeline(log: RunLog, path: Path, summary: dict) -> None:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    t_end = max(summary["duration_s"], 1e-3)
    rows = [("executed", segments(executed_events(log), t_end)),
            ("predicted", segments(log.predictions, t_end))]
    symbols = sorted({s for _, segs in rows for *_, s in segs})
    cmap = plt.get_cmap("tab20")
    colour = {s: cmap(i % 20) for i, s in enumerate(symbols)}
    fig, ax = plt.subplots(figsize=(12, 2.6))
    for y, (_, segs) in enumerate(rows):
        for a, b, s in segs:
            ax.barh(y, b - a, left=a, color=colour[s], edgecolor="white", linewidth=0.5)
            if b - a > 0.02 * t_end:
                ax.text((a + b) / 2, y, s, ha="center", va="center", fontsize=8)
    if summary.get("goal_first_reached_s") is not None:
        ax.axvline(summary["goal_first_reached_s"], color="k", ls="--", lw=1)
        ax.text(summary["goal_first_reached_s"], 1.45, " goal", fontsize=8)
    for e in log.goal[-1][1].get("events", []) if log.goal else []:   # perturbations (sim only)
        ax.axvline(e["t"], color="r", ls=":", lw=1.2)
        ax.text(e["t"], -0.55, f" {e.get('move') or 'door'} -> {e.get('to') or e.get('door')}",
                fontsize=7, color="r")
    ax.set_yticks([0, 1], [r[0] for r in rows])
    ax.set_xlim(0, t_end)
    ax.set_ylim(-0.6, 1.7)
    ax.set_xlabel("sim time (s)")
    ax.set_title(f"task {summary.get('task')}: executed {summary['symbols'] or '-'}, goal "
                 f"{'reached' if summary['goal_reached'] else 'not reached'}", fontsize=10)
    handles = [plt.Rectangle((0, 0), 1, 1, color=colour[s]) for s in symbols]
    ax.legend(handles, [f"{s} {contract.MANIP_MEANING.get(s, '')}" for s in symbols],
              fontsize=7, ncol=min(6, max(1, len(symbols))), loc="upper center",
              bbox_to_anchor=(0.5, -0.35), frameon=False)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def make_report(run_dir: str | Path, video: bool = True) -> dict:
    run_dir = Path(run_dir)
    log = read_run(run_dir / "run.mcap")
    summary = summarize(log)
    summary["run_dir"] = str(run_dir)
    summary["video_frames"] = write_video(log, run_dir / "camera.mp4") if video else 0
    write_timeline(log, run_dir / "timeline.png", summary)
    (run_dir / "summary.json").write_text(json.dumps(summary, indent=2) + "\n")
    return summary


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("run_dir")
    a = ap.parse_args(argv)
    try:
        s = make_report(a.run_dir)
    except FileNotFoundError as e:
        print(f"report: {e}", file=sys.stderr)
        return 2
    print(f"wrote {a.run_dir}/camera.mp4 ({s['video_frames']} frames), timeline.png, summary.json")
    print(json.dumps({k: s[k] for k in ("goal_reached", "duration_s", "symbols", "run_dir")}))
    return 0


if __name__ == "__main__":
    sys.exit(main())

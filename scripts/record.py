#!/usr/bin/env python3
"""Record teleoperated episodes: the scripted operator at the teleop device, through the real
graph (launch/record.yaml), one MCAP per episode.

    .venv/bin/python scripts/record.py --tasks C,ABC --episodes 2 --seed 31337 --out recordings

For each task and episode index the scene seed comes from --seed, the task and the index
(``sim_bridge.offline.datagen.episode_seed``; a failed attempt is retried with the next attempt's
seed, as data generation does). Each episode leaves ``<id>.mcap``, ``<id>.scene.json`` (the
scene, plan and the simulator's goal check: for evaluation only) and ``<id>.operator.json`` (the
operator's own per-frame labels: for scoring the labeller only), each written under a temp name
and renamed once complete; finished episodes are skipped on a rerun, failed attempts go to
``failed/``. An episode whose graph fails to start or dies is a failed attempt too (the
launcher's first error line in its ``failed/`` note) and the run goes on; the same episode's
graph failing to start twice in a row stops the run. When ``recordings.autolabel`` is installed, every recording is labelled and scored
against the operator files. Ends with ONE JSON line: episodes, frames, label_frame_agreement,
structure_match_rate, recordings.
"""
from __future__ import annotations

import argparse
import itertools
import json
import os
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

from graph_job import (Monitor, graph_env, launch_causes, start_graph,  # noqa: E402
                       wait_for_clock, watch)

SUFFIXES = (".mcap", ".scene.json", ".operator.json")


def parse(argv=None):
    from sil_common import contract
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--tasks", default="C", help="comma-separated contract tasks")
    ap.add_argument("--episodes", type=int, default=1, help="per task")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", default="recordings")
    ap.add_argument("--rtf", type=float, default=1.0,
                    help="target real-time factor (no lockstep: every node must keep up)")
    ap.add_argument("--time-limit", type=float, default=240.0, help="sim seconds per episode")
    ap.add_argument("--startup-timeout", type=float, default=180.0, help="wall seconds")
    ap.add_argument("--max-attempts", type=int, default=2, help="scene seeds tried per episode")
    ap.add_argument("--domain-id", type=int, default=None)
    ap.add_argument("--no-score", action="store_true", help="skip labelling and scoring")
    a = ap.parse_args(argv)
    a.tasks = [t.strip() for t in a.tasks.split(",") if t.strip()]
    for t in a.tasks:
        try:
            contract.task_spec(t)
        except ValueError as e:
            ap.error(f"--tasks: {e}")
    if a.episodes < 1 or a.max_attempts < 1 or a.rtf <= 0 or a.time_limit <= 0:
        ap.error("--episodes, --max-attempts, --rtf and --time-limit must be positive")
    a.out = Path(a.out)
    return a


def episode_name(seed: int, task: str, index: int) -> str:
    from sim_bridge.offline.datagen import episode_id
    return f"s{seed}-{episode_id(task, index)}"


def finished(out: Path, name: str) -> bool:
    return all((out / f"{name}{s}").is_file() for s in SUFFIXES)


def _part(path: Path) -> Path:
    """The name a file has until it is complete (never matched as a final file)."""
    return path.with_name(f".{path.name}.part")


def _write_json(path: Path, obj: dict) -> None:
    part = _part(path)
    part.write_text(json.dumps(obj, indent=1) + "\n")
    os.replace(part, path)


class GraphStartError(RuntimeError):
    """The record graph of an episode failed to start twice in a row."""


def record_one(a, task: str, scene_seed: int, name: str, domain: int, bar) -> dict:
    """One episode through launch/record.yaml; its files under temp names, and the outcome
    (``start_error``: why the graph did not start, else None; ``launch_error``: the launcher's
    first error line, if it wrote one)."""
    from sim_bridge.operator import episode_plan
    from sil_common import contract
    out = a.out
    mcap, ops = _part(out / f"{name}.mcap"), _part(out / f"{name}.operator.json")
    for p in (mcap, ops):
        p.unlink(missing_ok=True)
    log_dir = out / ".logs" / name
    log_dir.mkdir(parents=True, exist_ok=True)
    from sil_tools.launcher import stop_launched
    env = graph_env(domain)
    args = ["--task", task, "--seed", str(scene_seed), "--rtf", str(a.rtf), "--no-color",
            "--domain-id", str(domain), "--log-dir", str(log_dir),
            f"mcap:={mcap}", f"operator_labels:={ops}"]
    if task == "BLOCKS":
        blocks = ",".join(f"block_{c}" for c in contract.BLOCK_COLOURS.values())
        args += ["-p", f"perception.objects:=[{blocks}]"]
    log_path = log_dir / "launch.log"
    t0 = time.monotonic()
    launcher = start_graph("launch/record.yaml", args, env, log_path)
    mon = Monitor("record")
    why, start_error, done_at = "", None, None

    def step(t):
        nonlocal done_at
        bar.set_postfix_str(f"{name} {t:.0f} s sim")
        if done_at is None and ops.is_file():
            if json.loads(ops.read_text()).get("done"):
                done_at = t
        # One more goal status after the operator is done (1 Hz sim): the outcome is the
        # simulator's check then, not the operator's belief.
        return "operator done" if done_at is not None and t - done_at >= 1.5 else None
    try:
        try:
            wait_for_clock(mon, launcher, log_path, t0, a.startup_timeout)
        except RuntimeError as e:
            start_error = why = str(e).splitlines()[0]
        else:
            why = watch(mon, launcher, a.time_limit, step)
    finally:
        goal = dict(mon.goal)
        mon.close()
        stop_launched(launcher)
    wall = time.monotonic() - t0
    sc, plan = episode_plan(task, scene_seed)
    op = json.loads(ops.read_text()) if ops.is_file() else {}
    causes = launch_causes(log_path)
    return {"name": name, "task": task, "seed": scene_seed, "scenario": sc.to_dict(),
            "plan": plan, "start_error": start_error,
            "launch_error": causes[0] if causes else None,
            "goal_reached": bool(goal.get("goal_reached")),
            "goal_first_reached_s": goal.get("first_reached_at"),
            "sim_time_s": goal.get("sim_time"), "stop_reason": why,
            "operator_done": bool(op.get("done")), "operator_error": op.get("error"),
            "frames": len(op.get("symbols", "")), "wall_s": round(wall, 1),
            "blocked_waypoints": op.get("blocked_waypoints"),
            "mcap_ok": mcap.is_file() and launcher.returncode == 0, "log": str(log_path)}


def keep(out: Path, name: str, info: dict, ok: bool) -> None:
    """Rename the episode's files to their final names (under failed/ when not ok); the scene
    sidecar last, so its presence means the others are there."""
    dest = out if ok else out / "failed"
    dest.mkdir(parents=True, exist_ok=True)
    for s in (".mcap", ".operator.json"):
        part = _part(out / f"{name}{s}")
        if part.is_file():
            os.replace(part, dest / f"{name}{s}")
    _write_json(dest / f"{name}.scene.json", info)


def attempt_line(info: dict) -> str:
    """One line on how an attempt went."""
    if info["start_error"]:
        return (f"{info['name']} attempt {info['attempt']}: the graph did not start: "
                f"{info['launch_error'] or info['start_error']}")
    why = info["launch_error"] if not info["mcap_ok"] and info["launch_error"] else ""
    return (f"{info['name']} attempt {info['attempt']}: goal "
            f"{'reached' if info['goal_reached'] else 'NOT reached'}, {info['frames']} frames, "
            f"{info['sim_time_s']} s sim, {info['wall_s']} s wall"
            + (f", operator: {info['operator_error']}" if info["operator_error"] else "")
            + (f", graph: {why}" if why else ""))


def compact(symbols: str) -> str:
    return "".join(k for k, _ in itertools.groupby(symbols))


def score(out: Path, names: list[str], tasks: dict) -> tuple[float | None, float | None]:
    """Label each recording with recordings.autolabel and compare with the operator's labels,
    frame by frame (matched by stamp) and as compact sequences."""
    try:
        from recordings.autolabel import label_recording
    except ImportError:
        return None, None
    from sil_common.recording_reader import RecordingError
    from sim_bridge.operator import load_operator_record
    agree = total = same = 0
    for name in names:
        op = load_operator_record(out / f"{name}.operator.json")
        try:
            labels = label_recording(out / f"{name}.mcap", tasks[name])
        except RecordingError as e:
            print(f"record: not scored: {e}", file=sys.stderr)
            continue
        auto = [""] * len(labels.frame_stamps_ns)
        for seg in labels.segments:
            auto[seg.start:seg.end] = [seg.symbol] * (seg.end - seg.start)
        by_stamp = dict(zip(op["frame_stamps_ns"], op["symbols"]))
        pairs = [(s, by_stamp[t]) for t, s in zip(labels.frame_stamps_ns, auto) if t in by_stamp]
        agree += sum(x == y for x, y in pairs)
        total += len(pairs)
        same += compact("".join(x for x, _ in pairs)) == compact("".join(y for _, y in pairs))
    return (agree / total if total else None), (same / len(names) if names else None)


def main(argv=None) -> int:
    a = parse(argv)
    try:
        return run(a)
    except GraphStartError as e:
        print(e, file=sys.stderr)
        return 3
    except KeyboardInterrupt:
        # The episode in flight was written under a .part name, so nothing half-made is kept.
        print(f"record: interrupted; finished episodes stay in {a.out}, the same command goes on",
              file=sys.stderr)
        return 130


def run(a) -> int:
    from tqdm import tqdm

    from sil_tools.launcher import default_domain_id
    from sim_bridge.offline.datagen import episode_seed
    a.out.mkdir(parents=True, exist_ok=True)
    domain = a.domain_id if a.domain_id is not None else default_domain_id()
    jobs = [(t, i) for t in a.tasks for i in range(a.episodes)]
    names, tasks, results = [], {}, []
    with tqdm(jobs, unit="episode", dynamic_ncols=True) as bar:
        for task, i in bar:
            name = episode_name(a.seed, task, i)
            tasks[name] = task
            if finished(a.out, name):
                names.append(name)
                results.append(json.loads((a.out / f"{name}.scene.json").read_text()))
                continue
            start_failed = None
            for attempt in range(a.max_attempts):
                info = record_one(a, task, episode_seed(a.seed, task, i, attempt), name, domain,
                                  bar)
                info["attempt"] = attempt
                ok = info["goal_reached"] and info["operator_done"] and info["mcap_ok"]
                keep(a.out, name, info, ok)
                tqdm.write(attempt_line(info))
                if ok:
                    names.append(name)
                    results.append(info)
                    break
                if info["start_error"] and start_failed:
                    raise GraphStartError(
                        f"record: the graph of {name} failed to start twice in a row: "
                        f"{info['launch_error'] or info['start_error']} (see {info['log']})")
                start_failed = info["start_error"]
    agreement, structure = (None, None) if a.no_score else score(a.out, names, tasks)
    print(json.dumps({"episodes": len(names), "frames": sum(r["frames"] for r in results),
                      "label_frame_agreement": agreement, "structure_match_rate": structure,
                      "recordings": str(a.out)}))
    return 0 if len(names) == len(jobs) else 1


if __name__ == "__main__":
    sys.exit(main())

#!/usr/bin/env python3
"""The main job: one closed-loop episode of the whole graph on a scenario, with run outputs.

    .venv/bin/python scripts/run_episode.py --task C --seed 0 --rtf 2.0 [--scenario FILE]

Launches launch/graph.yaml (recording to runs/<id>/run.mcap; node output in runs/<id>/logs/),
shows progress (sim time, current prediction, queue, action being executed), stops when the
simulator's goal check holds (and the arm has settled) or the sim-time limit passes, writes the
run outputs (sil_tools.report: camera.mp4, timeline.png, summary.json), prints a short summary
and then ONE JSON line with goal_reached, duration_s, symbols, run_dir.
"""
from __future__ import annotations

import argparse
import json
import sys
import time
from datetime import datetime, timezone
from pathlib import Path

from graph_job import REPO, Monitor, failure, graph_env, start_graph, wait_for_clock, watch
#: What an episode writes into its run dir; a dir holding any of them holds an earlier run.
RUN_OUTPUTS = ("launch.log", "logs", "run.mcap", "camera.mp4", "timeline.png", "summary.json")


def parse(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--task", default="C")
    ap.add_argument("--scenario", default="", help="scenario file; default: sampled from --seed")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--rtf", type=float, default=2.0, help="target real-time factor")
    ap.add_argument("--time-limit", type=float, default=180.0, help="sim seconds")
    ap.add_argument("--settle", type=float, default=2.0,
                    help="sim seconds the goal must hold before the episode ends")
    ap.add_argument("--models", default="models", help="directory of the shipped models")
    ap.add_argument("--embedding", default="", help="default: MODELS/embedding_manip.pt")
    ap.add_argument("--predictor", default="", help="default: MODELS/<task>/seq2seq_sl20.pt")
    ap.add_argument("--primitives", default="learned", choices=("learned", "linear_baseline"))
    ap.add_argument("--force", default="", help="evaluation only: symbols forced into the queue "
                    "at the start, e.g. HC (a plan run through the real graph)")
    ap.add_argument("--ignore-predictions", action="store_true",
                    help="evaluation only: predictions never reach the queue (with --force)")
    ap.add_argument("--force-when", type=int, default=0, metavar="N",
                    help="evaluation only: force the --force symbols when the controller starts "
                    "its N-th action (0: at the start), predictions still flowing")
    ap.add_argument("--arg", action="append", default=[], metavar="NAME:=VALUE",
                    help="extra launch argument, e.g. queue_rule:=debounce (repeatable)")
    ap.add_argument("-p", "--param", action="append", default=[], metavar="NODE.PARAM:=VALUE",
                    help="node parameter override for the launcher, e.g. "
                    "symbol_predictor.flicker.min_len:=3 (repeatable)")
    ap.add_argument("--no-video", action="store_true", help="skip camera.mp4 (saves CPU)")
    ap.add_argument("--run-dir", default="", help="default: runs/<UTC time>-<task>-s<seed>; "
                    "refused when it already holds a run, unless --overwrite")
    ap.add_argument("--overwrite", action="store_true",
                    help="replace the earlier run's files in --run-dir (other files stay)")
    ap.add_argument("--domain-id", type=int, default=None)
    ap.add_argument("--startup-timeout", type=float, default=180.0, help="wall seconds")
    a = ap.parse_args(argv)
    from sil_common import contract
    try:
        contract.task_spec(a.task)
    except ValueError as e:
        ap.error(str(e))
    if a.rtf <= 0 or a.time_limit <= 0:
        ap.error(f"--rtf and --time-limit must be > 0, got {a.rtf}, {a.time_limit}")
    table_syms = contract.symbol_table_for(a.task)
    try:
        table_syms.encode(list(a.force))
    except ValueError as e:
        ap.error(f"--force: {e}")
    if a.force_when < 0:
        ap.error(f"--force-when must be >= 0, got {a.force_when}")
    bad = [x for x in a.arg + a.param if ":=" not in x]
    if bad:
        ap.error(f"--arg / --param need NAME:=VALUE, got {', '.join(bad)}")
    if a.scenario and not Path(a.scenario).is_file():
        ap.error(f"scenario file {a.scenario} does not exist")
    table = "blocks" if a.task == "BLOCKS" else "manip"
    a.embedding = a.embedding or f"{a.models}/embedding_{table}.pt"
    # BLOCKS: the IMU labels give `_` while the arm approaches a block, so the robot runs the
    # model trained on next-action targets, and perception must report the blocks.
    a.predictor = a.predictor or f"{a.models}/{a.task}/seq2seq_sl20" + (
        "_next.pt" if a.task == "BLOCKS" else ".pt")
    if a.task == "BLOCKS" and not any(x.startswith("perception.objects:=") for x in a.param):
        blocks = ",".join(f"block_{c}" for c in contract.BLOCK_COLOURS.values())
        a.param.append(f"perception.objects:=[{blocks}]")
    # Each block is placed once: the predictor masks every block already done (not only the
    # last), which stopped it re-placing finished blocks (docs/evaluation.md).
    if a.task == "BLOCKS" and not any(x.startswith("symbol_predictor.mask.mask_all_done:=")
                                      for x in a.param):
        a.param.append("symbol_predictor.mask.mask_all_done:=true")
    need = [a.embedding, a.predictor] + ([f"{a.models}/primitives"] if a.primitives == "learned"
                                         else [])
    missing = [p for p in need if not Path(p).exists()]
    if missing:
        ap.error(f"missing model files: {', '.join(missing)} (train them with `make train`, or "
                 f"pass --embedding/--predictor/--primitives linear_baseline)")
    a.run_dir = Path(a.run_dir or REPO / "runs" / datetime.now(timezone.utc).strftime(
        f"%Y%m%d-%H%M%S-{a.task}-s{a.seed}"))
    earlier = [n for n in RUN_OUTPUTS if (a.run_dir / n).exists()]
    if earlier and not a.overwrite:
        ap.error(f"run dir {a.run_dir} already holds a run ({', '.join(earlier)}); choose "
                 f"another --run-dir or pass --overwrite to replace it")
    return a


def clear_run(run_dir: Path) -> None:
    """Remove an earlier run's files (--overwrite), so none of them is taken for this run's."""
    import shutil
    for name in RUN_OUTPUTS:
        path = run_dir / name
        if path.is_dir():
            shutil.rmtree(path)
        elif path.exists():
            path.unlink()


def main(argv=None) -> int:
    a = parse(argv)
    from tqdm import tqdm

    from sil_tools.launcher import default_domain_id, stop_launched
    from sil_tools.report import make_report

    a.run_dir.mkdir(parents=True, exist_ok=True)
    clear_run(a.run_dir)
    domain = a.domain_id if a.domain_id is not None else default_domain_id()
    env = graph_env(domain)
    args = ["--task", a.task, "--seed", str(a.seed), "--rtf", str(a.rtf), "--record",
            "--run-dir", str(a.run_dir), "--log-dir", str(a.run_dir / "logs"), "--no-color",
            "--domain-id", str(domain), f"embedding:={a.embedding}", f"predictor:={a.predictor}",
            f"primitives:={a.primitives}"] + (["--scenario", a.scenario] if a.scenario else []) + (
                ["queue_rule:=debounce", "queue_min_repeats:=1000000"] if a.ignore_predictions
                else []) + a.arg + [x for p in a.param for x in ("-p", p)]
    print(f"run_episode: task {a.task}, seed {a.seed}, rtf {a.rtf}, run dir {a.run_dir}")
    log_path = a.run_dir / "launch.log"
    launcher = start_graph("launch/graph.yaml", args, env, log_path)
    mon = Monitor()
    reached_since, t0_wall = None, time.monotonic()
    try:
        try:
            wait_for_clock(mon, launcher, log_path, t0_wall, a.startup_timeout)
        except RuntimeError as e:
            raise SystemExit(f"run_episode: {e}") from None
        to_force, forced_at = a.force, None
        while mon.force.get_subscription_count() == 0 and to_force:
            mon.spin(0.2)

        def force_if_due():
            nonlocal to_force, forced_at
            if to_force and len(mon.ctrl.get("executed", [])) >= a.force_when:
                from std_msgs.msg import String
                for sym in to_force:
                    mon.force.publish(String(data=sym))
                print(f"forced {' '.join(to_force)} into the queue at {mon.sim_time():.2f} s sim "
                      f"(evaluation only)")
                to_force, forced_at = "", round(mon.sim_time(), 3)
        force_if_due()
        with tqdm(total=round(a.time_limit), unit="sim s", dynamic_ncols=True) as bar:
            def step(t):
                nonlocal reached_since
                force_if_due()
                bar.n = min(round(t), bar.total)
                bar.set_postfix_str(mon.line())
                if not mon.goal.get("goal_reached"):
                    reached_since = None
                    return None
                reached_since = reached_since if reached_since is not None else t
                return "goal reached" if t - reached_since >= a.settle else None
            why = watch(mon, launcher, a.time_limit, step, lambda: 0.5 if not to_force else 0.05)
    finally:
        mon.close()
        stop_launched(launcher)
    wall = time.monotonic() - t0_wall
    summary = make_report(a.run_dir, video=not a.no_video)
    summary.update(stop_reason=why, wall_s=round(wall, 1),
                   **({"forced": a.force, "forced_at_s": forced_at} if a.force else {}))
    (a.run_dir / "summary.json").write_text(json.dumps(summary, indent=2) + "\n")
    print(f"episode ended: {why}")
    if launcher.returncode:
        print(failure("the launcher reported:", log_path))
    print(f"  goal reached : {summary['goal_reached']} "
          f"(first at {summary['goal_first_reached_s']} s sim)")
    print(f"  duration     : {summary['duration_s']:.1f} s sim, {wall:.0f} s wall")
    print(f"  executed     : {summary['symbols'] or '-'}")
    print(f"  predicted    : {summary['predicted_compact'] or '-'}")
    print(f"  run files    : {a.run_dir}/(run.mcap, camera.mp4, timeline.png, summary.json, logs/)")
    print(json.dumps({k: summary[k] for k in ("goal_reached", "duration_s", "symbols", "run_dir")}))
    return 0


if __name__ == "__main__":
    sys.exit(main())

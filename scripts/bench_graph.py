#!/usr/bin/env python3
"""`make bench-graph`: timing of the running node graph with both cores loaded.

Launches launch/graph.yaml (task C, sim time) plus --load CPU hogs, keeps the arm moving by
forcing a symbol sequence into the queue (predictions are kept out of it: with random model
files they mean nothing), and measures for --duration wall seconds:

- control period: the sim-time stamps of consecutive /dsp_controller/tick messages (the
  controller's tick times, moving or not) against 1/20 s: p50/p99/max abs error, for the
  lockstep simulator (the default) and the free-running one;
- symbol loop rate (per sim second) and camera-frame-to-symbol latency: the
  /symbol_predictor/symbol_stamped's publication minus the colour frame's (DDS source
  timestamps, wall clock): transport + embedding + one model step;
- real-time factor (sim seconds per wall second) and CPU per node (/proc): % of one core, and
  CPU seconds per sim second, the figure that does not depend on what else the cores run.

The jitter and latency runs share the cores with --load CPU hogs, paced at --rtf. The headline
real-time factor comes from a third run: lockstep, no hogs, paced at --speed-rtf (faster than
the graph can go), i.e. how fast a closed loop runs on two cores of its own.

Uses the shipped models when they exist (models/embedding_manip.pt, models/C/seq2seq_sl20.pt,
models/primitives/), else small random ones through the checkpoint API and the linear DS
baseline (said so in the output). Writes results/graph/bench_graph.{png,json}; the last line
printed is one JSON object.
"""
from __future__ import annotations

import argparse
import json
import multiprocessing as mp
import os
import re
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
FORCE = ("H", "C", "#", "G", "A", "#")


def _hog(stop):
    while not stop.is_set():
        sum(i * i for i in range(10000))


def cpu_seconds(pid: int) -> float | None:
    try:
        f = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
        return (int(f[11]) + int(f[12])) / os.sysconf("SC_CLK_TCK")
    except (FileNotFoundError, ProcessLookupError, IndexError):
        return None


def models(tmp: Path) -> tuple[list[str], str]:
    shipped = [REPO / "models/embedding_manip.pt", REPO / "models/C/seq2seq_sl20.pt"]
    prims = "learned" if (REPO / "models/primitives").is_dir() else "linear_baseline"
    if all(p.is_file() for p in shipped):
        return [f"embedding:={shipped[0]}", f"predictor:={shipped[1]}",
                f"primitives:={prims}"], f"shipped models, {prims} primitives"
    sys.path.insert(0, str(REPO / "tests"))
    from ros_fixtures.graph_models import write_random_models
    m = write_random_models(tmp)
    return [f"embedding:={m['embedding']}", f"predictor:={m['predictor']}",
            f"primitives:={prims}"], f"RANDOM model files (no shipped models), {prims} primitives"


def _ms(v) -> str:
    return "n/a" if v is None else f"{v:.1f} ms"


def start_graph(a, lockstep: bool, model_args, domain, rtf: float):
    """The launcher as a child process, and what it prints: every line, and each node's pid (for
    its CPU time) as the launcher reports it."""
    launcher = subprocess.Popen(
        [sys.executable, str(REPO / "scripts/launch.py"), str(REPO / "launch/graph.yaml"),
         "--task", "C", "--seed", "0", "--rtf", str(rtf), "--domain-id", str(domain),
         "--no-color", "queue_rule:=debounce", "queue_min_repeats:=1000000",
         f"lockstep:={'true' if lockstep else 'false'}", *model_args, *a.launch_arg,
         *(["--record", "--run-dir", tempfile.mkdtemp(prefix="bench_graph_run_")]
           if a.record else [])],
        stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, start_new_session=True)
    pids: dict[str, int] = {}
    lines: list[str] = []

    def read():
        for line in launcher.stdout:
            lines.append(line.rstrip())
            m = re.match(r"\[launcher\] started (\w+) pid (\d+)", line)
            if m:
                pids[m.group(1)] = int(m.group(2))
    threading.Thread(target=read, daemon=True).start()
    return launcher, pids, lines


def subscribe(node, rec: dict):
    """Record, while ``rec["measuring"]``, the controller's tick stamps, trajectory messages and
    the stamps of frames and symbols; returns the queue's force publisher."""
    from sil_common.msg_convert import stamp_to_ns
    from sil_common.node_utils import contract_publisher, contract_subscription

    def on_tick(msg):
        if rec["measuring"]:
            rec["traj"].append((stamp_to_ns(msg.stamp), time.monotonic()))

    # Latency from the DDS source timestamps (the publishers' system clock, one host): when the
    # bridge published the frame and when the predictor published its symbol; this process's
    # own scheduling does not enter.
    def on_frame(msg, info):
        if rec["measuring"]:
            rec["frames"][stamp_to_ns(msg.header.stamp)] = info["source_timestamp"] * 1e-9

    def on_symbol(msg, info):
        if rec["measuring"]:
            rec["symbols"].append((stamp_to_ns(msg.stamp), info["source_timestamp"] * 1e-9))
    contract_subscription(node, "controller_tick", on_tick)
    contract_subscription(node, "joint_trajectory",
                          lambda m: rec.__setitem__("moves", rec["moves"] + rec["measuring"]))
    contract_subscription(node, "color_image", on_frame)
    contract_subscription(node, "symbol_stamped", on_symbol)
    return contract_publisher(node, "queue_force")


def wait_for_graph(node, force, launcher, lines) -> None:
    """Spin until sim time runs and the queue listens to forced symbols; exit with the
    launcher's errors if the graph dies or takes over 240 s."""
    import rclpy

    from sil_tools.launcher import launch_errors
    t0 = time.monotonic()
    while node.get_clock().now().nanoseconds == 0 or force.get_subscription_count() == 0:
        rclpy.spin_once(node, timeout_sec=0.2)
        if launcher.poll() is not None or time.monotonic() - t0 > 240:
            print("\n".join(lines[-30:]))
            raise SystemExit("\n".join(["the graph did not start", *launch_errors(
                "\n".join(lines))]))
    for _ in range(10):
        rclpy.spin_once(node, timeout_sec=0.1)


def measure(node, rec: dict, pids: dict, duration: float) -> dict:
    """Spin for ``duration`` wall seconds with ``rec`` recording; the sim and wall time that
    passed, and each node's CPU seconds over it and before it (start-up)."""
    import rclpy
    from tqdm import tqdm
    cpu0 = {n: cpu_seconds(p) for n, p in pids.items()}
    sim0, wall0 = node.get_clock().now().nanoseconds, time.monotonic()
    rec["measuring"] = True
    with tqdm(total=int(duration), unit="s", desc="measuring") as bar:
        while (el := time.monotonic() - wall0) < duration:
            rclpy.spin_once(node, timeout_sec=0.05)
            if int(el) > bar.n:
                bar.update(int(el) - bar.n)
    rec["measuring"] = False
    wall = time.monotonic() - wall0
    sim = (node.get_clock().now().nanoseconds - sim0) * 1e-9
    cpu_s = {n: cpu_seconds(p) - cpu0[n] for n, p in pids.items()
             if cpu0.get(n) is not None and cpu_seconds(p) is not None}
    return {"wall": wall, "sim": sim, "cpu_s": cpu_s,
            "startup_cpu": sum(v for v in cpu0.values() if v is not None)}


def summarize(rec: dict, span: dict, lockstep: bool):
    """Control periods (ms), camera-to-symbol latencies (ms) and the run's figures."""
    ts = np.array([t for t, _ in rec["traj"]], dtype=np.int64)
    periods = np.diff(ts) * 1e-6 if len(ts) > 1 else np.zeros(0)
    err = np.abs(periods - 50.0)
    lat = np.array([(w - rec["frames"][s]) * 1e3 for s, w in rec["symbols"] if s in rec["frames"]])
    sim, wall, cpu_s = span["sim"], span["wall"], span["cpu_s"]
    cpu = {n: v / wall * 100 for n, v in cpu_s.items()}
    return periods, lat, {
        "lockstep": lockstep,
        "control_periods": int(len(periods)), "trajectory_messages": rec["moves"],
        "control_period_p50_abs_err_ms": float(np.percentile(err, 50)) if len(err) else None,
        "control_period_p99_abs_err_ms": float(np.percentile(err, 99)) if len(err) else None,
        "control_period_max_abs_err_ms": float(err.max()) if len(err) else None,
        "control_periods_off_by_1ms_or_more": int(np.sum(err >= 1.0)),
        "symbol_rate_hz_sim": len(rec["symbols"]) / sim if sim > 0 else None,
        "symbol_rate_hz_wall": len(rec["symbols"]) / wall,
        "camera_to_symbol_ms_median": float(np.median(lat)) if len(lat) else None,
        "camera_to_symbol_ms_p90": float(np.percentile(lat, 90)) if len(lat) else None,
        "rtf": sim / wall, "cpu_percent_per_node": {k: round(v, 1) for k, v in cpu.items()},
        # load-independent: what one sim second costs each node, whatever else runs
        "cpu_s_per_sim_s": {k: round(v / sim, 4) for k, v in cpu_s.items()} if sim > 0 else {},
        "cpu_s_per_sim_s_total": round(sum(cpu_s.values()) / sim, 4) if sim > 0 else None,
        # what starting the graph cost (imports, model loading), paid once per launch
        "startup_cpu_s": round(span["startup_cpu"], 1),
    }


def run_once(a, lockstep: bool, model_args, domain, rtf: float, load: int):
    """One launch of the graph, measured for ``a.duration`` wall seconds beside ``load`` CPU
    hogs: (control periods, latencies, figures)."""
    import rclpy
    from rclpy.parameter import Parameter
    from std_msgs.msg import String

    from sil_tools.launcher import stop_launched
    launcher, pids, lines = start_graph(a, lockstep, model_args, domain, rtf)
    rclpy.init(args=[])
    node = rclpy.create_node("bench_graph", parameter_overrides=[
        Parameter("use_sim_time", Parameter.Type.BOOL, True)])
    rec = {"traj": [], "frames": {}, "symbols": [], "measuring": False, "moves": 0}
    force = subscribe(node, rec)
    stop = mp.Event()
    hogs = []
    try:
        wait_for_graph(node, force, launcher, lines)
        for s in FORCE:
            force.publish(String(data=s))
        hogs = [mp.Process(target=_hog, args=(stop,), daemon=True) for _ in range(load)]
        for h in hogs:
            h.start()
        span = measure(node, rec, pids, a.duration)
    finally:
        stop.set()
        for h in hogs:
            h.join(5)
        node.destroy_node()
        rclpy.try_shutdown()
        stop_launched(launcher)
        if a.log:
            Path(a.log).write_text("\n".join(lines) + "\n")
    return summarize(rec, span, lockstep)


def parse(argv):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--duration", type=float, default=40.0, help="wall seconds measured")
    ap.add_argument("--rtf", type=float, default=3.0, help="target real-time factor")
    ap.add_argument("--load", type=int, default=2, help="CPU hog processes during the run")
    ap.add_argument("--speed-rtf", type=float, default=10.0,
                    help="pace of the real-time-factor run (lockstep, no hogs): above what the "
                         "graph can do, so the run goes as fast as the graph allows; 0 skips it")
    ap.add_argument("--domain-id", type=int, default=None)
    ap.add_argument("--out", default=str(REPO / "results" / "graph"))
    ap.add_argument("--modes", choices=("both", "lockstep", "free"), default="both",
                    help="which simulator modes to measure (results/ is written only for both)")
    ap.add_argument("--launch-arg", action="append", default=[],
                    help="extra launcher argument, e.g. '-p=sim_bridge.clock_steps:=2' (A/B runs)")
    ap.add_argument("--record", action="store_true",
                    help="record the run as run_episode.py does (the recorder's CPU counts too)")
    ap.add_argument("--log", default="", help="FILE: write the graph's console output there")
    ap.add_argument("--profile", default="",
                    help="DIR: cProfile every node into DIR/<mode>/<node>.prof (SIL_PROFILE)")
    a = ap.parse_args(argv)
    if a.duration <= 5 or a.rtf <= 0 or a.load < 0 or a.speed_rtf < 0:
        ap.error("need --duration > 5, --rtf > 0, --load >= 0, --speed-rtf >= 0")
    return a


def write_one_mode(a, res: dict, model_note: str) -> None:
    """A single simulator mode's figures, in a file of their own (results/ is for both)."""
    res = dict(res, models=model_note, rtf_target=a.rtf, cpu_hogs=a.load)
    out = Path(a.out) / f"bench_graph_{a.modes}_rtf{a.rtf:g}.json"
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(res, indent=2) + "\n")
    print(json.dumps({k: res[k] for k in ("control_period_p99_abs_err_ms", "rtf",
                                          "camera_to_symbol_ms_median",
                                          "cpu_s_per_sim_s_total")}))


def combine(a, runs: dict, speed: dict | None, model_note: str) -> dict:
    """The lockstep run's figures, with the free-running and the unloaded speed run's beside."""
    res = runs[True][2]
    res_free = runs[False][2]
    res.update(models=model_note, rtf_paced=a.rtf, cpu_hogs=a.load,
               free_running=res_free,
               control_period_p99_abs_err_ms_free=res_free["control_period_p99_abs_err_ms"])
    # Headline `rtf`: the unloaded run; `rtf_loaded`: the lockstep run beside the hogs.
    res["rtf_loaded"] = res["rtf"]
    if speed is not None:
        res.update(rtf=speed["rtf"], rtf_target=3.0, speed_run=speed,
                   camera_to_symbol_ms_median_unloaded=speed["camera_to_symbol_ms_median"],
                   control_period_p99_abs_err_ms_unloaded=speed["control_period_p99_abs_err_ms"])
    return res


def plot(a, runs: dict, res: dict, model_note: str, path: Path) -> None:
    """Control-period histograms, the latency histogram and CPU per sim second per node."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    res_free = runs[False][2]
    fig, ax = plt.subplots(1, 3, figsize=(15, 3.6))
    ax[0].hist([runs[True][0], runs[False][0]], bins=40, label=["lockstep", "free-running"],
               color=["tab:blue", "tab:gray"])
    ax[0].legend(fontsize=8)
    ax[0].axvline(50, color="k", ls="--", lw=1)
    ax[0].set(xlabel="control period, sim time (ms)", ylabel="ticks",
              title=f"p99 |err| lockstep {_ms(res['control_period_p99_abs_err_ms'])}, free "
                    f"{_ms(res_free['control_period_p99_abs_err_ms'])}")
    ax[1].hist(runs[True][1], bins=30, color="tab:orange")
    ax[1].set(xlabel="camera frame -> symbol, wall (ms)",
              title=f"median {_ms(res['camera_to_symbol_ms_median'])}, "
                    f"RTF {res['rtf']:.2f}")
    names = list(res["cpu_s_per_sim_s"])
    y = np.arange(len(names))
    for k, (r, lab) in enumerate(((res, "lockstep"), (res_free, "free-running"))):
        ax[2].barh(y + 0.2 - 0.4 * k, [r["cpu_s_per_sim_s"].get(n, 0) for n in names], 0.4,
                   label=lab, color=["tab:blue", "tab:gray"][k])
    ax[2].set_yticks(y, names)
    ax[2].legend(fontsize=8)
    ax[2].set(xlabel="CPU seconds per sim second",
              title=f"total {res['cpu_s_per_sim_s_total']:.2f} (lockstep)")
    fig.suptitle(f"bench-graph ({a.load} CPU hogs, paced at {a.rtf:g}x; RTF from the unloaded run; "
                 f"{model_note})", fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=110)


def print_report(a, res: dict, speed: dict | None) -> None:
    for r in (res, res["free_running"]):
        print(f"[{'lockstep' if r['lockstep'] else 'free-running'}] control period (sim time): "
              f"{r['control_periods']} periods, |err| p50 {r['control_period_p50_abs_err_ms']} ms, "
              f"p99 {r['control_period_p99_abs_err_ms']} ms, max "
              f"{r['control_period_max_abs_err_ms']} ms; RTF {r['rtf']:.2f}; camera->symbol "
              f"median {r['camera_to_symbol_ms_median']} ms")
    print(f"headline (lockstep, the default) control period: {res['control_periods']} periods, |err| p50 "
          f"{res['control_period_p50_abs_err_ms']} ms, p99 {res['control_period_p99_abs_err_ms']}"
          f" ms, max {res['control_period_max_abs_err_ms']} ms (target p99 <= 5 ms)")
    print(f"symbol loop: {res['symbol_rate_hz_sim']} Hz per sim s, {res['symbol_rate_hz_wall']:.2f}"
          f" Hz wall; camera->symbol median {res['camera_to_symbol_ms_median']} ms, p90 "
          f"{res['camera_to_symbol_ms_p90']} ms (target median <= 30 ms)")
    if speed is not None:
        print(f"real-time factor of the lockstep closed loop on unloaded cores, paced at "
              f"{a.speed_rtf:g}x: {res['rtf']:.2f} (target >= 3); control period p99 |err| "
              f"{speed['control_period_p99_abs_err_ms']} ms; camera->symbol median "
              f"{speed['camera_to_symbol_ms_median']} ms; "
              f"{speed['cpu_s_per_sim_s_total']} CPU-s per sim-s")
    print(f"real-time factor beside {a.load} CPU hogs, paced at {a.rtf:g}x: "
          f"{res['rtf_loaded']:.2f}")
    print("CPU per node (% of one core): " + ", ".join(
        f"{k} {v:.0f}" for k, v in res["cpu_percent_per_node"].items()))
    print(f"CPU per sim second (CPU-s / sim-s, load-independent): total "
          f"{res['cpu_s_per_sim_s_total']}: " + ", ".join(
              f"{k} {v:.3f}" for k, v in res["cpu_s_per_sim_s"].items()))


def main(argv=None) -> int:
    a = parse(argv)
    from sil_tools.launcher import default_domain_id, discovery_env
    domain = a.domain_id if a.domain_id is not None else default_domain_id()
    # The monitor node in this process joins the graph the way the launched nodes do.
    os.environ.update(ROS_DOMAIN_ID=str(domain), **discovery_env("LOCALHOST"))
    tmp = Path(tempfile.mkdtemp(prefix="bench_graph_"))
    model_args, model_note = models(tmp)
    print(f"bench-graph: {model_note}; rtf {a.rtf}; {a.load} CPU hogs; domain {domain}")
    runs = {}
    for lockstep in {"both": (True, False), "lockstep": (True,), "free": (False,)}[a.modes]:
        mode = "lockstep" if lockstep else "free-running"
        print(f"--- {mode} simulator")
        if a.profile:
            os.environ["SIL_PROFILE"] = str(Path(a.profile).resolve() / mode)
        runs[lockstep] = run_once(a, lockstep, model_args, domain, a.rtf, a.load)
        print(json.dumps(runs[lockstep][2]))
    speed = None
    if a.modes == "both" and a.speed_rtf > 0:
        # The jitter runs share the cores with hogs, as the targets ask; how fast the graph can
        # run a closed loop is a separate question, asked of the lockstep default on cores it
        # has to itself (whatever else this machine runs still counts against it).
        print(f"--- real-time factor: lockstep, no CPU hogs, paced at {a.speed_rtf:g}x")
        if a.profile:
            os.environ["SIL_PROFILE"] = str(Path(a.profile).resolve() / "speed")
        speed = run_once(a, True, model_args, domain, a.speed_rtf, 0)[2]
        print(json.dumps(speed))
    if a.modes != "both":
        write_one_mode(a, runs[lockstep][2], model_note)
        return 0
    res = combine(a, runs, speed, model_note)
    fig_path = Path(a.out)
    fig_path.mkdir(parents=True, exist_ok=True)
    plot(a, runs, res, model_note, fig_path / "bench_graph.png")
    (fig_path / "bench_graph.json").write_text(json.dumps(res, indent=2) + "\n")
    print_report(a, res, speed)
    print(f"figures: {fig_path / 'bench_graph.png'}")
    print(json.dumps({k: res[k] for k in ("control_period_p99_abs_err_ms",
                                          "control_period_p99_abs_err_ms_free",
                                          "camera_to_symbol_ms_median", "rtf", "rtf_loaded",
                                          "symbol_rate_hz_sim", "control_periods",
                                          "cpu_s_per_sim_s_total")}))
    return 0


if __name__ == "__main__":
    sys.exit(main())

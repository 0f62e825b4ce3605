"""Benchmark of the 20 Hz controller core in the PyBullet world (no ROS).

Random scenes per task; the task planner's action order (each manipulation action preceded by
its approach symbol, as the demonstrations are labelled), then ``#``; every symbol run by
``Controller`` until it ends. Reports per-symbol success and final error, the task goal rate,
and the compute time of one control step (p50/p99; target p99 <= 5 ms). Object poses are the world's ground truth here: the benchmark measures the
controller and its primitives, not perception.

    python -m sim_bridge.offline.bench_controller [--episodes 4] [--tasks C,ABC,ABCDEF,BLOCKS]
        [--models models/primitives | --baseline linear] [--out results/primitives]

It runs the learned primitives in ``--models`` (missing or corrupt files are an error naming the
file); ``--baseline linear`` runs the linear stable DS stand-in instead.
The last line printed is one JSON object of headline figures.
"""
from __future__ import annotations

import argparse
import json
import time
from collections import defaultdict
from pathlib import Path

import numpy as np

from dsp_primitives.controller import Controller, ControllerConfig, LinearDS, ObjectObs, Status
from dsp_primitives.library import all_ds_names, load_primitives, places_from_layout, primitive_spec
from sil_common import contract


def run_symbol(world, ctrl: Controller, symbol: str, max_s: float = 30.0,
               step_times: list | None = None, step_cpu: list | None = None, on_tick=None):
    """Run one symbol's primitive in ``world`` at the control rate until it ends.

    Returns (final ControlOutput, log of (phase, world.grasped_object(), error) per tick). Ground-truth
    object poses stand in for perception. ``step_times`` / ``step_cpu`` collect each step's
    wall-clock and thread-CPU compute time (the CPU time excludes preemption by other work).
    ``on_tick(out, q)``, if given, sees every tick's output and the joint state it came from.
    """
    steps = int(round(contract.PHYSICS_HZ / ctrl.config.rate_hz))
    ctrl.start(symbol)
    t0, log, out = world.sim_time, [], None
    while world.sim_time - t0 < max_s:
        now = world.sim_time
        objs = {n: ObjectObs(*world.object_pose(n), now, True) for n in world.object_names()}
        q = world.joint_positions()
        tic, cpu = time.perf_counter(), time.thread_time()
        out = ctrl.step(now, q, objs, joint_stamp=now)
        if step_times is not None:
            step_times.append(time.perf_counter() - tic)
            step_cpu.append(time.thread_time() - cpu)
        if on_tick is not None:
            on_tick(out, q)
        if out.q_target is not None:
            world.set_arm_joint_targets(out.q_target)
        if out.gripper is not None:
            world.set_gripper(out.gripper)
        log.append((out.phase, world.grasped_object(), out.error))
        if out.status not in (Status.RUNNING, Status.HOLD):
            return out, log
        world.step(steps)
    ctrl.cancel()
    return out, log


def key_phase_error(symbol: str, table: str, log) -> float:
    """Tool error (m) when the symbol's key phase ended: the placing phase (the one that
    releases), else its last phase (a reach, home)."""
    phases = primitive_spec(symbol, table).phases
    key = next((p.name for p in reversed(phases) if p.on_end == "open"), phases[-1].name)
    errs = [e for ph, _, e in log if ph == key]
    return errs[-1] if errs else float("nan")


def symbols_for(task: str, plan) -> list[str]:
    """What the controller runs for a plan: manipulation actions after their approach symbol
    (as the demonstrations are labelled), block moves as they are; then the terminal symbol."""
    if task == "BLOCKS":
        return list(plan) + [contract.TERMINAL]
    return [s for a in plan for s in (contract.APPROACH_OF[a], a)] + [contract.TERMINAL]


def parse(argv):
    """The command line, checked: (arguments, task list)."""
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--episodes", type=int, default=4, help="scenes per task")
    ap.add_argument("--tasks", default="C,ABC,ABCDEF,BLOCKS")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--models", default="models/primitives")
    ap.add_argument("--baseline", choices=["linear"], default=None,
                    help="run the linear DS stand-in instead of the learned primitives")
    ap.add_argument("--out", default="results/primitives")
    args = ap.parse_args(argv)
    tasks = [t for t in args.tasks.split(",") if t]
    for t in tasks:
        if t not in contract.ALL_TASKS:
            raise SystemExit(f"--tasks: {t!r} is not a task ({', '.join(contract.ALL_TASKS)})")
    if args.episodes < 1:
        raise SystemExit(f"--episodes must be >= 1, got {args.episodes}")
    return args, tasks


def main(argv=None) -> dict:
    args, tasks = parse(argv)
    from tqdm import tqdm
    from sil_common import task_model
    from sim_bridge import assets, goals
    from sim_bridge.scenario import sample_scenario
    from sim_bridge.world import World

    if args.baseline == "linear":
        prims, kind = {n: LinearDS() for n in all_ds_names()}, "linear-baseline"
    else:
        try:
            prims, kind = load_primitives(args.models), "learned"
        except (FileNotFoundError, ValueError) as e:
            raise SystemExit(f"--models: {e} (fit them: make train-primitives; or pass "
                             f"--baseline linear)") from None
    rng = np.random.default_rng(args.seed)
    world = World()
    # '#' returns to the world's rest pose, as the demonstrator does.
    cfg = ControllerConfig(home_q=assets.HOME_Q, cabinet_front_x=assets.CAB_FRONT)
    ctrls = {t.name: Controller(prims, places_from_layout(), cfg, table=t.name)
             for t in (contract.MANIP_TABLE, contract.BLOCK_TABLE)}
    per_sym = defaultdict(lambda: {"n": 0, "ok": 0, "err": [], "fail": defaultdict(int)})
    goal_ok, step_times, step_cpu = defaultdict(list), [], []
    jobs = [t for t in tasks for _ in range(args.episodes)]
    for k, task in enumerate(tqdm(jobs, desc="episodes")):
        sc = sample_scenario(task, rng)
        world.reset(sc)
        table = contract.symbol_table_for(task).name
        ctrl = ctrls[table]
        ctrl.reset()
        plan = task_model.plan(task, task_model.state_from_scenario(sc.to_dict()), rng)
        ok = True
        for sym in symbols_for(task, plan):
            out, log = run_symbol(world, ctrl, sym, step_times=step_times, step_cpu=step_cpu)
            rec = per_sym[(table, sym)]
            rec["n"] += 1
            if out is not None and out.status is Status.DONE:
                rec["ok"] += 1
                rec["err"].append(key_phase_error(sym, table, log))
            else:
                # status@phase: which phase of the primitive failed, for the diagnosis
                rec["fail"][f"{out.status.value}@{out.phase}" if out else "timeout"] += 1
                if out is not None:
                    tqdm.write(f"episode {k} {task} {sym}: {out.status.value} - {out.message}")
                ok = False
                break
        world.step(60)
        goal_ok[task].append(ok and goals.goal_reached(task, world))
    world.close()

    ms, cpu_ms = np.array(step_times) * 1e3, np.array(step_cpu) * 1e3
    print(f"\nprimitives: {kind}; {len(jobs)} episodes, {len(ms)} control steps")
    print("final err: tool error when the placing phase (else the last phase) ended")
    print(f"{'sym':>7} {'meaning':<22} {'runs':>5} {'success':>8} {'final err mm':>13}  failures")
    rows = {}
    order = [(t.name, s) for t in (contract.MANIP_TABLE, contract.BLOCK_TABLE)
             for s in t.symbols + (contract.TERMINAL,)]
    for table, sym in sorted(per_sym, key=order.index):
        r = per_sym[(table, sym)]
        rate = r["ok"] / r["n"]
        err = 1e3 * float(np.mean(r["err"])) if r["err"] else float("nan")
        key = sym if table == contract.MANIP_TABLE.name else f"blocks:{sym}"
        rows[key] = {"runs": r["n"], "success": rate, "final_err_mm": err,
                     "failures": dict(r["fail"])}
        print(f"{key:>7} {primitive_spec(sym, table).meaning:<22} {r['n']:>5} {rate:>8.0%} "
              f"{err:>13.1f}  {dict(r['fail']) or ''}")
    for t in tasks:
        print(f"task {t}: goal reached in {np.mean(goal_ok[t]):.0%} of {len(goal_ok[t])}")
    p50, p99 = float(np.percentile(ms, 50)), float(np.percentile(ms, 99))
    c50, c99 = float(np.percentile(cpu_ms, 50)), float(np.percentile(cpu_ms, 99))
    print(f"control step compute, wall clock: p50 {p50:.2f} ms, p99 {p99:.2f} ms, max "
          f"{ms.max():.2f} ms; thread CPU: p50 {c50:.2f} ms, p99 {c99:.2f} ms "
          f"(budget {1e3 / contract.CONTROL_HZ:.0f} ms per tick, target p99 <= 5 ms)")

    out_dir = Path(args.out)
    out_dir.mkdir(parents=True, exist_ok=True)
    runs = sum(r["runs"] for r in rows.values())
    head = {"primitives": kind, "episodes": len(jobs), "steps": int(len(ms)),
            "step_p50_ms": round(p50, 3), "step_p99_ms": round(p99, 3),
            "step_max_ms": round(float(ms.max()), 3), "step_cpu_p50_ms": round(c50, 3),
            "step_cpu_p99_ms": round(c99, 3),
            "symbol_success": round(sum(r["success"] * r["runs"] for r in rows.values()) / runs, 4),
            "goal_rate": {t: float(np.mean(v)) for t, v in goal_ok.items()}}
    (out_dir / "bench_controller.json").write_text(json.dumps({**head, "symbols": rows}, indent=1))
    _plot(ms, cpu_ms, rows, out_dir / "bench_controller.png", kind)
    print(f"wrote {out_dir}/bench_controller.json and .png")
    print(json.dumps(head))
    return head


def _plot(ms, cpu_ms, rows, path, kind) -> None:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    fig, (a, b) = plt.subplots(1, 2, figsize=(11, 3.8))
    bins = np.linspace(0, max(ms.max(), cpu_ms.max()) * 1.02, 70)
    a.hist(ms, bins=bins, color="tab:blue", alpha=0.6, label="wall clock")
    a.hist(cpu_ms, bins=bins, color="tab:orange", alpha=0.6, label="thread CPU")
    for q, c in ((50, "k"), (99, "tab:red")):
        a.axvline(np.percentile(ms, q), color=c, ls="--", label=f"wall p{q} {np.percentile(ms, q):.2f} ms")
    a.set(xlabel="control step compute time (ms)", ylabel="steps", yscale="log",
          title="controller step (20 Hz budget: 50 ms)")
    a.legend()
    syms = list(rows)
    b.bar(syms, [100 * rows[s]["success"] for s in syms], color="tab:green")
    b.tick_params(axis="x", labelrotation=60, labelsize=8)
    for i, s in enumerate(syms):
        b.text(i, 2, str(rows[s]["runs"]), ha="center", color="w", fontsize=8)
    b.set(ylim=(0, 105), ylabel="success (%)", title=f"per symbol ({kind}; runs in bars)")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


if __name__ == "__main__":
    main()

#!/usr/bin/env python3
"""Closed-loop evaluation through the launched graph: the paper's Table 2, Fig. 6, Fig. 11, ablations.

    .venv/bin/python scripts/eval_closed_loop.py [--suite main,perturb,wrong,ablation,multi,blocks]
        [--runs 20] [--tasks C,ABC,ABCD,ABCDEF] [--seed 1000] [--rtf 3.0] [--jobs 1]

Every episode is one `scripts/run_episode.py` run (the whole graph, sim time, its own
ROS_DOMAIN_ID) on a scene drawn from SEED + episode index (seeds 0 and 7 made the training data),
with the learned predictor choosing every action. Episodes are classified from their recordings
(sil_tools.episode_eval: success / recovered / failure, goal from the simulator's physics).
Finished episodes (a summary.json in their run dir) are not run again, so a killed evaluation
continues where it stopped. Writes results/closed_loop/{table2.md, table2.json, bars_<task>.png,
perturbations.png, timelines/, episodes/, mcap/} and ends with ONE JSON line.
"""
from __future__ import annotations

import argparse
import json
import os
import queue
import shutil
import signal
import subprocess
import sys
import threading
import time
from concurrent.futures import ThreadPoolExecutor, as_completed
from dataclasses import asdict, dataclass, replace
from pathlib import Path
from types import MappingProxyType

import numpy as np

from sil_common import contract
from sil_tools import episode_eval as ee

REPO = Path(__file__).resolve().parents[1]
SUITES = ("main", "perturb", "wrong", "ablation", "multi", "blocks")
#: Sim seconds per task: about 3x the longest demonstration (C 14 s, ABC 32 s, ABCD 41 s,
#: ABCDEF 57 s at 10 Hz), since learned primitives move more slowly than the demonstrator.
TIME_LIMITS = MappingProxyType({"C": 60.0, "ABC": 120.0, "ABCD": 150.0, "ABCDEF": 200.0,
                                "BLOCKS": 240.0})
MAIN_ROW = "seq2seq_sl20"
MIN_MOVE = 0.06     # metres an event must move an object within its region


@dataclass(frozen=True)
class EvalConfig:
    runs: int = 20
    # Episodes per perturbation scenario: 4 files x 5 keeps main (80) + perturb (20) within the
    # issue's 60 minutes on 2 cores (about 35 CPU-s per episode, docs/evaluation.md).
    perturb_runs: int = 5
    tasks: tuple[str, ...] = contract.MANIP_TASKS
    seed: int = 1000
    rtf: float = 3.0
    jobs: int = 1
    time_scale: float = 1.0         # multiplies every time limit
    extra_time: float = 1.5         # perturbed and forced-symbol episodes get this much longer
    wrong_symbol: str = "J"         # forced into the queue mid-episode (Fig. 11)
    wrong_when: int = 0             # ... when the controller starts this action (0: mid-plan)
    flicker_min_len: int = 3        # ablation row "with_flicker_filter"
    debounce_repeats: int = 2       # ablation row "with_debounce_queue"
    keep_mcap: int = 2              # recordings copied into the results
    timelines: int = 1              # timeline PNGs copied per table cell
    domain_base: int = 215          # job slots take the first free ROS_DOMAIN_IDs from here
    # Suite blocks: models/BLOCKS/<this>.pt. The Table 1 model (seq2seq_sl20) learnt the IMU
    # labels, which say `_` while the arm approaches a block, so it never starts the robot; the
    # next-action model (train --next-action-targets) names the block to stack next.
    blocks_model: str = "seq2seq_sl20_next"

    def __post_init__(self) -> None:
        if not 1 <= self.runs <= 1000:
            raise ValueError(f"EvalConfig.runs must be in 1..1000, got {self.runs!r}")
        if not 1 <= self.perturb_runs <= 1000:
            raise ValueError(f"EvalConfig.perturb_runs must be in 1..1000, got "
                             f"{self.perturb_runs!r}")
        if not 1 <= self.jobs <= 8:
            raise ValueError(f"EvalConfig.jobs must be in 1..8, got {self.jobs!r}")
        for t in self.tasks:
            if t not in contract.MANIP_TASKS:
                raise ValueError(f"EvalConfig.tasks: {t!r} is not a manipulation task "
                                 f"({', '.join(contract.MANIP_TASKS)}); BLOCKS is --suite blocks")
        for k in ("rtf", "time_scale", "extra_time"):
            if not getattr(self, k) > 0:
                raise ValueError(f"EvalConfig.{k} must be > 0, got {getattr(self, k)!r}")
        contract.MANIP_TABLE.index(self.wrong_symbol)
        if self.wrong_when < 0 or self.flicker_min_len < 1 or self.debounce_repeats < 2:
            raise ValueError(f"EvalConfig: wrong_when >= 0, flicker_min_len >= 1 and "
                             f"debounce_repeats >= 2 needed, got {self.wrong_when}, "
                             f"{self.flicker_min_len}, {self.debounce_repeats}")
        if self.keep_mcap < 0 or self.timelines < 0:
            raise ValueError("EvalConfig.keep_mcap and timelines must be >= 0")
        if not self.blocks_model.replace("_", "").isalnum():
            raise ValueError(f"EvalConfig.blocks_model must be a file stem under models/BLOCKS/, "
                             f"got {self.blocks_model!r}")
        if not 0 <= self.domain_base <= 232 - self.jobs:
            raise ValueError(f"EvalConfig.domain_base must be in 0..{232 - self.jobs}, got "
                             f"{self.domain_base!r}")


@dataclass(frozen=True)
class Row:
    """One table cell's recipe: a suite, a row name, a task, the models and run_episode args."""

    suite: str
    name: str
    task: str
    predictor: str
    embedding: str
    args: tuple[str, ...] = ()
    template: str | None = None     # perturbation scenario file
    limit: float = 60.0
    forced: str = ""

    def missing(self) -> list[str]:
        return [p for p in (self.predictor, self.embedding) if not Path(p).exists()]


def build_rows(cfg: EvalConfig, suites, models: Path, scenarios: Path,
               episode_args: tuple[str, ...] = ()) -> list[Row]:
    def row(suite, name, task, predictor=None, scale=1.0, **kw):
        table = "blocks" if task == "BLOCKS" else "manip"
        return Row(suite, name, task, str(predictor or models / task / f"{MAIN_ROW}.pt"),
                   str(models / f"embedding_{table}.pt"),
                   limit=TIME_LIMITS[task] * cfg.time_scale * scale, **kw)

    # Each row is named for what it changes from the main row: "with_*" adds a component,
    # "no_*" switches one closed-loop rule off (the parameter it sets, where that says it).
    ablations = {
        "seq2seq_sl10": {"predictor": "seq2seq_sl10"}, "seq2seq_sl30": {"predictor": "seq2seq_sl30"},
        "attn_lstm_sl20": {"predictor": "attn_lstm_sl20"}, "tcn_sl20": {"predictor": "tcn_sl20"},
        # the seq2seq that also reads /joint_states (shipped for ABCDEF; the other tasks' rows
        # are skipped for lack of the file unless `make train` was told to train it)
        "seq2seq_joints_sl20": {"predictor": "seq2seq_joints_sl20"},
        "with_flicker_filter": {"args": ("-p", f"symbol_predictor.flicker.min_len:="
                                               f"{cfg.flicker_min_len}")},
        "with_debounce_queue": {"args": ("--arg", "queue_rule:=debounce", "--arg",
                                         f"queue_min_repeats:={cfg.debounce_repeats}")},
        # The closed-loop rules off, one at a time (docs/evaluation.md: the failure each answers)
        "no_retry_failed": {"args": ("-p", "action_queue.retry_failed:=false")},
        "no_recover_home": {"args": ("-p", "action_queue.recover_home:=false")},
        "no_one_slot_queue": {"args": ("-p", "action_queue.max_length:=16")},
        "no_mask_completed": {"args": ("-p", "symbol_predictor.mask.mask_completed:=false")},
        "no_mask_through_approach": {
            "args": ("-p", "symbol_predictor.mask.mask_through_approach:=false")},
        "no_approach_grammar": {"args": ("-p", "symbol_predictor.mask.approach_grammar:=false")},
        "no_approach_first": {"args": ("-p", "symbol_predictor.mask.approach_first:=false")},
        "no_mask_dead_approach": {
            "args": ("-p", "symbol_predictor.mask.mask_dead_approach:=false")},
        "no_home_mask_after_recovery": {
            "args": ("-p", "symbol_predictor.mask.no_done_after_recovery:=false")},
        "no_drop_done_pending": {"args": ("-p", "action_queue.drop_done_pending:=false")},
        "no_home_after_failures": {"args": ("-p", "action_queue.home_after_failures:=0")},
        "no_idle_no_action_mask": {"args": ("-p", "symbol_predictor.mask.idle_no_action_s:=0.0")},
        "no_requeue_standing": {"args": ("-p", "action_queue.requeue_standing:=0")},
        # ... and the approach grammar, recovery and idle rules off together: masking the
        # completed action and retrying from home are all that is left
        "no_grammar_recovery_idle_rules": {"args": (
            "-p", "symbol_predictor.mask.approach_grammar:=false",
            "-p", "symbol_predictor.mask.approach_first:=false",
            "-p", "symbol_predictor.mask.mask_dead_approach:=false",
            "-p", "symbol_predictor.mask.no_done_after_recovery:=false",
            "-p", "symbol_predictor.mask.idle_no_action_s:=0.0",
            "-p", "action_queue.drop_done_pending:=false",
            "-p", "action_queue.home_after_failures:=0",
            "-p", "action_queue.requeue_standing:=0")},
    }
    # Perception reports the manipulation objects unless told otherwise (its config); the block
    # primitives target the blocks ("no recent pose of 'block_yellow'").
    blocks = "[" + ",".join(contract.BLOCK_OBJECTS) + "]"
    rows = []
    for suite in suites:
        if suite == "main":
            rows += [row("main", MAIN_ROW, t) for t in cfg.tasks]
        elif suite == "ablation":
            for name, v in ablations.items():
                rows += [row("ablation", name, t, v.get("predictor") and
                             models / t / f"{v['predictor']}.pt", args=v.get("args", ()))
                         for t in cfg.tasks]
            # BLOCKS with only the last completed block masked (run_episode masks every one)
            # ... and with `_` allowed at rest (masked after 2 s by default)
            rows += [row("ablation", name, "BLOCKS", models / "BLOCKS" / f"{cfg.blocks_model}.pt",
                         args=("-p", f"perception.objects:={blocks}",
                               "-p", f"symbol_predictor.mask.{p}"))
                     for name, p in (("blocks_no_mask_all_done", "mask_all_done:=false"),
                                     ("blocks_no_idle_no_action_mask", "idle_no_action_s:=0.0"))]
        elif suite == "multi":
            rows += [row("multi", "multi_seq2seq_sl20", t, models / "MULTI" / f"{MAIN_ROW}.pt")
                     for t in cfg.tasks]
        elif suite == "wrong":
            w = cfg.wrong_symbol
            rows += [row("wrong", f"forced_{w}", t, scale=cfg.extra_time, forced=w,
                         args=("--force", w)) for t in cfg.tasks]
        elif suite == "blocks":
            rows.append(row("blocks", cfg.blocks_model, "BLOCKS",
                            models / "BLOCKS" / f"{cfg.blocks_model}.pt",
                            args=("-p", f"perception.objects:={blocks}")))
        elif suite == "perturb":
            files = sorted(scenarios.glob("*.yaml"))
            if not files:
                raise ValueError(f"no perturbation scenarios (*.yaml) in {scenarios}")
            for f in files:
                task = load_template(f)["task"]
                rows.append(row("perturb", f.stem, task, scale=cfg.extra_time, template=str(f)))
        else:
            raise ValueError(f"unknown suite {suite!r}; expected some of {', '.join(SUITES)}")
    return [replace(r, args=r.args + tuple(episode_args)) for r in rows]


# -- scenes -----------------------------------------------------------------------------------

def load_template(path: Path) -> dict:
    import yaml
    try:
        d = yaml.safe_load(Path(path).read_text())
    except (OSError, yaml.YAMLError) as e:
        raise ValueError(f"perturbation scenario {path}: {e}") from None
    if not isinstance(d, dict) or "task" not in d or not d.get("events"):
        raise ValueError(f"perturbation scenario {path} needs a task and at least one event")
    from sim_bridge import scenario as scen
    scen.from_dict(d)       # validates it as written
    return d


def scene_for(row: Row, seed: int) -> dict:
    """The episode's scenario (Scenario.to_dict form): sampled from the seed, or the row's
    perturbation template with its unspecified positions drawn from the seed. An event target
    given only as a region is drawn clear of where the other objects start and at least
    MIN_MOVE from where the moved object starts (else the "perturbation" might move nothing)."""
    from sim_bridge import scenario as scen
    if row.template is None:
        return scen.sample_scenario(row.task, np.random.default_rng(seed)).to_dict()
    t = load_template(Path(row.template))
    base = scen.from_dict({**t, "seed": seed, "events": []})
    rng = np.random.default_rng([seed, 1])     # not the stream from_dict drew the scene from
    events = []
    for e in t["events"]:
        e = dict(e)
        to = e.get("to")
        if isinstance(to, dict) and not ("x" in to and "y" in to):
            name = e["move"]
            others = {n: p for n, p in base.objects.items() if n != name}
            start = base.objects[name]
            for _ in range(200):
                pl = scen.draw_free({name: to["region"]}, rng, taken=others)[name]
                if start.region != pl.region or np.hypot(pl.x - start.x, pl.y - start.y) >= MIN_MOVE:
                    break
            else:
                raise ValueError(f"{row.template}: no free spot for {name} in {to['region']} "
                                 f"{MIN_MOVE} m from its start (seed {seed})")
            e["to"] = asdict(pl)
        events.append(e)
    return scen.from_dict({**base.to_dict(), "events": events}).to_dict()


def mid_plan(scene: dict) -> int:
    """The symbol count at the middle of the scene's shortest plan (each action comes with its
    approach, so that is the number of actions): forcing the wrong symbol when the controller
    starts that symbol makes it run mid-episode (after the first approach for task C)."""
    from sil_common import task_model
    return max(1, len(task_model.valid_orders(scene["task"],
                                              task_model.state_from_scenario(scene))[0]))


# -- running ----------------------------------------------------------------------------------

@dataclass
class Job:
    row: Row
    index: int
    seed: int
    run_dir: Path

    @property
    def key(self) -> str:
        return f"{self.row.suite}/{self.row.name}/{self.row.task}/{self.index:03d}"


class Runner:
    """Runs episodes as run_episode.py subprocesses, one ROS domain per job slot."""

    def __init__(self, cfg: EvalConfig, video: bool):
        self.cfg, self.video = cfg, video
        self.slots: queue.Queue = queue.Queue()
        self._locks = []
        for d in claim_domains(cfg.domain_base, cfg.jobs, self._locks):
            self.slots.put(d)
        self.live: set[subprocess.Popen] = set()
        self.lock = threading.Lock()
        self.stopping = False

    def run(self, job: Job) -> dict:
        r = job.row
        job.run_dir.mkdir(parents=True, exist_ok=True)
        scene = scene_for(r, job.seed)
        (job.run_dir / "scenario.json").write_text(json.dumps(scene, indent=1) + "\n")
        domain = self.slots.get()
        try:
            # --overwrite: only unfinished episodes get here, so whatever an interrupted attempt
            # left in the run dir is stale.
            cmd = [sys.executable, str(REPO / "scripts" / "run_episode.py"), "--task", r.task,
                   "--seed", str(job.seed), "--scenario", str(job.run_dir / "scenario.json"),
                   "--rtf", str(self.cfg.rtf), "--time-limit", f"{r.limit:.1f}",
                   "--embedding", r.embedding, "--predictor", r.predictor,
                   "--run-dir", str(job.run_dir), "--overwrite", "--domain-id", str(domain),
                   *r.args] + (
                       [] if self.video else ["--no-video"]) + (
                       ["--force-when", str(self.cfg.wrong_when or mid_plan(scene))]
                       if r.forced else [])
            env = dict(os.environ, ROS_DOMAIN_ID=str(domain), PYTHONUNBUFFERED="1",
                       ROS_AUTOMATIC_DISCOVERY_RANGE=os.environ.get(
                           "ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST"))
            with open(job.run_dir / "episode.log", "w") as log:
                if self.stopping:
                    raise KeyboardInterrupt
                p = subprocess.Popen(cmd, stdout=log, stderr=subprocess.STDOUT, env=env, cwd=REPO,
                                     start_new_session=True, preexec_fn=_interrupt_with_parent)
                with self.lock:
                    self.live.add(p)
                # wait4 gives the CPU time of the episode's whole process tree (the launcher
                # reaps its nodes), a figure that does not depend on the machine's load.
                _, status, ru = os.wait4(p.pid, 0)
                p.returncode = os.waitstatus_to_exitcode(status)
                with self.lock:
                    self.live.discard(p)
            (job.run_dir / "cpu.json").write_text(json.dumps(
                {"cpu_s": round(ru.ru_utime + ru.ru_stime, 1), "rc": p.returncode,
                 "time_limit": r.limit}) + "\n")
        finally:
            self.slots.put(domain)
        return record(job)

    def stop(self) -> None:
        self.stopping = True
        from sil_tools.launcher import stop_launched
        with self.lock:
            live = list(self.live)
        for p in live:
            stop_launched(p)


def claim_domains(base: int, n: int, locks: list) -> list[int]:
    """n ROS domain ids from base up (to 232) that no other evaluation on this host holds: each is
    claimed by an flock on /tmp/sil-eval-domain-<id>.lock, kept (in ``locks``) while we run, so
    two evaluations started side by side never share a domain (their clocks would mix)."""
    import fcntl
    out = []
    for d in range(base, 233):
        f = open(f"/tmp/sil-eval-domain-{d}.lock", "w")
        try:
            fcntl.flock(f, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            f.close()
            continue
        locks.append(f)
        out.append(d)
        if len(out) == n:
            return out
    raise ValueError(f"no {n} free ROS domain ids in {base}..232 (other evaluations hold them)")


def _interrupt_with_parent() -> None:
    # If the evaluation is killed outright, each episode still gets SIGINT (from the kernel),
    # which run_episode turns into an orderly stop of its graph. Runs between fork and exec.
    import ctypes
    try:
        ctypes.CDLL("libc.so.6", use_errno=True).prctl(1, signal.SIGINT)   # PR_SET_PDEATHSIG
    except OSError:
        pass


def done(run_dir: Path) -> bool:
    try:
        return "stop_reason" in ee.load_json(run_dir / "summary.json")
    except (FileNotFoundError, ValueError):
        return False


def record(job: Job) -> dict:
    """The episode's evaluation record (also written to RUN_DIR/eval.json)."""
    r, d = job.row, job.run_dir
    # the limit the episode ran with, even if --time-scale changed since
    ran = ee.load_json(d / "cpu.json") if (d / "cpu.json").is_file() else {}
    limit = ran.get("time_limit", r.limit)
    rec = {"key": job.key, "suite": r.suite, "row": r.name, "task": r.task, "index": job.index,
           "seed": job.seed, "run_dir": str(d), "time_limit": limit,
           "template": r.template and Path(r.template).name}
    if not done(d):
        log = (d / "episode.log").read_text(errors="replace")[-800:] if (
            d / "episode.log").is_file() else ""
        return {**rec, "status": "error", "error": log}
    s = ee.load_json(d / "summary.json")
    scene = ee.load_json(d / "scenario.json")
    # Only the row's own wrong symbol is a forced mistake; a plan forced through
    # --episode-args (plumbing tests) is not.
    forced = [(s["forced_at_s"], r.forced)] if r.forced and s.get("forced_at_s") is not None else []
    ep = ee.episode_from_run(d, scene, limit, forced=forced)
    v = ee.classify(ep)
    # A forced-symbol episode that never reached its N-th action was not forced: not counted.
    rec.update(status="unforced" if r.forced and not forced else "ok", **v.to_dict(), executed="".join(a.symbol for a in ep.actions),
               predicted=s.get("predicted_compact"), duration_s=s.get("duration_s"),
               wall_s=s.get("wall_s"), cpu_s=ran.get("cpu_s"), stop_reason=s.get("stop_reason"),
               events=[{"t": e.t, "label": e.label} for e in ep.events],
               event_expected=bool(scene.get("events")), forced=s.get("forced", ""),
               forced_at=s.get("forced_at_s"))
    (d / "eval.json").write_text(json.dumps(rec, indent=1) + "\n")
    return rec


# -- reporting --------------------------------------------------------------------------------

def pct(x) -> str:
    return "-" if x is None else f"{100 * x:.1f}%"


def cell(recs) -> ee.Tally:
    return ee.tally(r["outcome"] for r in recs if r["status"] == "ok")


def group(recs, *keys):
    out: dict = {}
    for r in recs:
        out.setdefault(tuple(r[k] for k in keys), []).append(r)
    return out


def perturb_stats(recs) -> dict:
    ok = [r for r in recs if r["status"] == "ok"]
    fired = [r for r in ok if r["events"]]
    reached = [r for r in fired if r["outcome"] != "failure"]
    rec_s = [r["recovery_s"] for r in reached if r["recovery_s"] is not None]
    return {"runs": len(ok), "fired": len(fired), "goal": len(reached),
            "goal_rate": len(reached) / len(fired) if fired else None,
            "recovery_s_median": float(np.median(rec_s)) if rec_s else None,
            "recovery_s_mean": float(np.mean(rec_s)) if rec_s else None,
            "task": recs[0]["task"]}


def write_tables(recs, out: Path, cfg: EvalConfig, skipped: dict) -> dict:
    by = group(recs, "suite", "row", "task")
    tasks_order = ["ABCDEF", "ABCD", "ABC", "C"]        # the paper's row order
    L = ["# Closed-loop evaluation (paper Table 2, Fig. 6, Fig. 11, ablations)", "",
         f"Learned predictor choosing every action through the ROS graph in sim time; scenes "
         f"from seed {cfg.seed} + episode index; goal from the simulator's physical state. "
         f"Success = goal in time with a plausible executed sequence; recovered = goal in time "
         f"after a wrong/implausible/failed action or a forced wrong symbol; failure = goal not "
         f"reached in time (docs/evaluation.md). **runs** = episodes behind each cell.", ""]
    J: dict = {"config": asdict(cfg), "time_limits": dict(TIME_LIMITS), "main": {},
               "perturb": {}, "wrong": {}, "ablation": {}, "multi": {}, "blocks": {},
               "errors": sum(r["status"] == "error" for r in recs), "not_run": skipped}
    L += ["## Table 2: robot task execution (seq2seq SL20, the paper's push rule, the shipped "
          "closed-loop rules of docs/evaluation.md)", "",
          "| Method | #Success | #Recovered | #Failure | Accuracy | runs | paper S/R/F | paper accuracy |",
          "|---|---|---|---|---|---|---|---|"]
    for t in tasks_order:
        c = cell(by.get(("main", MAIN_ROW, t), []))
        ps, pr, pf = ee.PAPER_TABLE2[t]
        J["main"][t] = {**c.to_dict(), "paper": {"success": ps, "recovered": pr, "failure": pf,
                                                  "goal_rate": (ps + pr) / 20}}
        k = c.counts
        L.append(f"| Manipulation {t} | {k['success']} | {k['recovered']} | {k['failure']} | "
                 f"{pct(c.goal_rate)} | {c.n} | {ps}/{pr}/{pf} | {pct((ps + pr) / 20)} |")
    pert = {row: perturb_stats(rs) for (s, row, _), rs in by.items() if s == "perturb"}
    if pert:
        L += ["", "## Dynamic interaction (Fig. 6): perturbation events", "",
              "Goal rate over the episodes whose event fired (an `on_action` trigger fires only "
              "if that action is executed, a `when_out` one only once those objects are out of "
              "the cabinet); recovery time = goal time - event time (sim s).", "",
              "| perturbation | task | runs | event fired | goal reached | goal rate | "
              "recovery median (s) | recovery mean (s) |", "|---|---|---|---|---|---|---|---|"]
        for name, p in sorted(pert.items()):
            J["perturb"][name] = p
            f = (lambda x: "-" if x is None else f"{x:.1f}")
            L.append(f"| {name} | {p['task']} | {p['runs']} | {p['fired']} | {p['goal']} | "
                     f"{pct(p['goal_rate'])} | {f(p['recovery_s_median'])} | "
                     f"{f(p['recovery_s_mean'])} |")
    when = f"symbol {cfg.wrong_when}" if cfg.wrong_when else "the middle symbol of the plan"
    for suite, title in (("wrong", f"Forced wrong symbol (Fig. 11): `{cfg.wrong_symbol}` forced "
                                   f"when the controller starts {when}"),
                         ("multi", "Multi-task model (models/MULTI, one set of weights)"),
                         ("blocks", "Block stacking executed by the robot (BLOCKS model)")):
        cells = {(row, t): cell(rs) for (s, row, t), rs in by.items() if s == suite}
        if not cells:
            continue
        L += ["", f"## {title}", "", "| row | task | #Success | #Recovered | #Failure | goal rate "
              "| runs |", "|---|---|---|---|---|---|---|"]
        for (row, t), c in sorted(cells.items()):
            J[suite][f"{row}/{t}"] = c.to_dict()
            k = c.counts
            L.append(f"| {row} | {t} | {k['success']} | {k['recovered']} | {k['failure']} | "
                     f"{pct(c.goal_rate)} | {c.n} |")
    abl = {(row, t): cell(rs) for (s, row, t), rs in by.items()
           if s == "ablation" or (s == "main" and row == MAIN_ROW)}
    if any(k for k in by if k[0] == "ablation"):
        rows = [MAIN_ROW] + sorted({r for r, _ in abl if r != MAIN_ROW})
        L += ["", "## Ablations: goal rate incl. recovered (goal episodes / runs)", "",
              "| row | " + " | ".join(tasks_order) + " |", "|---|" + "---|" * len(tasks_order)]
        for row in rows:
            cs = [abl.get((row, t), ee.Tally()) for t in tasks_order]
            J["ablation"][row] = {t: c.to_dict() for t, c in zip(tasks_order, cs)}
            L.append(f"| {row}{' (main)' if row == MAIN_ROW else ''} | " + " | ".join(
                f"{pct(c.goal_rate)} ({c.counts['success'] + c.counts['recovered']}/{c.n})"
                for c in cs) + " |")
    errs = [r for r in recs if r["status"] != "ok"]
    if errs or skipped:
        L += ["", "## Not counted", ""]
        L += [f"- {r['key']}: " + ("the episode did not finish (see "
                                   f"{r['run_dir']}/episode.log)" if r["status"] == "error" else
                                   "the wrong symbol was never forced (the controller did not "
                                   "reach that action)") for r in errs]
        L += [f"- {k}: not run, missing {', '.join(v)}" for k, v in sorted(skipped.items())]
    ok = [r for r in recs if r["status"] == "ok"]
    cpu = [r["cpu_s"] for r in ok if r.get("cpu_s")]
    L += ["", f"{len(ok)} episodes counted; CPU per episode (whole graph, all processes) "
              f"median {np.median(cpu):.0f} s" if cpu else f"{len(ok)} episodes counted.", ""]
    (out / "table2.md").write_text("\n".join(L))
    (out / "table2.json").write_text(json.dumps(J, indent=1) + "\n")
    return J


def write_bars(recs, out: Path) -> list[Path]:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    paths = []
    by = group([r for r in recs if r["status"] == "ok" and r["suite"] != "perturb"], "task")
    colours = {"success": "#2a9d55", "recovered": "#e9b53f", "failure": "#d1495b"}
    for task, rs in sorted(by.items()):
        cells = {f"{s}/{row}": cell(v) for (s, row), v in group(rs, "suite", "row").items()}
        if task[0] in ee.PAPER_TABLE2:
            cells["paper Table 2"] = ee.Tally(dict(zip(ee.OUTCOMES, ee.PAPER_TABLE2[task[0]])))
        names = sorted(cells, key=lambda n: (not n.startswith("main"), n == "paper Table 2", n))
        fig, ax = plt.subplots(figsize=(1.1 * len(names) + 2.5, 3.6))
        bottom = np.zeros(len(names))
        for o in ee.OUTCOMES:
            v = np.array([cells[n].counts[o] / cells[n].n for n in names])
            ax.bar(range(len(names)), v, bottom=bottom, color=colours[o], label=o)
            bottom += v
        for i, n in enumerate(names):
            ax.text(i, 1.02, f"n={cells[n].n}", ha="center", fontsize=7)
        ax.set_xticks(range(len(names)), [n.replace("/", "\n") for n in names], fontsize=7)
        ax.set_ylim(0, 1.12)
        ax.set_ylabel("fraction of episodes")
        ax.set_title(f"task {task[0]}: closed-loop outcomes", fontsize=10)
        ax.legend(fontsize=7, loc="lower right")
        fig.tight_layout()
        paths.append(out / f"bars_{task[0]}.png")
        fig.savefig(paths[-1], dpi=110)
        plt.close(fig)
    pert = {row: perturb_stats(v) for (row,), v in group(
        [r for r in recs if r["suite"] == "perturb"], "row").items()}
    if pert:
        names = sorted(pert)
        fig, (a1, a2) = plt.subplots(1, 2, figsize=(10, 3.4))
        a1.bar(range(len(names)), [pert[n]["goal_rate"] or 0 for n in names], color="#2a9d55")
        for i, n in enumerate(names):
            a1.text(i, 1.02, f"{pert[n]['goal']}/{pert[n]['fired']}", ha="center", fontsize=7)
        a1.set_ylim(0, 1.12)
        a1.set_ylabel("goal rate (event fired)")
        a2.set_ylabel("recovery time (sim s)")
        for i, n in enumerate(names):
            v = [r["recovery_s"] for r in recs if r["suite"] == "perturb" and r["row"] == n
                 and r["status"] == "ok" and r.get("recovery_s") is not None]
            a2.scatter([i] * len(v), v, color="#264653", s=12)
        a2.set_ylim(bottom=0)
        for a in (a1, a2):
            a.set_xticks(range(len(names)), [n.replace("_", "\n") for n in names], fontsize=7)
            a.set_xlim(-0.6, len(names) - 0.4)
        fig.suptitle("Dynamic interaction (Fig. 6): perturbation events", fontsize=10)
        fig.tight_layout()
        paths.append(out / "perturbations.png")
        fig.savefig(paths[-1], dpi=110)
        plt.close(fig)
    return paths


def export(recs, out: Path, cfg: EvalConfig) -> None:
    """Per-episode records, a few timelines and recordings, into the (small) results dir."""
    for sub in ("episodes", "timelines", "mcap"):
        shutil.rmtree(out / sub, ignore_errors=True)
    for r in recs:
        p = out / "episodes" / r["suite"] / r["row"] / f"{r['task']}-{r['index']:03d}.json"
        p.parent.mkdir(parents=True, exist_ok=True)
        p.write_text(json.dumps(r, indent=1) + "\n")
    ok = sorted((r for r in recs if r["status"] == "ok"),
                key=lambda r: (r["suite"] not in ("perturb", "main"), r["index"], r["key"]))
    (out / "timelines").mkdir(parents=True)
    for (s, row, t), rs in group(ok, "suite", "row", "task").items():
        for r in rs[:cfg.timelines]:
            src = Path(r["run_dir"]) / "timeline.png"
            if src.is_file():
                shutil.copy(src, out / "timelines" / f"{s}-{row}-{t}-{r['index']:03d}.png")
    (out / "mcap").mkdir(parents=True)
    seen = set()
    for r in ok:
        if len(seen) >= cfg.keep_mcap:
            break
        if (r["suite"], r["row"]) in seen:      # a spread of kinds, not one row's episodes
            continue
        seen.add((r["suite"], r["row"]))
        shutil.copy(Path(r["run_dir"]) / "run.mcap",
                    out / "mcap" / f"{r['suite']}-{r['row']}-{r['task']}-{r['index']:03d}.mcap")


# -- main -------------------------------------------------------------------------------------

def parse(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--suite", default="main,perturb",
                    help=f"comma-separated, from {', '.join(SUITES)} (or 'all'); the default is "
                    "the issue's whole evaluation: Table 2 and the perturbations")
    ap.add_argument("--rows", default="", help="comma-separated row names to keep (default: "
                    "every row of the suites), e.g. no_approach_grammar")
    ap.add_argument("--runs", type=int, default=20, help="episodes per table cell")
    ap.add_argument("--perturb-runs", type=int, default=EvalConfig.perturb_runs,
                    help="episodes per perturbation scenario (suite perturb)")
    ap.add_argument("--tasks", default=",".join(contract.MANIP_TASKS))
    ap.add_argument("--seed", type=int, default=1000, help="base seed of the scenes")
    ap.add_argument("--rtf", type=float, default=3.0)
    ap.add_argument("--jobs", type=int, default=1, help="episodes in parallel (own domain each)")
    ap.add_argument("--models", default="models")
    ap.add_argument("--scenarios", default="scenarios", help="perturbation scenario files")
    ap.add_argument("--out", default="results/closed_loop")
    ap.add_argument("--runs-dir", default="runs/closed_loop")
    ap.add_argument("--time-scale", type=float, default=1.0, help="multiplies the time limits")
    ap.add_argument("--video", action="store_true", help="also render camera.mp4 per episode")
    ap.add_argument("--report-only", action="store_true",
                    help="run nothing; rebuild the tables from the episodes on disk")
    ap.add_argument("--episode-args", default="",
                    help="extra run_episode.py arguments for every episode (plumbing tests only, "
                    "e.g. '--force HC --ignore-predictions --primitives linear_baseline')")
    for f in ("wrong_symbol", "wrong_when", "flicker_min_len", "debounce_repeats", "keep_mcap",
              "timelines", "domain_base", "blocks_model"):
        default = EvalConfig.__dataclass_fields__[f].default
        ap.add_argument("--" + f.replace("_", "-"), type=type(default), default=default)
    a = ap.parse_args(argv)
    suites = SUITES if a.suite == "all" else tuple(s for s in a.suite.split(",") if s)
    try:
        cfg = EvalConfig(runs=a.runs, perturb_runs=a.perturb_runs, tasks=tuple(t for t in a.tasks.split(",") if t),
                         seed=a.seed, rtf=a.rtf, jobs=a.jobs, time_scale=a.time_scale,
                         **{f: getattr(a, f) for f in ("wrong_symbol", "wrong_when",
                                                       "flicker_min_len", "debounce_repeats",
                                                       "keep_mcap", "timelines", "domain_base",
                                                       "blocks_model")})
        rows = build_rows(cfg, suites, Path(a.models), Path(a.scenarios),
                          tuple(a.episode_args.split()))
        keep = {x for x in a.rows.split(",") if x}
        if keep - {r.name for r in rows}:
            raise ValueError(f"--rows: no row {', '.join(sorted(keep - {r.name for r in rows}))} "
                             f"in suites {', '.join(suites)}")
        rows = [r for r in rows if not keep or r.name in keep]
    except ValueError as e:
        ap.error(str(e))
    return a, cfg, rows


def plan_jobs(cfg: EvalConfig, rows, runs_dir: Path) -> list:
    """Every episode of the rows: ``cfg.runs`` per cell, ``cfg.perturb_runs`` per perturbation.
    Index-major: an evaluation stopped early leaves every cell with about the same count."""
    return [Job(r, i, cfg.seed + i, runs_dir / r.suite / r.name / r.task / f"{i:03d}")
            for i in range(max(cfg.runs, cfg.perturb_runs)) for r in rows
            if i < (cfg.perturb_runs if r.suite == "perturb" else cfg.runs)]


def main(argv=None) -> int:
    a, cfg, rows = parse(argv)
    from tqdm import tqdm

    t0 = time.monotonic()
    runs_dir, out = Path(a.runs_dir), Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    # reporting needs only the episodes on disk, not the models
    skipped = {} if a.report_only else {f"{r.suite}/{r.name}/{r.task}": r.missing()
                                        for r in rows if r.missing()}
    for k, v in skipped.items():
        print(f"eval: skipping {k}: missing {', '.join(v)}")
    jobs = plan_jobs(cfg, [r for r in rows if f"{r.suite}/{r.name}/{r.task}" not in skipped],
                     runs_dir)
    if a.report_only:
        jobs = [j for j in jobs if j.run_dir.is_dir()]
    todo = [] if a.report_only else [j for j in jobs if not done(j.run_dir)]
    print(f"eval: {len(jobs)} episodes in {len(rows) - len(skipped)} cells, {len(todo)} to run "
          f"({len(jobs) - len(todo)} done before), {cfg.jobs} in parallel, rtf {cfg.rtf}")
    runner = Runner(cfg, a.video)
    print(f"eval: ROS domains {sorted(runner.slots.queue)}")

    def on_signal(signum, frame):
        raise KeyboardInterrupt
    signal.signal(signal.SIGTERM, on_signal)
    try:
        with ThreadPoolExecutor(cfg.jobs) as pool, tqdm(total=len(todo), unit="episode",
                                                        dynamic_ncols=True) as bar:
            futures = {pool.submit(runner.run, j): j for j in todo}
            seen: dict = {}
            try:
                for f in as_completed(futures):
                    try:
                        outcome = f.result().get("outcome", "error")
                    except (OSError, ValueError) as e:  # one broken episode must not stop the rest
                        print(f"eval: {futures[f].key}: {type(e).__name__}: {e}", file=sys.stderr)
                        outcome = "error"
                    seen[outcome] = seen.get(outcome, 0) + 1
                    bar.set_postfix_str(" ".join(f"{k} {v}" for k, v in sorted(seen.items())))
                    bar.update()
            except KeyboardInterrupt:
                for fut in futures:
                    fut.cancel()
                runner.stop()
                raise
    except KeyboardInterrupt:
        print("eval: interrupted; finished episodes are kept, run again to continue",
              file=sys.stderr)
        return 130
    recs = []
    for j in jobs:
        try:
            recs.append(record(j))
        except (FileNotFoundError, ValueError) as e:
            recs.append({"key": j.key, "suite": j.row.suite, "row": j.row.name,
                         "task": j.row.task, "index": j.index, "run_dir": str(j.run_dir),
                         "status": "error", "error": str(e)})
    J = write_tables(recs, out, cfg, skipped)
    write_bars(recs, out)
    export(recs, out, cfg)
    print((out / "table2.md").read_text())
    fired = [r for r in recs if r["status"] == "ok" and r["suite"] == "perturb" and r["events"]]
    headline = {
        "success_rate": {t: v["goal_rate"] for t, v in J["main"].items() if v["n"]},
        "perturbed_success_rate": (sum(r["outcome"] != "failure" for r in fired) / len(fired)
                                   if fired else None),
        "perturbations": {n: {k: p[k] for k in ("fired", "goal_rate", "recovery_s_median")}
                          for n, p in J["perturb"].items()},
        "wrong_symbol_goal_rate": _pooled(J["wrong"]), "multi_success_rate": _pooled(J["multi"]),
        "blocks_success_rate": _pooled(J["blocks"]),
        "episodes": sum(r["status"] == "ok" for r in recs), "errors": J["errors"],
        "cpu_s_median": (float(np.median([r["cpu_s"] for r in recs if r.get("cpu_s")]))
                         if any(r.get("cpu_s") for r in recs) else None),
        "wall_s": round(time.monotonic() - t0, 1)}
    print(json.dumps(headline))
    return 0


def _pooled(cells: dict) -> float | None:
    n = sum(c["n"] for c in cells.values())
    return sum(c["success"] + c["recovered"] for c in cells.values()) / n if n else None


if __name__ == "__main__":
    sys.exit(main())

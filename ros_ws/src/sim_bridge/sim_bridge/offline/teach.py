"""Demonstrations of every motion primitive, recorded in the PyBullet world (the stand-in for
kinesthetic teaching).

A teacher moves the arm through whole task episodes: the real ``Controller`` runs every symbol
(target frames, grasp orientations, gripper events, differential IK, physics grasps), but each
DS is replaced by a ``Teacher`` that leads the tool along a human-like path to the phase's
attractor: a minimum-jerk curve through one via-point off the straight line, at a speed drawn per
motion (as the scripted demonstrator varies its motions). What is recorded is where the arm
actually went: every tick the DS state the controller computed with ``Phase.ds_state`` from the
measured joints, i.e. the tool trajectory in the target frame, plus the tool orientation in that
frame and the time stamps. Start poses vary with the random scene, a random start posture and
wherever the previous primitive ended.

Which task (and, where the task's scenes draw it, which door state) each episode shows follows
what is still missing: ``next_teaching`` takes the tasks in turn but skips those that cannot
teach any DS still short of demonstrations, and closes the door when that teaches more of them
(a closed door puts E and its approach before everything else, where a failed phase cannot cut
them off). ``teaching_episode`` draws the scene, start posture and plan of an episode from
``[seed, episode]``, so the whole run is deterministic in the seed.

    python -m sim_bridge.offline.teach --out data/<data set>/primitive_demos [--seed 0]

The demonstrations are written with ``dsp_primitives.offline.demos.save_demos`` (their file
format is described there), which ``fit_primitives`` reads without the simulator.
"""
from __future__ import annotations

import argparse
import json
import sys
import time
from collections import Counter
from dataclasses import dataclass, field, replace
from functools import lru_cache
from types import MappingProxyType
from typing import Any, Mapping, NamedTuple

import numpy as np

from dsp_primitives.library import all_ds_names, primitive_spec
from dsp_primitives.offline.demos import Demo, save_demos, select_diverse
from dsp_primitives.trajectory import CartesianPath
from sil_common import contract

#: Per DS: (mean tool speed range m/s, via-point offset range as a fraction of the path length).
#: Transit motions are faster and curve more than the short, careful ones near objects; the door
#: handle is dragged nearly straight (the door resists sideways pulls). Offsets stay moderate:
#: with 20 % the learned reaches swung wide enough to end blocked short of the pre-grasp.
TEACH_STYLE = MappingProxyType({
    "approach": ((0.14, 0.24), (0.02, 0.10)), "enter": ((0.14, 0.22), (0.02, 0.08)),
    "grasp": ((0.05, 0.08), (0.0, 0.06)), "lift": ((0.06, 0.10), (0.0, 0.06)),
    "carry": ((0.12, 0.20), (0.03, 0.10)), "lower": ((0.04, 0.07), (0.0, 0.05)),
    "retreat": ((0.08, 0.14), (0.0, 0.08)), "slide": ((0.08, 0.12), (0.0, 0.03)),
    "home": ((0.14, 0.24), (0.03, 0.12)),
})


def teach_style(name: str):
    key = name.split("_")[0]
    if key not in TEACH_STYLE:
        raise ValueError(f"no teaching style for DS {name!r} (have {sorted(TEACH_STYLE)})")
    return TEACH_STYLE[key]


@dataclass(frozen=True)
class TeachConfig:
    n_demos: int = 5                      # demonstrations kept per DS
    tasks: tuple[str, ...] = ("ABCDEF", "BLOCKS", "ABC", "C")   # taken in turn (next_teaching)
    max_episodes: int = 60                # budget; a run stops as soon as every DS has its demos
    candidates: int = 2                   # record this many times n_demos, keep the most diverse
    start_jitter: float = 0.25            # rad of random offset on each start-posture joint
    seed: int = 0
    names: tuple[str, ...] = field(default_factory=lambda: tuple(all_ds_names()))

    def __post_init__(self) -> None:
        for f in ("n_demos", "max_episodes", "candidates"):
            v = getattr(self, f)
            if not (isinstance(v, int) and v >= 1):
                raise ValueError(f"TeachConfig.{f} must be an int >= 1, got {v!r}")
        bad = [t for t in self.tasks if t not in contract.ALL_TASKS]
        if not self.tasks or bad:
            raise ValueError(f"TeachConfig.tasks must be tasks of {contract.ALL_TASKS}, got "
                             f"{self.tasks!r}")
        if not (np.isfinite(self.start_jitter) and 0 <= self.start_jitter <= 1):
            raise ValueError(f"TeachConfig.start_jitter must be in [0, 1] rad, got "
                             f"{self.start_jitter!r}")
        unknown = set(self.names) - set(all_ds_names())
        if not self.names or unknown:
            raise ValueError(f"TeachConfig.names: unknown DS names {sorted(unknown)} (have "
                             f"{all_ds_names()})")
        untaught = set(self.names) - {n for t in self.tasks for n, k in sure_yield(t).items() if k}
        if untaught:
            raise ValueError(f"TeachConfig.tasks {self.tasks!r} cannot teach {sorted(untaught)} "
                             f"(no scene of them surely runs it); add a task that does")

    @property
    def want(self) -> int:
        """Candidate demonstrations recorded per DS before the most diverse are kept."""
        return self.n_demos * self.candidates



class _TeachingState:
    """What the teachers share with the episode loop: the tick count, this episode's rng and
    where the tool is (base frame)."""

    def __init__(self, cabinet_front_x: float):
        self.tick, self.rng, self.tool_pos = 0, np.random.default_rng(0), np.zeros(3)
        self.cabinet_front_x = cabinet_front_x


class Teacher:
    """A ``controller.Primitive`` that leads the tool along a human-like path to x = 0 and
    records the DS states it is given (one demo per run of a phase)."""

    def __init__(self, name: str, state: _TeachingState, dt: float):
        self.name, self.s, self.dt = name, state, dt
        self.demos: list[list] = []        # per demo: [(tick, x), ...]
        self._last_tick, self._last_x, self._path, self._k = -2, None, None, 0

    def _plan(self, x0: np.ndarray) -> None:
        (v_lo, v_hi), (d_lo, d_hi) = teach_style(self.name)
        rng, dist = self.s.rng, float(np.linalg.norm(x0))
        u = rng.normal(size=3)
        # Near the cabinet (the target is where the tool will be: tool - x0, to within the
        # frame's yaw) level motions swing sideways, never up toward its roof; elsewhere the
        # teacher arcs upward, over what stands on the table, never through it.
        near_cab = max(self.s.tool_pos[0], self.s.tool_pos[0] - x0[0]) > self.s.cabinet_front_x - 0.08
        if near_cab and abs(x0[2]) < 0.4 * dist:
            u[2] = 0.0
        else:
            u[2] = abs(u[2]) + 1.0
        u -= x0 * (u @ x0) / max(dist ** 2, 1e-12)
        u /= max(np.linalg.norm(u), 1e-12)
        via = 0.5 * x0 + rng.uniform(d_lo, d_hi) * dist * u
        self._path = CartesianPath([x0, via, np.zeros(3)], [np.eye(3)] * 2,
                                   speed=rng.uniform(v_lo, v_hi), min_duration=0.5)
        self._k = 0

    def velocity(self, x):
        return self._path.velocity(self._k * self.dt) if self._path else np.zeros(3)

    def step(self, x, dt):
        x = np.asarray(x, dtype=float)
        jump = self._last_x is not None and np.linalg.norm(x - self._last_x) > 0.05
        if self._last_tick != self.s.tick - 1 or jump:   # a new run of this DS begins
            self._plan(x)
            self.demos.append([])
        if self._last_tick != self.s.tick:
            self.demos[-1].append((self.s.tick, x.copy()))
            self._k += 1
        self._last_tick, self._last_x = self.s.tick, x
        return self._path.sample(self._k * dt)[0]


def _start_posture(world, q, steps: int = 240) -> None:
    """Move the arm from the rest pose to the episode's start posture with the same position
    control the controller uses."""
    world.set_arm_joint_targets(q)
    world.step(steps)


# ----------------------------------------------------------------------------------------------
# Which episodes to teach (no physics: the fast tests run these alone)
# ----------------------------------------------------------------------------------------------


def taught_by(task: str, plan, state) -> list[tuple[str, str]]:
    """(symbol, DS) of every phase a complete run of ``plan`` from the symbolic ``state`` runs,
    in order: what a teaching episode can record when nothing fails. Cabinet-only phases
    (``only_inside``) count only for an object that is in the cabinet when its symbol starts."""
    return list(_taught_by(task, tuple(plan), state))


@lru_cache(maxsize=4096)
def _taught_by(task: str, plan: tuple, state) -> tuple[tuple[str, str], ...]:
    from sil_common import task_model
    from .bench_controller import symbols_for
    table = contract.symbol_table_for(task).name
    actions = set(contract.task_spec(task).actions)
    out = []
    for sym in symbols_for(task, plan):
        for ph in primitive_spec(sym, table).phases:
            if ph.only_inside and getattr(state, ph.target, None) != "inside":
                continue
            out.append((sym, ph.ds))
        if sym in actions:
            state = task_model.apply(sym, state)
    return tuple(out)


@lru_cache(maxsize=None)
def _start_states(task: str, door: str | None) -> tuple:
    """Every symbolic start state a scene of ``task`` may have (object regions as the scenario
    allows them), with the door given or any."""
    import itertools
    from sil_common import task_model
    from sim_bridge.scenario import DOOR_STATES, TASK_REGIONS, objects_of
    names = objects_of(task)
    states = set()
    for d in (DOOR_STATES if door is None else (door,)):
        for regions in itertools.product(TASK_REGIONS[task], repeat=len(names)):
            states.add(task_model.state_from_scenario(
                {"task": task, "door": d,
                 "objects": {n: {"region": r} for n, r in zip(names, regions)}}))
    return tuple(sorted(states, key=repr))


@lru_cache(maxsize=None)
def sure_yield(task: str, door: str | None = None) -> Mapping[str, int]:
    """{DS: runs} that a complete episode of ``task`` teaches whatever its scene and plan: the
    minimum over every start state (door fixed to ``door``, or any the task can start with) and
    every valid order. Raises ValueError when ``task`` cannot start with that door."""
    from sil_common import task_model
    counts = []
    for s in _start_states(task, door):
        try:
            orders = task_model.valid_orders(task, s)
        except ValueError:
            if door is None:        # a door state this task's scenes never start with
                continue
            raise
        counts += [Counter(ds for _, ds in taught_by(task, o, s)) for o in orders]
    return MappingProxyType({n: min(c[n] for c in counts) for n in all_ds_names()})


def _door_choices(task: str) -> tuple[str | None, ...]:
    """None (the scene's own draw) and each door state the task can start with."""
    from sim_bridge.scenario import DOOR_STATES, scene_family
    out = [None]
    if scene_family(task) == "blocks":
        return tuple(out)
    for d in DOOR_STATES:
        try:
            sure_yield(task, d)
        except ValueError:
            continue
        out.append(d)
    return tuple(out)


def next_teaching(config: TeachConfig, have: Mapping[str, int],
                  previous: str | None = None) -> tuple[str, str | None] | None:
    """The (task, door) of the next teaching episode, or None when every DS of ``config.names``
    has ``config.want`` demonstrations in ``have``.

    Tasks are taken in turn after ``previous``, skipping any that surely teaches none of the DS
    still short; door None keeps the scene's own draw, a door state is forced only where it
    surely teaches more of what is short (a closed door in ABCDEF: E and its approach come
    first, and both door primitives run twice)."""
    short = {n: config.want - have.get(n, 0) for n in config.names
             if have.get(n, 0) < config.want}
    if not short:
        return None
    tasks = config.tasks
    first = (tasks.index(previous) + 1) % len(tasks) if previous in tasks else 0

    def value(task, door):
        y = sure_yield(task, door)
        return sum(min(k, y[n]) for n, k in short.items())

    for i in range(len(tasks)):
        task = tasks[(first + i) % len(tasks)]
        best = max(_door_choices(task), key=lambda d: value(task, d))   # first (None) on ties
        if value(task, best) > 0:
            return task, best
    # TeachConfig checks that its tasks teach every DS, so this means a library change
    raise RuntimeError(f"no task of {tasks!r} teaches {sorted(short)}")


class TeachEpisode(NamedTuple):
    episode: int
    task: str
    scene_seed: list            # [config.seed, episode]
    scenario: Any               # sim_bridge.scenario.Scenario
    start_q: np.ndarray         # (7,) start posture of the arm
    plan: list                  # action order (task_model.plan)
    rng: np.random.Generator    # the episode's stream, after these draws (the teacher's motions)


def teaching_episode(config: TeachConfig, episode: int, task: str,
                     door: str | None = None) -> TeachEpisode:
    """Scene, start posture and plan of one teaching episode, drawn from ``[seed, episode]``;
    ``door`` (not None) replaces the scene's drawn door state."""
    from sil_common import task_model
    from sim_bridge import assets
    from sim_bridge.scenario import sample_scenario
    scene_seed = [config.seed, episode]
    rng = np.random.default_rng(scene_seed)
    sc = sample_scenario(task, rng)
    if door is not None and sc.door != door:
        sc = replace(sc, door=door)
    start_q = np.asarray(assets.HOME_Q) + rng.uniform(-config.start_jitter, config.start_jitter, 7)
    plan = task_model.plan(task, task_model.state_from_scenario(sc.to_dict()), rng)
    return TeachEpisode(episode, task, scene_seed, sc, start_q, plan, rng)


def record_demos(config: TeachConfig | None = None, progress: bool = True,
                 report: dict | None = None) -> dict:
    """Run teaching episodes (``next_teaching``) until every DS has ``config.want`` complete
    demonstrations, or ``max_episodes`` ran; keep the ``n_demos`` most diverse of each.

    Returns {ds name: [Demo, ...]}; raises RuntimeError naming the DS that still lack
    ``n_demos`` after ``max_episodes``. ``report``, if given, receives the episodes run (their
    tasks and doors) and the candidates found per DS.
    """
    from tqdm import tqdm
    from dsp_primitives.controller import Controller, ControllerConfig, Status
    from dsp_primitives.library import places_from_layout
    from sim_bridge import assets
    from sim_bridge.world import World

    from .bench_controller import run_symbol, symbols_for

    config = config or TeachConfig()
    # The teacher leads each phase all the way to its attractor: with the controller's hybrid
    # switch (final_radius) the last 15 cm would go to the linear DS and no run would reach x = 0.
    cfg = ControllerConfig(home_q=assets.HOME_Q, cabinet_front_x=assets.CAB_FRONT, final_radius=0.0)
    shared = _TeachingState(assets.CAB_FRONT)
    names = all_ds_names()
    teachers = {n: Teacher(n, shared, cfg.dt) for n in names}
    ctrls = {t.name: Controller(teachers, places_from_layout(), cfg, table=t.name)
             for t in (contract.MANIP_TABLE, contract.BLOCK_TABLE)}
    found = {n: [] for n in config.names}
    world = World()
    run: list[dict] = []
    bar = tqdm(range(config.max_episodes), desc="teaching episodes", disable=not progress)
    try:
        for ep in bar:
            choice = next_teaching(config, {n: len(v) for n, v in found.items()},
                                   run[-1]["task"] if run else None)
            if choice is None:
                break
            e = teaching_episode(config, ep, *choice)
            task = e.task
            run.append({"task": task, "door": e.scenario.door, "plan": "".join(e.plan)})
            shared.rng = e.rng
            world.reset(e.scenario)
            _start_posture(world, e.start_q)
            table = contract.symbol_table_for(task).name
            ctrl = ctrls[table]
            ctrl.reset()
            ticks = {}                       # tick -> (symbol, phase, tool rotation in frame)
            for t in teachers.values():
                t.demos.clear()

            def on_tick(out, q, R_f=None, sym_table=table, w=world):
                if out.phase is not None:
                    spec = next(p for p in primitive_spec(out.symbol, sym_table).phases
                                if p.name == out.phase)
                    R_f = (spec.frame_rotation(w.object_pose(spec.target)[1])
                           if spec.target in w.object_names() else np.eye(3))
                    tool_pos, tool_R = ctrl.kin.fk(q)
                    ticks[shared.tick] = (out.symbol, out.phase, R_f.T @ tool_R)
                    shared.tool_pos = tool_pos
                shared.tick += 1

            for sym in symbols_for(task, e.plan):
                out, _ = run_symbol(world, ctrl, sym, on_tick=on_tick)
                if out is None or out.status is not Status.DONE:
                    break
            for n in config.names:
                for rec in teachers[n].demos:
                    demo = _as_demo(rec, ticks, cfg.dt, dict(episode=ep, task=task,
                                                              scene_seed=e.scene_seed))
                    if demo is not None:
                        found[n].append(demo)
            bar.set_postfix(missing=sum(max(0, config.want - len(v)) for v in found.values()))
    finally:
        world.close()
    if report is not None:
        report.update(episodes=len(run), run=run, candidates={n: len(v) for n, v in found.items()})
    short = {n: len(v) for n, v in found.items() if len(v) < config.n_demos}
    if short:
        raise RuntimeError(f"after {len(run)} episodes these DS lack demonstrations (have, of "
                           f"{config.n_demos}): {short}; raise max_episodes (now "
                           f"{config.max_episodes}) or add tasks")
    return {n: select_diverse(v, config.n_demos) for n, v in found.items()}


def _as_demo(rec, ticks: dict, dt: float, meta: dict) -> Demo | None:
    """A recorded run as a Demo, or None if the phase did not finish (it failed, or was cut
    short) or the run is too short to learn from."""
    from scipy.spatial.transform import Rotation
    if len(rec) < 8 or any(k not in ticks for k, _ in rec):
        return None
    x = np.array([xx for _, xx in rec])
    if np.linalg.norm(x[-1]) > 0.035 or np.linalg.norm(x[0]) < 0.03:
        return None
    t = (np.array([k for k, _ in rec]) - rec[0][0]) * dt
    sym, phase, _ = ticks[rec[0][0]]
    quat = Rotation.from_matrix(np.stack([ticks[k][2] for k, _ in rec])).as_quat()
    return Demo(t, x, np.gradient(x, t, axis=0), quat, {**meta, "symbol": sym, "phase": phase})




def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--out", required=True, help="directory (make data: <data set>/primitive_demos)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--demos", type=int, default=TeachConfig.n_demos, help="demonstrations per DS")
    ap.add_argument("--max-episodes", type=int, default=TeachConfig.max_episodes,
                    help="teaching episodes at most (a run stops once every DS has its demos)")
    args = ap.parse_args(argv)
    t0, report = time.perf_counter(), {}
    try:
        cfg = TeachConfig(n_demos=args.demos, seed=args.seed, max_episodes=args.max_episodes)
        demos = record_demos(cfg, report=report)
    except (ValueError, RuntimeError) as e:
        print(f"teach: {e}", file=sys.stderr)
        return 2
    out = save_demos(demos, args.out, cfg, {"teaching": report})
    for name, ds in demos.items():
        print(f"{name:>16}: {len(ds)} demos, {' '.join(f'{len(d.t)}' for d in ds)} samples, "
              f"from {', '.join(d.meta['symbol'] + '/' + d.meta['phase'] for d in ds)}")
    print(json.dumps({"primitive_demos": str(out), "ds": len(demos), "demos_per_ds": cfg.n_demos,
                      "episodes": report["episodes"],
                      "fewest_candidates": min(report["candidates"].values()),
                      "wall_s": round(time.perf_counter() - t0, 1)}))
    return 0


if __name__ == "__main__":
    sys.exit(main())

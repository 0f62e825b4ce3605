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

    python -m dsp_primitives.demos --out data/primitive_demos [--seed 0]

Files: ``<out>/<ds name>.npz`` (per demo i: ``t{i}`` (T,), ``x{i}`` (T, 3), ``v{i}`` (T, 3),
``quat{i}`` (T, 4) xyzw) and ``<out>/index.json`` (seed, config, per demo its episode, task,
scene seed, symbol and phase). ``load_demos`` reads them back, checked.
"""
from __future__ import annotations

import argparse
import json
from dataclasses import asdict, dataclass, field
from pathlib import Path
from types import MappingProxyType
from typing import NamedTuple

import numpy as np

from sil_common import contract

from .library import all_ds_names, primitive_spec
from .trajectory import CartesianPath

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
    tasks: tuple[str, ...] = ("ABCDEF", "BLOCKS", "ABC", "C")   # episodes cycle through these
    max_episodes: int = 18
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


class Demo(NamedTuple):
    t: np.ndarray       # (T,) s from the phase's start
    x: np.ndarray       # (T, 3) tool position in the target frame, relative to the attractor
    v: np.ndarray       # (T, 3) its velocity (m/s)
    quat: np.ndarray    # (T, 4) tool orientation in the target frame, xyzw
    meta: dict          # episode, task, scene seed, symbol, phase


class _Session:
    """What the teachers share with the episode loop: the tick count, this episode's rng and
    where the tool is (base frame)."""

    def __init__(self, cabinet_front_x: float):
        self.tick, self.rng, self.tool_pos = 0, np.random.default_rng(0), np.zeros(3)
        self.cabinet_front_x = cabinet_front_x


class Teacher:
    """A ``controller.Primitive`` that leads the tool along a human-like path to x = 0 and
    records the DS states it is given (one demo per run of a phase)."""

    def __init__(self, name: str, session: _Session, dt: float):
        self.name, self.s, self.dt = name, session, dt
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


def _start_posture(world, rng, jitter: float, steps: int = 240) -> None:
    """Move the arm from the rest pose to a random nearby posture (a different start each
    episode) with the same position control the controller uses."""
    from sim_bridge import assets
    q = np.asarray(assets.HOME_Q) + rng.uniform(-jitter, jitter, 7)
    world.set_arm_joint_targets(q)
    world.step(steps)


def record_demos(config: TeachConfig = TeachConfig(), progress: bool = True) -> dict:
    """Run teaching episodes until every DS has ``n_demos`` complete demonstrations.

    Returns {ds name: [Demo, ...]}; raises RuntimeError naming the DS that still lacks demos
    after ``max_episodes``.
    """
    from tqdm import tqdm
    from sil_common import task_model
    from sim_bridge import assets
    from sim_bridge.scenario import sample_scenario
    from sim_bridge.world import World

    from .bench_controller import run_symbol, symbols_for
    from .controller import Controller, ControllerConfig, Status
    from .library import places_from_layout

    # The teacher leads each phase all the way to its attractor: with the controller's hybrid
    # switch (final_radius) the last 15 cm would go to the linear DS and no run would reach x = 0.
    cfg = ControllerConfig(home_q=assets.HOME_Q, cabinet_front_x=assets.CAB_FRONT, final_radius=0.0)
    session = _Session(assets.CAB_FRONT)
    names = all_ds_names()
    teachers = {n: Teacher(n, session, cfg.dt) for n in names}
    ctrls = {t.name: Controller(teachers, places_from_layout(), cfg, table=t.name)
             for t in (contract.MANIP_TABLE, contract.BLOCK_TABLE)}
    found = {n: [] for n in config.names}
    world = World()
    bar = tqdm(range(config.max_episodes), desc="teaching episodes", disable=not progress)
    try:
        for ep in bar:
            task = config.tasks[ep % len(config.tasks)]
            scene_seed = [config.seed, ep]
            session.rng = np.random.default_rng(scene_seed)
            sc = sample_scenario(task, session.rng)
            world.reset(sc)
            _start_posture(world, session.rng, config.start_jitter)
            table = contract.symbol_table_for(task).name
            ctrl = ctrls[table]
            ctrl.reset()
            plan = task_model.plan(task, task_model.state_from_scenario(sc.to_dict()), session.rng)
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
                    ticks[session.tick] = (out.symbol, out.phase, R_f.T @ tool_R)
                    session.tool_pos = tool_pos
                session.tick += 1

            for sym in symbols_for(task, plan):
                out, _ = run_symbol(world, ctrl, sym, on_tick=on_tick)
                if out is None or out.status is not Status.DONE:
                    break
            for n in config.names:
                for rec in teachers[n].demos:
                    demo = _as_demo(rec, ticks, cfg.dt, dict(episode=ep, task=task,
                                                              scene_seed=scene_seed))
                    if demo is not None:
                        found[n].append(demo)
            want = config.n_demos * config.candidates
            bar.set_postfix(missing=sum(max(0, want - len(v)) for v in found.values()))
            if all(len(v) >= want for v in found.values()):
                break
    finally:
        world.close()
    short = {n: len(v) for n, v in found.items() if len(v) < config.n_demos}
    if short:
        raise RuntimeError(f"after {config.max_episodes} episodes these DS lack demonstrations "
                           f"(have): {short}; raise max_episodes or add tasks")
    return {n: select_diverse(v, config.n_demos) for n, v in found.items()}


def select_diverse(demos: list, n: int) -> list:
    """``n`` demos whose starts differ most (farthest-point sampling on the start direction and
    log distance), so a DS that serves several phases (a retreat up, off the door handle, out
    of the cabinet) is taught from each, as a teacher would show the typical cases."""
    x0 = np.array([d.x[0] for d in demos])
    r = np.linalg.norm(x0, axis=1)
    feat = np.column_stack([x0 / r[:, None], 0.5 * np.log(r)])
    pick = [int(np.argmax(r))]
    while len(pick) < min(n, len(demos)):
        d = np.linalg.norm(feat[:, None] - feat[pick][None], axis=2).min(axis=1)
        d[pick] = -1.0
        pick.append(int(np.argmax(d)))
    return [demos[i] for i in sorted(pick)]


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


def save_demos(demos: dict, out, config: TeachConfig) -> Path:
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    index = {"format": 1, "config": asdict(config), "demos": {}}
    for name, ds in demos.items():
        arrays = {f"{k}{i}": getattr(d, k) for i, d in enumerate(ds) for k in ("t", "x", "v", "quat")}
        np.savez(out / f"{name}.npz", **arrays)
        index["demos"][name] = [d.meta for d in ds]
    (out / "index.json").write_text(json.dumps(index, indent=1))
    return out


def load_demos(directory, names=None) -> dict:
    """{ds name: [Demo, ...]} from ``save_demos`` output; errors name the bad file."""
    directory = Path(directory)
    idx_path = directory / "index.json"
    if not idx_path.is_file():
        raise FileNotFoundError(f"{idx_path}: no demonstrations index (run `make data` or "
                                f"python -m dsp_primitives.demos)")
    try:
        index = json.loads(idx_path.read_text())
        metas = index["demos"]
    except (ValueError, KeyError, TypeError) as e:
        raise ValueError(f"{idx_path}: not a demonstrations index ({e})") from None
    out = {}
    for name in names or sorted(metas):
        path = directory / f"{name}.npz"
        if name not in metas:
            raise ValueError(f"{idx_path}: no demonstrations of {name!r}")
        try:
            with np.load(path, allow_pickle=False) as z:
                arr = {k: z[k] for k in z.files}
        except FileNotFoundError:
            raise FileNotFoundError(f"{path}: missing demonstrations file") from None
        except Exception as e:
            raise ValueError(f"{path}: unreadable demonstrations file ({e})") from None
        ds = []
        for i, meta in enumerate(metas[name]):
            try:
                t, x, v, q = (np.asarray(arr[f"{k}{i}"], float) for k in ("t", "x", "v", "quat"))
            except KeyError as e:
                raise ValueError(f"{path}: demo {i} lacks array {e}") from None
            T = len(t)
            if T < 8 or x.shape != (T, 3) or v.shape != (T, 3) or q.shape != (T, 4) or \
                    not all(np.all(np.isfinite(a)) for a in (t, x, v, q)) or np.any(np.diff(t) <= 0):
                raise ValueError(f"{path}: demo {i} is malformed (shapes {t.shape}, {x.shape}, "
                                 f"{v.shape}, {q.shape}, finite increasing times needed)")
            ds.append(Demo(t, x, v, q, meta))
        out[name] = ds
    return out


def main(argv=None) -> Path:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--out", default="data/primitive_demos")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--demos", type=int, default=5, help="demonstrations per DS")
    args = ap.parse_args(argv)
    cfg = TeachConfig(n_demos=args.demos, seed=args.seed)
    demos = record_demos(cfg)
    out = save_demos(demos, args.out, cfg)
    for name, ds in demos.items():
        print(f"{name:>16}: {len(ds)} demos, {' '.join(f'{len(d.t)}' for d in ds)} samples, "
              f"from {', '.join(d.meta['symbol'] + '/' + d.meta['phase'] for d in ds)}")
    print(f"wrote {out}/")
    return out


if __name__ == "__main__":
    main()

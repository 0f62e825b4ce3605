"""Scripted demonstrator: the stand-in for the paper's tele-operator (ROS-free).

Given a scenario and a plan (action symbols from sil_common.task_model), it executes every action
with reaching, grasping, carrying and releasing motions: Cartesian minimum-jerk paths through
via-points (dsp_primitives.trajectory) tracked by Pinocchio differential IK
(dsp_primitives.kinematics), with human-like variation drawn from a seeded rng (speed, via-points,
pauses). Every camera frame (10 Hz) is labelled with the symbol in progress.

Every grasp is top-down (the Panda cannot hold its hand horizontal near table height); the hand
passes the cabinet opening low, between the cup rims and the roof.
"""
from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np
import pybullet as p

from dsp_primitives.kinematics import HOME_Q as READY_Q
from dsp_primitives.kinematics import IKConfig, PandaKinematics
from dsp_primitives.trajectory import CartesianPath, min_jerk
from sil_common import contract
from sil_common.dataset import EpisodeRecord

from . import assets, goals
from .scenario import Placement, Scenario, Spot, from_dict, sample_placements, scene_family
from .world import World, WorldConfig

SAFE_Z = 0.22          # tool height for moves over the table (a carried cup clears the ball)
ENTER_Z = 0.13         # tool height of the empty hand passing the opening (clears a cup rim)
PRE_GRASP = 0.06       # the hand stops this far above the grasp point before going down
BLOCK_Z = 0.12         # tool height over the table when moving blocks (a held block clears a stack)


@dataclass(frozen=True)
class DemoConfig:
    control_hz: float = 30.0
    speed: tuple[float, float] = (0.25, 0.38)        # mean tool speed (m/s), drawn per motion
    pause: tuple[float, float] = (0.0, 0.5)          # s of stillness before each later action
    start_idle: tuple[float, float] = (0.7, 1.4)     # s of '_' first (IMU calibration rest)
    tail: tuple[float, float] = (1.0, 1.8)           # s of '#' rest after the arm is home
    via_jitter: float = 0.025                        # m of random offset on via-points
    grasp_timeout: float = 1.0                       # s to wait for a grasp to register
    max_frames: int = 900
    record_depth: bool = True
    imu_hz: float = 120.0                            # block-state rate for the IMU labeller

    def __post_init__(self) -> None:
        if not 10 <= self.control_hz <= 240 or 240 % self.control_hz:
            raise ValueError(f"DemoConfig.control_hz must divide 240 and be >= 10, got "
                             f"{self.control_hz!r}")
        for k in ("speed", "pause", "start_idle", "tail"):
            lo, hi = getattr(self, k)
            if not 0 <= lo <= hi:
                raise ValueError(f"DemoConfig.{k} must be a range 0 <= lo <= hi, got "
                                 f"{getattr(self, k)!r}")
        if self.speed[0] <= 0:
            raise ValueError(f"DemoConfig.speed must be > 0, got {self.speed!r}")
        if self.via_jitter < 0 or self.grasp_timeout <= 0 or self.max_frames < 10:
            raise ValueError("DemoConfig: via_jitter >= 0, grasp_timeout > 0, max_frames >= 10 "
                             f"needed, got {self.via_jitter!r}, {self.grasp_timeout!r}, "
                             f"{self.max_frames!r}")
        if not 100 <= self.imu_hz <= 240 or 240 % self.imu_hz:
            raise ValueError(f"DemoConfig.imu_hz must divide 240 and be >= 100, got "
                             f"{self.imu_hz!r}")


class DemoFailed(RuntimeError):
    """A motion did not do what it had to (missed grasp, lost object, too long)."""


def _rot(z_axis, y_axis) -> np.ndarray:
    z = np.asarray(z_axis, float) / np.linalg.norm(z_axis)
    y = np.asarray(y_axis, float)
    y = y - z * (y @ z)
    y /= np.linalg.norm(y)
    return np.column_stack([np.cross(y, z), y, z])


def top_rotation(closing_yaw: float) -> np.ndarray:
    """Tool axis straight down, fingers closing along the horizontal direction ``closing_yaw``.
    The yaw is folded into [-pi, 0), around the ready pose's -pi/2, so joint 7 stays in range."""
    a = closing_yaw % np.pi - np.pi
    return _rot((0, 0, -1), (np.cos(a), np.sin(a), 0.0))


class Recorder:
    """Collects what the episode record needs, every camera frame (and block states at imu_hz)."""

    def __init__(self, world: World, record_depth: bool, imu_every: int | None):
        self.w, self.record_depth, self.imu_every = world, record_depth, imu_every
        self.names = world.object_names()
        self.rgb, self.depth, self.stamps, self.q, self.ee, self.labels = [], [], [], [], [], []
        self.poses = {n: [] for n in self.names}
        self.blocks = {n: [] for n in world.bodies} if imu_every else None

    def on_step(self, step: int, label: str) -> None:
        w = self.w
        if self.blocks is not None and step % self.imu_every == 0:
            for n in self.blocks:
                pos, quat = w.object_pose(n)
                lin, ang = w.object_velocity(n)
                self.blocks[n].append(np.concatenate([pos, quat, lin, ang]))
        if step % w.config.steps_per_frame == 0:
            f = w.render()
            self.rgb.append(f.rgb)
            if self.record_depth:
                self.depth.append(f.depth.astype(np.float16))
            self.stamps.append(f.stamp)
            self.q.append(w.joint_positions())
            self.ee.append(np.concatenate(w.ee_pose()))
            for n in self.names:
                self.poses[n].append(np.concatenate(w.object_pose(n)))
            self.labels.append(label)

    def __len__(self) -> int:
        return len(self.labels)


class Demonstrator:
    """Executes plans in a World. One instance per process; reuse it across episodes."""

    def __init__(self, world: World, config: DemoConfig | None = None):
        self.w = world
        self.cfg = config or DemoConfig()
        self.kin = PandaKinematics()
        self.ik = IKConfig()
        self.steps_per_tick = int(round(world.config.physics_hz / self.cfg.control_hz))
        self.dt = 1.0 / self.cfg.control_hz
        self.rng = np.random.default_rng(0)
        self.rec: Recorder | None = None
        self.label = contract.NO_ACTION
        self.action = contract.NO_ACTION
        self.last_error: str | None = None
        self.q_cmd = np.array(assets.HOME_Q)

    # -- low level -------------------------------------------------------------------------------

    def _tick(self, q7=None) -> None:
        if q7 is not None:
            self.q_cmd = np.asarray(q7, float)
            self.w.set_arm_joint_targets(self.q_cmd)
        for _ in range(self.steps_per_tick):
            self.rec.on_step(self.w.step_count, self.label)
            self.w.step()
        if len(self.rec) > self.cfg.max_frames:
            raise DemoFailed(f"demonstration longer than {self.cfg.max_frames} frames")

    def wait(self, seconds: float) -> None:
        for _ in range(int(round(seconds * self.cfg.control_hz))):
            self._tick()

    def _speed(self) -> float:
        return float(self.rng.uniform(*self.cfg.speed))

    def joint_move(self, q_goal, duration: float) -> None:
        q0 = self.q_cmd.copy()
        n = max(2, int(duration * self.cfg.control_hz))
        for i in range(1, n + 1):
            s, _ = min_jerk(i / n)
            self._tick(q0 + s * (np.asarray(q_goal) - q0))

    def move(self, points, R_goal, speed: float | None = None, settle: float = 0.15,
             curved: bool = False) -> None:
        """Go through ``points`` in straight min-jerk legs, turning to ``R_goal`` on the first.

        Legs stop at every point: a spline through sharp corners overshoots (into the cabinet
        walls). ``curved`` bends each free-space leg through a jittered midpoint instead.
        """
        for pt in np.atleast_2d(points):
            pos0, R0 = self.kin.fk(self.q_cmd)
            pts = [pos0, self.via((pos0 + pt) / 2), pt] if curved else [pos0, pt]
            path = CartesianPath(pts, [R0, R_goal], speed=speed or self._speed(),
                                 angular_speed=1.5, min_duration=0.3)
            q = self.q_cmd
            for t in np.arange(self.dt, path.duration + 1e-9, self.dt):
                # min_jerk can round to 1 + 1e-16 just below the end, which Slerp rejects.
                pos, R = path.sample(min(t, path.duration * (1 - 1e-4)))
                q = self.kin.diff_ik_step(q, pos, R, self.dt, self.ik)
                self._tick(q)
        for _ in range(int(settle * self.cfg.control_hz)):
            q = self.kin.diff_ik_step(q, pt, R_goal, self.dt, self.ik)
            self._tick(q)
        err = np.linalg.norm(self.kin.fk(q)[0] - pt)
        if err > 0.01:
            raise DemoFailed(f"IK could not reach {np.round(pt, 3)} (residual {err:.3f} m)")

    def via(self, point) -> np.ndarray:
        j = self.cfg.via_jitter
        return np.asarray(point, float) + self.rng.uniform(-j, j, 3) * (1, 1, 0.5)

    def grasp(self, name: str) -> None:
        self.w.set_gripper(0.0)
        for _ in range(int(self.cfg.grasp_timeout * self.cfg.control_hz)):
            self._tick()
            if self.w.grasped_object() == name:
                self.wait(0.15)
                return
        raise DemoFailed(f"grasp of {name!r} did not register")

    def release(self, settle: float = 0.3) -> None:
        self.w.set_gripper(contract.GRIPPER_MAX_WIDTH)
        self.wait(settle)

    def check_held(self, name: str) -> None:
        if self.w.grasped_object() != name:
            raise DemoFailed(f"lost {name!r} while carrying it")

    def tool(self) -> tuple[np.ndarray, np.ndarray]:
        return self.kin.fk(self.q_cmd)

    # -- grasp geometry --------------------------------------------------------------------------

    def grasp_pose(self, name: str) -> tuple[np.ndarray, np.ndarray]:
        """Top-down grasp point and tool rotation for ``name`` as it lies now."""
        pos, quat = self.w.object_pose(name)
        yaw = p.getEulerFromQuaternion(quat)[2]
        if name == "cup":   # square cup: close across the pair of walls facing +-y the most
            k = np.round((np.pi / 2 - yaw) / (np.pi / 2))
            return pos + (0, 0, assets.CUP_HEIGHT - 0.02), top_rotation(yaw + k * np.pi / 2)
        if name == "ball":
            return pos.copy(), top_rotation(np.pi / 2 + self.rng.uniform(-0.2, 0.2))
        if name == "handle":
            return np.array([assets.HANDLE_GRASP_X, pos[1], pos[2]]), top_rotation(np.pi / 2)
        shape = assets.BLOCK_SHAPES[name.removeprefix("block_")]
        c, s = np.cos(yaw), np.sin(yaw)
        off = shape.grasp_offset()
        g = pos + (c * off[0] - s * off[1], s * off[0] + c * off[1],
                   assets.BLOCK_HEIGHT / 2 - 0.015)
        return g, top_rotation(yaw + (np.pi / 2 if shape.grasp_axis == "y" else 0.0))

    # -- routes ----------------------------------------------------------------------------------

    def route(self, goal, R, z_in: float = ENTER_Z, z_out: float = SAFE_Z,
              speed: float | None = None) -> None:
        """Move the tool to ``goal`` avoiding table clutter and the cabinet: up, over the table
        at z_out (a curved, jittered leg), through the cabinet opening at z_in, then down."""
        goal = np.asarray(goal, float)
        cur, _ = self.tool()
        inside = lambda pt: pt[0] > assets.CAB_FRONT - 0.03  # noqa: E731
        if inside(cur):
            self.move([(cur[0], cur[1], z_in), (assets.CAB_FRONT - 0.10, cur[1], z_in)], R,
                      speed=0.15, settle=0.0)
            cur, _ = self.tool()
        hz = z_out if inside(goal) else max(z_out, goal[2])
        stage = (assets.CAB_FRONT - 0.10, goal[1], hz) if inside(goal) else (goal[0], goal[1], hz)
        if cur[2] < hz - 0.02:
            self.move([(cur[0], cur[1], hz)], R, speed=speed, settle=0.0)
        self.move([self.via(stage) if inside(goal) else stage], R, speed=speed, settle=0.0,
                  curved=True)
        tail = [(assets.CAB_FRONT - 0.10, goal[1], z_in), (goal[0], goal[1], z_in)] \
            if inside(goal) else []
        self.move(tail + [goal], R, speed=speed)

    def retreat(self, R, up: float = 0.06) -> None:
        cur, _ = self.tool()
        pts = [cur + (0, 0, up)]
        if cur[0] > assets.CAB_FRONT - 0.03:
            pts.append((assets.CAB_FRONT - 0.10, cur[1], max(cur[2] + up, ENTER_Z)))
        self.move(pts, R, speed=0.15, settle=0.05)

    # -- manipulation actions --------------------------------------------------------------------

    def _current_spots(self, skip: str) -> dict[str, Spot]:
        out = {}
        for n in self.w.bodies:
            if n != skip:
                pos, _ = self.w.object_pose(n)
                region = "inside" if self.w.cabinet is not None and \
                    goals.object_inside_cabinet(self.w, n) else (
                        "front" if self.w.cabinet is not None else "table")
                out[n] = Spot(region, float(pos[0]), float(pos[1]))
        return out

    def free_spot(self, name: str, region: str) -> Placement:
        taken = self._current_spots(skip=name)
        if name == "cup" and "ball" in taken and goals.ball_in_cup(self.w):
            taken.pop("ball")          # the ball travels with the cup
        try:
            return sample_placements([name], {name: region}, self.rng, taken=taken)[name]
        except ValueError as e:
            raise DemoFailed(str(e)) from None

    def approach(self, name: str) -> tuple[np.ndarray, np.ndarray]:
        """Open the hand and bring it above ``name``'s grasp point."""
        self.w.set_gripper(contract.GRIPPER_MAX_WIDTH)
        g, R = self.grasp_pose(name)
        self.route(g + (0, 0, PRE_GRASP), R, z_out=max(SAFE_Z, g[2] + 0.1))
        return g, R

    def pick(self, name: str, g, R) -> None:
        self.move([g], R, speed=0.07, settle=0.2)
        self.grasp(name)

    def carry_to(self, name: str, g, R, target_g, z_in: float, z_out: float = SAFE_Z) -> None:
        """Lift the held object, carry it so that the grasp point reaches ``target_g``."""
        cur, _ = self.tool()
        self.move([cur + (0, 0, 0.04)], R, speed=0.1, settle=0.05)
        self.check_held(name)
        self.route(np.asarray(target_g) + (0, 0, 0.03), R, z_in=z_in, z_out=z_out)
        self.check_held(name)

    def tool_goal(self, name: str, target, R_goal=None, block_yaw: float | None = None):
        """Tool pose that puts the held object at ``target`` (its frame's position).

        Uses the hand-object relation as actually grasped (the object may have shifted while
        the fingers closed), not as planned. Keeps the tool rotation ``R_goal``, or with
        ``block_yaw`` turns the tool so the object ends at that yaw (modulo pi: top_rotation
        folds the wrist)."""
        tool, Rt = self.w.ee_pose()
        Rt = np.array(p.getMatrixFromQuaternion(Rt)).reshape(3, 3)
        pos, quat = self.w.object_pose(name)
        yaw_t = np.arctan2(Rt[1, 1], Rt[0, 1])
        c, s = np.cos(-yaw_t), np.sin(-yaw_t)
        d = pos - tool
        d_local = np.array([c * d[0] - s * d[1], s * d[0] + c * d[1], d[2]])
        if block_yaw is not None:
            dyaw = p.getEulerFromQuaternion(quat)[2] - yaw_t
            R_goal = top_rotation(block_yaw - dyaw)
        yaw_g = np.arctan2(R_goal[1, 1], R_goal[0, 1])
        c, s = np.cos(yaw_g), np.sin(yaw_g)
        d_goal = np.array([c * d_local[0] - s * d_local[1], s * d_local[0] + c * d_local[1],
                           d_local[2]])
        return np.asarray(target, float) - d_goal, R_goal

    def act_move(self, name: str, region: str) -> None:
        target = self.free_spot(name, region)
        g, R = self.approach(name)
        self.label = self.action
        self.pick(name, g, R)
        goal_g, _ = self.tool_goal(name, (target.x, target.y, assets.REST_Z[name] + 0.003), R)
        self.carry_to(name, g, R, goal_g, z_in=goal_g[2] + 0.045)
        self.move([goal_g], R, speed=0.06, settle=0.2)
        self.release()
        self.retreat(R)

    def act_ball_into_cup(self) -> None:
        g, R = self.approach("ball")
        self.label = self.action
        self.pick("ball", g, R)
        cup, _ = self.w.object_pose("cup")
        above = np.array([cup[0], cup[1], assets.CUP_HEIGHT + assets.BALL_RADIUS + 0.03])
        self.carry_to("ball", g, R, above, z_in=g[2] + 0.06)
        self.move([above], R, speed=0.06, settle=0.2)
        self.release(settle=0.5)
        self.retreat(R)

    def act_door(self, open_: bool) -> None:
        g, R = self.approach("handle")
        self.label = self.action
        self.pick("handle", g, R)
        dq = (assets.DOOR_TRAVEL if open_ else 0.0) - self.w.door_position()
        self.move([g + (0, dq, 0)], R, speed=0.12, settle=0.25)
        self.check_held("handle")
        self.release(settle=0.2)
        self.retreat(R, up=0.08)

    def act_block(self, letter: str, targets: dict) -> None:
        name = f"block_{contract.BLOCK_COLOURS[letter]}"
        g, R = self.grasp_pose(name)
        self.label = contract.NO_ACTION       # blocks: the symbol marks the block's own motion
        self.w.set_gripper(contract.GRIPPER_MAX_WIDTH)
        self.route(g + (0, 0, 0.05), R, z_out=BLOCK_Z)
        self.pick(name, g, R)
        self.label = letter
        tx, ty, tz, tyaw = targets[letter]()
        goal_g, R_goal = self.tool_goal(name, (tx, ty, tz + 0.003), block_yaw=tyaw)
        self.move([g + (0, 0, 0.05)], R, speed=0.12, settle=0.05)
        self.check_held(name)
        self.route(goal_g + (0, 0, 0.05), R_goal, z_out=BLOCK_Z)
        self.move([goal_g], R_goal, speed=0.06, settle=0.2)
        self.w.set_gripper(contract.GRIPPER_MAX_WIDTH)
        self.wait(0.25)
        self.label = contract.NO_ACTION
        self.move([goal_g + (0, 0, 0.05)], R_goal, speed=0.15, settle=0.0)

    # -- episodes --------------------------------------------------------------------------------

    def run(self, scenario: Scenario, plan: list[str], seed: int) -> dict:
        """Execute ``plan`` in ``scenario``; returns the recorded arrays and the outcome."""
        self.rng = np.random.default_rng(seed)
        self.w.reset(scenario)
        blocks = scene_family(scenario.task) == "blocks"
        imu_every = int(round(self.w.config.physics_hz / self.cfg.imu_hz)) if blocks else None
        self.rec = Recorder(self.w, self.cfg.record_depth, imu_every)
        self.q_cmd = np.array(assets.HOME_Q)
        self.label = contract.NO_ACTION
        t0 = time.perf_counter()
        durations = {}
        error = None
        try:
            self.wait(self.rng.uniform(*self.cfg.start_idle))
            targets = self._block_targets() if blocks else None
            for i, a in enumerate(plan):
                ts = self.w.sim_time
                self.action = a
                self.w.notify_action_started(a)
                self.label = contract.NO_ACTION if blocks else contract.APPROACH_OF[a]
                if i == 0:   # leave the tucked rest pose for the ready pose
                    self.joint_move(READY_Q, float(self.rng.uniform(1.0, 1.5)))
                else:
                    # The operator hesitates before the next action. In manipulation the pause
                    # belongs to the coming approach: a 0-5 frame `_` run between actions would
                    # put a symbol in the compact form that no one-step-ahead model can foresee
                    # (the paper's compact example EBACDF_ has none).
                    self.wait(self.rng.uniform(*self.cfg.pause))
                if blocks:
                    self.act_block(a, targets)
                elif a in "AB":
                    self.act_move("cup" if a == "A" else "ball", "front")
                elif a == "C":
                    self.act_ball_into_cup()
                elif a == "D":
                    self.act_move("cup", "inside")
                else:
                    self.act_door(a == "E")
                durations[a] = round(self.w.sim_time - ts, 3)
                self.label = contract.NO_ACTION
            ok = goals.goal_reached(scenario.task, self.w)
            if ok:
                self.label = contract.NO_ACTION if blocks else contract.TERMINAL
                self.joint_move(READY_Q, float(self.rng.uniform(0.8, 1.2)))
                self.joint_move(assets.HOME_Q, float(self.rng.uniform(1.0, 1.5)))
                self.wait(self.rng.uniform(*self.cfg.tail))
                ok = goals.goal_reached(scenario.task, self.w)
        except DemoFailed as e:
            ok, error = False, str(e)
        if not ok and error is None:
            error = "goal not reached"
        self.last_error = error
        return {"success": bool(ok), "error": error, "recorder": self.rec,
                "durations": durations, "wall_s": time.perf_counter() - t0}

    def _block_targets(self) -> dict:
        """Goal spots: yellow and red at fresh spots, blue alone; green/pink on top of their base
        wherever it actually landed (looked up when the move starts)."""
        spots = {}

        def fresh(letter):
            def f():
                if letter not in spots:
                    name = f"block_{contract.BLOCK_COLOURS[letter]}"
                    taken = self._current_spots(skip=name)
                    taken.update({f"block_{contract.BLOCK_COLOURS[k]}@goal": v
                                  for k, v in spots.items()})
                    try:
                        spots[letter] = sample_placements([name], {name: "table"}, self.rng,
                                                          taken=taken)[name]
                    except ValueError as e:
                        raise DemoFailed(str(e)) from None
                pl = spots[letter]
                return pl.x, pl.y, assets.BLOCK_HEIGHT / 2, pl.yaw
            return f

        def on(base):
            def f():
                pos, quat = self.w.object_pose(f"block_{contract.BLOCK_COLOURS[base]}")
                yaw = p.getEulerFromQuaternion(quat)[2]
                return pos[0], pos[1], pos[2] + assets.BLOCK_HEIGHT, yaw
            return f
        return {"Y": fresh("Y"), "R": fresh("R"), "B": fresh("B"), "G": on("Y"), "P": on("R")}


_CACHE: dict[str, Demonstrator] = {}


def _demonstrator(config: DemoConfig, world_config: WorldConfig | None) -> Demonstrator:
    """One World (pybullet client) and kinematics model per process and world config."""
    key = repr(world_config)
    d = _CACHE.get(key)
    if d is None:
        d = _CACHE[key] = Demonstrator(World(world_config), config)
    d.cfg = config
    return d


def record_episode(scenario: Scenario, plan: list[str], seed: int,
                   config: DemoConfig | None = None,
                   world_config: WorldConfig | None = None) -> EpisodeRecord | None:
    """Demonstrate ``plan`` in ``scenario``; the EpisodeRecord, or None when the goal failed."""
    if isinstance(scenario, dict):
        scenario = from_dict(scenario)
    config = config or DemoConfig()
    spec = contract.task_spec(scenario.task)
    bad = [a for a in plan if a not in spec.actions]
    if bad:
        raise ValueError(f"plan {plan} has actions {bad} not in task {scenario.task}")
    d = _demonstrator(config, world_config)
    out = d.run(scenario, list(plan), seed)
    if not out["success"]:
        return None
    r = out["recorder"]
    w = d.w
    blocks = r.blocks is not None
    return EpisodeRecord(
        task=scenario.task, scenario=scenario.to_dict(), plan=list(plan), labels="".join(r.labels),
        rgb=np.stack(r.rgb), depth=np.stack(r.depth) if r.depth else None,
        stamps=np.array(r.stamps), joint_positions=np.stack(r.q), ee_pose=np.stack(r.ee),
        object_poses={n: np.stack(v) for n, v in r.poses.items()},
        K=w.camera.K.copy(), T_base_camera=w.camera.T_base_camera.copy(),
        block_states={n: np.stack(v) for n, v in r.blocks.items()} if blocks else None,
        imu_hz=config.imu_hz if blocks else None, block_t0=0.0,
        meta={"seed": int(seed), "success": True, "durations": out["durations"],
              "wall_s": round(out["wall_s"], 3), "frames": len(r),
              "source": "scripted demonstrator (sim_bridge.demonstrator)"})

"""The PyBullet stand-in world: Panda on a table, cabinet with sliding door, cup, ball, blocks,
an RGB-D head camera, physical grasping and scenario events (ROS-free).

Poses are in the robot base frame (contract.BASE_FRAME); quaternions are xyzw. Ground truth
(object_pose, object_velocity) is for the demonstrator, labels and evaluation only.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import pybullet as p

from sil_common import contract

from . import assets, goals
from .camera import Camera, CameraConfig, CameraFrame
from .driver import JointLimits
from .scenario import Event, Placement, Scenario, scene_family

_FINGER_LINKS = ("panda_leftfinger", "panda_rightfinger")


@dataclass(frozen=True)
class WorldConfig:
    camera: CameraConfig = field(default_factory=CameraConfig)
    physics_hz: float = contract.PHYSICS_HZ
    camera_hz: float = contract.CAMERA_HZ
    arm_forces: tuple[float, ...] = (87.0, 87.0, 87.0, 87.0, 12.0, 12.0, 12.0)
    finger_force: float = 20.0          # N per finger, the Panda hand's continuous force
    grasp_max_force: float = 200.0      # N the holding constraint may apply
    solver_iterations: int = 30
    settle_steps: int = 48              # physics steps after reset, before time starts
    cache_dir: str | None = None        # where the fast-render Panda URDF is written

    def __post_init__(self) -> None:
        if not isinstance(self.camera, CameraConfig):
            raise ValueError(f"WorldConfig.camera must be a CameraConfig, got {self.camera!r}")
        if not 60.0 <= self.physics_hz <= 2000.0:
            raise ValueError(f"WorldConfig.physics_hz must be in 60..2000, got {self.physics_hz!r}")
        ratio = self.physics_hz / self.camera_hz if self.camera_hz > 0 else 0.0
        if self.camera_hz <= 0 or abs(ratio - round(ratio)) > 1e-9:
            raise ValueError(f"WorldConfig.camera_hz must divide physics_hz, got "
                             f"{self.camera_hz!r} for {self.physics_hz!r}")
        if len(self.arm_forces) != 7 or min(self.arm_forces) <= 0:
            raise ValueError(f"WorldConfig.arm_forces needs 7 positive values, got "
                             f"{self.arm_forces!r}")
        for k in ("finger_force", "grasp_max_force"):
            if getattr(self, k) <= 0:
                raise ValueError(f"WorldConfig.{k} must be > 0, got {getattr(self, k)!r}")
        if self.solver_iterations < 1 or self.settle_steps < 0:
            raise ValueError("WorldConfig.solver_iterations must be >= 1 and settle_steps >= 0, "
                             f"got {self.solver_iterations!r}, {self.settle_steps!r}")

    @property
    def steps_per_frame(self) -> int:
        return int(round(self.physics_hz / self.camera_hz))


class World:
    """One PyBullet client (p.DIRECT); reset(scenario) per episode rebuilds the scene."""

    def __init__(self, config: WorldConfig | None = None):
        self.config = config or WorldConfig()
        self.cid = p.connect(p.DIRECT)
        self.camera = Camera(self.config.camera, self.cid)
        self._urdf = assets.fast_panda_urdf(self.config.cache_dir)
        self.family: str | None = None
        self.bodies: dict[str, int] = {}
        self.cabinet: int | None = None
        self._grasp: tuple[str, int] | None = None      # (object name, constraint id)
        self._gripper_cmd = contract.GRIPPER_MAX_WIDTH
        self._events: list[Event] = []
        #: (sim time, event) of every scenario event applied since the last reset
        self.fired_events: list[tuple[float, Event]] = []
        self._step_count = 0
        self.scenario: Scenario | None = None
        self._build(None)

    # -- scene -----------------------------------------------------------------------------------

    def _build(self, family: str | None) -> None:
        """Build the whole simulation from scratch. Done at every reset (~20 ms): a reused
        simulation keeps solver caches, so an episode would depend on the ones before it."""
        cid = self.cid
        p.resetSimulation(physicsClientId=cid)
        p.setTimeStep(1.0 / self.config.physics_hz, physicsClientId=cid)
        p.setGravity(0, 0, -9.81, physicsClientId=cid)
        p.setPhysicsEngineParameter(numSolverIterations=self.config.solver_iterations,
                                    deterministicOverlappingPairs=1, physicsClientId=cid)
        self.table = assets.build_table(cid)
        self.robot = p.loadURDF(self._urdf, (0, 0, 0), useFixedBase=True, physicsClientId=cid)
        info = [p.getJointInfo(self.robot, j, physicsClientId=cid)
                for j in range(p.getNumJoints(self.robot, physicsClientId=cid))]
        names = {i[1].decode(): i[0] for i in info}
        links = {i[12].decode(): i[0] for i in info}
        self._arm = [names[n] for n in contract.ARM_JOINTS]
        self._fingers = [names[n] for n in contract.FINGER_JOINTS]
        self._finger_links = [links[n] for n in _FINGER_LINKS]
        self._hand = links["panda_hand"]
        self._ee = links[contract.EE_FRAME]
        for j in range(-1, len(info)):
            dark = j in (self._hand, *self._finger_links)
            p.changeVisualShape(self.robot, j, rgbaColor=assets.COLOURS[
                "robot_dark" if dark else "robot"], physicsClientId=cid)
        for fl in self._finger_links:
            p.changeDynamics(self.robot, fl, lateralFriction=1.2, physicsClientId=cid)
        self.bodies, self.cabinet, self._grasp = {}, None, None
        if family == "manipulation":
            self.cabinet = assets.build_cabinet(cid)
            self.bodies = {"cup": assets.build_cup(cid), "ball": assets.build_ball(cid)}
        elif family == "blocks":
            self.bodies = {f"block_{c}": assets.build_block(cid, c) for c in assets.BLOCK_SHAPES}
        self.family = family

    def reset(self, scenario: Scenario) -> None:
        if not isinstance(scenario, Scenario):
            raise ValueError(f"World.reset needs a Scenario, got {type(scenario).__name__}")
        self._build(scene_family(scenario.task))
        for j, q in zip(self._arm, assets.HOME_Q):
            p.resetJointState(self.robot, j, q, 0.0, physicsClientId=self.cid)
        for j in self._fingers:
            p.resetJointState(self.robot, j, contract.GRIPPER_MAX_WIDTH / 2, 0.0,
                              physicsClientId=self.cid)
        self.set_arm_joint_targets(assets.HOME_Q)
        self.set_gripper(contract.GRIPPER_MAX_WIDTH)
        if self.cabinet is not None:
            self._set_door(scenario.door)
        for name, pl in scenario.objects.items():
            self._place(name, pl)
        self.scenario = scenario
        self._events = list(scenario.events)
        self.fired_events = []
        for _ in range(self.config.settle_steps):
            p.stepSimulation(physicsClientId=self.cid)
        self._step_count = 0

    def _place(self, name: str, pl: Placement) -> None:
        if self._grasp and self._grasp[0] == name:
            self._release()
        quat = p.getQuaternionFromEuler((0, 0, pl.yaw))
        p.resetBasePositionAndOrientation(self.bodies[name], (pl.x, pl.y, assets.REST_Z[name]),
                                          quat, physicsClientId=self.cid)
        p.resetBaseVelocity(self.bodies[name], (0, 0, 0), (0, 0, 0), physicsClientId=self.cid)

    def _set_door(self, state: str) -> None:
        if self._grasp and self._grasp[0] == "handle":
            self._release()
        q = assets.DOOR_TRAVEL if state == "open" else 0.0
        p.resetJointState(self.cabinet, 0, q, 0.0, physicsClientId=self.cid)
        # A velocity motor with zero target and bounded force acts as dry joint friction.
        p.setJointMotorControl2(self.cabinet, 0, p.VELOCITY_CONTROL, targetVelocity=0.0,
                                force=assets.DOOR_FRICTION, physicsClientId=self.cid)

    # -- time ------------------------------------------------------------------------------------

    @property
    def sim_time(self) -> float:
        return self._step_count / self.config.physics_hz

    @property
    def step_count(self) -> int:
        """Physics steps since reset; a camera frame is due when divisible by steps_per_frame."""
        return self._step_count

    def step(self, n: int = 1) -> None:
        for _ in range(int(n)):
            self._apply_events(lambda e: e.at is not None and e.at <= self.sim_time)
            if self._grasp is None and self._gripper_cmd < contract.GRIPPER_MAX_WIDTH - 0.005 \
                    and self._step_count % 4 == 0:
                self._try_grasp()
            p.stepSimulation(physicsClientId=self.cid)
            self._step_count += 1

    def notify_action_started(self, symbol: str) -> None:
        """Fire the events triggered by the start of action ``symbol``."""
        self._apply_events(lambda e: e.on_action in (symbol, "*") and not any(
            goals.object_inside_cabinet(self, n) for n in e.when_out))

    def _apply_events(self, due) -> None:
        fire = [e for e in self._events if due(e)]
        for e in fire:
            self._events.remove(e)
            self.fired_events.append((self.sim_time, e))
            if e.move is not None:
                self._place(e.move, e.to)
            elif self.cabinet is not None:
                self._set_door(e.door)

    # -- robot -----------------------------------------------------------------------------------

    def set_arm_joint_targets(self, q7, max_velocity=None) -> None:
        """Position servo setpoints for the 7 arm joints; ``max_velocity`` (rad/s, one value or
        one per joint) caps how fast the servos move them, None: only the motor forces do."""
        q7 = np.asarray(q7, float)
        if q7.shape != (7,) or not np.all(np.isfinite(q7)):
            raise ValueError(f"set_arm_joint_targets needs 7 finite values, got {q7!r}")
        if max_velocity is None:
            p.setJointMotorControlArray(self.robot, self._arm, p.POSITION_CONTROL,
                                        targetPositions=q7, forces=self.config.arm_forces,
                                        physicsClientId=self.cid)
            return
        vmax = np.asarray(max_velocity, float)
        if vmax.shape not in ((), (7,)) or not np.all(np.isfinite(vmax)) or np.any(vmax <= 0):
            raise ValueError(f"max_velocity must be > 0 (one value or 7), got {max_velocity!r}")
        for j, q, f, v in zip(self._arm, q7, self.config.arm_forces, np.broadcast_to(vmax, (7,))):
            p.setJointMotorControl2(self.robot, j, p.POSITION_CONTROL, targetPosition=q, force=f,
                                    maxVelocity=float(v), physicsClientId=self.cid)

    def arm_joint_limits(self) -> JointLimits:
        """The loaded arm model's (URDF) joint ranges and velocity limits, panda_joint1..7."""
        info = [p.getJointInfo(self.robot, j, physicsClientId=self.cid) for j in self._arm]
        return JointLimits(tuple(i[8] for i in info), tuple(i[9] for i in info),
                           tuple(i[11] for i in info))

    def set_gripper(self, width: float) -> None:
        """Command the finger opening in metres (0 .. GRIPPER_MAX_WIDTH). Opening releases."""
        if not 0.0 <= width <= contract.GRIPPER_MAX_WIDTH + 1e-9:
            raise ValueError(f"gripper width must be in 0..{contract.GRIPPER_MAX_WIDTH}, "
                             f"got {width!r}")
        # A full-open command always releases: fingers jammed open on a diagonal grasp (79.5 of
        # 80 mm) kept a block stuck to the hand for good (closed-loop BLOCKS scene 1000).
        if self._grasp is not None and (width > self.gripper_width() + 0.002
                                        or width >= contract.GRIPPER_MAX_WIDTH - 1e-6):
            self._release()
        self._gripper_cmd = float(width)
        p.setJointMotorControlArray(self.robot, self._fingers, p.POSITION_CONTROL,
                                    targetPositions=[width / 2] * 2,
                                    forces=[self.config.finger_force] * 2,
                                    physicsClientId=self.cid)

    def gripper_width(self) -> float:
        return float(sum(s[0] for s in p.getJointStates(self.robot, self._fingers,
                                                        physicsClientId=self.cid)))

    def joint_positions(self) -> np.ndarray:
        st = p.getJointStates(self.robot, self._arm + self._fingers, physicsClientId=self.cid)
        return np.array([s[0] for s in st])

    def joint_velocities(self) -> np.ndarray:
        st = p.getJointStates(self.robot, self._arm + self._fingers, physicsClientId=self.cid)
        return np.array([s[1] for s in st])

    def ee_pose(self) -> tuple[np.ndarray, np.ndarray]:
        """Ground-truth pose of contract.EE_FRAME (the point between the fingertips)."""
        s = p.getLinkState(self.robot, self._ee, computeForwardKinematics=True,
                           physicsClientId=self.cid)
        return np.array(s[4]), np.array(s[5])

    # -- grasping --------------------------------------------------------------------------------

    def _target(self, name: str) -> tuple[int, int]:
        if name == "handle":
            if self.cabinet is None:
                raise ValueError("this scene has no cabinet, so no handle")
            return self.cabinet, 0
        if name not in self.bodies:
            raise ValueError(f"unknown object {name!r}; this scene has "
                             f"{', '.join(self.object_names())}")
        return self.bodies[name], -1

    def object_names(self) -> tuple[str, ...]:
        return tuple(self.bodies) + (("handle",) if self.cabinet is not None else ())

    def _try_grasp(self) -> None:
        pos, quat = self.ee_pose()
        R = np.array(p.getMatrixFromQuaternion(quat)).reshape(3, 3)
        for name in self.object_names():
            body, link = self._target(name)
            sides = []
            for fl, sign in zip(self._finger_links, (1.0, -1.0)):
                cps = p.getContactPoints(self.robot, body, fl, link, physicsClientId=self.cid)
                # Between the fingers = the contact lies on the finger's inner side, within its
                # length along the approach axis.
                ok = False
                for c in cps:
                    loc = R.T @ (np.array(c[5]) - pos)
                    if sign * loc[1] > 0 and -0.055 < loc[2] < 0.015 and abs(loc[0]) < 0.02:
                        ok = True
                        break
                sides.append(ok)
            if all(sides):
                self._attach(name, body, link)
                return

    def _frame(self, body: int, link: int):
        if link == -1:
            return p.getBasePositionAndOrientation(body, physicsClientId=self.cid)
        s = p.getLinkState(body, link, computeForwardKinematics=True, physicsClientId=self.cid)
        return s[0], s[1]

    def _attach(self, name: str, body: int, link: int) -> None:
        hp, hq = self._frame(self.robot, self._hand)
        op, oq = self._frame(body, link)
        inv_p, inv_q = p.invertTransform(hp, hq)
        rel_p, rel_q = p.multiplyTransforms(inv_p, inv_q, op, oq)
        cid = p.createConstraint(self.robot, self._hand, body, link, p.JOINT_FIXED, (0, 0, 0),
                                 rel_p, (0, 0, 0), rel_q, (0, 0, 0, 1), physicsClientId=self.cid)
        p.changeConstraint(cid, maxForce=self.config.grasp_max_force, physicsClientId=self.cid)
        self._grasp = (name, cid)

    def _release(self) -> None:
        if self._grasp is not None:
            p.removeConstraint(self._grasp[1], physicsClientId=self.cid)
            self._grasp = None

    def grasped_object(self) -> str | None:
        return self._grasp[0] if self._grasp else None

    # -- state -----------------------------------------------------------------------------------

    def door_position(self) -> float:
        """Door joint value in metres: 0 closed, assets.DOOR_TRAVEL fully open."""
        if self.cabinet is None:
            raise ValueError("this scene has no cabinet, so no door")
        return float(p.getJointState(self.cabinet, 0, physicsClientId=self.cid)[0])

    def object_pose(self, name: str) -> tuple[np.ndarray, np.ndarray]:
        """Ground truth (pos, quat xyzw). The cup's frame is its bottom centre; the handle's is
        the centre of its bar; ball and blocks: their centre."""
        body, link = self._target(name)
        if name == "handle":
            s = p.getLinkState(body, 0, computeForwardKinematics=True, physicsClientId=self.cid)
            off = (0.5 * sum(assets.HANDLE_X), assets.HANDLE_DY, assets.HANDLE_Z)
            pos, quat = p.multiplyTransforms(s[4], s[5], off, (0, 0, 0, 1))
            return np.array(pos), np.array(quat)
        pos, quat = p.getBasePositionAndOrientation(body, physicsClientId=self.cid)
        return np.array(pos), np.array(quat)

    def object_velocity(self, name: str) -> tuple[np.ndarray, np.ndarray]:
        """Ground truth (linear, angular) velocity in the base frame."""
        body, link = self._target(name)
        if link == -1:
            lin, ang = p.getBaseVelocity(body, physicsClientId=self.cid)
        else:
            s = p.getLinkState(body, link, computeLinkVelocity=True, physicsClientId=self.cid)
            lin, ang = s[6], s[7]
        return np.array(lin), np.array(ang)

    def in_contact(self, a: str, b: str) -> bool:
        """Whether objects a and b touch (b may be 'table')."""
        ba, la = self._target(a)
        if b == "table":
            return bool(p.getContactPoints(ba, self.table, la, -1, physicsClientId=self.cid))
        bb, lb = self._target(b)
        return bool(p.getContactPoints(ba, bb, la, lb, physicsClientId=self.cid))

    def render(self) -> CameraFrame:
        return self.camera.render(self.sim_time)

    def close(self) -> None:
        if self.cid is not None and p.isConnected(self.cid):
            p.disconnect(self.cid)
        self.cid = None

    def __enter__(self) -> "World":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

"""The PyBullet world as the hardware stand-in (docs/interfaces.md, "arm driver contract").

It publishes what a real arm + RGB-D camera driver publishes (/clock aside) and accepts what
ros2_control's joint_trajectory_controller and a gripper adapter accept. Physics advances from a
wall-clock timer whose period follows ``rtf``; /clock is published every ``clock_steps`` physics
steps (20 Hz sim: every node wakes for every /clock message, so its rate is the graph's main
fixed cost), so sim time is exactly what has been simulated and every other node (use_sim_time)
follows it. When the machine cannot keep up, the achieved real-time factor drops (reported on
/diagnostics); nothing is skipped.

Sim-only extras (not part of the driver contract): /sim/reset, scenario events (a person moving
things, fired by time or by the start of an action seen on /dsp_controller/state) and the
ground-truth /sim/goal_status for evaluation, which no predictor or controller reads.
"""
from __future__ import annotations

import json
import math
import sys
from dataclasses import dataclass

import numpy as np
from rclpy.clock import ClockType
from rclpy.node import Node
from rosgraph_msgs.msg import Clock
from std_msgs.msg import String
from std_srvs.srv import Trigger

from sil_common import contract
from sil_common.msg_convert import (MessageError, K_to_camera_info, array_to_image,
                                    arrays_to_joint_state, controller_state_from_msg,
                                    ns_to_stamp, stamp_to_ns)
from sil_common.node_utils import (OK, WARN, Diagnostics, NodeConfigError, PolledSubscription,
                                   ThrottledLog, contract_publisher, contract_service,
                                   contract_subscription, declare_params_from_dataclass, run_node)

from . import goals, scenario as scen
from .driver import ArmDriver, ArmDriverConfig, mark_no_return, scene_for
from .pacing import TIMED_OUT, WAIT, Lockstep, Pacer, pace_period_s
from .world import World, WorldConfig


@dataclass(frozen=True)
class SimBridgeConfig:
    task: str = "C"
    scenario: str = ""          # scenario file (yaml/json); empty: sampled from ``seed``
    seed: int = 0
    rtf: float = 1.0            # target real-time factor (sim seconds per wall second)
    #: physics steps per /clock message (12 at 240 Hz: 20 Hz, one per control tick); must
    #: divide the control and the camera periods, so those land exactly on a clock message
    clock_steps: int = 12
    joint_state_steps: int = 4  # physics steps per /joint_states (4 at 240 Hz: 60 Hz)
    goal_period_s: float = 1.0  # sim seconds between /sim/goal_status messages
    #: topics that must each have a publisher before sim time starts (the graph's slow
    #: starters, e.g. the controller's state): an episode must not run ahead of its robot
    start_after: tuple[str, ...] = ()
    #: Lockstep (sim only): sim time does not pass a 20 Hz control tick until the controller
    #: has announced that tick on /dsp_controller/tick, as if the controller ran on a real-time
    #: kernel; waits at most lockstep_timeout_s (wall) so a dead controller does not stop the
    #: world. Off: the world runs free and a late controller tick is late in sim time too.
    lockstep: bool = False
    lockstep_timeout_s: float = 0.25
    #: the arm driver's limits: velocity cap (parameter ``arm.max_joint_velocity``) and how far
    #: outside the joint range a target may lie before it is refused
    arm: ArmDriverConfig = ArmDriverConfig()

    def __post_init__(self) -> None:
        contract.task_spec(self.task)
        if not self.lockstep_timeout_s > 0:
            raise ValueError(f"SimBridgeConfig.lockstep_timeout_s must be > 0, got "
                             f"{self.lockstep_timeout_s!r}")
        if not (math.isfinite(self.rtf) and 0.01 <= self.rtf <= 100.0):
            raise ValueError(f"SimBridgeConfig.rtf must be in 0.01..100, got {self.rtf!r}")
        for k in ("clock_steps", "joint_state_steps"):
            if not 1 <= getattr(self, k) <= 240:
                raise ValueError(f"SimBridgeConfig.{k} must be in 1..240, got {getattr(self, k)!r}")
        lo, hi = sorted((self.clock_steps, self.joint_state_steps))
        if hi % lo:
            raise ValueError(f"SimBridgeConfig.joint_state_steps ({self.joint_state_steps}) and "
                             f"clock_steps ({self.clock_steps}): one must be a multiple of the "
                             f"other")
        if self.goal_period_s <= 0:
            raise ValueError(f"SimBridgeConfig.goal_period_s must be > 0, got {self.goal_period_s!r}")


def load_scenario(cfg: SimBridgeConfig) -> scen.Scenario:
    return scene_for(cfg.task, cfg.seed, cfg.scenario)


class SimBridgeNode(Node):
    def __init__(self):
        super().__init__("sim_bridge")
        self.cfg = declare_params_from_dataclass(self, SimBridgeConfig)
        try:
            self.scenario = load_scenario(self.cfg)
        except ValueError as e:
            self.get_logger().error(str(e))
            raise NodeConfigError(str(e)) from None
        self.world = World(WorldConfig())
        self.world.reset(self.scenario)
        self.driver = ArmDriver(self.world, self.cfg.arm)
        control_steps = self.world.config.physics_hz / contract.CONTROL_HZ
        if self.world.config.steps_per_frame % self.cfg.clock_steps or \
                control_steps % self.cfg.clock_steps:
            msg = (f"clock_steps {self.cfg.clock_steps} must divide the camera period of "
                   f"{self.world.config.steps_per_frame} and the control period of "
                   f"{control_steps:g} physics steps")
            self.get_logger().error(msg)
            raise NodeConfigError(msg)
        self.log = ThrottledLog(self)
        self.pub_clock = contract_publisher(self, "clock")
        self.pub_js = contract_publisher(self, "joint_states")
        self.pub_rgb = contract_publisher(self, "color_image")
        self.pub_depth = contract_publisher(self, "depth_image")
        self.pub_info = contract_publisher(self, "color_info")
        self.pub_goal = contract_publisher(self, "sim_goal_status")
        # Commands only matter when physics steps: taken before each step instead of waking
        # the node per message (docs/launcher.md, "CPU").
        self._commands = [(PolledSubscription(self, "joint_trajectory"), self.on_trajectory),
                          (PolledSubscription(self, "gripper_command"), self.on_gripper),
                          (PolledSubscription(self, "controller_state"), self.on_controller_state)]
        contract_subscription(self, "controller_tick", self.on_controller_tick)
        self.lockstep = Lockstep(self.cfg.lockstep, int(round(1e9 / contract.CONTROL_HZ)),
                                 self.cfg.lockstep_timeout_s)
        contract_service(self, "sim_reset", self.on_reset)
        # The bridge's own clock must be wall time: it is what /clock is made from.
        self.diag = Diagnostics(self, expected_rate_hz=None, period_s=1.0)
        self._names = list(contract.ARM_JOINTS + contract.FINGER_JOINTS)
        self._last_action = None
        self._goal_t = -1e9
        self._reached_at = None
        # Physics advances in units of the finer of the two publication periods.
        self._unit = min(self.cfg.clock_steps, self.cfg.joint_state_steps)
        self.pacer = Pacer(self.cfg.rtf, self._unit / self.world.config.physics_hz)
        # While lockstep waits for the controller, the awaited tick itself resumes stepping and
        # the timer only watches for the timeout.
        self._pace_ns = int(pace_period_s(self.cfg.clock_steps, self.world.config.physics_hz,
                                          self.cfg.rtf) * 1e9)
        self._watch_ns = int(self.cfg.lockstep_timeout_s * 1e9)
        self._running = not self.cfg.start_after
        self._timer = self.create_timer(self._pace_ns * 1e-9, self.tick, clock=self._wall_clock())
        if not self._running:
            self.get_logger().info(f"sim time starts once these have publishers: "
                                   f"{', '.join(self.cfg.start_after)}")
            self._wait_timer = self.create_timer(0.5, self.check_start, clock=self._wall_clock())
        self.publish_clock()
        self.get_logger().info(
            f"sim_bridge: task {self.cfg.task}, scenario "
            f"{self.cfg.scenario or f'sampled (seed {self.cfg.seed})'}, door {self.scenario.door}, "
            f"objects {', '.join(f'{n}@{p.region}' for n, p in self.scenario.objects.items())}, "
            f"rtf {self.cfg.rtf}")

    def _wall_clock(self):
        from rclpy.clock import Clock as RclClock
        return RclClock(clock_type=ClockType.STEADY_TIME)

    # -- time -------------------------------------------------------------------------------
    def _stamp(self):
        return ns_to_stamp(int(round(self.world.sim_time * 1e9)))

    def publish_clock(self) -> None:
        self.pub_clock.publish(Clock(clock=self._stamp()))

    def check_start(self) -> None:
        missing = [t for t in self.cfg.start_after if self.count_publishers(t) == 0]
        self.publish_clock()
        if missing:
            self.diag.set_status(WARN, f"waiting for publishers on {', '.join(missing)}")
            return
        self._wait_timer.cancel()
        self.diag.set_status(OK)
        self._running = True
        self.pacer.restart(self.world.sim_time)
        self.publish_camera()
        self.get_logger().info("all awaited publishers are up: sim time starts")
        self.tick()

    def on_controller_tick(self, msg) -> None:
        if self.lockstep.announced(stamp_to_ns(msg.stamp)):
            self.tick()                 # the awaited tick: go on now, not at the next wake

    def _lockstep_wait(self) -> bool:
        now_ns = int(round(self.world.sim_time * 1e9))
        state = self.lockstep.check(now_ns)
        if state == TIMED_OUT:
            self.log.warn("lockstep", f"no controller tick for sim time {now_ns * 1e-9:.3f} s "
                                      f"after {self.cfg.lockstep_timeout_s} s: running on")
        return state == WAIT

    def tick(self) -> None:
        """Advance sim time as ``pacing.Pacer`` says, waiting for the controller in lockstep."""
        if not self._running:
            self._set_timer(self._watch_ns)     # nothing to pace before the start
            return
        waiting = self.pacer.advance(lambda: self.world.sim_time, self.step_unit,
                                     self._lockstep_wait)
        self._set_timer(self._watch_ns if waiting else self._pace_ns)

    def _set_timer(self, period_ns: int) -> None:
        if self._timer.timer_period_ns != period_ns:
            self._timer.timer_period_ns = period_ns
            self._timer.reset()

    def step_unit(self) -> None:
        for sub, handle in self._commands:
            for msg in sub.take():
                handle(msg)
        w, n = self.world, self.world.step_count + self._unit
        w.step(self._unit)
        # Joint state before the clock: a controller tick woken by this clock sees it.
        if n % self.cfg.joint_state_steps == 0:
            self.pub_js.publish(arrays_to_joint_state(self._names, w.joint_positions(),
                                                      w.joint_velocities(), stamp=self._stamp()))
        if n % self.cfg.clock_steps:
            return
        self.publish_clock()
        # The camera after the clock: its consumers' clocks have reached its stamp.
        if n % w.config.steps_per_frame == 0:
            self.publish_camera()
        if w.sim_time - self._goal_t >= self.cfg.goal_period_s:
            self.publish_goal()
        self.diag.tick()
        rtf = self.pacer.achieved_rtf(w.sim_time)
        if rtf is not None:
            self.diag.set_value("rtf", f"{rtf:.3f}")
        self.diag.set_value("sim_time_s", f"{w.sim_time:.3f}")
        self.diag.set_value("lockstep_waits", self.lockstep.waits)

    def publish_camera(self) -> None:
        f = self.world.render()
        stamp, frame = self._stamp(), contract.CAMERA_FRAME
        h, w = f.depth.shape
        self.pub_rgb.publish(array_to_image(f.rgb, "rgb8", stamp, frame))
        self.pub_depth.publish(array_to_image(
            mark_no_return(f.depth, self.world.config.camera.far), "32FC1", stamp, frame))
        self.pub_info.publish(K_to_camera_info(f.K, w, h, stamp, frame))

    def publish_goal(self) -> None:
        self._goal_t = self.world.sim_time
        reached = bool(goals.goal_reached(self.cfg.task, self.world))
        if reached and self._reached_at is None:
            self._reached_at = self.world.sim_time
        self.pub_goal.publish(String(data=json.dumps({
            "task": self.cfg.task, "goal_reached": reached, "sim_time": round(self.world.sim_time, 3),
            "first_reached_at": self._reached_at, "grasped": self.world.grasped_object(),
            **self._ground_truth()})))

    def _ground_truth(self) -> dict:
        """For evaluation only: fired scenario events and object positions (metres, base frame)."""
        w = self.world
        names = [n for n in w.object_names() if n != "handle"]
        truth = {"objects": {n: [round(float(v), 4) for v in w.object_pose(n)[0]] for n in names},
                 "events": [{"t": round(t, 3), **{k: v for k, v in e.__dict__.items()
                                                  if v is not None and k != "to"},
                             **({"to": e.to.region} if e.to else {})}
                            for t, e in w.fired_events]}
        if w.cabinet is not None:
            truth["door"] = round(w.door_position(), 4)
        return truth

    # -- commands ---------------------------------------------------------------------------
    def on_trajectory(self, msg) -> None:
        # The first point is the target (the controller sends one); header.stamp,
        # time_from_start and any later points do not change what the servos do.
        try:
            if not msg.points:
                raise MessageError("JointTrajectory has no points")
            self.driver.command_arm(msg.joint_names, msg.points[0].positions)
        except ValueError as e:
            self.log.warn("trajectory", f"dropped arm command (holding the last target): {e}")
            return
        self.diag.input()

    def on_gripper(self, msg) -> None:
        try:
            warning = self.driver.command_gripper(msg.data)
        except ValueError as e:
            self.log.warn("gripper", f"dropped {e}")
            return
        if warning:
            self.log.warn("gripper_clamped", warning)

    def on_controller_state(self, msg) -> None:
        try:
            symbol = controller_state_from_msg(msg).symbol
        except MessageError as e:
            self.log.warn("state", f"dropped {e}")
            return
        if symbol and symbol != self._last_action:
            self.world.notify_action_started(symbol)
        self._last_action = symbol

    def on_reset(self, request, response):
        self.world.reset(self.scenario)
        self._reached_at, self._goal_t, self._last_action = None, -1e9, None
        self.lockstep.reset()
        self.pacer.restart(0.0)
        self.publish_clock()
        response.success, response.message = True, "world reset to the scenario; sim time 0"
        self.get_logger().info(response.message)
        return response

    def destroy_node(self):
        self.world.close()
        return super().destroy_node()


def main(args=None):
    sys.exit(run_node(SimBridgeNode, args))


if __name__ == "__main__":
    main()

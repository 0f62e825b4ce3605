"""The 20 Hz control loop: the controller core on the latest joint state and object poses.

Each tick (sim time) takes the joint states and object poses received since the last tick (polled,
so the 60 Hz joint states do not wake the node between ticks); if either is older than
``max_input_age_s`` (or never came), the arm is HELD: no command is published (the driver keeps
its last target), and /diagnostics and the log say why. Otherwise ``Controller.step`` runs and its
joint targets go out as a one-point JointTrajectory (time_from_start = one control period), its
gripper events as a Float64 width. When no primitive runs (idle, done or failed) the node asks
the action queue for the next symbol (/action_queue/next); `#` is the primitive that returns home.
The executed-action state (JSON, latched) is republished on every change of symbol, phase or
status.
"""
from __future__ import annotations

import json
import math
import sys
from dataclasses import dataclass

import numpy as np
from builtin_interfaces.msg import Duration
from rclpy.node import Node
from std_msgs.msg import Float64, Header, String
from trajectory_msgs.msg import JointTrajectory, JointTrajectoryPoint

from sil_common import contract
from sil_common.msg_convert import (MessageError, check_stamp, joint_state_to_arrays,
                                    ns_to_stamp, stamp_to_ns)
from sil_common.node_utils import (ERROR, OK, Diagnostics, NodeConfigError, ThrottledLog,
                                   PolledSubscription, contract_client, contract_publisher,
                                   declare_params_from_dataclass, run_node)

from .control_loop import Changed, Hold, NextActionPolling, stale_input
from .controller import Controller, ControllerConfig, LinearDS, ObjectObs, Status
from .library import all_ds_names, load_primitives, places_from_layout

PRIMITIVE_KINDS = ("learned", "linear_baseline")
#: Wall seconds an /action_queue/next call may go unanswered (the queue answers in
#: milliseconds) before it is given up and asked again.
NEXT_ACTION_TIMEOUT_S = 2.0


@dataclass(frozen=True)
class ControllerNodeConfig:
    task: str = "C"
    primitives_dir: str = "models/primitives"
    #: "learned": the DS models in primitives_dir; "linear_baseline": x_dot = -k x for every
    #: primitive (dsp_primitives.controller.LinearDS), to test the graph without models
    primitives: str = "learned"
    max_input_age_s: float = 1.0     # joint state or object poses older than this: hold
    poll_period_s: float = 0.25      # how often an idle controller asks the queue again

    def __post_init__(self) -> None:
        contract.task_spec(self.task)
        if self.primitives not in PRIMITIVE_KINDS:
            raise ValueError(f"ControllerNodeConfig.primitives must be one of {PRIMITIVE_KINDS}, "
                             f"got {self.primitives!r}")
        for k in ("max_input_age_s", "poll_period_s"):
            v = getattr(self, k)
            if not (math.isfinite(v) and v > 0):
                raise ValueError(f"ControllerNodeConfig.{k} must be > 0, got {v!r}")


def pose_array_to_obs(msg) -> dict[str, ObjectObs]:
    if len(msg.poses) != len(contract.PERCEIVED_OBJECTS):
        raise MessageError(f"PoseArray has {len(msg.poses)} poses, expected "
                           f"{len(contract.PERCEIVED_OBJECTS)} ({', '.join(contract.PERCEIVED_OBJECTS)})")
    if msg.header.frame_id != contract.BASE_FRAME:
        raise MessageError(f"PoseArray frame_id {msg.header.frame_id!r}, expected "
                           f"{contract.BASE_FRAME!r}")
    t = stamp_to_ns(msg.header.stamp) * 1e-9
    out = {}
    for name, p in zip(contract.PERCEIVED_OBJECTS, msg.poses):
        pos = np.array([p.position.x, p.position.y, p.position.z])
        quat = np.array([p.orientation.x, p.orientation.y, p.orientation.z, p.orientation.w])
        visible = bool(np.all(np.isfinite(pos)) and np.all(np.isfinite(quat))
                       and abs(np.linalg.norm(quat) - 1) < 1e-2)
        out[name] = ObjectObs(pos, quat, t, visible)
    return out


class DspControllerNode(Node):
    def __init__(self):
        super().__init__("dsp_controller")
        self.ncfg = declare_params_from_dataclass(self, ControllerNodeConfig)
        self.ccfg = declare_params_from_dataclass(self, ControllerConfig, "controller.")
        try:
            if self.ncfg.primitives == "learned":
                prims = load_primitives(self.ncfg.primitives_dir)
            else:
                prims = {n: LinearDS() for n in all_ds_names()}
        except (FileNotFoundError, ValueError) as e:
            self.get_logger().error(f"cannot load the primitives: {e}")
            raise NodeConfigError(str(e)) from None
        table = contract.symbol_table_for(self.ncfg.task).name
        self.ctrl = Controller(prims, places_from_layout(), self.ccfg, table)
        self.log = ThrottledLog(self)
        self.diag = Diagnostics(self, expected_rate_hz=self.ccfg.rate_hz,
                                max_input_age_s=self.ncfg.max_input_age_s)
        self.pub_traj = contract_publisher(self, "joint_trajectory")
        self.pub_grip = contract_publisher(self, "gripper_command")
        self.pub_state = contract_publisher(self, "controller_state")
        self.pub_tick = contract_publisher(self, "controller_tick")
        self.in_joints = PolledSubscription(self, "joint_states")
        self.in_poses = PolledSubscription(self, "object_poses")
        self.next_client, self._Req = contract_client(self, "next_action")
        self.q9 = self.js_ns = self.objects = self.poses_ns = None
        self.polling = NextActionPolling(self.ncfg.poll_period_s, NEXT_ACTION_TIMEOUT_S)
        self.state_changed = Changed()
        self.executed: list[str] = []
        self.hold = Hold()
        self.create_timer(self.ccfg.dt, self.tick)
        self.publish_state("idle", "")
        self.get_logger().info(f"dsp_controller: task {self.ncfg.task}, primitives "
                               f"{self.ncfg.primitives} ({self.ncfg.primitives_dir})")

    # -- inputs -----------------------------------------------------------------------------
    # A stamp from the future or older than max_input_age_s is dropped, not held: taken as the
    # newest input it would make this tick hold and the next resume, once per bad message.
    def on_joints(self, msg, now_ns: int) -> None:
        try:
            pos, _, _ = joint_state_to_arrays(msg, contract.ARM_JOINTS + contract.FINGER_JOINTS)
            ns = check_stamp(msg.header.stamp, now_ns, self.ncfg.max_input_age_s)
        except MessageError as e:
            self.log.warn("joints", f"dropped joint state: {e}")
            return
        self.q9, self.js_ns = pos, ns

    def on_poses(self, msg, now_ns: int) -> None:
        try:
            objects = pose_array_to_obs(msg)
            ns = check_stamp(msg.header.stamp, now_ns, self.ncfg.max_input_age_s)
        except MessageError as e:
            self.log.warn("poses", f"dropped object poses: {e}")
            return
        self.objects, self.poses_ns = objects, ns
        self.diag.input(msg.header.stamp)

    # -- the tick ---------------------------------------------------------------------------
    def tick(self) -> None:
        now_ns = self.get_clock().now().nanoseconds
        for msg in self.in_joints.take():
            self.on_joints(msg, now_ns)
        for msg in self.in_poses.take():
            self.on_poses(msg, now_ns)
        try:
            self._tick(now_ns)
        finally:        # also after a hold: the simulator's lockstep waits for every tick
            self.pub_tick.publish(Header(stamp=ns_to_stamp(now_ns), frame_id="dsp_controller"))

    def _tick(self, now_ns: int) -> None:
        now = now_ns * 1e-9
        self.diag.tick()
        why = stale_input({"joint state": self.js_ns, "object poses": self.poses_ns}, now_ns,
                          self.ncfg.max_input_age_s)
        change = self.hold.update(why)
        if why:
            if change:
                self.get_logger().warning(f"HOLDING the arm (no motion commands): {why}")
            self.diag.set_status(ERROR, f"holding: {why}")
            self.publish_state("hold_stale_input", why)
            return
        if change:
            self.get_logger().info("inputs fresh: controlling" if change == "control" else
                                   "inputs fresh again: resuming")
            self.diag.set_status(OK)
        if self.ctrl.status not in (Status.RUNNING, Status.HOLD):
            self.request_next(now)
        out = self.ctrl.step(now, self.q9, self.objects, self.js_ns * 1e-9)
        if out.q_target is not None:
            traj = JointTrajectory(joint_names=list(contract.ARM_JOINTS))
            traj.header.stamp = ns_to_stamp(now_ns)      # the tick's time: its period is measurable
            dt = self.ccfg.dt
            traj.points = [JointTrajectoryPoint(
                positions=[float(v) for v in out.q_target],
                time_from_start=Duration(sec=int(dt), nanosec=int((dt % 1) * 1e9)))]
            self.pub_traj.publish(traj)
        if out.gripper is not None:
            self.pub_grip.publish(Float64(data=float(out.gripper)))
        if out.status.failed and out.message:
            self.log.warn("failed", f"{out.symbol}: {out.status.value}: {out.message}")
        self.publish_state(out.status.value, out.message, out.phase)

    def request_next(self, now: float) -> None:
        overdue = self.polling.overdue()
        if overdue is not None:
            self.next_client.remove_pending_request(overdue)
            self.log.warn("queue", f"next-action call unanswered after {NEXT_ACTION_TIMEOUT_S} "
                                   f"s (the queue restarted?): asking again")
        if not self.polling.due(now):
            return
        if not self.next_client.service_is_ready():
            self.log.warn("queue", "action queue service not available yet")
            return
        call = self.next_client.call_async(self._Req())
        self.polling.asked(now, call)
        call.add_done_callback(self.on_next)

    def on_next(self, future) -> None:
        started = False
        try:
            started = self._start_next(future)
        finally:
            self.polling.answered(started)
        if started:
            self.publish_state(self.ctrl.status.value, "started")

    def _start_next(self, future) -> bool:
        try:
            res = future.result()
        except Exception as e:  # noqa: BLE001 -- a failed call is retried on the next poll
            self.log.warn("queue", f"next-action call failed: {e}")
            return False
        if not res.success:
            return False
        try:
            self.ctrl.start(res.message)
        except ValueError as e:
            self.log.warn("start", f"cannot run symbol {res.message!r}: {e}")
            return False
        self.executed.append(res.message)
        self.get_logger().info(f"executing {res.message}")
        return True

    def publish_state(self, status: str, message: str, phase: str | None = None) -> None:
        symbol = self.ctrl.spec.symbol if self.ctrl.spec else None
        if not self.state_changed((symbol, phase, status, len(self.executed))):
            return
        self.pub_state.publish(String(data=json.dumps({
            "symbol": symbol, "phase": phase, "status": status, "message": message,
            "executed": self.executed[-50:], "stamp_ns": self.get_clock().now().nanoseconds})))
        self.diag.set_value("symbol", symbol or "-")
        self.diag.set_value("status", status)


def main(args=None):
    sys.exit(run_node(DspControllerNode, args))


if __name__ == "__main__":
    main()

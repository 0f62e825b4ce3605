"""Teleoperation: /teleop/twist and /teleop/gripper drive the arm (docs/interfaces.md,
"Teleoperation").

A timer at ``rate_hz`` (node clock: sim time under use_sim_time) takes the joint states received
since the last tick (polled: the 60 Hz stream does not wake the node), steps ``core.Teleop`` and
publishes its target as a one-point JointTrajectory in the arm-driver contract (the 7 arm
joints, reached in one period, stamped with the tick's time), also while holding (the same
target again). The gripper command goes out when it changes; /teleop/state (latched JSON) when
the status or a drop count changes. Twists are timed on arrival, by this node's clock: a Twist
carries no stamp.
"""
from __future__ import annotations

import json
import sys

from builtin_interfaces.msg import Duration
from rclpy.node import Node
from std_msgs.msg import Float64, String
from trajectory_msgs.msg import JointTrajectory, JointTrajectoryPoint

from sil_common import contract
from sil_common.msg_convert import MessageError, check_stamp, joint_state_to_arrays, ns_to_stamp
from sil_common.node_utils import (OK, WARN, Diagnostics, NodeConfigError, PolledSubscription,
                                   ThrottledLog, contract_publisher, contract_subscription,
                                   declare_params_from_dataclass, run_node)

from .core import MOVING, WAITING, Teleop, TeleopConfig


class TeleopNode(Node):
    def __init__(self):
        super().__init__("teleop")
        self.cfg = declare_params_from_dataclass(self, TeleopConfig)
        try:
            self.core = Teleop(self.cfg)
        except (FileNotFoundError, ValueError) as e:
            self.get_logger().error(f"cannot load the arm's kinematics: {e}")
            raise NodeConfigError(str(e)) from None
        self.log = ThrottledLog(self)
        self.diag = Diagnostics(self, expected_rate_hz=self.cfg.rate_hz)
        self.pub_traj = contract_publisher(self, "joint_trajectory")
        self.pub_grip = contract_publisher(self, "gripper_command")
        self.pub_state = contract_publisher(self, "teleop_state")
        self.in_joints = PolledSubscription(self, "joint_states")
        contract_subscription(self, "teleop_twist", self.on_twist)
        contract_subscription(self, "teleop_gripper", self.on_gripper)
        period = self.cfg.period_s
        self._reach = Duration(sec=int(period), nanosec=int(round((period % 1) * 1e9)))
        self._last_state = None
        self.create_timer(period, self.tick)
        self.publish_state(WAITING)
        self.get_logger().info(
            f"teleop: {self.cfg.rate_hz:g} Hz, caps {self.cfg.max_linear_speed:g} m/s and "
            f"{self.cfg.max_angular_speed:g} rad/s, deadman {self.cfg.deadman_s:g} s")

    # -- inputs -----------------------------------------------------------------------------
    def on_twist(self, msg) -> None:
        now = self.get_clock().now().nanoseconds * 1e-9
        why = self.core.twist((msg.linear.x, msg.linear.y, msg.linear.z),
                              (msg.angular.x, msg.angular.y, msg.angular.z), now)
        if why:
            self.log.warn("twist", f"dropped twist on {contract.TOPICS['teleop_twist'].name}: "
                                   f"{why}")
            self.publish_state(self.core.status)
            return
        self.diag.input()

    def on_gripper(self, msg) -> None:
        self.core.gripper(bool(msg.data))

    def on_joints(self, msg, now_ns: int) -> None:
        try:
            pos, _, _ = joint_state_to_arrays(msg, contract.ARM_JOINTS)
            ns = check_stamp(msg.header.stamp, now_ns, self.cfg.max_joint_age_s)
        except MessageError as e:
            self.core.dropped["joint_states"] += 1
            self.log.warn("joints", f"dropped joint state: {e}")
            return
        self.core.joint_state(pos, ns * 1e-9)

    # -- the tick ---------------------------------------------------------------------------
    def tick(self) -> None:
        now_ns = self.get_clock().now().nanoseconds
        for msg in self.in_joints.take():
            self.on_joints(msg, now_ns)
        out = self.core.step(now_ns * 1e-9)
        if out.q_target is not None:
            traj = JointTrajectory(joint_names=list(contract.ARM_JOINTS))
            traj.header.stamp = ns_to_stamp(now_ns)
            traj.points = [JointTrajectoryPoint(positions=[float(v) for v in out.q_target],
                                                time_from_start=self._reach)]
            self.pub_traj.publish(traj)
        if out.gripper is not None:
            self.pub_grip.publish(Float64(data=float(out.gripper)))
        if out.status == WAITING:
            self.diag.set_status(WARN, "no fresh joint state")
        else:
            self.diag.set_status(OK)
        self.diag.set_value("scaled", self.core.scaled)
        for k, v in self.core.limited.items():
            self.diag.set_value(f"limited_{k}", v)
        self.publish_state(out.status)
        self.diag.tick()

    def publish_state(self, status: str) -> None:
        state = (status, tuple(sorted(self.core.dropped.items())))
        if state == self._last_state:
            return
        if self._last_state is not None and status != self._last_state[0]:
            self.get_logger().info(f"status {status}" + (
                "" if status != MOVING else " (anchored at the measured pose)"))
        self._last_state = state
        self.pub_state.publish(String(data=json.dumps({
            "status": status, "dropped": dict(self.core.dropped),
            "stamp_ns": self.get_clock().now().nanoseconds})))
        self.diag.set_value("status", status)


def main(args=None):
    sys.exit(run_node(TeleopNode, args))


if __name__ == "__main__":
    main()

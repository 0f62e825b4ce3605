"""Scripted operator node: performs the task by publishing only /teleop/twist and
/teleop/gripper, as a person at a teleop device would (core: ``sim_bridge.operator``).

It reads /joint_states (tool pose by forward kinematics, finger width) and
/perception/object_poses, never commands joints, and writes its own per-frame notion of the
action (stamps of /camera/color/image_raw) to ``operator_labels_path``: when it is done, and
whatever it has when it stops.
"""
from __future__ import annotations

import math
import struct
import sys

from geometry_msgs.msg import Twist
from rclpy.node import Node
from std_msgs.msg import Bool

from dsp_primitives.dsp_controller_node import pose_array_to_obs
from sil_common import contract
from sil_common.msg_convert import MessageError, joint_state_to_arrays
from sil_common.node_utils import (Diagnostics, NodeConfigError, PolledSubscription, ThrottledLog,
                                   contract_publisher, contract_subscription,
                                   declare_params_from_dataclass, run_node)

from .operator import Operator, OperatorConfig, operator_record, write_json_atomic

_JOINTS = contract.ARM_JOINTS + contract.FINGER_JOINTS


def image_stamp_ns(data: bytes) -> int:
    """The header stamp of a serialized sensor_msgs/Image (CDR: a 4-byte encapsulation, then
    the stamp's int32 sec and uint32 nanosec), without deserializing the pixels."""
    if len(data) < 12 or data[0] != 0 or data[1] not in (0, 1):
        raise MessageError("not a CDR-encoded message")
    sec, nsec = struct.unpack_from("<iI" if data[1] == 1 else ">iI", data, 4)
    if sec < 0 or nsec >= 1_000_000_000:
        raise MessageError(f"bad image stamp {sec} s {nsec} ns")
    return sec * 1_000_000_000 + nsec


def poses_from_msg(msg) -> dict:
    """PoseArray (the controller's reading of it) -> {name: (pos, yaw)} of visible objects."""
    out = {}
    for name, o in pose_array_to_obs(msg).items():
        if o.visible:
            x, y, z, w = o.quat
            out[name] = (o.pos, math.atan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z)))
    return out


class OperatorNode(Node):
    def __init__(self):
        super().__init__("operator")
        self.cfg = declare_params_from_dataclass(self, OperatorConfig)
        try:
            self.core = Operator(self.cfg)
        except ValueError as e:
            self.get_logger().error(f"cannot build the scene: {e}")
            raise NodeConfigError(str(e)) from None
        self.log = ThrottledLog(self)
        self.pub_twist = contract_publisher(self, "teleop_twist")
        self.pub_grip = contract_publisher(self, "teleop_gripper")
        self.js = PolledSubscription(self, "joint_states")
        self.poses = PolledSubscription(self, "object_poses")
        contract_subscription(self, "color_image", self.on_frame, raw=True)
        self.diag = Diagnostics(self, expected_rate_hz=self.cfg.rate_hz, max_input_age_s=0.5)
        self.stamps, self.symbols = [], []
        self._q = None
        self._grip: bool | None = None
        self._grip_sent_at = -1e9
        self._written_done = False
        self.create_timer(1.0 / self.cfg.rate_hz, self.tick)
        self.get_logger().info(
            f"operator: task {self.cfg.task}, seed {self.cfg.seed}, plan "
            f"{''.join(self.core.plan)}, labels to {self.cfg.operator_labels_path or '(none)'}")

    def on_frame(self, data: bytes) -> None:
        try:
            stamp = image_stamp_ns(data)
        except MessageError as e:
            self.log.warn("frame", f"dropped a colour frame: {e}")
            return
        if self.stamps and stamp <= self.stamps[-1]:
            return              # a repeat or a world reset: frames are counted once, in order
        self.stamps.append(stamp)
        self.symbols.append(self.core.label)

    def _latest_joints(self) -> None:
        for msg in self.js.take():
            try:
                pos, _, _ = joint_state_to_arrays(msg, _JOINTS)
            except MessageError as e:
                self.log.warn("joint_states", f"dropped /joint_states: {e}")
                continue
            self._q = pos
            self.diag.input(msg.header.stamp)

    def _latest_poses(self) -> dict:
        out = {}
        for msg in self.poses.take():
            try:
                out = poses_from_msg(msg)
            except MessageError as e:
                self.log.warn("poses", f"dropped /perception/object_poses: {e}")
        return out

    def tick(self) -> None:
        self._latest_joints()
        poses = self._latest_poses()
        if self._q is None:
            self.diag.set_value("state", "waiting_for_joint_states")
            return
        now = self.get_clock().now().nanoseconds * 1e-9
        pos, R = self.core.kin.fk(self._q[:7])
        was_done = self.core.done
        cmd = self.core.step(now, pos, R, float(self._q[7] + self._q[8]), poses)
        if cmd.gripper_close is not None:
            self._grip = cmd.gripper_close
        # The gripper command again every second: a late-joining teleop node still gets it.
        if self._grip is not None and (cmd.gripper_close is not None or
                                       now - self._grip_sent_at >= 1.0):
            self.pub_grip.publish(Bool(data=bool(self._grip)))
            self._grip_sent_at = now
        if not self.core.done:
            t = Twist()
            t.linear.x, t.linear.y, t.linear.z = (float(v) for v in cmd.linear)
            t.angular.x, t.angular.y, t.angular.z = (float(v) for v in cmd.angular)
            self.pub_twist.publish(t)
        self.diag.tick()
        self.diag.set_value("symbol", self.core.label)
        self.diag.set_value("action", self.core.action_index)
        if self.core.done and not was_done:
            self.get_logger().info(
                f"operator done at {now:.2f} s: " + (f"FAILED: {self.core.error}" if
                                                     self.core.error else "plan performed"))
            self.write_labels()

    def write_labels(self) -> None:
        if not self.cfg.operator_labels_path:
            return
        try:
            write_json_atomic(self.cfg.operator_labels_path,
                              operator_record(self.core, self.stamps, self.symbols))
        except OSError as e:
            self.get_logger().error(f"cannot write {self.cfg.operator_labels_path}: {e}")

    def destroy_node(self):
        # Every frame it saw, also those after it was done (the recording holds them too); a
        # stopped episode that was not done says so.
        self.write_labels()
        return super().destroy_node()


def main(args=None):
    sys.exit(run_node(OperatorNode, args))


if __name__ == "__main__":
    main()

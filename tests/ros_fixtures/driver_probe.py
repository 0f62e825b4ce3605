"""A test-side node for the driver contract test (run as its own process, in the test's domain).

  driver_probe.py OUT.json

Against a running sim bridge: records one camera frame's three messages and a joint state as
published, then sends the commands whose handling docs/interfaces.md defines (a trajectory of
1e308, one naming the finger joints, NaN and out-of-range gripper widths) and records the joint
states that follow each. Writes what it saw as JSON.
"""
from __future__ import annotations

import json
import math
import sys
import time

import numpy as np
import rclpy
from std_msgs.msg import Float64
from trajectory_msgs.msg import JointTrajectory, JointTrajectoryPoint

from sil_common import contract
from sil_common.node_utils import contract_publisher, contract_subscription

ARM = list(contract.ARM_JOINTS)
FINGERS = list(contract.FINGER_JOINTS)


def main(out: str) -> None:
    rclpy.init()
    node = rclpy.create_node("driver_probe")
    seen = {"joint_states": None, "frames": {}}

    def on_js(msg):
        seen["joint_states"] = msg

    def on_part(kind):
        def cb(msg):
            seen["frames"].setdefault((msg.header.stamp.sec, msg.header.stamp.nanosec), {})[kind] = msg
        return cb

    contract_subscription(node, "joint_states", on_js)
    for kind, key in (("info", "color_info"), ("depth", "depth_image"), ("rgb", "color_image")):
        contract_subscription(node, key, on_part(kind))
    traj = contract_publisher(node, "joint_trajectory")
    grip = contract_publisher(node, "gripper_command")

    def spin_until(ok, timeout):
        end = time.monotonic() + timeout
        while not ok() and time.monotonic() < end:
            rclpy.spin_once(node, timeout_sec=0.05)
        return ok()

    def spin(seconds):
        spin_until(lambda: False, seconds)

    def positions():
        m = seen["joint_states"]
        return dict(zip(m.name, m.position))

    def complete():
        return next((f for f in seen["frames"].values() if len(f) == 3), None)

    result = {}
    assert spin_until(lambda: seen["joint_states"] is not None and complete(), 60), \
        "no joint state or complete camera frame from the sim bridge in 60 s"
    frame = complete()
    info, depth = frame["info"], frame["depth"]
    d = np.frombuffer(bytes(depth.data), np.float32)
    js = seen["joint_states"]
    result["camera_info"] = {
        "frame_id": info.header.frame_id, "distortion_model": info.distortion_model,
        "d": list(info.d), "k": list(info.k), "r": list(info.r), "p": list(info.p),
        "width": info.width, "height": info.height, "binning": [info.binning_x, info.binning_y],
        "frame_ids": sorted({m.header.frame_id for m in frame.values()})}
    result["depth"] = {"encoding": depth.encoding, "zeros": int((d == 0).sum()),
                       "min_nonzero": float(d[d > 0].min()), "max": float(d.max())}
    result["joint_states"] = {"frame_id": js.header.frame_id, "names": list(js.name)}
    for pub in (traj, grip):
        spin_until(lambda: pub.get_subscription_count() > 0, 20)

    def send_traj(names, values):
        msg = JointTrajectory(joint_names=names)
        msg.points = [JointTrajectoryPoint(positions=[float(v) for v in values])]
        msg.points[0].time_from_start.nanosec = 50_000_000
        traj.publish(msg)

    q0 = positions()
    for _ in range(10):                               # 0.5 s of the attack, at 20 Hz
        send_traj(ARM, [1e308] * 7)
        spin(0.05)
    spin(1.6)                   # past the bridge's 2 s log throttle, so the next drop shows too
    q1 = positions()
    result["huge_moved"] = max(abs(q1[n] - q0[n]) for n in ARM)
    arm_plus = ARM + FINGERS
    send_traj(arm_plus, [q0[n] + (0.3 if n in ARM else 0.0) for n in arm_plus])
    spin(0.5)
    q2 = positions()
    result["with_fingers_moved"] = max(abs(q2[n] - q0[n]) for n in ARM)
    grip.publish(Float64(data=-0.5))
    spin(1.5)
    result["width_after_minus"] = sum(positions()[n] for n in FINGERS)
    grip.publish(Float64(data=math.nan))
    spin(0.8)
    result["width_after_nan"] = sum(positions()[n] for n in FINGERS)
    grip.publish(Float64(data=1.0))
    spin(1.5)
    result["width_after_big"] = sum(positions()[n] for n in FINGERS)
    with open(out, "w") as f:
        json.dump(result, f)
    node.destroy_node()
    rclpy.shutdown()


if __name__ == "__main__":
    main(sys.argv[1])

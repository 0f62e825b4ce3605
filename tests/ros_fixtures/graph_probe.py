"""A test-side node for the graph tests (run as its own process, in the test's domain).

  graph_probe.py record OUT.json DURATION [--force SYM ...]
      records the wall time of every /arm_controller/joint_trajectory and gripper command,
      after forcing the given symbols into the action queue (once a subscriber is there),
      for DURATION s or until SIGINT
  graph_probe.py malformed
      publishes malformed messages on every topic a node of the graph subscribes to
  graph_probe.py decodable DURATION
      for DURATION s, bad input that decodes: a JSON nest on the latched controller state,
      joint states and object poses stamped far from the clock, camera images of another
      size or frame
"""
from __future__ import annotations

import json
import math
import sys
import time

import rclpy
from rclpy.executors import ExternalShutdownException
from builtin_interfaces.msg import Time
from geometry_msgs.msg import Pose, PoseArray
from sensor_msgs.msg import CameraInfo, Image, JointState
from std_msgs.msg import Float64, Header, String
from trajectory_msgs.msg import JointTrajectory, JointTrajectoryPoint

from sil_common.node_utils import contract_publisher, contract_subscription


def _spin_for(node, seconds: float) -> None:
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        rclpy.spin_once(node, timeout_sec=0.05)


def _wait_subscribers(node, pub, timeout: float = 30.0) -> None:
    end = time.monotonic() + timeout
    while pub.get_subscription_count() == 0 and time.monotonic() < end:
        rclpy.spin_once(node, timeout_sec=0.1)


def record(out: str, duration: float, force: list[str]) -> None:
    node = rclpy.create_node("graph_probe")
    times = {"trajectory": [], "gripper": [], "trajectory_names": []}

    def on_traj(msg):
        times["trajectory"].append(time.time())
        times["trajectory_names"] = list(msg.joint_names)
        if len(times["trajectory"]) == 1:   # tells a waiting test that commands reach the probe
            open(out + ".heard", "w").close()

    contract_subscription(node, "joint_trajectory", on_traj)
    contract_subscription(node, "gripper_command", lambda m: times["gripper"].append(time.time()))
    pub = contract_publisher(node, "queue_force")
    if force:
        _wait_subscribers(node, pub)
        _spin_for(node, 0.5)
        for s in force:
            pub.publish(String(data=s))
        print(f"probe forced {' '.join(force)}", flush=True)
    try:
        _spin_for(node, duration)
    except (KeyboardInterrupt, ExternalShutdownException):   # SIGINT: stop early, still write
        pass
    with open(out, "w") as f:
        json.dump(times, f)
    node.destroy_node()


def malformed() -> None:
    """Every kind of bad input the nodes must log and drop; each sent a few times."""
    node = rclpy.create_node("malformed_publisher")
    nan = math.nan
    bad_img = Image(height=4, width=4, encoding="rgb8", step=12, data=bytes(10))   # short data
    odd_enc = Image(height=2, width=2, encoding="yuv422", step=4, data=bytes(8))
    nan_depth = Image(height=1, width=2, encoding="32FC1", step=8,
                      data=bytes(bytearray(b"\x00\x00\xc0\x7f" * 2)))              # NaN depth
    bad_info = CameraInfo(width=0, height=0)                                         # K all zero
    emb_short = Image(height=1, width=3, encoding="32FC1", step=12, data=bytes(12))
    emb_nan = Image(height=1, width=16, encoding="32FC1", step=64,
                    data=bytes(bytearray(b"\x00\x00\xc0\x7f" * 16)))
    js_missing = JointState(name=["panda_joint1"], position=[0.0])
    js_nan = JointState(name=[f"panda_joint{i}" for i in range(1, 8)]
                        + ["panda_finger_joint1", "panda_finger_joint2"], position=[nan] * 9)
    poses_short = PoseArray(poses=[Pose()])
    poses_frame = PoseArray(poses=[Pose()] * 8)
    poses_frame.header.frame_id = "world"
    traj_names = JointTrajectory(joint_names=["elbow"], points=[JointTrajectoryPoint(
        positions=[0.0])])
    traj_nan = JointTrajectory(joint_names=[f"panda_joint{i}" for i in range(1, 8)],
                               points=[JointTrajectoryPoint(positions=[nan] * 7)])
    traj_empty = JointTrajectory(joint_names=[f"panda_joint{i}" for i in range(1, 8)])
    sends = {
        "color_image": [bad_img, odd_enc],
        "depth_image": [nan_depth, odd_enc],
        "color_info": [bad_info],
        "embedding": [emb_short, emb_nan, odd_enc],
        "symbol_stamped": [Header(stamp=Time(sec=1), frame_id="Z"), Header(frame_id="")],
        "queue_force": [String(data="not-a-symbol")],
        "joint_states": [js_missing, js_nan],
        "object_poses": [poses_short, poses_frame],
        "joint_trajectory": [traj_names, traj_nan, traj_empty],
        "gripper_command": [Float64(data=nan), Float64(data=5.0)],
        "controller_state": [String(data="{not json")],
    }
    pubs = {k: contract_publisher(node, k) for k in sends}
    # Volatile messages sent before a subscriber has matched are lost, and on loaded cores
    # discovery can take longer than any fixed wait: wait for every topic's subscribers, then
    # give the subscriber side (which matches on its own schedule) a moment more.
    for pub in pubs.values():
        _wait_subscribers(node, pub)
    _spin_for(node, 1.0)
    for _ in range(5):
        for k, msgs in sends.items():
            for m in msgs:
                pubs[k].publish(m)
        _spin_for(node, 0.3)
    print("malformed messages sent", flush=True)
    node.destroy_node()


def decodable(duration: float) -> None:
    node = rclpy.create_node("decodable_publisher")
    pubs = {k: contract_publisher(node, k) for k in ("controller_state", "joint_states",
                                                     "object_poses", "color_image")}
    for pub in pubs.values():
        _wait_subscribers(node, pub)
    _spin_for(node, 1.0)
    # latched: a subscriber that (re)starts while this node lives gets it too
    pubs["controller_state"].publish(String(data="[" * 60_000))
    joints = [f"panda_joint{i}" for i in range(1, 8)] + ["panda_finger_joint1",
                                                         "panda_finger_joint2"]
    images = [Image(height=h, width=w, encoding="rgb8", step=3 * w, data=bytes(3 * w * h))
              for h, w in ((1, 1), (2, 3), (1, 4000), (128, 128), (128, 128))]
    images[3].header.frame_id = "base_link"          # the last one keeps frame_id ""
    for m in images[:3]:
        m.header.frame_id = "camera_color_optical_frame"
    end = time.monotonic() + duration
    while time.monotonic() < end:
        for sec in (0, 2_000_000_000):               # stamp 0 and one in 2033
            js = JointState(name=joints, position=[0.0, -0.3, 0.0, -2.2, 0.0, 2.0, 0.8,
                                                   0.04, 0.04])
            js.header.stamp = Time(sec=sec)
            poses = PoseArray(poses=[Pose()] * 8)
            poses.header.stamp, poses.header.frame_id = Time(sec=sec), "panda_link0"
            pubs["joint_states"].publish(js)
            pubs["object_poses"].publish(poses)
        for m in images:
            pubs["color_image"].publish(m)
        _spin_for(node, 0.1)
    print("decodable messages sent", flush=True)
    node.destroy_node()


if __name__ == "__main__":
    rclpy.init()
    try:
        if sys.argv[1] == "record":
            record(sys.argv[2], float(sys.argv[3]),
                   sys.argv[sys.argv.index("--force") + 1:] if "--force" in sys.argv else [])
        elif sys.argv[1] == "malformed":
            malformed()
        elif sys.argv[1] == "decodable":
            decodable(float(sys.argv[2]))
        else:
            sys.exit(f"unknown command {sys.argv[1]!r}")
    finally:
        rclpy.try_shutdown()

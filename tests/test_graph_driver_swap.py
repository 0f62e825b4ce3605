"""The driver swap: the graph without the simulator bridge (`--driver external`) runs on a minimal
arm + camera driver written here from docs/interfaces.md alone (topic names, types, QoS, joint
names and units spelled out; no project module). The camera is a canned RGB-D frame. Random
models and the linear DS baseline: this checks the contract, not behaviour."""
import json
import signal
import subprocess
import sys
import textwrap
import time

import numpy as np
import pytest

from ros_fixtures.graph import FIXTURES, REPO, LaunchedGraph, ros_env, unique_domain_id
from ros_fixtures.graph_models import write_random_models

pytestmark = pytest.mark.ros

DRIVER = textwrap.dedent('''
    import json, signal, sys, time
    import numpy as np
    import rclpy
    from rclpy.executors import ExternalShutdownException
    from rclpy.qos import QoSProfile, ReliabilityPolicy, DurabilityPolicy, HistoryPolicy
    from sensor_msgs.msg import Image, CameraInfo, JointState
    from std_msgs.msg import Float64
    from trajectory_msgs.msg import JointTrajectory

    ARM = [f"panda_joint{i}" for i in range(1, 8)]
    FINGERS = ["panda_finger_joint1", "panda_finger_joint2"]
    reliable = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=10,
                          reliability=ReliabilityPolicy.RELIABLE,
                          durability=DurabilityPolicy.VOLATILE)
    sensor = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=5,
                        reliability=ReliabilityPolicy.BEST_EFFORT,
                        durability=DurabilityPolicy.VOLATILE)
    frame = np.load(sys.argv[1])
    out = sys.argv[2]
    rclpy.init()
    node = rclpy.create_node("minimal_arm_driver")
    q = [1.0, -1.0, 0.0, -2.7, 0.0, 1.75, 0.785]
    width = 0.08
    got = {"trajectories": 0, "rejected": 0, "gripper": [], "names": None}

    def on_traj(msg):
        names = list(msg.joint_names)
        if sorted(names) != sorted(ARM) or not msg.points:
            got["rejected"] += 1
            return
        pos = list(msg.points[0].positions)
        if len(pos) != 7 or not all(np.isfinite(pos)):
            got["rejected"] += 1
            return
        for n, v in zip(names, pos):
            q[ARM.index(n)] = v           # a perfect position controller
        got["trajectories"] += 1
        got["names"] = names

    def on_grip(msg):
        global width
        if 0.0 <= msg.data <= 0.08:
            width = msg.data
            got["gripper"].append(msg.data)

    node.create_subscription(JointTrajectory, "/arm_controller/joint_trajectory", on_traj,
                             reliable)
    node.create_subscription(Float64, "/gripper_controller/command", on_grip, reliable)
    js = node.create_publisher(JointState, "/joint_states", reliable)
    pubs = [node.create_publisher(Image, "/camera/color/image_raw", sensor),
            node.create_publisher(Image, "/camera/depth/image_raw", sensor),
            node.create_publisher(CameraInfo, "/camera/color/camera_info", sensor)]
    rgb, depth, K = frame["rgb"], frame["depth"].astype(np.float32), frame["K"]
    h, w = depth.shape

    def image(arr, enc, step, stamp):
        m = Image(height=h, width=w, encoding=enc, is_bigendian=0, step=step,
                  data=arr.tobytes())
        m.header.stamp, m.header.frame_id = stamp, "camera_color_optical_frame"
        return m

    def joints():
        m = JointState(name=ARM + FINGERS, position=[float(v) for v in q] + [width / 2] * 2)
        m.header.stamp = node.get_clock().now().to_msg()
        js.publish(m)

    def camera():
        stamp = node.get_clock().now().to_msg()
        info = CameraInfo(width=w, height=h, distortion_model="plumb_bob", d=[0.0] * 5,
                          k=[float(v) for v in K.ravel()],
                          r=[1.0, 0, 0, 0, 1.0, 0, 0, 0, 1.0],
                          p=[float(K[0, 0]), 0, float(K[0, 2]), 0, 0, float(K[1, 1]),
                             float(K[1, 2]), 0, 0, 0, 1.0, 0])
        info.header.stamp, info.header.frame_id = stamp, "camera_color_optical_frame"
        pubs[0].publish(image(rgb, "rgb8", w * 3, stamp))
        pubs[1].publish(image(depth, "32FC1", w * 4, stamp))
        pubs[2].publish(info)

    node.create_timer(0.02, joints)        # 50 Hz
    node.create_timer(0.1, camera)         # 10 Hz
    print("driver ready", flush=True)
    try:
        rclpy.spin(node)
    except (KeyboardInterrupt, ExternalShutdownException):
        # SIGINT surfaces as either, depending on where it finds the main thread: rclpy's
        # handler shuts the context down (spin raises ExternalShutdownException) and chains
        # to Python's, which raises KeyboardInterrupt (seen in a CI run).
        pass
    with open(out, "w") as f:
        json.dump(got, f)
''')


def canned_frame(path):
    """One RGB-D frame of a task C scene, as a camera would have taken it."""
    from sim_bridge.scenario import sample_scenario
    from sim_bridge.world import World
    with World() as w:
        w.reset(sample_scenario("C", np.random.default_rng(3)))
        f = w.render()
    np.savez(path, rgb=f.rgb, depth=f.depth, K=f.K)


def test_graph_runs_on_a_driver_written_from_the_docs(tmp_path):
    canned_frame(tmp_path / "frame.npz")
    (tmp_path / "driver.py").write_text(DRIVER)
    models = write_random_models(tmp_path / "models")
    domain = unique_domain_id("driver_swap")
    env = ros_env(domain)
    driver = subprocess.Popen([sys.executable, str(tmp_path / "driver.py"),
                               str(tmp_path / "frame.npz"), str(tmp_path / "got.json")],
                              env=env, cwd=tmp_path, stdout=subprocess.PIPE,
                              stderr=subprocess.STDOUT, text=True)
    g = LaunchedGraph(REPO / "launch" / "graph.yaml", "--driver", "external", "--task", "C",
                      "sim_time:=false", f"embedding:={models['embedding']}",
                      f"predictor:={models['predictor']}", "primitives:=linear_baseline",
                      "queue_rule:=debounce", "queue_min_repeats:=1000000", domain_id=domain)
    try:
        g.wait_for(r"\[dsp_controller\] .*inputs fresh", timeout=150)
        # The ball is seen in the canned frame; the approach moves the (driver's) arm.
        # A fixed recording window (6 s) missed the motion on loaded cores (CI):
        # record until the probe has heard the arm commands, then stop it.
        probe = subprocess.Popen([sys.executable, str(FIXTURES / "graph_probe.py"), "record",
                                  str(tmp_path / "probe.json"), "60", "--force", "H"], env=env,
                                 cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                                 text=True)
        try:
            g.wait_for(r"\[dsp_controller\] .*executing H", timeout=30)
            heard, end = tmp_path / "probe.json.heard", time.monotonic() + 30
            while not heard.exists() and time.monotonic() < end:
                time.sleep(0.1)
            time.sleep(1.0)                                    # motion under way
        finally:
            probe.send_signal(signal.SIGINT)
            out, _ = probe.communicate(timeout=30)
        assert probe.returncode == 0, out
        assert json.loads((tmp_path / "probe.json").read_text())["trajectory"], \
            "the probe heard no arm command within 30 s of 'executing H'"
        assert g.stop(signal.SIGINT, timeout=60) == 0
        text = g.text()
        assert "started sim_bridge" not in text and "Traceback" not in text
        assert not g.leftover_pids()
    finally:
        g.kill_everything()
        if driver.poll() is None:
            driver.send_signal(signal.SIGINT)
        try:
            out, _ = driver.communicate(timeout=20)
        except subprocess.TimeoutExpired:
            driver.kill()
            out, _ = driver.communicate()
    assert "Traceback" not in out, out
    got = json.loads((tmp_path / "got.json").read_text())
    assert got["trajectories"] > 10 and got["rejected"] == 0, got
    assert sorted(got["names"]) == [f"panda_joint{i}" for i in range(1, 8)]
    assert got["gripper"] and got["gripper"][0] == pytest.approx(0.08)  # approach opens it

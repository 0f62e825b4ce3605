"""teleop_node on the simulator bridge, both real processes: a Twist published from here moves
the simulated tool point that way, the arm holds once the twist stops, and the node's
trajectories are in the arm-driver contract (docs/interfaces.md)."""
import json
import signal
import time

import numpy as np
import pytest

from ros_fixtures.graph import REPO, LaunchedGraph, unique_domain_id
from sil_common import contract
from sil_common.msg_convert import joint_state_to_arrays

pytestmark = pytest.mark.ros

SPEED = 0.15        # m/s along +x, under the 0.25 m/s cap
PUSH_S = 1.5        # wall seconds of twist


def description(tmp_path):
    # The bridge without its graph settings: sim time runs from the start (no start_after)
    # and free (no lockstep: no controller announces ticks here).
    text = f"""
global_parameters:
  use_sim_time: true
nodes:
  - name: sim_bridge
    module: sim_bridge.sim_bridge_node
    overrides: {{use_sim_time: false, task: C, seed: 3, rtf: 1.0}}
  - name: teleop
    module: teleop.teleop_node
    parameters: [{REPO / 'config' / 'teleop.yaml'}]
"""
    path = tmp_path / "teleop_graph.yaml"
    path.write_text(text)
    return path


def test_a_twist_moves_the_simulated_tool_point_and_the_arm_holds_after(tmp_path):
    import rclpy
    from geometry_msgs.msg import Twist, Vector3
    from std_msgs.msg import Bool
    from rclpy.executors import SingleThreadedExecutor

    from dsp_primitives.kinematics import PandaKinematics
    from sil_common.node_utils import contract_publisher, contract_subscription

    kin = PandaKinematics()
    domain = unique_domain_id("graph_teleop")
    g = LaunchedGraph(description(tmp_path), domain_id=domain)
    ctx = rclpy.Context()
    rclpy.init(args=[], context=ctx, domain_id=domain)
    try:
        node = rclpy.create_node("teleop_probe", context=ctx)
        exe = SingleThreadedExecutor(context=ctx)
        exe.add_node(node)
        seen = {"q": None, "states": [], "traj": [], "grip": []}

        def on_js(msg):
            seen["q"] = joint_state_to_arrays(msg, contract.ARM_JOINTS)[0]

        contract_subscription(node, "joint_states", on_js)
        contract_subscription(node, "teleop_state",
                              lambda m: seen["states"].append(json.loads(m.data)))
        contract_subscription(node, "joint_trajectory", seen["traj"].append)
        contract_subscription(node, "gripper_command", lambda m: seen["grip"].append(m.data))
        pub = contract_publisher(node, "teleop_twist")
        pub_grip = contract_publisher(node, "teleop_gripper")

        def spin_until(ok, timeout, what):
            end = time.monotonic() + timeout
            while not ok():
                assert time.monotonic() < end, f"{what} within {timeout} s:\n" + g.text()[-3000:]
                exe.spin_once(timeout_sec=0.05)

        def spin_for(seconds):
            end = time.monotonic() + seconds
            while time.monotonic() < end:
                exe.spin_once(timeout_sec=0.01)

        def tool():
            return kin.fk(seen["q"])[0]

        def status():
            return seen["states"][-1]["status"] if seen["states"] else None

        spin_until(lambda: seen["q"] is not None and status() == "hold", 120,
                   "no joint states and teleop hold")
        spin_until(lambda: pub.get_subscription_count() > 0, 20, "teleop not subscribed")
        p0 = tool()
        end = time.monotonic() + PUSH_S
        while time.monotonic() < end:
            pub.publish(Twist(linear=Vector3(x=SPEED)))
            spin_for(0.05)
        assert "moving" in [s["status"] for s in seen["states"]], seen["states"]
        spin_until(lambda: status() == "hold", 10, "no hold after the twist stopped")
        spin_for(0.5)           # the last commanded step reached
        p1 = tool()
        spin_for(1.0)           # held: the arm stays where it is
        p2 = tool()
        d = p1 - p0
        # How far depends on the real-time factor the loaded cores reached; the direction not.
        assert d[0] > 0.05, (p0, p1)
        assert np.linalg.norm(d[1:]) < 0.25 * d[0], (p0, p1)
        assert d[0] < SPEED * (PUSH_S + 0.5) + 0.01, (p0, p1)      # deadman: 0.5 s more at most
        assert np.linalg.norm(p2 - p1) < 2e-3, (p1, p2)
        traj = seen["traj"][-1]
        assert list(traj.joint_names) == list(contract.ARM_JOINTS) and len(traj.points) == 1
        reach = traj.points[0].time_from_start
        assert (reach.sec, reach.nanosec) == (0, 50_000_000)
        assert traj.header.stamp.sec > 0 or traj.header.stamp.nanosec > 0
        assert all(sum(s["dropped"].values()) == 0 for s in seen["states"])
        # bad twists over the topic: dropped and counted, the arm stays held
        pub.publish(Twist(linear=Vector3(x=float("nan"))))
        pub.publish(Twist(angular=Vector3(z=50.0)))
        spin_until(lambda: seen["states"][-1]["dropped"] == {
            "twist_non_finite": 1, "twist_too_fast": 1, "joint_states": 0}, 10,
            "bad twists not counted")
        spin_for(0.5)
        assert status() == "hold" and np.linalg.norm(tool() - p2) < 2e-3
        assert "dropped twist on /teleop/twist: twist is not finite" in g.text()
        spin_until(lambda: pub_grip.get_subscription_count() > 0, 20, "no gripper subscriber")
        pub_grip.publish(Bool(data=True))
        spin_until(lambda: seen["grip"] == [0.0], 10, "no gripper close command")
        node.destroy_node()
        rclpy.try_shutdown(context=ctx)
        rc = g.stop(signal.SIGINT, timeout=60)
        text = g.text()
        assert rc == 0 and "Traceback" not in text, text[-3000:]
        assert not g.leftover_pids()
    finally:
        rclpy.try_shutdown(context=ctx)
        g.kill_everything()

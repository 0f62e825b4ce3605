"""The symbol predictor node with a model that reads the joint state: it subscribes to
/joint_states, pairs each embedding with the joint state at its stamp, publishes symbols, and
skips (logs, does not die on) frames with no joint state near them. A real node process; the
test side publishes embeddings and joint states in a private domain. Random weights: this
checks the plumbing, not behaviour."""
import subprocess
import sys
import time

import numpy as np
import pytest
import torch

from ros_fixtures.graph import REPO, ros_env, unique_domain_id
from sil_common import contract
from sil_common.msg_convert import array_to_image, arrays_to_joint_state, ns_to_stamp
from sil_common.node_utils import contract_publisher, contract_subscription
from symbol_predictor.checkpoint import save_checkpoint
from symbol_predictor.joints import JOINT_FEATURES, JOINT_NAMES
from symbol_predictor.models import build

pytestmark = pytest.mark.ros


def test_predictor_pairs_embeddings_with_joint_states(tmp_path, monkeypatch):
    import rclpy
    from rclpy.executors import SingleThreadedExecutor

    torch.manual_seed(0)
    model = tmp_path / "C" / "seq2seq_joints_sl20.pt"
    save_checkpoint(model, build("seq2seq", window=10, hidden=32, symbol_dim=8,
                                 joint_dim=JOINT_FEATURES),
                    {"note": "random weights, graph tests only", "task": "C"})
    domain = unique_domain_id("predictor_joints")
    env = ros_env(domain)
    monkeypatch.setenv("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    proc = subprocess.Popen(
        [sys.executable, "-m", "symbol_predictor.symbol_predictor_node", "--ros-args",
         "-p", f"model_path:={model}", "-p", "task:=C"], env=env, cwd=REPO,
        stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    ctx = rclpy.Context()
    rclpy.init(args=[], context=ctx, domain_id=domain)
    try:
        node = rclpy.create_node("joints_probe", context=ctx)
        executor = SingleThreadedExecutor(context=ctx)
        executor.add_node(node)
        spin = lambda s: executor.spin_once(timeout_sec=s)  # noqa: E731
        emb_pub = contract_publisher(node, "embedding")
        js_pub = contract_publisher(node, "joint_states")
        heard = []
        contract_subscription(node, "symbol_stamped",
                              lambda m: heard.append(m.stamp.sec * 10**9 +
                                                     m.stamp.nanosec))
        end = time.monotonic() + 60
        while (emb_pub.get_subscription_count() == 0 or js_pub.get_subscription_count() == 0
               or node.count_publishers(contract.TOPICS["symbol_stamped"].name) == 0):
            assert time.monotonic() < end and proc.poll() is None, "predictor never came up"
            spin(0.1)
        rng = np.random.default_rng(0)
        last = [0]

        def publish(n: int, with_joints: bool) -> None:
            for _ in range(n):
                # 10 Hz camera stamps on the wall clock the node judges them by (a frame far
                # from its clock is dropped): the next tenth of a second, never behind it
                ns = max(last[0] + 100_000_000, time.time_ns() // 100_000_000 * 100_000_000)
                last[0] = ns
                if with_joints:
                    q = rng.normal(scale=0.1, size=len(JOINT_NAMES))
                    js_pub.publish(arrays_to_joint_state(JOINT_NAMES, q, stamp=ns_to_stamp(ns)))
                    spin(0.02)
                emb_pub.publish(array_to_image(rng.normal(size=(1, 16)).astype(np.float32),
                                               "32FC1", ns_to_stamp(ns)))
                t_end = time.monotonic() + 0.1
                while time.monotonic() < t_end:
                    spin(0.02)

        publish(30, True)                   # 3 s of stamps: a symbol per 0.5 s
        end = time.monotonic() + 10
        while len(heard) < 4 and time.monotonic() < end:
            spin(0.1)
        assert len(heard) >= 4, "no symbols from a joint-state model fed joint states"
        assert all(h % 100_000_000 == 0 for h in heard)     # stamped with camera frames
        before = len(heard)
        publish(15, False)                  # the arm driver stops: frames are skipped
        assert len(heard) == before and proc.poll() is None
        publish(15, True)                   # it comes back: symbols again
        end = time.monotonic() + 10
        while len(heard) <= before and time.monotonic() < end:
            spin(0.1)
        assert len(heard) > before and proc.poll() is None
        executor.shutdown()
        node.destroy_node()
    finally:
        rclpy.shutdown(context=ctx)
        proc.terminate()
        try:
            out, _ = proc.communicate(timeout=20)
        except subprocess.TimeoutExpired:
            proc.kill()
            out, _ = proc.communicate()
    assert "no /joint_states within 0.05 s" in out, out
    assert "Traceback" not in out, out

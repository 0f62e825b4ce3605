"""A real sim-time node (the action queue, as the launcher starts it) against a /clock message
with negative seconds, which rclpy's time source cannot turn into a Time (ValueError in its
callback), and against set_parameters calls its frozen config cannot honour."""
import re
import signal
import subprocess
import sys
import time

import pytest
import rclpy
from diagnostic_msgs.msg import DiagnosticArray
from rcl_interfaces.srv import GetParameters, SetParameters
from rclpy.node import Node
from rclpy.parameter import Parameter
from rosgraph_msgs.msg import Clock

from ros_fixtures.graph import REPO, ros_env, unique_domain_id
from sil_common.node_utils import contract_publisher, contract_subscription

pytestmark = pytest.mark.ros


@pytest.fixture
def queue_node(request):
    d = unique_domain_id(request.node.name)
    proc = subprocess.Popen([sys.executable, "-m", "symbol_predictor.action_queue_node",
                             "--ros-args", "-p", "use_sim_time:=true", "-p", "task:=C"],
                            env=ros_env(d), cwd=REPO, stdout=subprocess.PIPE,
                            stderr=subprocess.STDOUT, text=True)
    ctx = rclpy.Context()
    rclpy.init(context=ctx, domain_id=d)
    node = Node("clock_probe", context=ctx, enable_rosout=False)
    exe = rclpy.executors.SingleThreadedExecutor(context=ctx)
    exe.add_node(node)
    try:
        yield proc, node, exe
    finally:
        node.destroy_node()
        rclpy.try_shutdown(context=ctx)
        if proc.poll() is None:
            proc.send_signal(signal.SIGTERM)
        try:
            proc.communicate(timeout=30)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.communicate()


@pytest.mark.slow
def test_negative_clock_does_not_kill_a_sim_time_node(queue_node):
    proc, node, exe = queue_node
    clock = contract_publisher(node, "clock")
    stamps = []      # /diagnostics of the queue: published every 1 s of its (sim) clock

    def on_diag(msg: DiagnosticArray):
        if any(s.name == "action_queue" for s in msg.status):
            stamps.append(msg.header.stamp.sec + msg.header.stamp.nanosec * 1e-9)

    contract_subscription(node, "diagnostics", on_diag)
    t = [0.0]

    def run_clock(until):
        """Publish /clock in 0.1 s steps (at ~5x real time) until ``until()`` or 30 s."""
        end = time.monotonic() + 30
        while not until() and time.monotonic() < end and proc.poll() is None:
            t[0] += 0.1
            clock.publish(Clock(clock=rclpy.time.Time(nanoseconds=int(t[0] * 1e9)).to_msg()))
            exe.spin_once(timeout_sec=0.02)
        return until()

    assert run_clock(lambda: len(stamps) >= 2), proc.poll()
    bad = Clock()
    bad.clock.sec = -5      # builtin_interfaces/Time.sec is an int32
    for _ in range(3):
        clock.publish(bad)
        exe.spin_once(timeout_sec=0.05)
    before = len(stamps)
    assert run_clock(lambda: len(stamps) >= before + 3), (stamps, proc.poll())
    assert proc.poll() is None
    assert stamps[-1] > stamps[before - 1] >= 1.0       # its clock went on with /clock
    proc.send_signal(signal.SIGTERM)
    out = proc.communicate(timeout=30)[0]
    assert proc.returncode == 0, out
    assert re.search(r"a callback raised ValueError: Seconds value must not be negative", out), out
    assert out.count("Traceback (most recent call last)") == 1, out


def test_set_parameters_refuses_what_the_frozen_config_ignores(queue_node):
    proc, node, exe = queue_node
    cli = node.create_client(SetParameters, "/action_queue/set_parameters")
    end = time.monotonic() + 30
    while not cli.service_is_ready() and time.monotonic() < end:
        exe.spin_once(timeout_sec=0.1)
    assert cli.service_is_ready(), proc.poll()

    def set_params(*params):
        fut = cli.call_async(SetParameters.Request(
            parameters=[p.to_parameter_msg() for p in params]))
        exe.spin_until_future_complete(fut, timeout_sec=20)
        assert fut.done(), "no answer from set_parameters"
        return fut.result().results

    bad = [Parameter("task", value="NOPE"), Parameter("rule", value="/etc/passwd"),
           Parameter("min_repeats", value=7), Parameter("", value=1.0)]
    results = set_params(*bad)
    assert [r.successful for r in results] == [False] * len(bad), results
    assert results[0].reason == "task is read at start; restart the node with the new value"
    assert results[3].reason == "a parameter name must not be empty"
    (same,) = set_params(Parameter("task", value="C"))      # its value already: nothing changes
    assert same.successful, same.reason
    got = node.create_client(GetParameters, "/action_queue/get_parameters")
    fut = got.call_async(GetParameters.Request(names=["task", "rule", "min_repeats"]))
    exe.spin_until_future_complete(fut, timeout_sec=20)
    assert [v.string_value for v in fut.result().values[:2]] == ["C", "paper"]
    assert fut.result().values[2].integer_value == 2
    assert proc.poll() is None

"""run_node's spin: an exception from a callback is logged (its traceback once, repeats
throttled) and the node goes on; signals and sys.exit still end it with their exit codes."""
import re
import signal
import subprocess
import sys
import time

import pytest
import rclpy
from rclpy.node import Node
from std_msgs.msg import String

from ros_fixtures.graph import FIXTURES, REPO, ros_env, unique_domain_id
from sil_common.contract import QOS_RELIABLE
from sil_common.ros_qos import to_qos_profile

pytestmark = pytest.mark.ros


@pytest.mark.parametrize("executor,stop,code", [
    ("single", "SIGTERM", 0), ("events", "SIGTERM", 0), ("single", "SIGINT", 0),
    ("single", "exit", 3), ("events", "exit", 3)])
def test_callback_exceptions_are_logged_and_the_node_goes_on(request, executor, stop, code):
    d = unique_domain_id(request.node.name)
    proc = subprocess.Popen([sys.executable, str(FIXTURES / "faulty.py")],
                            env={**ros_env(d), "SIL_EXECUTOR": executor}, cwd=REPO,
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    ctx = rclpy.Context()
    rclpy.init(context=ctx, domain_id=d)
    node = Node("faulty_probe", context=ctx, enable_rosout=False)
    ticks = []
    try:
        qos = to_qos_profile(QOS_RELIABLE)
        node.create_subscription(String, "/demo/chatter",
                                 lambda m: ticks.append(int(m.data.split()[1])), qos)
        poke = node.create_publisher(String, "/demo/poke", qos)
        exe = rclpy.executors.SingleThreadedExecutor(context=ctx)
        exe.add_node(node)

        def spin_until(cond, timeout=30.0):
            end = time.monotonic() + timeout
            while not cond() and time.monotonic() < end and proc.poll() is None:
                exe.spin_once(timeout_sec=0.05)
            return cond()

        assert spin_until(lambda: ticks and poke.get_subscription_count() > 0), "no tick"
        for i in range(3):
            poke.publish(String(data=f"poke {i}"))
        first = ticks[-1]
        # 40 more ticks: 20 more ValueErrors, each raised after the tick was published.
        assert spin_until(lambda: ticks[-1] >= first + 40), (ticks[-5:], proc.poll())
        assert proc.poll() is None
        if stop == "exit":
            poke.publish(String(data=f"exit {code}"))
            proc.wait(timeout=30)
        else:
            proc.send_signal(getattr(signal, stop))
        out = proc.communicate(timeout=30)[0]
    finally:
        node.destroy_node()
        rclpy.try_shutdown(context=ctx)
        if proc.poll() is None:
            proc.kill()
            proc.communicate()
    assert proc.returncode == code, out
    raised = re.findall(r"a callback raised ValueError: tick \d+ is even", out)
    # Throttled to one line per 5 s, however many ticks raised (a wall-clock bound: a slow
    # machine may take longer than one period).
    assert 1 <= len(raised) <= 4 and ticks[-1] // 2 >= 20, (len(raised), ticks[-1])
    assert "a callback raised RuntimeError: poked with 'poke 0'" in out, out
    # One traceback per raising place: the timer and the subscription.
    assert out.count("Traceback (most recent call last)") == 2, out
    assert "node crashed" not in out, out

"""run_node's spin: an exception from a callback is logged (its traceback once, repeats
throttled) and the node goes on; signals and sys.exit still end it with their exit codes."""
import contextlib
import re
import signal
import subprocess
import sys
import time
from types import SimpleNamespace

import pytest
import rclpy
from rclpy.node import Node
from std_msgs.msg import String

from ros_fixtures.graph import FIXTURES, REPO, ros_env, unique_domain_id
from sil_common.contract import QOS_RELIABLE
from sil_common.ros_qos import to_qos_profile

pytestmark = pytest.mark.ros


@contextlib.contextmanager
def fixture_node(request, script: str, executor: str):
    """``script`` (a run_node fixture) as a process, and a node of ours in its domain. The
    test stops the process; its output is ``.out`` after the block (killed on an error)."""
    d = unique_domain_id(request.node.name)
    run = SimpleNamespace(out="", proc=subprocess.Popen(
        [sys.executable, str(FIXTURES / script)], env={**ros_env(d), "SIL_EXECUTOR": executor},
        cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True))
    ctx = rclpy.Context()
    rclpy.init(context=ctx, domain_id=d)
    run.node = Node("probe", context=ctx, enable_rosout=False)
    try:
        yield run
    except BaseException:
        run.proc.kill()
        raise
    finally:
        run.node.destroy_node()
        rclpy.try_shutdown(context=ctx)
        try:
            run.out = run.proc.communicate(timeout=30)[0]
        except subprocess.TimeoutExpired:
            run.proc.kill()
            run.out = run.proc.communicate()[0]


@pytest.mark.slow
@pytest.mark.parametrize("executor,stop,code", [
    ("single", "SIGINT", 0), ("events", "SIGTERM", 0), ("single", "exit", 3)])
def test_callback_exceptions_are_logged_and_the_node_goes_on(request, executor, stop, code):
    ticks = []
    with fixture_node(request, "faulty.py", executor) as run:
        node, proc = run.node, run.proc
        qos = to_qos_profile(QOS_RELIABLE)
        node.create_subscription(String, "/demo/chatter",
                                 lambda m: ticks.append(int(m.data.split()[1])), qos)
        poke = node.create_publisher(String, "/demo/poke", qos)
        exe = rclpy.executors.SingleThreadedExecutor(context=node.context)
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
            spin_until(lambda: False, timeout=1.0)      # until it has gone
        else:
            proc.send_signal(getattr(signal, stop))
    out = run.out
    assert proc.returncode == code, out
    raised = re.findall(r"a callback raised ValueError: tick \d+ is even", out)
    # Throttled to one line per 5 s, however many ticks raised (a wall-clock bound: a slow
    # machine may take longer than one period).
    assert 1 <= len(raised) <= 4 and ticks[-1] // 2 >= 20, (len(raised), ticks[-1])
    assert "a callback raised RuntimeError: poked with 'poke 0'" in out, out
    # One traceback per raising place: the timer and the subscription.
    assert out.count("Traceback (most recent call last)") == 2, out
    assert "node crashed" not in out, out


# A CDR header and then too few bytes for any field: rmw cannot deserialize it.
GARBAGE = b"\x00\x01\x00\x00\x07"


@pytest.mark.slow
@pytest.mark.parametrize("executor", ["single", "events"])
def test_undecodable_payloads_are_dropped_with_one_throttled_warning(request, executor):
    """rmw leaves each failed deserialization in the rcutils error state; uncleared, every
    next bad payload printed rcutils' multi-line "error state is being overwritten" block."""
    from sensor_msgs.msg import Image

    from sil_common.contract import QOS_SENSOR
    with fixture_node(request, "listener.py", executor) as run:
        node, proc = run.node, run.proc
        img = node.create_publisher(Image, "/demo/image", to_qos_profile(QOS_SENSOR))
        txt = node.create_publisher(String, "/demo/chatter", to_qos_profile(QOS_RELIABLE))
        end = time.monotonic() + 30
        while time.monotonic() < end and not (img.get_subscription_count()
                                               and txt.get_subscription_count()):
            time.sleep(0.05)
        time.sleep(0.3)
        for _ in range(10):
            img.publish(GARBAGE)
            txt.publish(GARBAGE)
            time.sleep(0.02)
        txt.publish(String(data="after the garbage"))
        time.sleep(1.0)
        assert proc.poll() is None
        proc.send_signal(signal.SIGTERM)
    out = run.out
    assert proc.returncode == 0, out
    assert "heard 'after the garbage'" in out, out
    assert "error state is being overwritten" not in out and "rcutils" not in out, out
    for typ in ("sensor_msgs/msg/Image", "std_msgs/msg/String"):
        assert out.count(f"dropped a message that does not decode as {typ} ") == 1, out


def test_polled_subscription_skips_undecodable_payloads(request, capfd):
    from sensor_msgs.msg import JointState

    from sil_common.node_utils import PolledSubscription, contract_publisher
    ctx = rclpy.Context()
    rclpy.init(context=ctx, domain_id=unique_domain_id(request.node.name))
    node = Node("polled", context=ctx, enable_rosout=False)
    try:
        polled = PolledSubscription(node, "joint_states")
        pub = contract_publisher(node, "joint_states")
        end = time.monotonic() + 20
        while pub.get_subscription_count() == 0 and time.monotonic() < end:
            time.sleep(0.05)
        for i in range(3):
            pub.publish(GARBAGE)
            pub.publish(GARBAGE)
            pub.publish(JointState(name=["j"], position=[float(i)]))
        got, end = [], time.monotonic() + 10
        while len(got) < 3 and time.monotonic() < end:
            got += polled.take()
            time.sleep(0.05)
    finally:
        node.destroy_node()
        rclpy.try_shutdown(context=ctx)
    assert [m.position[0] for m in got] == [0.0, 1.0, 2.0]
    err = capfd.readouterr().err
    assert "error state is being overwritten" not in err, err
    assert err.count("dropped a message that does not decode as sensor_msgs/msg/JointState") == 1


def test_spin_gives_up_on_an_executor_that_fails_at_once_every_time(request):
    """Exceptions from callbacks are survived; an executor that raises on every call without a
    pause (nothing a callback does) would spin hot forever, so it ends the node."""
    from sil_common.node_utils import HOT_FAILURES, CallbackErrors, spin

    class Broken:
        calls = 0

        def spin_once(self, timeout_sec=None):
            self.calls += 1
            raise RuntimeError("wait set broken")

    class SlowlyFailing(Broken):
        def spin_once(self, timeout_sec=None):
            if self.calls == 3:
                ctx.shutdown()
            time.sleep(0.01)
            super().spin_once()

    ctx = rclpy.Context()
    rclpy.init(context=ctx, domain_id=unique_domain_id(request.node.name))
    node = Node("spin_hot", context=ctx, enable_rosout=False)
    try:
        errors = CallbackErrors(node)
        with pytest.raises(RuntimeError, match="wait set broken"):
            spin(Broken(), node, errors)
        assert errors.count == HOT_FAILURES - 1
        slow = SlowlyFailing()
        with pytest.raises(RuntimeError):      # raised while the context shuts down: re-raised
            spin(slow, node, errors)
        assert slow.calls == 4 and errors.count == HOT_FAILURES + 2
    finally:
        node.destroy_node()
        rclpy.try_shutdown(context=ctx)

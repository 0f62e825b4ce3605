"""The topic tool against a running graph (the demo talker/listener in a private domain)."""
import json
import signal

import pytest

from ros_fixtures.graph import FIXTURES, LaunchedGraph, topic_tool, unique_domain_id
from sil_common.msg_convert import MessageError, message_class


def test_message_class_resolution():
    from sensor_msgs.msg import Image
    assert message_class("sensor_msgs/msg/Image") is Image
    assert message_class("sensor_msgs/Image") is Image
    with pytest.raises(MessageError, match="expected 'package/msg/Type'"):
        message_class("Image")
    with pytest.raises(MessageError, match="not installed here"):
        message_class("no_such_msgs/msg/Thing")


@pytest.fixture(scope="module")
def graph():
    g = LaunchedGraph(FIXTURES / "demo_launch.yaml", domain_id=unique_domain_id(__name__))
    try:
        g.wait_for(r"^\[listener\] .*heard")
        yield g
        assert g.stop(signal.SIGINT) == 0
        assert not g.leftover_pids()
    finally:
        g.kill_everything()


def until(check, *args, tries: int = 6):
    """Run the tool until ``check(result)`` holds: on a loaded machine a fresh participant may
    answer before discovery completes, and a user would simply run it again. (In a full CI
    run the listener's image reader stayed undiscovered through 3 tries while its node was
    already listed; endpoint discovery lags participant discovery under load.)"""
    for _ in range(tries):
        r = topic_tool(*args)
        if check(r):
            return r
    return r


@pytest.mark.ros
def test_list_nodes_and_info(graph):
    want = {"/demo/image [sensor_msgs/msg/Image]", "/demo/chatter [std_msgs/msg/String]",
            "/diagnostics [diagnostic_msgs/msg/DiagnosticArray]"}
    r = until(lambda r: want <= set(r.stdout.splitlines()), graph.domain_id, "list", "-t")
    assert r.returncode == 0 and want <= set(r.stdout.splitlines()), r.stdout + r.stderr
    r = until(lambda r: len(r.stdout.split()) == 2, graph.domain_id, "nodes")
    assert r.stdout.split() == ["/listener", "/talker"]  # the tool's own node stays hidden
    r = until(lambda r: "Publisher count: 1" in r.stdout and "Subscription count: 1" in r.stdout,
              graph.domain_id, "info", "/demo/image")
    assert r.returncode == 0, r.stderr
    out = r.stdout
    assert "Type: sensor_msgs/msg/Image" in out
    assert ("Publisher count: 1\n    /talker  [sensor_msgs/msg/Image]  QoS: best_effort, "
            "volatile") in out
    assert "Subscription count: 1\n    /listener  [sensor_msgs/msg/Image]  QoS: best_effort" in out
    r = topic_tool(graph.domain_id, "info", "/nope", "--wait", "0.5")
    assert r.returncode == 1 and "unknown topic /nope" in r.stderr


@pytest.mark.ros
def test_echo_summarises_images_and_counts(graph):
    r = topic_tool(graph.domain_id, "echo", "/demo/image", "--once")
    assert r.returncode == 0, r.stderr
    assert "encoding: rgb8" in r.stdout and "frame_id: camera" in r.stdout
    assert "data: <uint8[2304] min" in r.stdout and "(24, 32, 3)" in r.stdout
    assert r.stdout.count("\n---") == 1
    r = topic_tool(graph.domain_id, "echo", "/demo/chatter", "-n", "3")
    assert r.returncode == 0, r.stderr
    texts = [ln for ln in r.stdout.splitlines() if ln.startswith("data: ")]
    nums = [int(t.rsplit(" ", 1)[1]) for t in texts]
    assert len(nums) == 3 and nums == sorted(nums) and texts[0].startswith("data: from-arg")
    r = topic_tool(graph.domain_id, "echo", "/missing", "--timeout", "0.5")
    assert r.returncode == 1 and "no publisher on /missing" in r.stderr


@pytest.mark.ros
def test_hz_measures_rate_and_jitter(graph):
    r = topic_tool(graph.domain_id, "hz", "/demo/image", "--duration", "2.0", "--json")
    assert r.returncode == 0, r.stderr
    lines = r.stdout.strip().splitlines()
    assert any(ln.startswith("average rate: ") for ln in lines[:-1])
    fig = json.loads(lines[-1])
    assert fig["type"] == "sensor_msgs/msg/Image" and fig["messages"] >= 8
    # The talker runs at 10 Hz; the bound only catches a wrong computation, not a slow machine.
    assert 4.0 < fig["rate_hz"] < 25.0
    assert 0 < fig["period_min_ms"] <= fig["period_max_ms"] and fig["period_std_ms"] >= 0
    assert fig["bytes_per_s"] > fig["rate_hz"] * 2304  # raw CDR: pixels plus header

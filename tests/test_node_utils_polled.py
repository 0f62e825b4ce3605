"""The executor-cost measures of node_utils: a polled subscription never wakes the executor yet
loses nothing up to its QoS depth, and contract publishers/subscriptions add only the event
handlers they need (each is one more entity in every wait of the single-threaded executor)."""
import time

import pytest
import rclpy
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from sensor_msgs.msg import JointState

from ros_fixtures.graph import unique_domain_id
from sil_common.node_utils import PolledSubscription, contract_publisher, contract_subscription


@pytest.fixture
def ctx_node(request):
    ctx = rclpy.Context()
    rclpy.init(context=ctx, args=[], domain_id=unique_domain_id(request.node.name))
    node = Node("polled_test", context=ctx, enable_rosout=False)
    yield ctx, node
    node.destroy_node()
    rclpy.try_shutdown(context=ctx)


def test_polled_subscription_takes_everything_in_order_without_callbacks(ctx_node):
    ctx, node = ctx_node
    pub = contract_publisher(node, "joint_states")
    polled = PolledSubscription(node, "joint_states")
    woken = []
    node.create_timer(0.01, lambda: woken.append(1))    # proves the executor does run
    exe = SingleThreadedExecutor(context=ctx)
    exe.add_node(node)
    end = time.monotonic() + 10
    while pub.get_subscription_count() == 0 and time.monotonic() < end:
        exe.spin_once(timeout_sec=0.05)
    for i in range(5):
        pub.publish(JointState(name=["j"], position=[float(i)]))
    got, end = [], time.monotonic() + 10
    while len(got) < 5 and time.monotonic() < end:
        exe.spin_once(timeout_sec=0.05)
        assert not polled._delivered, "the executor ran the polled subscription's callback"
        got += polled.take()
    assert [m.position[0] for m in got] == [0.0, 1.0, 2.0, 3.0, 4.0]
    assert woken, "the executor never ran"
    assert polled.take() == []


def test_contract_endpoints_carry_only_the_incompatible_qos_handler(ctx_node):
    _, node = ctx_node
    before = len(list(node.waitables))
    contract_publisher(node, "joint_trajectory")
    assert len(list(node.waitables)) == before          # no handlers on publishers
    contract_subscription(node, "joint_states", lambda m: None)
    assert len(list(node.waitables)) == before + 1      # one: incompatible QoS, logged

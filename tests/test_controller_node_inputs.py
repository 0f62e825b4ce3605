"""The controller node's input handling, in-process on a private domain (nothing spins: the
test calls the node's polled-input handlers and its tick with the times it chooses)."""
import time

import pytest
import rclpy
from geometry_msgs.msg import Pose, PoseArray

from dsp_primitives.dsp_controller_node import NEXT_ACTION_TIMEOUT_S, DspControllerNode
from ros_fixtures.graph import unique_domain_id
from sil_common import contract
from sil_common.msg_convert import arrays_to_joint_state, ns_to_stamp

pytestmark = pytest.mark.ros

S = 1_000_000_000
Q9 = [0.0, -0.3, 0.0, -2.2, 0.0, 2.0, 0.8, 0.04, 0.04]


class Log:
    """Stands in for the node's logger: keeps every line."""

    def __init__(self):
        self.lines: list[str] = []

    def __getattr__(self, level):
        return lambda text, **kw: self.lines.append(f"{level}: {text}")

    def count(self, text: str) -> int:
        return sum(text in line for line in self.lines)


@pytest.fixture
def node(request):
    rclpy.init(args=["x", "--ros-args", "-p", "primitives:=linear_baseline"],
               domain_id=unique_domain_id(request.node.name))
    n = DspControllerNode()
    log = Log()
    n.get_logger = lambda: log
    n.test_log = log
    yield n
    n.destroy_node()
    rclpy.try_shutdown()


def joints(ns: int):
    return arrays_to_joint_state(contract.ARM_JOINTS + contract.FINGER_JOINTS, Q9,
                                 stamp=ns_to_stamp(ns))


def poses(ns: int) -> PoseArray:
    msg = PoseArray(poses=[Pose() for _ in contract.PERCEIVED_OBJECTS])
    msg.header.stamp, msg.header.frame_id = ns_to_stamp(ns), contract.BASE_FRAME
    return msg


def tick(node, now: int, js=True, bad: int | None = None) -> None:
    """One control period: this tick's inputs (and a badly stamped copy of each, stamped
    ``bad``), handled as the node's tick handles what it polled, then the tick itself. The
    warnings' throttle runs on the same time, so what it lets through does not depend on how
    fast the machine is."""
    node.log._time = lambda: now * 1e-9
    if js:
        node.on_joints(joints(now - 10_000_000), now)
    node.on_poses(poses(now - 50_000_000), now)
    if bad is not None:
        node.on_joints(joints(bad), now)
        node.on_poses(poses(bad), now)
    node._tick(now)


def test_far_stamps_are_dropped_and_a_hold_is_logged_once(node):
    log, t0, dt = node.test_log, 100 * S, 50_000_000
    # the outside probe: stamps at 0 and in 2033 among the real ones, 18 s of them; each
    # was taken as the newest input and the controller logged HOLDING 293 times
    for k in range(360):
        now = t0 + k * dt
        tick(node, now, bad=(2_000_000_000 * S, 0)[k % 2] if k % 3 == 0 else None)
        assert (node.js_ns, node.poses_ns) == (now - 10_000_000, now - 50_000_000)
    assert log.count("HOLDING the arm") == 0, log.lines
    assert log.count("inputs fresh: controlling") == 1
    # 120 bad messages per input in 18 s; one warning per 2 s gets through, at the first bad
    # message after it: ticks 0, 42, ... 336 (all of them stamped in 2033)
    assert log.count("dropped joint state: stamp 2000000000.000 s is 1999999900.000 s ahead") \
        == 1
    assert log.count("dropped joint state: stamp 2000000000.000 s") == 9
    assert log.count("dropped object poses: stamp 2000000000.000 s") == 9
    assert log.count("dropped") == 18, log.lines
    # the joint states stop for 3 s (a real hold), bad stamps still coming: HOLDING once
    t1 = t0 + 360 * dt
    for k in range(60):
        tick(node, t1 + k * dt, js=False, bad=0 if k % 3 == 0 else None)
    assert log.count("HOLDING the arm") == 1, log.lines
    assert log.count("HOLDING the arm (no motion commands): joint state is 1.0") == 1
    tick(node, t1 + 60 * dt)
    assert log.count("inputs fresh again: resuming") == 1
    assert node.hold.holding is False


def test_a_world_reset_takes_the_new_stamps(node):
    log = node.test_log
    for k in range(10):
        tick(node, 30 * S + k * 50_000_000)
    # sim time back to 0: the old stamps now lie in the future of the clock
    tick(node, 200_000_000)
    assert (node.js_ns, node.poses_ns) == (190_000_000, 150_000_000)
    assert log.count("HOLDING") == 0 and log.count("dropped") == 0 and node.hold.holding is False


def test_an_unanswered_next_action_call_is_asked_again(node):
    # a queue killed with the controller's request in flight never answers it; the respawned
    # one was never asked (the controller waited on the lost call for good)
    from std_srvs.srv import Trigger
    dead = rclpy.create_node("dead_queue")
    dead.create_service(Trigger, contract.SERVICES["next_action"].name, lambda req, res: res)
    try:
        for _ in range(100):                 # discovery within the process: never spun, the
            if node.next_client.service_is_ready():    # server never answers
                break
            time.sleep(0.05)
        assert node.next_client.service_is_ready()
        node.request_next(10.0)
        first = node.polling.pending
        assert first is not None
        node.request_next(11.0)
        assert node.polling.pending is first       # within the timeout: still waiting
        node.polling._pending_since -= NEXT_ACTION_TIMEOUT_S
        node.request_next(12.0)
        assert node.polling.pending is not None and node.polling.pending is not first
        assert node.test_log.count("next-action call unanswered after 2.0 s") == 1
    finally:
        dead.destroy_node()

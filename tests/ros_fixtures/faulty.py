"""Test node whose callbacks raise: every second tick of its timer raises ValueError, and every
message on /demo/poke raises RuntimeError, except "exit N", which calls sys.exit(N). It
publishes each tick's number on /demo/chatter first, so a test can see that it goes on."""
from __future__ import annotations

import sys

from rclpy.node import Node
from std_msgs.msg import String

from sil_common.contract import QOS_RELIABLE
from sil_common.node_utils import run_node
from sil_common.ros_qos import to_qos_profile


class Faulty(Node):
    def __init__(self):
        super().__init__("faulty")
        self.pub = self.create_publisher(String, "/demo/chatter", to_qos_profile(QOS_RELIABLE))
        self.create_subscription(String, "/demo/poke", self.on_poke, to_qos_profile(QOS_RELIABLE))
        self.n = 0
        self.create_timer(0.02, self.step)

    def step(self):
        self.n += 1
        self.pub.publish(String(data=f"tick {self.n}"))
        if self.n % 2 == 0:
            raise ValueError(f"tick {self.n} is even")

    def on_poke(self, msg: String):
        if msg.data.startswith("exit "):
            sys.exit(int(msg.data.split()[1]))
        raise RuntimeError(f"poked with {msg.data!r}")


if __name__ == "__main__":
    sys.exit(run_node(Faulty))

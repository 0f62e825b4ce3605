"""Demo node for the infrastructure tests: publishes an rgb8 Image and a String at ``rate_hz``."""
from __future__ import annotations

import sys
from dataclasses import dataclass

import numpy as np
from rclpy.node import Node
from std_msgs.msg import String
from sensor_msgs.msg import Image

from sil_common.contract import QOS_RELIABLE, QOS_SENSOR
from sil_common.msg_convert import array_to_image
from sil_common.node_utils import Diagnostics, declare_params_from_dataclass, run_node
from sil_common.ros_qos import to_qos_profile

IMAGE_TOPIC, TEXT_TOPIC = "/demo/image", "/demo/chatter"


@dataclass(frozen=True)
class TalkerConfig:
    rate_hz: float = 10.0
    width: int = 32
    height: int = 24
    text: str = "hello"
    frame_id: str = "camera"

    def __post_init__(self):
        if not 0.0 < self.rate_hz <= 1000.0:
            raise ValueError(f"rate_hz must be in (0, 1000], got {self.rate_hz}")
        if self.width <= 0 or self.height <= 0:
            raise ValueError(f"width/height must be > 0, got {self.width}x{self.height}")


class Talker(Node):
    def __init__(self):
        super().__init__("talker")
        self.cfg = declare_params_from_dataclass(self, TalkerConfig)
        self.img_pub = self.create_publisher(Image, IMAGE_TOPIC, to_qos_profile(QOS_SENSOR))
        self.txt_pub = self.create_publisher(String, TEXT_TOPIC, to_qos_profile(QOS_RELIABLE))
        self.diag = Diagnostics(self, expected_rate_hz=self.cfg.rate_hz)
        self.n = 0
        self.create_timer(1.0 / self.cfg.rate_hz, self.step)
        self.get_logger().info(f"talker started rate_hz={self.cfg.rate_hz} text={self.cfg.text} "
                               f"size={self.cfg.width}x{self.cfg.height}")

    def step(self):
        # A gradient whose offset is the counter, so every frame differs.
        img = ((np.arange(self.cfg.width)[None, :, None] + self.n)
               * np.ones((self.cfg.height, 1, 3))).astype(np.uint8)
        stamp = self.get_clock().now().to_msg()
        self.img_pub.publish(array_to_image(img, "rgb8", stamp, self.cfg.frame_id))
        self.txt_pub.publish(String(data=f"{self.cfg.text} {self.n}"))
        self.diag.tick()
        self.n += 1


if __name__ == "__main__":
    sys.exit(run_node(Talker))

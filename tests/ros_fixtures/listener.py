"""Demo node for the infrastructure tests: converts what the talker sends, drops bad images."""
from __future__ import annotations

import sys

from rclpy.node import Node
from sensor_msgs.msg import Image
from std_msgs.msg import String

from sil_common.contract import QOS_RELIABLE, QOS_SENSOR
from sil_common.msg_convert import MessageError, image_to_array
from sil_common.node_utils import Diagnostics, run_node
from sil_common.ros_qos import to_qos_profile

IMAGE_TOPIC, TEXT_TOPIC = "/demo/image", "/demo/chatter"


class Listener(Node):
    def __init__(self):
        super().__init__("listener")
        self.diag = Diagnostics(self, max_input_age_s=1.0)
        self.create_subscription(Image, IMAGE_TOPIC, self.on_image, to_qos_profile(QOS_SENSOR))
        self.create_subscription(String, TEXT_TOPIC, self.on_text, to_qos_profile(QOS_RELIABLE))
        self.images = self.texts = 0

    def on_image(self, msg: Image):
        try:
            img = image_to_array(msg, "rgb8")
        except MessageError as e:
            self.get_logger().warning(f"dropped image: {e}")
            return
        self.diag.input(msg.header.stamp)
        self.diag.latency_from(msg.header.stamp)
        self.images += 1
        if self.images % 10 == 1:
            self.get_logger().info(f"image {self.images} shape={img.shape} max={int(img.max())}")

    def on_text(self, msg: String):
        self.texts += 1
        if self.texts % 10 == 1:
            self.get_logger().info(f"heard {msg.data!r}")


if __name__ == "__main__":
    sys.exit(run_node(Listener))

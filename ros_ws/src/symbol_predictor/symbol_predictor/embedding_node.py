"""Each colour frame -> its 16-d embedding (symbol_predictor.models.EmbeddingNet).

Output on /embedding: a 1 x D sensor_msgs/Image, encoding 32FC1, whose header is the colour
frame's header (same stamp, same frame_id), so the predictor downstream and any latency
measurement see which frame an embedding came from.
"""
from __future__ import annotations

import sys
from dataclasses import dataclass

import numpy as np
import torch
from rclpy.node import Node

from sil_common import contract
from sil_common.msg_convert import (EpisodeStamps, MessageError, array_to_image,
                                    check_camera_message, check_stamp, image_to_array)
from sil_common.node_utils import (Diagnostics, ThrottledLog, contract_publisher,
                                   contract_subscription, declare_params_from_dataclass,
                                   run_node)

from .checkpoint import load_model
from .streaming import FrameEmbedder


@dataclass(frozen=True)
class EmbeddingNodeConfig:
    model_path: str = "models/embedding_manip.pt"
    threads: int = 1            # torch intra-op threads (1 is fastest on shared cores)

    def __post_init__(self) -> None:
        if not self.model_path:
            raise ValueError("EmbeddingNodeConfig.model_path must name a model file")
        if not 1 <= self.threads <= 64:
            raise ValueError(f"EmbeddingNodeConfig.threads must be in 1..64, got {self.threads!r}")


class EmbeddingNode(Node):
    def __init__(self):
        super().__init__("embedding")
        self.cfg = declare_params_from_dataclass(self, EmbeddingNodeConfig)
        torch.set_num_threads(self.cfg.threads)
        self.model, self.meta = load_model(self, self.cfg.model_path, "embedding")
        self.embedder = FrameEmbedder(self.model)
        self.stamps = EpisodeStamps()
        self.log = ThrottledLog(self)
        self.diag = Diagnostics(self, expected_rate_hz=contract.CAMERA_HZ, max_input_age_s=0.5)
        self.pub = contract_publisher(self, "embedding")
        contract_subscription(self, "color_image", self.on_image)
        self.get_logger().info(f"embedding: {self.cfg.model_path} "
                               f"({self.model.cfg.embed_dim}-d, {self.model.cfg.backbone}, "
                               f"motion lag {self.model.cfg.motion_lag} frames)")

    def on_image(self, msg) -> None:
        try:
            check_camera_message(msg, "image")
            ns = check_stamp(msg.header.stamp, self.get_clock().now().nanoseconds)
            rgb = image_to_array(msg, "rgb8")
        except MessageError as e:
            self.log.warn("image", f"dropped image: {e}")
            return
        if self.stamps.update(ns):
            # A new episode: a motion CNN must not pair this frame with one of the episode
            # before (the predictor resets on the same sign).
            self.embedder.reset()
        self.diag.input(msg.header.stamp)
        emb = self.embedder(rgb).astype(np.float32)
        self.pub.publish(array_to_image(emb[None], "32FC1", msg.header.stamp,
                                        msg.header.frame_id))
        self.diag.latency_from(msg.header.stamp)
        self.diag.tick()


def main(args=None):
    sys.exit(run_node(EmbeddingNode, args))


if __name__ == "__main__":
    main()

"""Recorder node: subscribes (raw=True) to every topic it discovers and writes an MCAP file.

    python -m sil_tools.recorder_node --ros-args -p output:=runs/x/run.mcap

The launcher starts it with ``--record``. Topics are re-discovered every ``discovery_period_s``;
a topic is subscribed once it has a publisher, with a QoS that matches all its publishers then
(reliable only if all are). Log times are on the node clock: sim time under use_sim_time.
The file is finalised when the node stops (SIGINT/SIGTERM); a SIGKILLed recorder leaves a file
without its summary section.
"""
from __future__ import annotations

import json
import re
import sys
from dataclasses import dataclass

from rclpy.event_handler import SubscriptionEventCallbacks
from rclpy.node import Node

from sil_common.msg_convert import MessageError, message_class
from sil_common.node_utils import Diagnostics, declare_params_from_dataclass, run_node
from sil_tools.recorder import COMPRESSIONS, McapRecorder, MessageDefinitionError
from sil_common.ros_qos import compatible_subscription_qos, describe_qos


@dataclass(frozen=True)
class RecorderConfig:
    output: str = "run.mcap"
    discovery_period_s: float = 1.0
    topics: tuple[str, ...] = ()            # empty: every topic
    exclude: tuple[str, ...] = ()           # regular expressions matched against topic names
    compression: str = "zstd"
    run_info: str = ""                      # JSON object, stored as the file's "run" metadata

    def __post_init__(self):
        if not self.output:
            raise ValueError("output must be a file path, got ''")
        if self.discovery_period_s <= 0:
            raise ValueError(f"discovery_period_s must be > 0, got {self.discovery_period_s}")
        if self.compression not in COMPRESSIONS:
            raise ValueError(f"compression must be one of {list(COMPRESSIONS)}, got "
                             f"{self.compression!r}")
        if self.run_info:
            try:
                if not isinstance(json.loads(self.run_info), dict):
                    raise ValueError("not an object")
            except ValueError as e:
                raise ValueError(f"run_info must be a JSON object, got {self.run_info!r}: "
                                 f"{e}") from None
        for pattern in self.exclude:
            try:
                re.compile(pattern)
            except re.error as e:
                raise ValueError(f"exclude pattern {pattern!r} is not a regular expression: "
                                 f"{e}") from None


class RecorderNode(Node):
    def __init__(self):
        super().__init__("recorder")
        self.cfg = declare_params_from_dataclass(self, RecorderConfig)
        self._exclude = [re.compile(p) for p in self.cfg.exclude]
        self.rec = McapRecorder(self.cfg.output, self.cfg.compression)
        if self.cfg.run_info:
            self.rec.add_metadata("run", json.loads(self.cfg.run_info))
        self._subs, self._skipped = {}, set()
        self.diag = Diagnostics(self)
        self.create_timer(self.cfg.discovery_period_s, self.discover)
        self.get_logger().info(f"recording to {self.cfg.output}")
        self.discover()

    def _wanted(self, topic: str) -> bool:
        if self.cfg.topics and topic not in self.cfg.topics:
            return False
        return not any(p.search(topic) for p in self._exclude)

    def discover(self) -> None:
        for topic, types in self.get_topic_names_and_types():
            if topic in self._subs or topic in self._skipped or not self._wanted(topic):
                continue
            pubs = self.get_publishers_info_by_topic(topic)
            if not pubs:
                continue
            if len(types) != 1:
                self._skipped.add(topic)
                self.get_logger().warning(f"not recording {topic}: several types {types}")
                continue
            try:
                cls = message_class(types[0])
                self.rec.add_topic(topic, types[0])
            except (MessageDefinitionError, MessageError) as e:
                self._skipped.add(topic)
                self.get_logger().warning(f"not recording {topic} [{types[0]}]: {e}")
                continue
            qos = compatible_subscription_qos((p.qos_profile for p in pubs), depth=100)
            # No QoS event handlers: each would be one more entity in every executor wake,
            # and the recorder wakes for every message of the graph.
            self._subs[topic] = self.create_subscription(
                cls, topic, lambda data, t=topic: self._on_raw(t, data), qos, raw=True,
                event_callbacks=SubscriptionEventCallbacks(use_default_callbacks=False))
            self.get_logger().info(f"recording {topic} [{types[0]}] ({describe_qos(qos)})")
        self.diag.set_value("topics", len(self._subs))
        self.diag.set_value("messages", sum(self.rec.counts.values()))

    def _on_raw(self, topic: str, data: bytes) -> None:
        self.rec.write(topic, data, self.get_clock().now().nanoseconds)
        self.diag.tick()

    def destroy_node(self):
        self.rec.close()
        text = (f"wrote {sum(self.rec.counts.values())} messages on {len(self.rec.counts)} "
                f"topics to {self.cfg.output}")
        if self.context.ok():
            self.get_logger().info(text)
        else:  # after SIGINT the context is gone and a log call would fail to reach /rosout
            print(f"[recorder] {text}", flush=True)
        return super().destroy_node()


def main(args=None):
    sys.exit(run_node(RecorderNode, args))


if __name__ == "__main__":
    main()

"""The action queue between the 2 Hz symbol loop and the 20 Hz controller (paper, section 5.2).

Every stamped prediction is offered to ``action_queue.ActionQueue`` (its push rule is the
``rule`` parameter); the controller takes the next action with the /action_queue/next Trigger
service (success + message = the symbol; success false when nothing is queued). The state
(JSON on a latched std_msgs/String) is republished on every change. Sim/eval-only:
/action_queue/force (std_msgs/String, a symbol queued whatever the rule: a wrong action
injected on purpose) and /action_queue/clear.
"""
from __future__ import annotations

import json
import sys
from dataclasses import dataclass

from rclpy.node import Node
from std_msgs.msg import String

from sil_common import contract
from sil_common.msg_convert import MessageError, check_stamp, controller_state_from_msg
from sil_common.node_utils import (Diagnostics, ThrottledLog, contract_publisher,
                                   contract_service, contract_subscription,
                                   declare_params_from_dataclass, run_node)

from .action_queue import ActionEnds, ActionQueue, QueueConfig


@dataclass(frozen=True)
class QueueNodeConfig:
    task: str = "C"

    def __post_init__(self) -> None:
        contract.task_spec(self.task)


class ActionQueueNode(Node):
    def __init__(self):
        super().__init__("action_queue")
        self.ncfg = declare_params_from_dataclass(self, QueueNodeConfig)
        self.qcfg = declare_params_from_dataclass(self, QueueConfig)
        self.queue = ActionQueue(self.qcfg, contract.symbol_table_for(self.ncfg.task))
        self.log = ThrottledLog(self)
        self.diag = Diagnostics(self, expected_rate_hz=contract.SYMBOL_HZ, max_input_age_s=2.0)
        self.pub = contract_publisher(self, "queue_state")
        contract_subscription(self, "symbol_stamped", self.on_prediction)
        contract_subscription(self, "queue_force", self.on_force)
        contract_subscription(self, "controller_state", self.on_controller_state)
        contract_service(self, "next_action", self.on_next)
        contract_service(self, "queue_clear", self.on_clear)
        self.last_prediction, self.last_stamp_ns, self.popped = None, None, []
        self.ends = ActionEnds()
        self.publish_state()
        self.get_logger().info(f"action_queue: task {self.ncfg.task}, rule {self.qcfg.rule}")

    def _check(self, symbol: str, what: str) -> bool:
        try:
            self.queue.table.index(symbol)
            return True
        except ValueError as e:
            self.log.warn(what, f"dropped {what}: {e}")
            return False

    def on_prediction(self, msg) -> None:
        symbol = msg.frame_id
        if not self._check(symbol, "prediction"):
            return
        try:
            ns = check_stamp(msg.stamp, self.get_clock().now().nanoseconds)
        except MessageError as e:
            self.log.warn("prediction", f"dropped prediction {symbol}: {e}")
            return
        self.diag.input(msg.stamp)
        self.last_prediction, self.last_stamp_ns = symbol, ns
        again = self.queue.requeued
        if self.queue.offer(symbol):
            again = " again (standing prediction, controller idle)" \
                if self.queue.requeued > again else ""
            self.get_logger().info(f"queued {symbol}{again}; pending "
                                   f"{''.join(self.queue.pending)}")
        self.publish_state()
        self.diag.latency_from(msg.stamp)
        self.diag.tick()

    def on_force(self, msg) -> None:
        if not self._check(msg.data, "forced symbol"):
            return
        self.queue.force(msg.data)
        self.get_logger().warning(f"forced {msg.data} into the queue (evaluation only)")
        self.publish_state()

    def on_controller_state(self, msg) -> None:
        try:
            st = controller_state_from_msg(msg)
        except MessageError as e:
            self.log.warn("controller_state", f"dropped {e}")
            return
        self.queue.controller_status(st.status)
        ended = self.ends.ended(st.symbol, st.status, st.executed)
        if ended == "done":
            self.queue.primitive_done(st.symbol)
            self.publish_state()
        elif ended == "failed":
            if self.queue.primitive_failed(st.symbol):
                home = " after # (home)" if self.queue.pending[:1] == (contract.TERMINAL,) \
                    else ""
                self.get_logger().info(f"{st.symbol} failed: the next prediction may queue it "
                                       f"again{home}")
            elif st.symbol in self.queue.gave_up:
                self.get_logger().warning(
                    f"{st.symbol} failed {self.queue.config.max_retries + 1} times: gave "
                    f"up retrying it (it runs again only when the prediction changes to it)")
            self.publish_state()

    def on_next(self, request, response):
        symbol = self.queue.pop()
        response.success, response.message = symbol is not None, symbol or ""
        if symbol is not None:
            self.popped.append(symbol)
            self.publish_state()
        return response

    def on_clear(self, request, response):
        self.queue.clear()
        self.publish_state()
        response.success, response.message = True, "queue cleared"
        return response

    def publish_state(self) -> None:
        self.pub.publish(String(data=json.dumps({
            "pending": list(self.queue.pending), "last_prediction": self.last_prediction,
            "prediction_stamp_ns": self.last_stamp_ns, "pushed": self.queue.pushed[-50:],
            "popped": self.popped[-50:], "dropped": self.queue.dropped,
            "retries": self.queue.retries, "recoveries": self.queue.recoveries,
            "gave_up": self.queue.gave_up, "requeued": self.queue.requeued})))
        self.diag.set_value("pending", "".join(self.queue.pending) or "-")


def main(args=None):
    sys.exit(run_node(ActionQueueNode, args))


if __name__ == "__main__":
    main()

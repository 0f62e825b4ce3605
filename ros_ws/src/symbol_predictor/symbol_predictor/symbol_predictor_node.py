"""The symbol loop: embeddings in, the next action symbol (k = 1) out at 2 Hz of sim time.

Every embedding (10 Hz, one per camera frame) is stepped through
``streaming.StreamingPredictor``, the class the offline evaluation uses, so the model sees
frames at the rate it was trained on. A symbol is published for the first frame of each
1/publish_hz period of its stamp (every 5th frame at 10 Hz), right when that frame's embedding
arrives: the camera-to-symbol latency is embedding + one model step, not a timer's wait.

Outputs: /symbol_predictor/symbol (std_msgs/String, the bare symbol: readable in an echo) and
/symbol_predictor/symbol_stamped (std_msgs/Header: stamp = the source camera frame's stamp,
frame_id = the symbol), which the action queue reads.

A model that also reads the arm's joint state (``SeqConfig.joint_dim``, joints.py) makes the
node subscribe to /joint_states and pair each embedding with the joint state nearest its stamp;
a frame with none within ``joint_tolerance_s`` is logged and skipped.
"""
from __future__ import annotations

import sys
from dataclasses import dataclass

import numpy as np
import torch
from rclpy.node import Node
from std_msgs.msg import Header, String

from sil_common import contract
from sil_common.msg_convert import (EpisodeStamps, MessageError, check_stamp,
                                    controller_state_from_msg, image_to_array,
                                    joint_state_to_arrays)
from sil_common.node_utils import (Diagnostics, NodeConfigError, ThrottledLog,
                                   contract_publisher, contract_subscription,
                                   declare_params_from_dataclass, run_node)

from .checkpoint import load_model
from .joints import JOINT_FEATURES, JOINT_NAMES, JointBuffer, JointFeatures
from .masking import MaskConfig, SymbolMasker
from .postprocess import FlickerConfig
from .streaming import StreamingPredictor


@dataclass(frozen=True)
class PredictorNodeConfig:
    model_path: str = ""            # empty: models/<task>/seq2seq_sl20.pt
    task: str = "C"
    publish_hz: float = contract.SYMBOL_HZ
    threads: int = 1
    # Joint-state models only: how far the /joint_states sample paired with a camera frame may
    # lie from the frame's stamp (the sim publishes at 60 Hz: the nearest is <= 8 ms away).
    joint_tolerance_s: float = 0.05
    # Parameters flicker.<field> (postprocess.FlickerConfig). Off by default (min_len 0): the
    # closed-loop main rows run on the raw predictions; eval_offline.TUNED_FILTERS holds the
    # settings tuned offline.
    flicker: FlickerConfig = FlickerConfig(min_len=0)
    # Parameters mask.<field>: the closed-loop masking rules (masking.MaskConfig: why each one
    # exists).
    mask: MaskConfig = MaskConfig()

    def __post_init__(self) -> None:
        contract.task_spec(self.task)
        if not self.model_path:
            object.__setattr__(self, "model_path", f"models/{self.task}/seq2seq_sl20.pt")
        if not 0 < self.publish_hz <= contract.CAMERA_HZ:
            raise ValueError(f"PredictorNodeConfig.publish_hz must be in (0, "
                             f"{contract.CAMERA_HZ}], got {self.publish_hz!r}")
        if not 1 <= self.threads <= 64:
            raise ValueError(f"PredictorNodeConfig.threads must be in 1..64, got {self.threads!r}")
        if not 0 < self.joint_tolerance_s <= 1.0:
            raise ValueError(f"PredictorNodeConfig.joint_tolerance_s must be in (0, 1] s, got "
                             f"{self.joint_tolerance_s!r}")


class SymbolPredictorNode(Node):
    def __init__(self):
        super().__init__("symbol_predictor")
        self.cfg = declare_params_from_dataclass(self, PredictorNodeConfig)
        torch.set_num_threads(self.cfg.threads)
        model, self.meta = load_model(self, self.cfg.model_path, ("seq2seq", "attn_lstm", "tcn"))
        self.table = contract.symbol_table_for(self.cfg.task)
        if model.cfg.n_symbols != len(self.table):
            msg = (f"model {self.cfg.model_path} predicts {model.cfg.n_symbols} symbols; task "
                   f"{self.cfg.task} uses the {len(self.table)}-symbol {self.table.name} table")
            self.get_logger().error(msg)
            raise NodeConfigError(msg)
        task = (contract.MANIP_TASKS.index(self.cfg.task) if model.cfg.n_tasks else None)
        try:
            self.sp = StreamingPredictor(model, 1, task, self.cfg.flicker)
        except ValueError as e:
            self.get_logger().error(f"model {self.cfg.model_path}: {e}")
            raise NodeConfigError(str(e)) from None
        self.dim = model.cfg.embed_dim
        if model.cfg.joint_dim not in (0, JOINT_FEATURES):
            msg = (f"model {self.cfg.model_path} reads {model.cfg.joint_dim} joint features per "
                   f"frame; this code computes {JOINT_FEATURES} (joints.py)")
            self.get_logger().error(msg)
            raise NodeConfigError(msg)
        self.joint_buffer = JointBuffer() if model.cfg.joint_dim else None
        self.joint_features = JointFeatures()
        self.log = ThrottledLog(self)
        self.diag = Diagnostics(self, expected_rate_hz=self.cfg.publish_hz, max_input_age_s=0.5)
        self.pub = contract_publisher(self, "symbol")
        self.pub_stamped = contract_publisher(self, "symbol_stamped")
        contract_subscription(self, "embedding", self.on_embedding)
        contract_subscription(self, "controller_state", self.on_controller_state)
        if self.joint_buffer is not None:
            contract_subscription(self, "joint_states", self.on_joint_states)
        self.masker = SymbolMasker(self.cfg.mask, self.table)
        self.stamps, self._last_slot = EpisodeStamps(), None
        self.get_logger().info(f"symbol_predictor: {self.cfg.model_path} (task {self.cfg.task}, "
                               f"SL {model.cfg.window}, flicker "
                               f"{self.cfg.flicker if self.cfg.flicker.enabled else 'off'})")

    def on_joint_states(self, msg) -> None:
        try:
            pos, _, _ = joint_state_to_arrays(msg, JOINT_NAMES)
            ns = check_stamp(msg.header.stamp, self.get_clock().now().nanoseconds)
            self.joint_buffer.add(ns * 1e-9, pos)
        except (MessageError, ValueError) as e:
            self.log.warn("joint_states", f"dropped joint state: {e}")

    def on_controller_state(self, msg) -> None:
        try:
            st = controller_state_from_msg(msg)
            self.masker.on_controller(st.symbol, st.status)
        except ValueError as e:         # MessageError, or a symbol not in the task's table
            self.log.warn("controller_state", f"dropped {e}")

    def on_embedding(self, msg) -> None:
        try:
            emb = image_to_array(msg, "32FC1").ravel()
            if emb.shape != (self.dim,) or not np.all(np.isfinite(emb)):
                raise MessageError(f"embedding must be {self.dim} finite floats, got "
                                   f"{emb.shape[0]} values (finite: {bool(np.all(np.isfinite(emb)))})")
            ns = check_stamp(msg.header.stamp, self.get_clock().now().nanoseconds)
        except MessageError as e:
            self.log.warn("embedding", f"dropped embedding: {e}")
            return
        if self.stamps.repeated(ns):
            return
        if self.stamps.went_back(ns):
            self.get_logger().info("stamps went back in time: predictor reset")
            self.sp.reset()
            self.joint_features.reset()
            self._last_slot = None
            self.masker.reset()
        x = emb
        if self.joint_buffer is not None:
            q = self.joint_buffer.at(ns * 1e-9, self.cfg.joint_tolerance_s)
            if q is None:
                self.log.warn("joints", f"skipped a frame: no /joint_states within "
                                        f"{self.cfg.joint_tolerance_s} s of its stamp")
                return
            x = np.concatenate([emb, self.joint_features(q, ns * 1e-9)])
        self.stamps.accept(ns)
        self.diag.input(msg.header.stamp)
        exclude = np.array([self.masker.mask(ns * 1e-9) or [-1]])
        index = int(self.sp.step(x[None], exclude)[0])
        slot = int(ns * 1e-9 * self.cfg.publish_hz)
        if slot == self._last_slot or index < 0:    # index -1: flicker filter has no symbol yet
            return
        self._last_slot = slot
        symbol = self.table.symbol(index)
        self.pub.publish(String(data=symbol))
        self.masker.on_published(symbol)
        self.pub_stamped.publish(Header(stamp=msg.header.stamp, frame_id=symbol))
        self.diag.latency_from(msg.header.stamp)
        self.diag.set_value("symbol", symbol)
        self.diag.set_value("p_max", f"{float(self.sp.probs[0].max()):.3f}")
        self.diag.tick()


def main(args=None):
    sys.exit(run_node(SymbolPredictorNode, args))


if __name__ == "__main__":
    main()

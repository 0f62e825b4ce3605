"""Object poses from the RGB-D camera topics alone (never from the simulator).

Colour, depth and camera_info of one frame are matched by their header stamp (exact: they come
from one capture); each complete frame goes through ``perception.detector.Detector``. Output: one
geometry_msgs/PoseArray on /perception/object_poses, header = the source frame's stamp and
contract.BASE_FRAME, one pose per ``contract.PERCEIVED_OBJECTS`` name in that order; an object
not visible (or not detected by this node's config) has an all-NaN pose: no guess.

The camera extrinsics (T_base_camera) are this node's parameters, as a hand-eye calibration
would give them (a real system could read the same from tf's static transform); the defaults
are the simulated head camera's pose.
"""
from __future__ import annotations

import math
import sys
from dataclasses import dataclass

import numpy as np
from geometry_msgs.msg import Pose, PoseArray
from rclpy.node import Node

from sil_common import contract
from sil_common.msg_convert import (EpisodeStamps, MessageError, camera_info_to_K,
                                    check_camera_message, check_stamp, image_to_array)
from sil_common.node_utils import (Diagnostics, NodeConfigError, ThrottledLog,
                                   contract_publisher, contract_subscription,
                                   declare_params_from_dataclass, run_node)

from .detector import Detector, PerceptionConfig
from .geometry import check_camera_pose, pose_matrix
from .smoothing import PoseSmoother, SmoothingConfig


@dataclass(frozen=True)
class PerceptionNodeConfig:
    objects: tuple[str, ...] = contract.MANIP_OBJECTS
    #: camera optical frame in contract.BASE_FRAME: position (m) and quaternion xyzw
    camera_position: tuple[float, ...] = (0.1, -0.55, 0.85)
    camera_quat: tuple[float, ...] = (0.8662895827011374, -0.32315488453267605,
                                      0.13314044917966888, -0.35691301503083067)
    smoothing: bool = True      # perception.smoothing.PoseSmoother (SmoothingConfig defaults)
    depth_noise: float = 0.0    # PerceptionConfig.depth_noise: the sensor's depth sd at 1 m

    def __post_init__(self) -> None:
        bad = [o for o in self.objects if o not in contract.PERCEIVED_OBJECTS]
        if bad or not self.objects:
            raise ValueError(f"PerceptionNodeConfig.objects has unknown names {bad or '(empty)'}; "
                             f"expected some of {', '.join(contract.PERCEIVED_OBJECTS)}")
        check_camera_pose("PerceptionNodeConfig", self.camera_position, self.camera_quat)

    def T_base_camera(self) -> np.ndarray:
        return pose_matrix(self.camera_position, self.camera_quat)


#: The three parts of a camera frame, as the drop warnings name them.
PARTS = {"rgb": "colour image", "depth": "depth image", "info": "camera_info"}


def estimates_to_pose_array(estimates, stamp) -> PoseArray:
    msg = PoseArray()
    msg.header.stamp = stamp
    msg.header.frame_id = contract.BASE_FRAME
    for name in contract.PERCEIVED_OBJECTS:
        e = estimates.get(name)
        pose = Pose()
        pos, quat = (e.pos, e.quat) if e is not None and e.visible else ((math.nan,) * 3,
                                                                         (math.nan,) * 4)
        pose.position.x, pose.position.y, pose.position.z = (float(v) for v in pos)
        o = pose.orientation
        o.x, o.y, o.z, o.w = (float(v) for v in quat)
        msg.poses.append(pose)
    return msg


class PerceptionNode(Node):
    def __init__(self):
        super().__init__("perception")
        self.cfg = declare_params_from_dataclass(self, PerceptionNodeConfig)
        try:
            self.detector = Detector(PerceptionConfig(objects=self.cfg.objects,
                                                      depth_noise=self.cfg.depth_noise))
        except ValueError as e:
            self.get_logger().error(f"invalid perception config: {e}")
            raise NodeConfigError(str(e)) from None
        self.T = self.cfg.T_base_camera()
        self.smoother = PoseSmoother(SmoothingConfig()) if self.cfg.smoothing else None
        self.log = ThrottledLog(self)
        self.diag = Diagnostics(self, expected_rate_hz=contract.CAMERA_HZ, max_input_age_s=0.5)
        self.pub = contract_publisher(self, "object_poses")
        self._parts: dict[str, tuple[int, object]] = {}
        self.stamps = EpisodeStamps()
        contract_subscription(self, "color_image", lambda m: self.on_part("rgb", m))
        contract_subscription(self, "depth_image", lambda m: self.on_part("depth", m))
        contract_subscription(self, "color_info", lambda m: self.on_part("info", m))
        self.get_logger().info(f"perception: objects {', '.join(self.cfg.objects)}")

    def on_part(self, kind: str, msg) -> None:
        try:
            check_camera_message(msg, PARTS[kind])
            ns = check_stamp(msg.header.stamp, self.get_clock().now().nanoseconds)
            if kind == "rgb":
                data = image_to_array(msg, "rgb8")
            elif kind == "depth":
                data = np.asarray(image_to_array(msg, "32FC1"), dtype=np.float64)
                if not np.all(np.isfinite(data)) or np.any(data < 0):
                    raise MessageError("depth image has NaN/inf or negative values (0 marks "
                                       "missing returns)")
            else:
                data = camera_info_to_K(msg)
        except MessageError as e:
            self.log.warn(kind, f"dropped {kind} message: {e}")
            return
        self._parts[kind] = (ns, data)
        if len(self._parts) == 3 and all(p[0] == ns for p in self._parts.values()):
            self.process(ns, msg.header.stamp)

    def process(self, ns: int, stamp) -> None:
        rgb, depth, (K, w, h) = (self._parts[k][1] for k in ("rgb", "depth", "info"))
        self._parts.clear()
        if rgb.shape[:2] != depth.shape or (w, h) != (rgb.shape[1], rgb.shape[0]):
            self.log.warn("size", f"dropped frame: rgb {rgb.shape[:2]}, depth {depth.shape}, "
                                  f"camera_info {w}x{h} disagree")
            return
        if self.stamps.update(ns) and self.smoother:     # a new episode: no old tracks
            self.smoother.reset()
        self.diag.input(stamp)
        try:
            est = self.detector.detect(rgb, depth, K, self.T, ns * 1e-9)
        except ValueError as e:
            self.log.warn("detect", f"dropped frame: {e}")
            return
        if self.smoother:
            est = self.smoother.update(est)
        self.pub.publish(estimates_to_pose_array(est, stamp))
        self.diag.latency_from(stamp)
        self.diag.set_value("visible", ",".join(n for n, e in est.items() if e.visible) or "-")
        self.diag.tick()


def main(args=None):
    sys.exit(run_node(PerceptionNode, args))


if __name__ == "__main__":
    main()

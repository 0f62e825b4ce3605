"""The node shells' pieces that need no running graph: config validation, the camera extrinsics
default, the PoseArray encoding of object poses both ways, optional parameters."""
import math

import numpy as np
import pytest

from ros_fixtures.graph import unique_domain_id
from sil_common import contract


def test_node_configs_validate_with_clear_errors():
    from dsp_primitives.dsp_controller_node import ControllerNodeConfig
    from perception.perception_node import PerceptionNodeConfig
    from sim_bridge.sim_bridge_node import SimBridgeConfig
    from symbol_predictor.symbol_predictor_node import PredictorNodeConfig
    with pytest.raises(ValueError, match="rtf"):
        SimBridgeConfig(rtf=0.0)
    with pytest.raises(ValueError, match="joint_state_steps"):
        SimBridgeConfig(clock_steps=3, joint_state_steps=4)
    with pytest.raises(ValueError, match="unknown task 'X'"):
        SimBridgeConfig(task="X")
    with pytest.raises(ValueError, match="camera_quat"):
        PerceptionNodeConfig(camera_quat=(0.0, 0.0, 0.0, 2.0))
    with pytest.raises(ValueError, match="objects has unknown names"):
        PerceptionNodeConfig(objects=("teapot",))
    with pytest.raises(ValueError, match="primitives must be one of"):
        ControllerNodeConfig(primitives="magic")
    with pytest.raises(ValueError, match="publish_hz"):
        PredictorNodeConfig(publish_hz=50.0)
    assert PredictorNodeConfig(task="ABC").model_path == "models/ABC/seq2seq_sl20.pt"
    assert not PredictorNodeConfig().flicker.enabled     # the graph runs unfiltered


def test_perception_extrinsics_default_is_the_simulated_camera():
    from perception.perception_node import PerceptionNodeConfig
    from sim_bridge.camera import CameraConfig, extrinsics
    assert np.allclose(PerceptionNodeConfig().T_base_camera(), extrinsics(CameraConfig()),
                       atol=1e-9)


def test_object_poses_roundtrip_and_not_visible_is_nan():
    from dsp_primitives.dsp_controller_node import pose_array_to_obs
    from perception.detector import ObjectEstimate
    from perception.perception_node import estimates_to_pose_array
    from sil_common.msg_convert import MessageError, ns_to_stamp
    q = np.array([0.0, 0.0, math.sin(0.2), math.cos(0.2)])
    est = {"ball": ObjectEstimate("ball", np.array([0.5, 0.1, 0.02]), q, True, 40, 1.5),
           "cup": ObjectEstimate.unseen("cup", 1.5, "few pixels")}
    msg = estimates_to_pose_array(est, ns_to_stamp(1_500_000_000))
    assert len(msg.poses) == len(contract.PERCEIVED_OBJECTS)
    assert msg.header.frame_id == contract.BASE_FRAME
    obs = pose_array_to_obs(msg)
    assert obs["ball"].visible and np.allclose(obs["ball"].pos, [0.5, 0.1, 0.02])
    assert np.allclose(obs["ball"].quat, q) and obs["ball"].stamp == pytest.approx(1.5)
    assert not obs["cup"].visible and np.all(np.isnan(obs["cup"].pos))
    assert not obs["block_red"].visible          # not detected by this config: NaN, not absent
    msg.poses = msg.poses[:3]
    with pytest.raises(MessageError, match="3 poses, expected 8"):
        pose_array_to_obs(msg)


def test_optional_config_fields_become_unset_parameters():
    from dataclasses import dataclass

    import rclpy

    from sil_common.node_utils import declare_params_from_dataclass

    @dataclass(frozen=True)
    class Cfg:
        limit: float | None = None
        n: int = 3

    for args, want in (([], None), (["--ros-args", "-p", "limit:=2.5"], 2.5)):
        ctx = rclpy.Context()
        rclpy.init(args=args, context=ctx, domain_id=unique_domain_id("optional_params"))
        try:
            node = rclpy.create_node("cfg_test", context=ctx)
            assert declare_params_from_dataclass(node, Cfg) == Cfg(want, 3)
            node.destroy_node()
        finally:
            rclpy.shutdown(context=ctx)

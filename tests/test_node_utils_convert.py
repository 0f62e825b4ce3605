"""Message <-> numpy converters and the readable form (ROS-free: no rclpy)."""
import numpy as np
import pytest

from sil_common.msg_convert import (MessageError, K_to_camera_info, array_to_image,
                                    arrays_to_joint_state, camera_info_to_K, image_to_array,
                                    joint_state_to_arrays, ns_to_stamp, pos_quat_to_pose,
                                    pose_to_pos_quat, readable, stamp_to_ns)
from sil_common.rate_stats import RateMeter


def rgb(h=4, w=5):
    return (np.arange(h * w * 3) % 251).astype(np.uint8).reshape(h, w, 3)


def test_image_roundtrip_rgb8_and_depth():
    img = rgb()
    msg = array_to_image(img, "rgb8", stamp=1_500_000_001, frame_id="cam")
    assert (msg.height, msg.width, msg.step, msg.encoding) == (4, 5, 15, "rgb8")
    assert stamp_to_ns(msg.header.stamp) == 1_500_000_001 and msg.header.frame_id == "cam"
    np.testing.assert_array_equal(image_to_array(msg, "rgb8"), img)
    depth = np.linspace(0.1, 2.0, 12, dtype=np.float32).reshape(3, 4)
    dmsg = array_to_image(depth, "32FC1")
    assert dmsg.step == 16
    out = image_to_array(dmsg, "32FC1")
    assert out.dtype == np.float32 and np.array_equal(out, depth)


def test_image_row_padding_and_big_endian_are_read():
    img = rgb(3, 2)
    msg = array_to_image(img, "rgb8")
    msg.step = 8  # 6 bytes of pixels + 2 of padding per row
    msg.data = b"".join(img[r].tobytes() + b"\xff\xff" for r in range(3))
    np.testing.assert_array_equal(image_to_array(msg), img)
    depth = np.array([[1.5, -2.0]], dtype=np.float32)
    be = array_to_image(depth, "32FC1")
    be.is_bigendian, be.data = 1, depth.astype(">f4").tobytes()
    np.testing.assert_array_equal(image_to_array(be), depth)


@pytest.mark.parametrize("field,value,match", [
    ("step", 14, r"step=14 is smaller than width\*channels\*bytes=5\*3\*1=15"),
    ("data", b"\x00" * 59, r"data has 59 bytes, expected step\*height=15\*4=60"),
    ("encoding", "yuv422", r"encoding 'yuv422' is not supported"),
    ("height", 0, r"size must be positive"),
])
def test_malformed_image_raises_clear_error(field, value, match):
    msg = array_to_image(rgb(), "rgb8")
    setattr(msg, field, value)
    with pytest.raises(MessageError, match=match):
        image_to_array(msg)


def test_image_wrong_expected_encoding_and_bad_arrays():
    msg = array_to_image(rgb(), "rgb8")
    with pytest.raises(MessageError, match=r"encoding is 'rgb8', expected '32FC1'"):
        image_to_array(msg, "32FC1")
    with pytest.raises(MessageError, match=r"shape \(4, 5\) does not fit rgb8"):
        array_to_image(np.zeros((4, 5), np.uint8), "rgb8")
    with pytest.raises(MessageError, match=r"dtype float64 does not fit 32FC1"):
        array_to_image(np.zeros((4, 5)), "32FC1")


def test_camera_info_roundtrip_and_validation():
    K = np.array([[100.0, 0, 32], [0, 101.0, 24], [0, 0, 1]])
    msg = K_to_camera_info(K, 64, 48, frame_id="cam")
    K2, w, h = camera_info_to_K(msg)
    np.testing.assert_array_equal(K2, K)
    assert (w, h) == (64, 48) and len(msg.p) == 12 and msg.p[0] == 100.0
    msg.k = [0.0] * 9
    with pytest.raises(MessageError, match="not a valid pinhole matrix"):
        camera_info_to_K(msg)


def test_joint_state_order_missing_and_nan():
    msg = arrays_to_joint_state(["b", "a"], [2.0, 1.0], velocity=[0.2, 0.1])
    pos, vel, eff = joint_state_to_arrays(msg, ["a", "b"])
    np.testing.assert_array_equal(pos, [1.0, 2.0])
    np.testing.assert_array_equal(vel, [0.1, 0.2])
    assert np.all(np.isnan(eff))  # an empty effort field is allowed by the standard
    with pytest.raises(MessageError, match=r"lacks joints \['c'\]"):
        joint_state_to_arrays(msg, ["a", "c"])
    msg.position = [float("nan"), 1.0]
    with pytest.raises(MessageError, match="non-finite"):
        joint_state_to_arrays(msg)
    msg.position = [1.0]
    with pytest.raises(MessageError, match="2 names but 1 positions"):
        joint_state_to_arrays(msg)


def test_pose_roundtrip_normalises_and_rejects_bad():
    msg = pos_quat_to_pose([0.1, 0.2, 0.3], [0, 0, 0, 2.0], "panda_link0", stamp=5)
    pos, quat = pose_to_pos_quat(msg)
    np.testing.assert_allclose(pos, [0.1, 0.2, 0.3])
    np.testing.assert_allclose(quat, [0, 0, 0, 1])
    assert msg.header.frame_id == "panda_link0"
    msg.pose.orientation.w = 3.0
    with pytest.raises(MessageError, match="not a unit quaternion"):
        pose_to_pos_quat(msg)
    with pytest.raises(MessageError, match="quaternion is zero"):
        pos_quat_to_pose([0, 0, 0], [0, 0, 0, 0], "x")
    with pytest.raises(MessageError, match=">= 0"):
        ns_to_stamp(-1)


def test_readable_summarises_images_and_long_arrays():
    msg = array_to_image(np.full((4, 5, 3), 7, np.uint8), "rgb8")
    r = readable(msg)
    assert r["encoding"] == "rgb8" and r["height"] == 4
    assert r["data"].startswith("<uint8[60] min 7 max 7 mean 7>")
    msg.step = 3
    assert "unreadable" in readable(msg)["data"]
    js = arrays_to_joint_state([f"j{i}" for i in range(20)], np.arange(20.0))
    assert readable(js)["position"].startswith("<float64[20] min 0 max 19")
    assert readable(js, max_array=32)["position"] == list(np.arange(20.0))


def test_rate_meter_rate_and_jitter():
    m = RateMeter(window=10)
    assert m.stats() is None
    for t in [0.0, 0.1, 0.2, 0.35, 0.4]:
        m.tick(t)
    s = m.stats()
    assert s.samples == 4 and s.rate_hz == pytest.approx(10.0)
    assert s.period_min_s == pytest.approx(0.05) and s.period_max_s == pytest.approx(0.15)
    assert s.period_std_s == pytest.approx(np.std([0.1, 0.1, 0.15, 0.05]))
    assert m.stats(now_s=5.0, stale_after_s=1.0) is None
    with pytest.raises(ValueError, match="window must be >= 2"):
        RateMeter(1)


def test_controller_state_parsed_once_for_every_node():
    from std_msgs.msg import String

    from sil_common.msg_convert import controller_state_from_msg
    st = controller_state_from_msg(String(data='{"symbol": "C", "status": "failed_grasp_lost", '
                                                '"executed": ["H", "C"]}'))
    assert (st.symbol, st.status, st.executed, st.failed) == ("C", "failed_grasp_lost", 2, True)
    idle = controller_state_from_msg(String(data='{"symbol": null, "status": "idle"}'))
    assert idle.symbol is None and idle.executed == 0 and not idle.failed
    for bad in ("not json", "[1, 2]", '{"symbol": 3}'):
        with pytest.raises(MessageError, match="controller state"):
            controller_state_from_msg(String(data=bad))

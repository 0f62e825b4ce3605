"""Bad input that decodes, judged by the ROS-free converters every node calls: JSON too deep
or too big on the String topics, stamps far from the node's clock, camera messages of another
size or frame."""
import json

import numpy as np
import pytest
from std_msgs.msg import String

from sil_common import contract
from sil_common.msg_convert import (K_to_camera_info, MessageError, array_to_image,
                                    check_camera_message, check_stamp, controller_state_from_msg,
                                    decode_json, ns_to_stamp)
from sim_bridge.camera import CameraConfig, intrinsics


def nested(depth: int) -> str:
    return "[" * depth + "]" * depth


def test_nested_controller_state_is_a_clear_error_not_a_recursion_error():
    # the outside probe's payload: an unclosed "[" x 100000 raised RecursionError in the
    # decoder and killed every subscriber of /dsp_controller/state
    with pytest.raises(MessageError, match="controller state: 100000 characters"):
        controller_state_from_msg(String(data="[" * 100_000))
    with pytest.raises(MessageError, match=r"controller state: nested deeper than 16 levels "
                                           r"at character 16"):
        controller_state_from_msg(String(data="[" * 60_000))
    with pytest.raises(MessageError, match="nested deeper"):
        controller_state_from_msg(String(data='{"symbol": ' + nested(5000) + "}"))


def test_oversize_payload_is_dropped_before_decoding():
    big = json.dumps({"symbol": "H", "status": "running", "message": "x" * 70_000})
    with pytest.raises(MessageError, match=rf"controller state: {len(big)} characters, more "
                                           rf"than the 65536 allowed"):
        controller_state_from_msg(String(data=big))


def test_the_limits_are_exact():
    assert decode_json(nested(contract.JSON_MAX_DEPTH)) == eval(nested(contract.JSON_MAX_DEPTH))
    with pytest.raises(MessageError, match="nested deeper than 16"):
        decode_json(nested(contract.JSON_MAX_DEPTH + 1))
    s = '"' + "a" * (contract.JSON_MAX_CHARS - 2) + '"'
    assert len(decode_json(s)) == contract.JSON_MAX_CHARS - 2
    with pytest.raises(MessageError, match="65537 characters"):
        decode_json(s + " ")


def test_brackets_inside_strings_do_not_count():
    deep_text = {"message": "[" * 1000 + '\\" {{{', "executed": [["H"]]}
    assert decode_json(json.dumps(deep_text)) == deep_text
    st = controller_state_from_msg(String(data=json.dumps({"symbol": "H", "status": "done",
                                                           "message": "[" * 500,
                                                           "executed": ["H"]})))
    assert (st.symbol, st.status, st.executed) == ("H", "done", 1)


@pytest.mark.parametrize("bad, match", [("{not json", "Expecting property name"),
                                        ("1" * 5000, "Exceeds the limit"),
                                        (b"{}", "expected a JSON string")])
def test_other_undecodable_payloads_are_message_errors(bad, match):
    with pytest.raises(MessageError, match=match):
        decode_json(bad, "payload")


# ---------------------------------------------------------------------------------------------
# Stamps judged against the receiving node's clock
# ---------------------------------------------------------------------------------------------

S = 1_000_000_000


@pytest.mark.parametrize("stamp_ns, now_ns, max_age_s", [
    (30 * S, 30 * S, 5.0),                  # taken at its own time
    (30 * S + 200_000_000, 30 * S, 5.0),    # 0.2 s ahead: the tolerance, inclusive
    (30 * S + 50_000_000, 30 * S, 1.0),     # sim: a joint state leads its /clock by 50 ms
    (25 * S, 30 * S, 5.0),                  # 5 s old: the limit, inclusive
    (29 * S, 30 * S, 1.0),
    (0, 0, 5.0),                            # a world reset: stamps and clock back at 0
])
def test_usable_stamps_come_back_in_ns(stamp_ns, now_ns, max_age_s):
    assert check_stamp(ns_to_stamp(stamp_ns), now_ns, max_age_s) == stamp_ns
    assert check_stamp(stamp_ns, now_ns, max_age_s) == stamp_ns


@pytest.mark.parametrize("stamp_ns, now_ns, max_age_s, match", [
    (30 * S + 201_000_000, 30 * S, 5.0,
     r"stamp 30.201 s is 0.201 s ahead of this node's clock 30.000 s: from the future "
     r"\(tolerance 0.2 s\)"),
    (2_000_000_000 * S, 30 * S, 5.0, "1999999970.000 s ahead"),   # the probe's year-2033 stamp
    (24_999_000_000, 30 * S, 5.0,
     r"stamp 24.999 s is 5.001 s older than this node's clock 30.000 s: stale \(limit 5.0 s\)"),
    (0, 1_700_000_000 * S, 5.0, "1700000000.000 s older"),        # stamp 0 on the wall clock
    (28_900_000_000, 30 * S, 1.0, r"1.100 s older .* \(limit 1.0 s\)"),
    (3 * S, 0, 5.0, r"no /clock yet\?"),
])
def test_stamps_from_the_future_or_stale_are_dropped(stamp_ns, now_ns, max_age_s, match):
    with pytest.raises(MessageError, match=match):
        check_stamp(ns_to_stamp(stamp_ns), now_ns, max_age_s)


def test_stamp_limits_are_the_contracts():
    assert check_stamp(30 * S - int(contract.STAMP_MAX_AGE_S * S), 30 * S) >= 0
    with pytest.raises(MessageError, match="stale"):
        check_stamp(30 * S - int(contract.STAMP_MAX_AGE_S * S) - 1, 30 * S)
    with pytest.raises(MessageError, match="future"):
        check_stamp(30 * S + int(contract.STAMP_FUTURE_TOLERANCE_S * S) + 1, 30 * S)


# ---------------------------------------------------------------------------------------------
# Camera messages: the contract's frame and size
# ---------------------------------------------------------------------------------------------

W, H = contract.CAMERA_WIDTH, contract.CAMERA_HEIGHT


def rgb(h=H, w=W, frame=contract.CAMERA_FRAME):
    return array_to_image(np.zeros((h, w, 3), np.uint8), "rgb8", frame_id=frame)


def test_contract_camera_messages_pass():
    check_camera_message(rgb(), "image")
    check_camera_message(array_to_image(np.zeros((H, W), np.float32), "32FC1",
                                        frame_id=contract.CAMERA_FRAME), "depth image")
    info = K_to_camera_info(intrinsics(CameraConfig()), W, H, frame_id=contract.CAMERA_FRAME)
    check_camera_message(info, "camera_info")
    assert (CameraConfig().width, CameraConfig().height) == (W, H)   # the simulated camera


@pytest.mark.parametrize("h, w", [(1, 1), (2, 3), (1, 4000), (480, 640), (64, 64),
                                  (256, 256), (128, 127)])
def test_images_of_another_size_are_dropped(h, w):
    # 1x1, 2x3 and 1x4000 were resized and embedded; a 640x480 frame would be squashed square
    with pytest.raises(MessageError, match=rf"image is {w} x {h} \(width x height\), "
                                           rf"expected 128 x 128"):
        check_camera_message(rgb(h, w), "image")
    with pytest.raises(MessageError, match=rf"camera_info is {w} x {h}"):
        check_camera_message(K_to_camera_info(np.eye(3), w, h,
                                              frame_id=contract.CAMERA_FRAME), "camera_info")


@pytest.mark.parametrize("frame", ["base_link", "", "panda_link0", "camera_link"])
def test_camera_messages_in_another_frame_are_dropped(frame):
    with pytest.raises(MessageError, match=rf"image frame_id is '{frame}', expected "
                                           r"'camera_color_optical_frame'"):
        check_camera_message(rgb(frame=frame), "image")
    with pytest.raises(MessageError, match="camera_info frame_id"):
        check_camera_message(K_to_camera_info(np.eye(3), W, H, frame_id=frame), "camera_info")

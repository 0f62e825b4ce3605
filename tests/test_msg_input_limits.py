"""Bad input that decodes: JSON too deep or too big on the String topics (ROS-free cores)."""
import json

import pytest
from std_msgs.msg import String

from sil_common import contract
from sil_common.msg_convert import MessageError, controller_state_from_msg, decode_json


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

"""MCAP recording: ros2msg schemas from the installed .msg files, a raw-CDR writer that
mcap_ros2 reads back, and the recorder node recording a launched graph."""
import re
import signal
from collections import Counter

import numpy as np
import pytest
from mcap.reader import make_reader
from mcap_ros2.reader import read_ros2_messages
from rclpy.serialization import serialize_message
from std_msgs.msg import String

from ros_fixtures.graph import FIXTURES, LaunchedGraph, unique_domain_id
from sil_common.msg_convert import array_to_image, image_to_array
from sil_tools.recorder import (SEPARATOR, McapRecorder, MessageDefinitionError, field_types,
                                 message_definition)


def test_message_definition_has_dependencies_once():
    text = message_definition("sensor_msgs/msg/CameraInfo")
    assert text.startswith("# This message defines meta information for a camera.")
    deps = re.findall(r"^MSG: (\S+)$", text, flags=re.M)
    assert deps == ["std_msgs/Header", "builtin_interfaces/Time", "sensor_msgs/RegionOfInterest"]
    assert text.count(SEPARATOR) == 3
    assert field_types("uint8 A=1\nstd_msgs/Header header\nPoint[] pts  # c\nstring<=5 s\n",
                       "geometry_msgs") == ["std_msgs/Header", "geometry_msgs/Point"]
    with pytest.raises(MessageDefinitionError, match="no definition nope_msgs/msg/X.msg"):
        message_definition("nope_msgs/msg/X")


def test_raw_cdr_roundtrip(tmp_path):
    path = tmp_path / "sub" / "t.mcap"
    with McapRecorder(path) as rec:
        rec.add_topic("/img", "sensor_msgs/msg/Image")
        rec.add_topic("/txt", "std_msgs/msg/String")
        for i in range(4):
            img = np.full((3, 4, 3), i, np.uint8)
            rec.write("/img", serialize_message(array_to_image(img, "rgb8", i, "cam")), 100 + i)
        rec.write("/txt", serialize_message(String(data="hi")), 200)
        with pytest.raises(KeyError, match="/other was not added"):
            rec.write("/other", b"", 1)
    with pytest.raises(ValueError, match="is closed"):
        rec.write("/txt", b"", 1)
    msgs = list(read_ros2_messages(str(path)))
    assert [m.channel.topic for m in msgs] == ["/img"] * 4 + ["/txt"]
    assert [m.log_time_ns for m in msgs] == [100, 101, 102, 103, 200]
    assert msgs[2].schema.name == "sensor_msgs/msg/Image" and msgs[2].schema.encoding == "ros2msg"
    assert np.all(image_to_array(msgs[2].ros_msg) == 2) and msgs[-1].ros_msg.data == "hi"
    with pytest.raises(ValueError, match="compression must be one of"):
        McapRecorder(tmp_path / "x.mcap", compression="bz2")


@pytest.mark.ros
def test_recorder_node_records_launched_graph(request, tmp_path):
    run_dir = tmp_path / "run"
    g = LaunchedGraph(FIXTURES / "demo_launch.yaml", "--record", "--run-dir", run_dir,
                      domain_id=unique_domain_id(request.node.name))
    try:
        g.wait_for(r"^\[recorder\] .*recording /demo/image \[sensor_msgs/msg/Image\]")
        g.wait_for(r"^\[listener\] .*image \d+", count=3)  # a few seconds of traffic
        assert g.stop(signal.SIGINT) == 0
        assert not g.leftover_pids()
    finally:
        g.kill_everything()
    m = g.wait_for(r"^\[recorder\] .*wrote (\d+) messages on (\d+) topics to (\S+)")[0]
    assert m.group(3) == str(run_dir / "run.mcap")
    msgs = list(read_ros2_messages(m.group(3)))
    counts = Counter(x.channel.topic for x in msgs)
    assert sum(counts.values()) == int(m.group(1))
    # Images are best effort (a loaded machine may drop a few), the chatter reliable.
    assert counts["/demo/image"] >= 10 and counts["/demo/chatter"] >= 10
    # Every recorded frame is the talker's gradient (value = column + frame counter), in order.
    offsets = []
    for x in msgs:
        if x.channel.topic == "/demo/image":
            img = image_to_array(x.ros_msg, "rgb8")
            assert img.shape == (24, 32, 3)
            assert np.all(np.diff(img[0, :, 0].astype(int)) == 1)
            offsets.append(int(img[0, 0, 0]))
    assert offsets == sorted(offsets) and len(set(offsets)) == len(offsets)
    with open(m.group(3), "rb") as fh:
        reader = make_reader(fh)
        summary = reader.get_summary()
        meta = {r.name: r.metadata for r in reader.iter_metadata()}
    assert meta["run"]["run_dir"] == str(run_dir) and meta["run"]["record"] == "True"
    assert summary.statistics.message_count == len(msgs)
    assert {c.message_encoding for c in summary.channels.values()} == {"cdr"}

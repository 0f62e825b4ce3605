"""Run outputs from a recording (sil_tools.report): a synthetic MCAP of a short run, written
with the project's recorder, must give the right summary, a timeline PNG and an MP4 with one
frame per recorded camera frame."""
import json

import numpy as np
import pytest
from rclpy.serialization import serialize_message
from std_msgs.msg import Header, String

from sil_common import contract
from sil_common.msg_convert import array_to_image, ns_to_stamp
from sil_tools.recorder import McapRecorder
from sil_tools.report import make_report, segments

T = contract.TOPICS
S = 1_000_000_000


def write_run(path, n_frames=30):
    with McapRecorder(path) as rec:
        for k in ("color_image", "symbol_stamped", "queue_state", "controller_state",
                  "sim_goal_status"):
            rec.add_topic(T[k].name, T[k].type)
        rec.add_metadata("run", {"task": "C", "seed": "4"})
        for i in range(n_frames):                         # 10 Hz, 3 s
            ns = i * S // 10
            img = np.full((16, 16, 3), 8 * i, np.uint8)
            rec.write(T["color_image"].name,
                      serialize_message(array_to_image(img, "rgb8", ns, "cam")), ns)
        for ns, sym in ((0, "H"), (S // 2, "H"), (S, "C"), (3 * S // 2, "C"), (2 * S, "#")):
            rec.write(T["symbol_stamped"].name,
                      serialize_message(Header(stamp=ns_to_stamp(ns), frame_id=sym)), ns + 10)
        for ns, sym, status, done in ((100, "H", "running", []), (S, "H", "done", ["H"]),
                                      (S + 1000, "C", "running", ["H"]),
                                      (2 * S, "C", "done", ["H", "C"])):
            state = {"symbol": sym, "status": status, "phase": None, "executed": done or [sym],
                     "stamp_ns": ns}
            rec.write(T["controller_state"].name,
                      serialize_message(String(data=json.dumps(state))), ns)
        rec.write(T["queue_state"].name,
                  serialize_message(String(data=json.dumps({"pending": ["C"]}))), S // 2)
        for ns, ok in ((S, False), (2 * S + S // 2, True)):
            goal = {"task": "C", "goal_reached": ok, "sim_time": ns / S,
                    "first_reached_at": 2.5 if ok else None}
            rec.write(T["sim_goal_status"].name,
                      serialize_message(String(data=json.dumps(goal))), ns)


def test_report_from_a_recording(tmp_path):
    write_run(tmp_path / "run.mcap")
    s = make_report(tmp_path)
    assert s["goal_reached"] and s["goal_first_reached_s"] == 2.5
    assert s["symbols"] == "HC" and s["predicted_compact"] == "HC#"
    assert s["n_frames"] == 30 and s["video_frames"] == 30 and s["task"] == "C"
    assert s["duration_s"] == pytest.approx(2.9)
    assert s["run_info"] == {"task": "C", "seed": "4"}
    assert json.loads((tmp_path / "summary.json").read_text())["symbols"] == "HC"
    assert (tmp_path / "timeline.png").read_bytes()[:4] == b"\x89PNG"
    import imageio.v2 as imageio
    with imageio.get_reader(tmp_path / "camera.mp4") as r:
        assert r.count_frames() == 30


def test_report_needs_a_recording(tmp_path):
    with pytest.raises(FileNotFoundError, match="run.mcap"):
        make_report(tmp_path)


def test_segments_merge_repeats_and_end_at_run_end():
    ev = [(0.0, "H"), (0.5, "H"), (1.0, None), (2.0, "C")]
    assert segments(ev, 3.0) == [(0.0, 1.0, "H"), (2.0, 3.0, "C")]

"""Small hand-made recordings for the labelling page's tests: colour frames with distinct
contents on the contract's colour topic, written with mcap_ros2's writer (no ROS needed)."""
from __future__ import annotations

from pathlib import Path

import numpy as np
from mcap_ros2.writer import Writer

from sil_common import contract
from sil_common import labels as L
from sil_tools.recorder import message_definition

# Wall-clock nanoseconds on purpose: they exceed a JavaScript number's exact integer range.
T0_NS = 1_760_000_000_123_456_789
DT_NS = int(1e9 / contract.CAMERA_HZ)


def frame(i: int) -> np.ndarray:
    """Frame i: one colour per frame, so a shown frame can be told from its neighbours."""
    img = np.empty((contract.CAMERA_HEIGHT, contract.CAMERA_WIDTH, 3), np.uint8)
    img[...] = ((7 * i) % 256, (255 - 5 * i) % 256, (40 + 11 * i) % 256)
    return img


def stamps(n: int) -> tuple[int, ...]:
    return tuple(T0_NS + k * DT_NS for k in range(n))


def write_recording(path: Path, n: int = 30, task: str | None = "C",
                    topic: str = contract.TOPICS["color_image"].name,
                    frame_stamps: tuple[int, ...] | None = None) -> Path:
    path = Path(path)
    with open(path, "wb") as fh:
        w = Writer(fh)
        img_schema = w.register_msgdef("sensor_msgs/msg/Image",
                                       message_definition("sensor_msgs/msg/Image"))
        txt_schema = w.register_msgdef("std_msgs/msg/String",
                                       message_definition("std_msgs/msg/String"))
        if task is not None:
            w.add_metadata("run", {"task": task})
        for k, t in enumerate(frame_stamps or stamps(n)):
            img = frame(k)
            msg = {"header": {"stamp": {"sec": t // 10**9, "nanosec": t % 10**9},
                              "frame_id": contract.CAMERA_FRAME},
                   "height": img.shape[0], "width": img.shape[1], "encoding": "rgb8",
                   "is_bigendian": 0, "step": img.shape[1] * 3, "data": img.tobytes()}
            w.write_message(topic, img_schema, msg, log_time=t, publish_time=t)
            w.write_message("/other", txt_schema, {"data": f"not a frame {k}"}, log_time=t + 1,
                            publish_time=t + 1)
        w.finish()
    return path


def auto_labels(name: str, n: int, runs: str, task: str = "C") -> L.Labels:
    """Labels by the automatic labeller from a run string like "5_,10H,10C,5#"."""
    syms = []
    for part in runs.split(","):
        syms += [part[-1]] * int(part[:-1])
    assert len(syms) == n, (len(syms), n)
    return L.Labels(name, task, stamps(n), L.segments_from_frames(syms, ["auto"] * n))

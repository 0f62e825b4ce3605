"""Reading one teleoperation recording (an MCAP file written by sil_tools.recorder) into arrays
per colour frame, without ROS. The converter and the automatic labeller (through the
``recordings.reader`` name) and the labelling page all read recordings here, so they accept and
refuse the same files.

The frames of a recording are its colour-image messages on ``/camera/color/image_raw`` in the
order they were recorded; everything else is paired to them by header stamp:

- depth (``/camera/depth/image_raw``, 32FC1 metres or 16UC1 millimetres): the depth image
  with the nearest stamp, within ``depth_tolerance_s`` (the camera stamps both with the
  same time, so any distance is a camera fault);
- joint positions (``/joint_states``): the message nearest in stamp, within
  ``joint_tolerance_s`` (0.05 s, the joint-state predictor's own pairing rule), the 9
  ``contract.ARM_JOINTS + FINGER_JOINTS`` taken by name;
- object poses (``/perception/object_poses``): the nearest PoseArray within
  ``pose_tolerance_s``; a frame without one has NaN poses, the same as "not visible".

The command streams (arm trajectory points, gripper commands, teleop twists and gripper
buttons) are returned raw, each with its own stamps, for labellers that want them.
``read_frames`` reads only the colour frames (and the file's metadata), for a reader that has
no use for the robot state.

A recording that cannot give consistent frames is refused with ``RecordingError`` naming the
file and what is wrong. A truncated file (a killed recorder leaves no summary or footer) is
refused too: the non-seeking reader says how much of it is readable, but the end of an
episode is what tells its last action, and a converter must not guess it.
"""
from __future__ import annotations

import io
import json
import os
import struct
import sys
from dataclasses import dataclass, field
from pathlib import Path
from typing import Iterator

import numpy as np
from mcap.exceptions import McapError
from mcap.reader import SeekingReader
from mcap.records import Channel, Footer, Message
from mcap.stream_reader import MAGIC_SIZE, StreamReader
from mcap_ros2.decoder import DecoderFactory

from sil_common import contract
from sil_common.msg_convert import MessageError, image_to_array

__all__ = [
    "MAGIC", "TOPIC_COLOR", "TOPIC_INFO", "TOPIC_DEPTH", "TOPIC_JOINTS", "TOPIC_POSES",
    "TOPIC_TRAJ", "TOPIC_GRIPPER", "TOPIC_TWIST", "TOPIC_TELEOP_GRIPPER", "REQUIRED_TOPICS",
    "STAMPED_TOPICS", "COMMAND_TOPICS", "JOINTS", "GAP_FACTOR", "RecordingError", "ReadConfig",
    "CameraInfo", "Commands", "ColourFrames", "Recording", "read_recording", "read_frames",
    "read_frame_stamps", "iter_frames", "summary", "main"]

MAGIC = b"\x89MCAP0\r\n"
TOPIC_COLOR = contract.TOPICS["color_image"].name
TOPIC_INFO = contract.TOPICS["color_info"].name
TOPIC_DEPTH = contract.TOPICS["depth_image"].name
TOPIC_JOINTS = contract.TOPICS["joint_states"].name
TOPIC_POSES = contract.TOPICS["object_poses"].name
TOPIC_TRAJ = contract.TOPICS["joint_trajectory"].name
TOPIC_GRIPPER = contract.TOPICS["gripper_command"].name
TOPIC_TWIST = contract.TOPICS["teleop_twist"].name
TOPIC_TELEOP_GRIPPER = contract.TOPICS["teleop_gripper"].name
#: Without these a recording has no frames, no intrinsics or no robot state.
REQUIRED_TOPICS = (TOPIC_COLOR, TOPIC_INFO, TOPIC_JOINTS)
JOINTS: tuple[str, ...] = contract.ARM_JOINTS + contract.FINGER_JOINTS
#: A frame interval longer than this many nominal periods is a gap (dropped frames).
GAP_FACTOR = 2.5


class RecordingError(ValueError):
    """A recording that cannot be used; the message names the file and what is wrong."""


@dataclass(frozen=True)
class ReadConfig:
    joint_tolerance_s: float = 0.05
    depth_tolerance_s: float = 0.02
    pose_tolerance_s: float = 0.05
    camera_hz: float = contract.CAMERA_HZ
    gap_factor: float = GAP_FACTOR
    edge_trim_s: float = 1.0       # colour frames up to this far outside the paired streams: dropped

    def __post_init__(self) -> None:
        for name in ("joint_tolerance_s", "depth_tolerance_s", "pose_tolerance_s", "camera_hz",
                     "edge_trim_s"):
            if not getattr(self, name) > 0:
                raise ValueError(f"ReadConfig.{name} must be > 0, got {getattr(self, name)!r}")
        if not self.gap_factor > 1:
            raise ValueError(f"ReadConfig.gap_factor must be > 1, got {self.gap_factor!r}")


@dataclass(frozen=True)
class CameraInfo:
    K: np.ndarray           # (3, 3)
    width: int
    height: int
    frame_id: str


@dataclass(frozen=True, eq=False)
class Commands:
    """The raw command streams, each in recording order with its stamps (ns).

    Trajectory stamps are the header stamps (the log time where a header stamp is zero);
    the headerless streams carry the recorder's log time, on the same clock."""

    arm_stamps_ns: np.ndarray          # (N,) int64
    arm_positions: np.ndarray          # (N, 7) first point, contract.ARM_JOINTS order
    gripper_stamps_ns: np.ndarray      # (M,) int64
    gripper_width: np.ndarray          # (M,) commanded finger opening, metres
    twist_stamps_ns: np.ndarray        # (P,) int64
    twist: np.ndarray                  # (P, 6) linear xyz, angular xyz (base frame)
    teleop_gripper_stamps_ns: np.ndarray  # (Q,) int64
    teleop_gripper_close: np.ndarray   # (Q,) bool, True = close


@dataclass(frozen=True, eq=False)
class ColourFrames:
    """A recording's colour frames (T of them) and what its file says of itself."""

    path: Path
    frame_stamps_ns: np.ndarray        # (T,) int64, strictly increasing
    rgb: np.ndarray | None             # (T, H, W, 3) uint8; None when read with images=False
    topics: dict                       # topic -> (type, message count)
    metadata: dict                     # MCAP metadata records: name -> dict

    @property
    def frames(self) -> int:
        return len(self.frame_stamps_ns)

    @property
    def stamps_s(self) -> np.ndarray:
        return self.frame_stamps_ns.astype(np.float64) * 1e-9

    @property
    def task(self) -> str | None:
        """The task named in the recorder's "run" metadata (``run_info``), if it was given."""
        task = self.metadata.get("run", {}).get("task")
        return task if task in contract.TASKS else None


@dataclass(frozen=True, eq=False)
class Recording(ColourFrames):
    """One recording, per colour frame (T frames)."""

    depth: np.ndarray | None           # (T, H, W) float32 metres; None when not recorded/read
    camera_info: CameraInfo
    joint_names: tuple[str, ...]
    joint_positions: np.ndarray        # (T, 9)
    gripper_width: np.ndarray          # (T,) finger1 + finger2, metres
    object_poses: dict                 # name -> (T, 7) pos + quat xyzw, NaN when not seen
    commands: Commands

    @property
    def has_depth(self) -> bool:
        return TOPIC_DEPTH in self.topics

    @property
    def has_object_poses(self) -> bool:
        return TOPIC_POSES in self.topics


# ----------------------------------------------------------------------------------------------
# Opening the file
# ----------------------------------------------------------------------------------------------


def _stamp_ns(header) -> int:
    return int(header.stamp.sec) * 1_000_000_000 + int(header.stamp.nanosec)


def _fmt_s(ns: int, t0: int) -> str:
    return f"t={(ns - t0) * 1e-9:.2f} s (stamp {ns} ns)"


def _truncated_error(path: Path, data: bytes, why: str) -> RecordingError:
    """Reads what the non-seeking reader can and says how much that was."""
    counts: dict[str, int] = {}
    channels: dict[int, str] = {}
    last = None
    try:
        for rec in StreamReader(io.BytesIO(data), skip_magic=False, emit_chunks=False).records:
            if isinstance(rec, Channel):
                channels[rec.id] = rec.topic
            elif isinstance(rec, Message):
                topic = channels.get(rec.channel_id, "?")
                counts[topic] = counts.get(topic, 0) + 1
                last = rec.log_time if last is None else max(last, rec.log_time)
            elif isinstance(rec, Footer):
                break
    except (McapError, EOFError, ValueError, struct.error):
        pass
    frames = counts.get(TOPIC_COLOR, 0)
    return RecordingError(
        f"{path}: truncated MCAP ({why}; was the recorder killed?): {sum(counts.values())} "
        f"messages readable, {frames} colour frames, last log time {last} ns; refused, since "
        f"the episode's end is missing: record it again")


def _open(path: Path) -> tuple[bytes, SeekingReader]:
    path = Path(path)
    if not path.is_file():
        raise RecordingError(f"{path}: no such recording")
    try:
        data = path.read_bytes()
    except OSError as e:
        raise RecordingError(f"{path}: cannot read ({e.strerror or e})") from None
    if data[:MAGIC_SIZE] != MAGIC:
        raise RecordingError(f"{path}: not an MCAP file (no MCAP magic at the start)")
    if len(data) < 2 * MAGIC_SIZE or data[-MAGIC_SIZE:] != MAGIC:
        raise _truncated_error(path, data, "no footer or closing magic")
    reader = SeekingReader(io.BytesIO(data), decoder_factories=[DecoderFactory()])
    try:
        summary = reader.get_summary()
    except (McapError, EOFError, ValueError, struct.error) as e:
        raise _truncated_error(path, data, f"unreadable summary: {e}") from None
    if summary is None:
        raise _truncated_error(path, data, "no summary section")
    return data, reader


def _topics(reader: SeekingReader) -> dict[str, tuple[str, int]]:
    summary = reader.get_summary()
    counts = summary.statistics.channel_message_counts if summary.statistics else {}
    out = {}
    for cid, ch in summary.channels.items():
        schema = summary.schemas.get(ch.schema_id)
        name, n = (schema.name if schema else "?"), int(counts.get(cid, 0))
        prev = out.get(ch.topic)
        out[ch.topic] = (name, n + (prev[1] if prev else 0))
    return out


def _check_topics(path: Path, topics: dict, required=REQUIRED_TOPICS) -> None:
    for topic in required:
        if topic not in topics or topics[topic][1] == 0:
            kind = next(t.type for t in contract.TOPICS.values() if t.name == topic)
            raise RecordingError(f"{path}: topic {topic} [{kind}] is missing (recorded topics: "
                                 f"{', '.join(sorted(topics)) or 'none'})")
    for topic, (type_name, _) in topics.items():
        want = next((t.type for t in contract.TOPICS.values() if t.name == topic), None)
        if want is not None and type_name != want:
            raise RecordingError(f"{path}: topic {topic} has type {type_name}, expected {want}")


def _messages(path: Path, reader: SeekingReader, topics) -> Iterator[tuple[str, int, object]]:
    """(topic, log_time_ns, decoded message) in the order they were written: a clock that went
    back (a world reset) must show as stamps going back, not be merged by log time."""
    try:
        for _schema, channel, message, decoded in reader.iter_decoded_messages(
                topics=list(topics), log_time_order=False):
            yield channel.topic, int(message.log_time), decoded
    except (McapError, EOFError, ValueError, struct.error) as e:
        if isinstance(e, RecordingError):
            raise
        raise RecordingError(f"{path}: corrupt MCAP ({type(e).__name__}: {e})") from None


def _metadata(reader: SeekingReader) -> dict:
    out = {}
    try:
        for m in reader.iter_metadata():
            out[m.name] = dict(m.metadata)
    except (McapError, EOFError, ValueError):
        pass
    return out


# ----------------------------------------------------------------------------------------------
# Messages to arrays
# ----------------------------------------------------------------------------------------------


def _rgb(path: Path, msg, index: int) -> np.ndarray:
    try:
        if msg.encoding not in ("rgb8", "bgr8"):
            raise MessageError(f"encoding {msg.encoding!r}, expected rgb8 or bgr8")
        arr = image_to_array(msg)
    except MessageError as e:
        raise RecordingError(f"{path}: colour frame {index} on {TOPIC_COLOR}: {e}") from None
    return np.ascontiguousarray(arr[..., ::-1] if msg.encoding == "bgr8" else arr)


def _depth(path: Path, msg, stamp: int) -> np.ndarray:
    try:
        if msg.encoding == "32FC1":
            return np.asarray(image_to_array(msg), np.float32)
        if msg.encoding == "16UC1":
            return image_to_array(msg).astype(np.float32) * 1e-3
        raise MessageError(f"encoding {msg.encoding!r}, expected 32FC1 (m) or 16UC1 (mm)")
    except MessageError as e:
        raise RecordingError(f"{path}: depth image at stamp {stamp} ns on {TOPIC_DEPTH}: "
                             f"{e}") from None


def _camera_info(path: Path, msg) -> CameraInfo:
    K = np.asarray(msg.k, np.float64)
    if K.shape != (9,) or not np.all(np.isfinite(K)) or not K[0] > 0 or not K[4] > 0:
        raise RecordingError(f"{path}: {TOPIC_INFO}: k is not a 3x3 intrinsic matrix with "
                             f"positive focal lengths: {K.tolist()}")
    return CameraInfo(K.reshape(3, 3), int(msg.width), int(msg.height), str(msg.header.frame_id))


def _nearest(sorted_stamps: np.ndarray, queries: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Index of the nearest of ``sorted_stamps`` for each query, and its distance (ns)."""
    if len(sorted_stamps) == 0:
        return (np.zeros(len(queries), np.int64),
                np.full(len(queries), np.iinfo(np.int64).max, np.int64))
    hi = np.clip(np.searchsorted(sorted_stamps, queries), 1, len(sorted_stamps) - 1) \
        if len(sorted_stamps) > 1 else np.zeros(len(queries), np.int64)
    lo = np.maximum(hi - 1, 0)
    d_lo = np.abs(queries - sorted_stamps[lo])
    d_hi = np.abs(sorted_stamps[hi] - queries)
    idx = np.where(d_hi < d_lo, hi, lo)
    return idx, np.minimum(d_lo, d_hi)


def _sorted_by_stamp(stamps: list[int], rows: list) -> tuple[np.ndarray, list]:
    order = np.argsort(np.asarray(stamps, np.int64), kind="stable")
    return np.asarray(stamps, np.int64)[order], [rows[i] for i in order]


def _check_frames(path: Path, stamps: np.ndarray, cfg: ReadConfig) -> None:
    if len(stamps) == 0:
        raise RecordingError(f"{path}: no colour frames on {TOPIC_COLOR}")
    d = np.diff(stamps)
    back = np.flatnonzero(d <= 0)
    if len(back):
        i = int(back[0]) + 1
        raise RecordingError(f"{path}: colour frame {i} at stamp {int(stamps[i])} ns does not "
                             f"come after frame {i - 1} ({int(stamps[i - 1])} ns): stamps must "
                             f"increase (a world reset inside one recording?)")
    limit = cfg.gap_factor * 1e9 / cfg.camera_hz
    gaps = np.flatnonzero(d > limit)
    if len(gaps):
        i = int(gaps[0])
        raise RecordingError(
            f"{path}: camera gap of {d[i] * 1e-9:.3f} s after frame {i} at "
            f"{_fmt_s(int(stamps[i]), int(stamps[0]))} (nominal {1 / cfg.camera_hz:.3f} s, "
            f"more than {cfg.gap_factor:g}x is a gap; {len(gaps)} gap(s) in all)")


def _joint_rows(path: Path, stamps: list[int], msgs: list) -> tuple[np.ndarray, np.ndarray]:
    """The usable joint states' stamps and (N, 9) positions; a message that lacks a joint or
    has a non-finite position is left out (the pairing then reaches for a neighbour)."""
    keep_t, rows = [], []
    for t, m in zip(stamps, msgs):
        names = list(m.name)
        pos = list(m.position)
        if len(pos) != len(names):
            continue
        where = {n: i for i, n in enumerate(names)}
        if not all(j in where for j in JOINTS):
            continue
        row = [float(pos[where[j]]) for j in JOINTS]
        if not all(np.isfinite(row)):
            continue
        keep_t.append(t)
        rows.append(row)
    if not rows:
        raise RecordingError(f"{path}: no {TOPIC_JOINTS} message carries all of "
                             f"{', '.join(JOINTS)} with finite positions")
    t, r = _sorted_by_stamp(keep_t, rows)
    return t, np.asarray(r, np.float64)


def _commands(logged: dict[str, list]) -> Commands:
    traj, grip = logged[TOPIC_TRAJ], logged[TOPIC_GRIPPER]
    twist, tgrip = logged[TOPIC_TWIST], logged[TOPIC_TELEOP_GRIPPER]
    arm_t, arm_q = [], []
    for log_t, m in traj:
        names = list(m.joint_names)
        if not m.points or not all(j in names for j in contract.ARM_JOINTS):
            continue
        pos = list(m.points[0].positions)
        if len(pos) != len(names):
            continue
        stamp = _stamp_ns(m.header)
        arm_t.append(stamp if stamp > 0 else log_t)
        arm_q.append([float(pos[names.index(j)]) for j in contract.ARM_JOINTS])
    return Commands(
        arm_stamps_ns=np.asarray(arm_t, np.int64),
        arm_positions=np.asarray(arm_q, np.float64).reshape(-1, len(contract.ARM_JOINTS)),
        gripper_stamps_ns=np.asarray([t for t, _ in grip], np.int64),
        gripper_width=np.asarray([float(m.data) for _, m in grip], np.float64),
        twist_stamps_ns=np.asarray([t for t, _ in twist], np.int64),
        twist=np.asarray([[m.linear.x, m.linear.y, m.linear.z,
                           m.angular.x, m.angular.y, m.angular.z] for _, m in twist],
                         np.float64).reshape(-1, 6),
        teleop_gripper_stamps_ns=np.asarray([t for t, _ in tgrip], np.int64),
        teleop_gripper_close=np.asarray([bool(m.data) for _, m in tgrip], bool))


# ----------------------------------------------------------------------------------------------
# One pass over the messages, then each stream paired to the frames
# ----------------------------------------------------------------------------------------------

#: Paired to the colour frames by header stamp.
STAMPED_TOPICS = (TOPIC_DEPTH, TOPIC_JOINTS, TOPIC_POSES)
#: The streams paired to every colour frame: a frame outside their span at a recording's start
#: or end is dropped (``_within_stream_span``).
SPAN_TOPICS = (TOPIC_JOINTS, TOPIC_DEPTH)
#: Returned raw with the recorder's log time (most of them carry no header).
COMMAND_TOPICS = (TOPIC_TRAJ, TOPIC_GRIPPER, TOPIC_TWIST, TOPIC_TELEOP_GRIPPER)


@dataclass
class _Streams:
    """What one pass over a recording's messages collects, in the order they were written."""

    frame_t: list[int] = field(default_factory=list)
    frames: list = field(default_factory=list)     # (H, W, 3) arrays, None where not decoded
    info: CameraInfo | None = None
    stamped: dict = field(default_factory=lambda: {t: ([], []) for t in STAMPED_TOPICS})
    logged: dict = field(default_factory=lambda: {t: [] for t in COMMAND_TOPICS})


def _open_checked(path, required) -> tuple[Path, SeekingReader, dict]:
    path = Path(path)
    _data, reader = _open(path)
    topics = _topics(reader)
    _check_topics(path, topics, required)
    return path, reader, topics


def _collect(path: Path, reader: SeekingReader, topics: dict, want, images: bool) -> _Streams:
    s = _Streams()
    for topic, log_t, m in _messages(path, reader, [t for t in want if t in topics]):
        if topic == TOPIC_COLOR:
            s.frame_t.append(_stamp_ns(m.header))
            s.frames.append(_rgb(path, m, len(s.frames)) if images else None)
        elif topic == TOPIC_INFO:
            s.info = s.info or _camera_info(path, m)
        elif topic in s.stamped:
            s.stamped[topic][0].append(_stamp_ns(m.header))
            s.stamped[topic][1].append(m)
        else:
            s.logged[topic].append((log_t, m))
    return s


def _within_stream_span(s: _Streams, config: ReadConfig) -> None:
    """Drop the colour frames before the first and after the last joint state and depth image
    (within their pairing tolerances). A recorder subscribes to each topic on its own, so its
    first camera frame can come before the arm's first state or the first depth image, and the
    last after theirs; those frames cannot be paired, and every reader (converter, labeller,
    page) drops the same ones so labels stay aligned. A frame without a partner inside that
    span is still an error, and so is an edge longer than ``edge_trim_s``."""
    if not s.frame_t:
        return
    lo, hi = s.frame_t[0], s.frame_t[-1]
    for topic, tol_s in ((TOPIC_JOINTS, config.joint_tolerance_s),
                         (TOPIC_DEPTH, config.depth_tolerance_s)):
        t = s.stamped[topic][0]
        if t:
            lo = max(lo, min(t) - int(tol_s * 1e9))
            hi = min(hi, max(t) + int(tol_s * 1e9))
    # Only a start-up or shut-down edge: a stream that stops for longer mid-recording stays an
    # error instead of silently shortening the episode.
    edge = int(config.edge_trim_s * 1e9)
    if lo - s.frame_t[0] > edge or s.frame_t[-1] - hi > edge:
        return
    keep = [i for i, t in enumerate(s.frame_t) if lo <= t <= hi]
    if keep and len(keep) < len(s.frame_t):
        s.frame_t = [s.frame_t[i] for i in keep]
        s.frames = [s.frames[i] for i in keep]


def _frame_arrays(path: Path, s: _Streams, images: bool,
                  config: ReadConfig) -> tuple[np.ndarray, np.ndarray | None]:
    """The checked frame stamps, and the frames stacked (None without images)."""
    _within_stream_span(s, config)
    stamps = np.asarray(s.frame_t, np.int64)
    _check_frames(path, stamps, config)
    if not images:
        return stamps, None
    shapes = {f.shape for f in s.frames}
    if len(shapes) != 1:
        raise RecordingError(f"{path}: colour frames change size: {sorted(shapes)}")
    return stamps, np.stack(s.frames)


def _check_info_size(path: Path, info: CameraInfo, rgb: np.ndarray) -> None:
    if (info.width, info.height) != (rgb.shape[2], rgb.shape[1]):
        raise RecordingError(f"{path}: {TOPIC_INFO} says {info.width}x{info.height}, the "
                             f"colour frames are {rgb.shape[2]}x{rgb.shape[1]}")


def _pair(path: Path, sorted_t: np.ndarray, stamps: np.ndarray, tolerance_s: float,
          what: str) -> np.ndarray:
    """For each frame the index of the nearest of ``sorted_t``; RecordingError naming the
    first frame that has none within ``tolerance_s``."""
    idx, dist = _nearest(sorted_t, stamps)
    bad = np.flatnonzero(dist > tolerance_s * 1e9)
    if len(bad):
        i = int(bad[0])
        near = f"no {what} at all" if len(sorted_t) == 0 else \
            f"the nearest is {dist[i] * 1e-9:.3f} s away"
        raise RecordingError(
            f"{path}: colour frame {i} at {_fmt_s(int(stamps[i]), int(stamps[0]))} has no "
            f"{what} within {tolerance_s} s ({near}; {len(bad)} of {len(stamps)} frames "
            f"unpaired)")
    return idx


def _paired_depth(path: Path, stamps: np.ndarray, depth_t: list, depth_msgs: list,
                  rgb: np.ndarray, config: ReadConfig) -> np.ndarray:
    dt, dm = _sorted_by_stamp(depth_t, depth_msgs)
    idx = _pair(path, dt, stamps, config.depth_tolerance_s, "depth image")
    depth_arr = np.stack([_depth(path, dm[j], int(dt[j])) for j in idx])
    if depth_arr.shape != rgb.shape[:3]:
        raise RecordingError(f"{path}: depth images are {depth_arr.shape[1:]}, colour "
                             f"frames {rgb.shape[1:3]}: depth must be aligned to colour")
    return depth_arr


def _paired_joints(path: Path, stamps: np.ndarray, joint_t: list, joint_msgs: list,
                   config: ReadConfig) -> np.ndarray:
    jt, jq = _joint_rows(path, joint_t, joint_msgs)
    return jq[_pair(path, jt, stamps, config.joint_tolerance_s, f"{TOPIC_JOINTS} message")]


def _paired_poses(stamps: np.ndarray, pose_t: list, pose_msgs: list,
                  config: ReadConfig) -> dict[str, np.ndarray]:
    T = len(stamps)
    poses = {name: np.full((T, 7), np.nan) for name in contract.PERCEIVED_OBJECTS}
    n_obj = len(contract.PERCEIVED_OBJECTS)
    good = [(t, m) for t, m in zip(pose_t, pose_msgs) if len(m.poses) == n_obj]
    if not good:
        return poses
    pt, pm = _sorted_by_stamp([t for t, _ in good], [m for _, m in good])
    arr = np.asarray([[[p.position.x, p.position.y, p.position.z, p.orientation.x,
                        p.orientation.y, p.orientation.z, p.orientation.w]
                       for p in m.poses] for m in pm], np.float64)
    idx, dist = _nearest(pt, stamps)
    ok = dist <= config.pose_tolerance_s * 1e9
    for k, name in enumerate(contract.PERCEIVED_OBJECTS):
        poses[name][ok] = arr[idx[ok], k]
    return poses


# ----------------------------------------------------------------------------------------------
# The public functions
# ----------------------------------------------------------------------------------------------


def read_recording(path: str | os.PathLike, images: bool = True, depth: bool = True,
                   config: ReadConfig = ReadConfig()) -> Recording:
    """The recording at ``path`` per colour frame. ``images=False`` leaves ``rgb`` (and depth)
    None without decoding the pixels; ``depth=False`` leaves only depth None. Raises
    RecordingError naming the file and the fault."""
    path, reader, topics = _open_checked(path, REQUIRED_TOPICS)
    read_depth = images and depth and TOPIC_DEPTH in topics
    # Depth stamps are read even when depth is not wanted: they decide which frames count.
    want = [TOPIC_COLOR, TOPIC_INFO, TOPIC_POSES, *SPAN_TOPICS, *COMMAND_TOPICS]
    s = _collect(path, reader, topics, want, images)
    stamps, rgb = _frame_arrays(path, s, images, config)
    if rgb is not None:
        _check_info_size(path, s.info, rgb)
    depth_arr = _paired_depth(path, stamps, *s.stamped[TOPIC_DEPTH], rgb, config) \
        if read_depth else None
    joints = _paired_joints(path, stamps, *s.stamped[TOPIC_JOINTS], config)
    return Recording(
        path=path, frame_stamps_ns=stamps, rgb=rgb, topics=topics, metadata=_metadata(reader),
        depth=depth_arr, camera_info=s.info, joint_names=JOINTS, joint_positions=joints,
        gripper_width=joints[:, 7] + joints[:, 8],
        object_poses=_paired_poses(stamps, *s.stamped[TOPIC_POSES], config),
        commands=_commands(s.logged))


def read_frames(path: str | os.PathLike, images: bool = True,
                config: ReadConfig = ReadConfig()) -> ColourFrames:
    """Only the colour frames (and the file's topics and metadata), checked like
    read_recording's: a recording without joint states or camera info reads here too."""
    path, reader, topics = _open_checked(path, (TOPIC_COLOR,))
    s = _collect(path, reader, topics, [TOPIC_COLOR, *SPAN_TOPICS], images)
    stamps, rgb = _frame_arrays(path, s, images, config)
    return ColourFrames(path=path, frame_stamps_ns=stamps, rgb=rgb, topics=topics,
                        metadata=_metadata(reader))


def read_frame_stamps(path: str | os.PathLike) -> np.ndarray:
    """Only the colour frames' header stamps (T,) int64, checked like read_recording's."""
    return read_frames(path, images=False).frame_stamps_ns


def iter_frames(path: str | os.PathLike) -> Iterator[tuple[int, int, np.ndarray]]:
    """(frame index, stamp ns, rgb (H,W,3) uint8) one at a time, decoding each frame only when
    it is asked for (a page showing one frame need not decode the rest)."""
    kept = set(read_frame_stamps(path).tolist())     # the same frames read_frames keeps
    path, reader, _ = _open_checked(path, (TOPIC_COLOR,))
    i = 0
    for _, _, m in _messages(path, reader, [TOPIC_COLOR]):
        if _stamp_ns(m.header) in kept:
            yield i, _stamp_ns(m.header), _rgb(path, m, i)
            i += 1


def summary(path: str | os.PathLike) -> dict:
    """Topics with types and counts, the MCAP metadata: a cheap look at a recording."""
    path = Path(path)
    _data, reader = _open(path)
    return {"path": str(path), "topics": {k: {"type": t, "messages": n}
                                          for k, (t, n) in sorted(_topics(reader).items())},
            "metadata": _metadata(reader)}


def main(argv=None) -> int:
    """A quick look: python -m sil_common.recording_reader FILE.mcap ..."""
    for p in sys.argv[1:] if argv is None else argv:
        try:
            r = read_recording(p, images=False)
        except RecordingError as e:
            print(f"error: {e}", file=sys.stderr)
            return 1
        print(json.dumps({"path": p, "frames": r.frames, "task": r.task,
                          "topics": {k: v[1] for k, v in r.topics.items()}}))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

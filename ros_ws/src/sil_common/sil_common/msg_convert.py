"""ROS message <-> numpy converters, free of rclpy (the message classes are plain Python).

Node shells call these on every received message; a malformed message raises ``MessageError``
(a ValueError) with a message that names the field and the bad value, so the node can log it and
drop the message instead of dying. ``Image.data`` is filled from ``ndarray.tobytes()``: assigning
an ndarray directly costs ~100 ms per frame (docs/design.md, "Environment facts").
"""
from __future__ import annotations

import importlib
import json
import math
import re
from dataclasses import dataclass

import numpy as np
from builtin_interfaces.msg import Time
from geometry_msgs.msg import PoseStamped
from sensor_msgs.msg import CameraInfo, Image, JointState

from sil_common import contract


class MessageError(ValueError):
    """A received message is malformed; log it and drop the message."""


#: encoding -> (dtype, channels). The project uses rgb8 colour and 32FC1 depth in metres;
#: the others are accepted so a real camera driver's usual outputs convert too.
IMAGE_ENCODINGS = {
    "rgb8": (np.uint8, 3),
    "bgr8": (np.uint8, 3),
    "rgba8": (np.uint8, 4),
    "mono8": (np.uint8, 1),
    "mono16": (np.uint16, 1),
    "16UC1": (np.uint16, 1),
    "32FC1": (np.float32, 1),
}


def message_class(type_name: str):
    """'sensor_msgs/msg/Image' -> the Python class (also accepts 'sensor_msgs/Image')."""
    parts = type_name.strip().split("/")
    if len(parts) == 2:
        parts = [parts[0], "msg", parts[1]]
    if len(parts) != 3 or not all(parts):
        raise MessageError(f"bad message type {type_name!r}; expected 'package/msg/Type'")
    try:
        return getattr(importlib.import_module(f"{parts[0]}.{parts[1]}"), parts[2])
    except (ImportError, AttributeError):
        raise MessageError(f"message type {type_name!r} is not installed here") from None


# ---------------------------------------------------------------------------------------------
# Time
# ---------------------------------------------------------------------------------------------

def stamp_to_ns(stamp: Time) -> int:
    return int(stamp.sec) * 1_000_000_000 + int(stamp.nanosec)


def ns_to_stamp(ns: int) -> Time:
    if ns < 0:
        raise MessageError(f"stamp must be >= 0 ns, got {ns}")
    return Time(sec=int(ns // 1_000_000_000), nanosec=int(ns % 1_000_000_000))


def check_stamp(stamp, now_ns: int, max_age_s: float = contract.STAMP_MAX_AGE_S,
                future_s: float = contract.STAMP_FUTURE_TOLERANCE_S) -> int:
    """A received message's ``stamp`` (a Time or ns) judged against the receiving node's clock
    ``now_ns``: returns the stamp in ns when the message may be used, raises MessageError when
    it is from the future (more than ``future_s`` ahead) or stale (more than ``max_age_s``
    old). Why: a consumer takes the newest stamp for the newest input, so one bad stamp would
    replace good data (and a stamp far back reads as a world reset)."""
    ns = stamp if isinstance(stamp, int) else stamp_to_ns(stamp)
    age_s = (now_ns - ns) * 1e-9
    if age_s < -future_s:
        clock = " (this node's clock reads 0: no /clock yet?)" if now_ns == 0 else ""
        raise MessageError(f"stamp {ns * 1e-9:.3f} s is {-age_s:.3f} s ahead of this node's "
                           f"clock {now_ns * 1e-9:.3f} s{clock}: from the future (tolerance "
                           f"{future_s} s)")
    if age_s > max_age_s:
        raise MessageError(f"stamp {ns * 1e-9:.3f} s is {age_s:.3f} s older than this node's "
                           f"clock {now_ns * 1e-9:.3f} s: stale (limit {max_age_s} s)")
    return ns



class EpisodeStamps:
    """The order of one input stream's stamps: the next frame, the same frame again, or a new
    episode.

    The simulator's clock starts again from 0 when the world is reset, so a stamp before the
    last one accepted begins a new episode: whatever a node keeps from frame to frame (a motion
    CNN's previous frame, a smoother's tracks, a predictor's window) belongs to the episode
    before and must be reset. ``accept`` is separate from the checks so that a node which then
    skips the frame keeps comparing with the last frame it used."""

    def __init__(self) -> None:
        self.last_ns = -1

    def went_back(self, ns: int) -> bool:
        return ns < self.last_ns

    def repeated(self, ns: int) -> bool:
        return ns == self.last_ns

    def accept(self, ns: int) -> None:
        self.last_ns = ns

    def update(self, ns: int) -> bool:
        """Accept ``ns``; True when it began a new episode."""
        back = self.went_back(ns)
        self.accept(ns)
        return back

def _stamp(stamp) -> Time:
    if stamp is None:
        return Time()
    return stamp if isinstance(stamp, Time) else ns_to_stamp(int(stamp))


# ---------------------------------------------------------------------------------------------
# Image
# ---------------------------------------------------------------------------------------------

def image_to_array(msg: Image, expected_encoding: str | None = None) -> np.ndarray:
    """Return the image as an (H, W) or (H, W, C) array (a view on the message buffer).

    Checks the encoding (and ``expected_encoding`` when given), the step against the width
    (row padding is allowed, as REP 118 permits) and the data length against step * height.
    """
    enc = msg.encoding
    if expected_encoding is not None and enc != expected_encoding:
        raise MessageError(f"Image.encoding is {enc!r}, expected {expected_encoding!r}")
    if enc not in IMAGE_ENCODINGS:
        raise MessageError(f"Image.encoding {enc!r} is not supported; expected one of "
                           f"{', '.join(IMAGE_ENCODINGS)}")
    dtype, channels = IMAGE_ENCODINGS[enc]
    h, w, step = int(msg.height), int(msg.width), int(msg.step)
    if h <= 0 or w <= 0:
        raise MessageError(f"Image size must be positive, got height={h} width={w}")
    itemsize = np.dtype(dtype).itemsize
    row_bytes = w * channels * itemsize
    if step < row_bytes:
        raise MessageError(f"Image.step={step} is smaller than width*channels*bytes="
                           f"{w}*{channels}*{itemsize}={row_bytes} for {enc}")
    if step % itemsize:
        raise MessageError(f"Image.step={step} is not a multiple of the {itemsize}-byte pixel "
                           f"element of {enc}")
    n = len(msg.data)
    if n != step * h:
        raise MessageError(f"Image.data has {n} bytes, expected step*height={step}*{h}="
                           f"{step * h}")
    # np.frombuffer on the received array.array is zero-copy.
    flat = np.frombuffer(msg.data, dtype=np.uint8)
    rows = flat.reshape(h, step)[:, :row_bytes]
    big = bool(msg.is_bigendian)
    dt = np.dtype(dtype).newbyteorder(">" if big else "<") if itemsize > 1 else np.dtype(dtype)
    arr = np.ascontiguousarray(rows).view(dt).reshape((h, w, channels) if channels > 1 else (h, w))
    if itemsize > 1 and big:
        arr = arr.astype(np.dtype(dtype).newbyteorder("="))
    return arr


def array_to_image(arr: np.ndarray, encoding: str, stamp=None, frame_id: str = "") -> Image:
    """Build an Image from an array whose shape and dtype match ``encoding``."""
    if encoding not in IMAGE_ENCODINGS:
        raise MessageError(f"encoding {encoding!r} is not supported; expected one of "
                           f"{', '.join(IMAGE_ENCODINGS)}")
    dtype, channels = IMAGE_ENCODINGS[encoding]
    arr = np.asarray(arr)
    want = "(H, W)" if channels == 1 else f"(H, W, {channels})"
    ok_shape = (arr.ndim == 2 and channels == 1) or (arr.ndim == 3 and arr.shape[2] == channels)
    if not ok_shape or arr.shape[0] == 0 or arr.shape[1] == 0:
        raise MessageError(f"array of shape {arr.shape} does not fit {encoding}: expected {want}")
    if arr.dtype != dtype:
        raise MessageError(f"array dtype {arr.dtype} does not fit {encoding}: expected "
                           f"{np.dtype(dtype)}")
    arr = np.ascontiguousarray(arr, dtype=np.dtype(dtype).newbyteorder("<"))
    msg = Image()
    msg.header.stamp = _stamp(stamp)
    msg.header.frame_id = frame_id
    msg.height, msg.width = int(arr.shape[0]), int(arr.shape[1])
    msg.encoding = encoding
    msg.is_bigendian = 0
    msg.step = int(arr.shape[1] * channels * arr.itemsize)
    msg.data = arr.tobytes()
    return msg


def check_camera_message(msg, what: str) -> None:
    """A camera Image or CameraInfo as the contract has them: ``header.frame_id`` =
    ``contract.CAMERA_FRAME`` and ``contract.CAMERA_WIDTH`` x ``CAMERA_HEIGHT``. Raises
    MessageError naming ``what``."""
    frame = msg.header.frame_id
    if frame != contract.CAMERA_FRAME:
        raise MessageError(f"{what} frame_id is {frame!r}, expected {contract.CAMERA_FRAME!r}")
    w, h = int(msg.width), int(msg.height)
    if (w, h) != (contract.CAMERA_WIDTH, contract.CAMERA_HEIGHT):
        raise MessageError(f"{what} is {w} x {h} (width x height), expected "
                           f"{contract.CAMERA_WIDTH} x {contract.CAMERA_HEIGHT}")


# ---------------------------------------------------------------------------------------------
# CameraInfo
# ---------------------------------------------------------------------------------------------

def camera_info_to_K(msg: CameraInfo) -> tuple[np.ndarray, int, int]:
    """Return (K 3x3 float64, width, height); rejects a K that is not a pinhole matrix."""
    K = np.asarray(msg.k, dtype=np.float64)
    if K.shape != (9,):
        raise MessageError(f"CameraInfo.k must have 9 values, got {K.shape[0]}")
    K = K.reshape(3, 3)
    if not np.all(np.isfinite(K)) or K[0, 0] <= 0 or K[1, 1] <= 0 or K[2, 2] != 1.0:
        raise MessageError(f"CameraInfo.k is not a valid pinhole matrix: {K.ravel().tolist()}")
    w, h = int(msg.width), int(msg.height)
    if w <= 0 or h <= 0:
        raise MessageError(f"CameraInfo size must be positive, got width={w} height={h}")
    return K, w, h


def K_to_camera_info(K, width: int, height: int, stamp=None, frame_id: str = "",
                     D=None) -> CameraInfo:
    K = np.asarray(K, dtype=np.float64)
    if K.shape != (3, 3):
        raise MessageError(f"K must be 3x3, got shape {K.shape}")
    if width <= 0 or height <= 0:
        raise MessageError(f"camera size must be positive, got width={width} height={height}")
    msg = CameraInfo()
    msg.header.stamp = _stamp(stamp)
    msg.header.frame_id = frame_id
    msg.width, msg.height = int(width), int(height)
    msg.distortion_model = "plumb_bob"
    msg.d = [float(x) for x in (np.zeros(5) if D is None else np.asarray(D, dtype=float))]
    msg.k = K.ravel().tolist()
    msg.r = np.eye(3).ravel().tolist()
    P = np.zeros((3, 4))
    P[:, :3] = K
    msg.p = P.ravel().tolist()
    return msg


# ---------------------------------------------------------------------------------------------
# JointState
# ---------------------------------------------------------------------------------------------

def joint_state_to_arrays(msg: JointState, names=None) -> tuple[np.ndarray, np.ndarray,
                                                                 np.ndarray]:
    """Return (position, velocity, effort), ordered as ``names`` (default: the message order).

    Velocity/effort may be empty in a message (the standard allows it): they come back as NaN.
    Positions must be finite.
    """
    msg_names = list(msg.name)
    n = len(msg_names)
    pos = np.asarray(msg.position, dtype=np.float64)
    if pos.shape[0] != n:
        raise MessageError(f"JointState has {n} names but {pos.shape[0]} positions")
    cols = []
    for field in ("velocity", "effort"):
        v = np.asarray(getattr(msg, field), dtype=np.float64)
        if v.shape[0] == 0:
            v = np.full(n, np.nan)
        elif v.shape[0] != n:
            raise MessageError(f"JointState has {n} names but {v.shape[0]} {field} values")
        cols.append(v)
    if names is not None:
        index = {nm: i for i, nm in enumerate(msg_names)}
        missing = [nm for nm in names if nm not in index]
        if missing:
            raise MessageError(f"JointState lacks joints {missing}; it has {msg_names}")
        order = [index[nm] for nm in names]
        pos, cols = pos[order], [c[order] for c in cols]
    if not np.all(np.isfinite(pos)):
        raise MessageError(f"JointState.position has non-finite values: {pos.tolist()}")
    return pos, cols[0], cols[1]


def arrays_to_joint_state(names, position, velocity=None, effort=None, stamp=None) -> JointState:
    names = list(names)
    msg = JointState()
    msg.header.stamp = _stamp(stamp)
    msg.name = names
    for field, values in (("position", position), ("velocity", velocity), ("effort", effort)):
        if values is None:
            continue
        v = np.asarray(values, dtype=np.float64).ravel()
        if v.shape[0] != len(names):
            raise MessageError(f"{field} has {v.shape[0]} values for {len(names)} joints")
        setattr(msg, field, v.tolist())
    return msg


# ---------------------------------------------------------------------------------------------
# PoseStamped (quaternions x, y, z, w as in geometry_msgs)
# ---------------------------------------------------------------------------------------------

def pose_to_pos_quat(msg: PoseStamped) -> tuple[np.ndarray, np.ndarray]:
    p, q = msg.pose.position, msg.pose.orientation
    pos = np.array([p.x, p.y, p.z], dtype=np.float64)
    quat = np.array([q.x, q.y, q.z, q.w], dtype=np.float64)
    if not (np.all(np.isfinite(pos)) and np.all(np.isfinite(quat))):
        raise MessageError(f"PoseStamped has non-finite values: position={pos.tolist()} "
                           f"orientation={quat.tolist()}")
    norm = float(np.linalg.norm(quat))
    if not math.isclose(norm, 1.0, abs_tol=1e-3):
        raise MessageError(f"PoseStamped orientation is not a unit quaternion (norm {norm:.4f})")
    return pos, quat / norm


def pos_quat_to_pose(pos, quat, frame_id: str, stamp=None) -> PoseStamped:
    pos = np.asarray(pos, dtype=np.float64).ravel()
    quat = np.asarray(quat, dtype=np.float64).ravel()
    if pos.shape != (3,) or quat.shape != (4,):
        raise MessageError(f"pose needs 3 position and 4 quaternion values, got {pos.shape[0]} "
                           f"and {quat.shape[0]}")
    norm = float(np.linalg.norm(quat))
    if not np.isfinite(norm) or norm < 1e-9 or not np.all(np.isfinite(pos)):
        raise MessageError(f"pose is not finite / quaternion is zero: {pos.tolist()} "
                           f"{quat.tolist()}")
    quat = quat / norm
    msg = PoseStamped()
    msg.header.stamp = _stamp(stamp)
    msg.header.frame_id = frame_id
    msg.pose.position.x, msg.pose.position.y, msg.pose.position.z = (float(v) for v in pos)
    o = msg.pose.orientation
    o.x, o.y, o.z, o.w = (float(v) for v in quat)
    return msg


# ---------------------------------------------------------------------------------------------
# JSON on std_msgs/String
# ---------------------------------------------------------------------------------------------

#: A whole JSON string (escapes included) or one bracket outside strings.
_JSON_TOKEN = re.compile(r'"(?:[^"\\]|\\[\s\S])*"|[\[\]{}]')


def decode_json(text: str, what: str = "JSON") -> object:
    """``json.loads`` for text that arrived on a topic, within ``contract.JSON_MAX_CHARS`` and
    ``contract.JSON_MAX_DEPTH``. The depth is counted before decoding (brackets outside
    strings, one linear scan), since the decoder's own recursion on ``[[[[...`` ends in a
    RecursionError that no caller expects. Raises MessageError naming ``what``."""
    if not isinstance(text, str):
        raise MessageError(f"{what}: expected a JSON string, got {type(text).__name__}")
    if len(text) > contract.JSON_MAX_CHARS:
        raise MessageError(f"{what}: {len(text)} characters, more than the "
                           f"{contract.JSON_MAX_CHARS} allowed")
    depth = 0
    for m in _JSON_TOKEN.finditer(text):
        c = m.group()
        if c in "[{":
            depth += 1
            if depth > contract.JSON_MAX_DEPTH:
                raise MessageError(f"{what}: nested deeper than {contract.JSON_MAX_DEPTH} "
                                   f"levels at character {m.start()}")
        elif c in "]}":
            depth -= 1
    try:
        return json.loads(text)
    except (ValueError, RecursionError) as e:
        raise MessageError(f"{what} {text[:80]!r}: {e}") from None


# ---------------------------------------------------------------------------------------------
# Readable form (topic echo): fields as nested dicts, large arrays and images summarised
# ---------------------------------------------------------------------------------------------

@dataclass(frozen=True)
class ControllerState:
    """What /dsp_controller/state (std_msgs/String, JSON) says: the action running or last run,
    its status (``running``, ``done``, ``failed_*``, ...) and how many actions were started."""

    symbol: str | None
    status: str
    executed: int

    @property
    def failed(self) -> bool:
        return self.status.startswith("failed")


def controller_state_from_msg(msg) -> ControllerState:
    st = decode_json(msg.data, "controller state")
    try:
        symbol = st.get("symbol")
        if symbol is not None and not isinstance(symbol, str):
            raise TypeError(f"symbol must be a string or null, got {symbol!r}")
        return ControllerState(symbol, str(st.get("status", "")), len(st.get("executed") or ()))
    except (ValueError, AttributeError, TypeError) as e:
        raise MessageError(f"controller state {msg.data[:80]!r}: {e}") from None


def _array_summary(values) -> str:
    a = np.asarray(values)
    if a.size and a.dtype.kind in "biuf":
        return (f"<{a.dtype}[{a.size}] min {a.min():.4g} max {a.max():.4g} "
                f"mean {a.astype(np.float64).mean():.4g}>")
    return f"<{len(values)} items>"


def readable(msg, max_array: int = 16):
    """A message as plain dicts/lists/scalars for printing. Sequences longer than ``max_array``
    become one summary string; an Image's pixels are summarised per encoding (or the reason they
    cannot be read)."""
    if hasattr(msg, "get_fields_and_field_types"):
        out = {}
        for name in msg.get_fields_and_field_types():
            value = getattr(msg, name)
            if isinstance(msg, Image) and name == "data":
                try:
                    px = image_to_array(msg)
                    out[name] = f"{_array_summary(px)} ({px.shape})"
                except MessageError as e:
                    out[name] = f"<{len(value)} bytes, unreadable: {e}>"
                continue
            out[name] = readable(value, max_array)
        return out
    if isinstance(msg, (bytes, bytearray)):
        if len(msg) == 1:  # a `byte` field, e.g. DiagnosticStatus.level
            return msg[0]
        return msg.hex() if len(msg) <= max_array else f"<{len(msg)} bytes>"
    if isinstance(msg, (list, tuple, np.ndarray)) or hasattr(msg, "typecode"):
        if len(msg) <= max_array:
            return [readable(v, max_array) for v in msg]
        if hasattr(msg[0], "get_fields_and_field_types"):
            return [readable(m, max_array) for m in msg[:max_array]] + [f"... {len(msg)} items"]
        return _array_summary(msg)
    if isinstance(msg, (np.floating, np.integer)):
        return msg.item()
    return msg

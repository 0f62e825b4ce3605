"""Small hand-made recordings for tests: the topics a teleoperation recording holds, written with
mcap_ros2's writer from plain arrays (schemas from the installed .msg files, as the recorder's).

Not a simulator: the caller gives the frames and states; this only puts them into an MCAP the
way the recorded graph would (header stamps = frame stamps, joint states at their own rate).
"""
from __future__ import annotations

from pathlib import Path

import numpy as np
from mcap.writer import CompressionType
from mcap_ros2.writer import Writer

from sil_common import contract
from sil_tools.recorder import message_definition

from recordings import reader as R

TYPES = {t.name: t.type for t in contract.TOPICS.values()}


def _stamp(ns: int) -> dict:
    return {"sec": int(ns) // 1_000_000_000, "nanosec": int(ns) % 1_000_000_000}


def _header(ns: int, frame_id: str = "") -> dict:
    return {"stamp": _stamp(ns), "frame_id": frame_id}


def _image(arr: np.ndarray, encoding: str, ns: int, frame_id: str) -> dict:
    arr = np.ascontiguousarray(arr)
    h, w = arr.shape[:2]
    return {"header": _header(ns, frame_id), "height": h, "width": w, "encoding": encoding,
            "is_bigendian": 0, "step": arr.nbytes // h, "data": arr.tobytes()}


def default_K(width: int, height: int) -> np.ndarray:
    f = 0.5 * width / np.tan(np.radians(30))
    return np.array([[f, 0, width / 2], [0, f, height / 2], [0, 0, 1]], np.float64)


def write_recording(path, stamps_ns, rgb, joint_positions, *, depth=None, object_poses=None,
                    joint_stamps_ns=None, depth_stamps_ns=None, K=None,
                    arm_commands=None, gripper_commands=None, twists=None,
                    teleop_gripper=None, skip_topics=(), run_info: dict | None = None,
                    rgb_encoding: str = "rgb8", chunk_size: int = 1 << 20) -> Path:
    """Write a recording of T colour frames.

    ``joint_positions`` is (N, 9) at ``joint_stamps_ns`` (default: the frame stamps);
    ``object_poses`` {name: (T, 7)} at the frame stamps; ``arm_commands`` [(ns, (7,))],
    ``gripper_commands`` [(ns, width)], ``twists`` [(ns, (6,))], ``teleop_gripper``
    [(ns, bool)]; ``skip_topics`` are left out (to make broken recordings)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    stamps_ns = [int(t) for t in stamps_ns]
    T, H, W = len(stamps_ns), rgb.shape[1], rgb.shape[2]
    joint_stamps_ns = stamps_ns if joint_stamps_ns is None else [int(t) for t in joint_stamps_ns]
    depth_stamps_ns = stamps_ns if depth_stamps_ns is None else [int(t) for t in depth_stamps_ns]
    K = default_K(W, H) if K is None else np.asarray(K, np.float64)
    events: list[tuple[int, str, dict]] = []
    for i, t in enumerate(stamps_ns):
        events.append((t, R.TOPIC_COLOR, _image(rgb[i], rgb_encoding, t,
                                                contract.CAMERA_FRAME)))
        events.append((t, R.TOPIC_INFO, {
            "header": _header(t, contract.CAMERA_FRAME), "height": H, "width": W,
            "distortion_model": "plumb_bob", "d": [0.0] * 5, "k": K.ravel().tolist(),
            "r": np.eye(3).ravel().tolist(),
            "p": np.hstack([K, np.zeros((3, 1))]).ravel().tolist(),
            "binning_x": 0, "binning_y": 0,
            "roi": {"x_offset": 0, "y_offset": 0, "height": 0, "width": 0, "do_rectify": False}}))
        if object_poses is not None:
            poses = [dict(zip(("position", "orientation"), (
                dict(zip("xyz", map(float, object_poses[n][i][:3]))),
                dict(zip("xyzw", map(float, object_poses[n][i][3:]))))))
                for n in contract.PERCEIVED_OBJECTS]
            events.append((t, R.TOPIC_POSES, {"header": _header(t, contract.BASE_FRAME),
                                              "poses": poses}))
    if depth is not None:
        for i, t in enumerate(depth_stamps_ns):
            events.append((t, R.TOPIC_DEPTH, _image(np.asarray(depth[i], np.float32), "32FC1", t,
                                                    contract.CAMERA_FRAME)))
    for t, q in zip(joint_stamps_ns, np.asarray(joint_positions, np.float64)):
        events.append((t, R.TOPIC_JOINTS, {"header": _header(t), "name": list(R.JOINTS),
                                           "position": q.tolist(), "velocity": [], "effort": []}))
    for t, q in arm_commands or ():
        events.append((t, R.TOPIC_TRAJ, {
            "header": _header(t), "joint_names": list(contract.ARM_JOINTS),
            "points": [{"positions": list(map(float, q)), "velocities": [], "accelerations": [],
                        "effort": [], "time_from_start": {"sec": 0, "nanosec": 50_000_000}}]}))
    for t, w in gripper_commands or ():
        events.append((t, R.TOPIC_GRIPPER, {"data": float(w)}))
    for t, v in twists or ():
        events.append((t, R.TOPIC_TWIST, {"linear": dict(zip("xyz", map(float, v[:3]))),
                                          "angular": dict(zip("xyz", map(float, v[3:])))}))
    for t, b in teleop_gripper or ():
        events.append((t, R.TOPIC_TELEOP_GRIPPER, {"data": bool(b)}))
    events.sort(key=lambda e: e[0])
    with open(path, "wb") as fh:
        writer = Writer(fh, chunk_size=chunk_size, compression=CompressionType.ZSTD)
        schemas = {}
        seq: dict[str, int] = {}
        for t, topic, msg in events:
            if topic in skip_topics:
                continue
            type_name = TYPES[topic]
            if type_name not in schemas:
                schemas[type_name] = writer.register_msgdef(type_name,
                                                            message_definition(type_name))
            writer.write_message(topic, schemas[type_name], msg, log_time=t,
                                 sequence=seq.get(topic, 0))
            seq[topic] = seq.get(topic, 0) + 1
        if run_info:
            writer._writer.add_metadata("run", {str(k): str(v) for k, v in run_info.items()})
        writer.finish()
    return path


def demo_arrays(T: int = 30, size: int = 16, t0_ns: int = 5_000_000_000, seed: int = 0) -> dict:
    """Distinct frames (frame i's pixels encode i), a smooth joint path, ball and cup poses."""
    rng = np.random.default_rng(seed)
    period = int(1e9 / contract.CAMERA_HZ)
    stamps = t0_ns + period * np.arange(T, dtype=np.int64)
    rgb = rng.integers(0, 255, (T, size, size, 3), dtype=np.uint8)
    rgb[:, 0, 0, 0] = np.arange(T) % 256
    depth = (0.5 + 0.01 * np.arange(T)[:, None, None] + np.zeros((T, size, size))).astype(np.float32)
    s = np.linspace(0, 1, T)[:, None]
    home = np.array([0.0, -0.785, 0.0, -2.356, 0.0, 1.571, 0.785])
    arm = home + 0.3 * np.sin(np.pi * s) * np.array([1, 0.5, -0.3, 0.4, 0.2, -0.2, 0.1])
    fingers = np.where(s < 0.5, 0.04, 0.012) * np.ones((T, 2))
    poses = {n: np.full((T, 7), np.nan) for n in contract.PERCEIVED_OBJECTS}
    poses["ball"] = np.hstack([0.5 + 0.1 * s, 0 * s, 0.03 + 0 * s, np.zeros((T, 3)), np.ones((T, 1))])
    poses["cup"] = np.tile([0.6, 0.2, 0.05, 0, 0, 0, 1.0], (T, 1))
    poses["cup"][:3] = np.nan  # not seen at first
    return {"stamps_ns": stamps, "rgb": rgb, "depth": depth,
            "joint_positions": np.hstack([arm, fingers]), "object_poses": poses}

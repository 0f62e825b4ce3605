"""recordings.reader on hand-made MCAP recordings: the frames, joint states, depth, perceived
poses and commands come back as written, and each broken recording is refused with an error
naming the file and the fault. No ROS."""
import numpy as np
import pytest

from recordings import reader as R
from recordings import synth
from sil_common import contract


@pytest.fixture()
def demo():
    return synth.demo_arrays(T=30, size=16)


def _write(path, d, **kw):
    args = dict(depth=d["depth"], object_poses=d["object_poses"],
                joint_positions=d["joint_positions"])
    args.update(kw)
    return synth.write_recording(path, d["stamps_ns"], d["rgb"], **args)


def test_round_trip_frames_depth_joints_poses_commands(tmp_path, demo):
    d = demo
    period = int(1e9 / contract.CAMERA_HZ)
    # Joint states at their own rate (~60 Hz) and phase, as a driver publishes them.
    jt = d["stamps_ns"][0] - 20_000_000 + 16_666_667 * np.arange(200)
    s = (jt - d["stamps_ns"][0]) / (period * 29)
    q = np.interp(s, np.linspace(0, 1, 30), np.arange(30))[:, None] * np.ones((1, 9))
    st = d["stamps_ns"]
    path = _write(tmp_path / "ep.mcap", d, joint_stamps_ns=jt, joint_positions=q,
                  arm_commands=[(st[1], np.arange(7) * 0.1), (st[2], np.arange(7) * 0.2)],
                  gripper_commands=[(st[3], 0.01)], twists=[(st[4], [0.1, 0, 0, 0, 0, 0.2])],
                  teleop_gripper=[(st[5], True), (st[9], False)], run_info={"task": "ABC"})
    r = R.read_recording(path)
    assert r.frames == 30 and r.task == "ABC"
    assert np.array_equal(r.frame_stamps_ns, d["stamps_ns"])
    assert np.array_equal(r.rgb, d["rgb"])
    assert r.depth.dtype == np.float32 and np.array_equal(r.depth, d["depth"])
    assert r.joint_names == contract.ARM_JOINTS + contract.FINGER_JOINTS
    # Each frame gets the nearest joint state: the value at that time within one sample.
    assert np.max(np.abs(r.joint_positions[:, 0] - np.arange(30))) < 0.17
    assert np.allclose(r.gripper_width, r.joint_positions[:, 7] + r.joint_positions[:, 8])
    assert np.allclose(r.object_poses["ball"], d["object_poses"]["ball"])
    assert np.isnan(r.object_poses["cup"][:3]).all() and np.isfinite(r.object_poses["cup"][3:]).all()
    assert np.isnan(r.object_poses["block_red"]).all()
    assert set(r.object_poses) == set(contract.PERCEIVED_OBJECTS)
    assert r.camera_info.width == 16 and r.camera_info.frame_id == contract.CAMERA_FRAME
    assert np.allclose(r.camera_info.K, synth.default_K(16, 16))
    c = r.commands
    assert c.arm_stamps_ns.tolist() == [st[1], st[2]]
    assert np.allclose(c.arm_positions[1], np.arange(7) * 0.2)
    assert c.gripper_width.tolist() == [0.01] and c.gripper_stamps_ns.tolist() == [st[3]]
    assert np.allclose(c.twist, [[0.1, 0, 0, 0, 0, 0.2]])
    assert c.teleop_gripper_close.tolist() == [True, False]


def test_lazy_reading_and_bgr(tmp_path, demo):
    path = _write(tmp_path / "ep.mcap", demo, rgb_encoding="bgr8", depth=None)
    r = R.read_recording(path, images=False)
    assert r.rgb is None and r.depth is None and r.frames == 30
    assert np.array_equal(R.read_frame_stamps(path), demo["stamps_ns"])
    it = R.iter_frames(path)
    i, stamp, img = next(it)
    assert (i, stamp) == (0, demo["stamps_ns"][0])
    assert np.array_equal(img, demo["rgb"][0][..., ::-1])  # written as bgr8, read back as rgb
    assert R.read_recording(path).depth is None


@pytest.mark.parametrize("topic", R.REQUIRED_TOPICS)
def test_missing_topic_is_named(tmp_path, demo, topic):
    path = _write(tmp_path / "ep.mcap", demo, skip_topics=(topic,))
    with pytest.raises(R.RecordingError, match=rf"ep\.mcap: topic {topic} \[.*\] is missing"):
        R.read_recording(path)


def test_camera_gap_names_time_and_length(tmp_path, demo):
    st = demo["stamps_ns"].copy()
    st[12:] += 300_000_000      # 0.4 s between frames 11 and 12
    path = _write(tmp_path / "gap.mcap", {**demo, "stamps_ns": st})
    with pytest.raises(R.RecordingError,
                       match=r"gap\.mcap: camera gap of 0\.400 s after frame 11 at t=1\.10 s"):
        R.read_recording(path)
    # 2x the period is jitter, not a gap
    st = demo["stamps_ns"].copy()
    st[12:] += 100_000_000
    assert R.read_recording(_write(tmp_path / "ok.mcap", {**demo, "stamps_ns": st})).frames == 30


def test_stamps_going_back_refused(tmp_path, demo):
    st = demo["stamps_ns"].copy()
    st[20:] -= 100_000_000      # frame 20 repeats frame 19's stamp
    with pytest.raises(R.RecordingError, match=r"colour frame 20 .* does not come after frame 19"):
        R.read_recording(_write(tmp_path / "back.mcap", {**demo, "stamps_ns": st}))


def test_unpairable_joint_states_name_the_frame(tmp_path, demo):
    st = demo["stamps_ns"]
    path = _write(tmp_path / "j.mcap", demo, joint_stamps_ns=st[:10],
                  joint_positions=demo["joint_positions"][:10])
    with pytest.raises(R.RecordingError, match=r"j\.mcap: colour frame 10 at t=1\.00 s .* no "
                                               r"/joint_states message within 0\.05 s"):
        R.read_recording(path)
    # joint states 30 ms off still pair (tolerance 50 ms)
    path = _write(tmp_path / "j2.mcap", demo, joint_stamps_ns=st + 30_000_000)
    assert np.allclose(R.read_recording(path).joint_positions, demo["joint_positions"])


def test_depth_not_paired_with_colour(tmp_path, demo):
    path = _write(tmp_path / "d.mcap", demo, depth_stamps_ns=demo["stamps_ns"] + 40_000_000)
    with pytest.raises(R.RecordingError, match=r"d\.mcap: colour frame 0 .* has no depth image "
                                               r"within 0\.02 s"):
        R.read_recording(path)
    # Without depth the same recording reads.
    assert R.read_recording(path, depth=False).depth is None


def test_truncated_mcap_is_refused_saying_what_is_readable(tmp_path, demo):
    path = _write(tmp_path / "full.mcap", demo, chunk_size=4096)
    data = path.read_bytes()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(data[:len(data) * 2 // 3])
    with pytest.raises(R.RecordingError, match=r"cut\.mcap: truncated MCAP") as e:
        R.read_recording(cut)
    n = int(str(e.value).split(" colour frames")[0].rsplit(" ", 1)[1])
    assert 0 < n < 30, e.value


def test_missing_and_not_mcap(tmp_path):
    with pytest.raises(R.RecordingError, match=r"nope\.mcap: no such recording"):
        R.read_recording(tmp_path / "nope.mcap")
    (tmp_path / "x.mcap").write_text("hello")
    with pytest.raises(R.RecordingError, match=r"x\.mcap: not an MCAP file"):
        R.read_recording(tmp_path / "x.mcap")


def test_frames_before_the_first_joint_state_are_dropped_by_every_reader(tmp_path, demo):
    # A recorder subscribes to each topic on its own: its first camera frames can come before
    # the arm's first joint state (seen: frame 0, 0.067 s before it). Every reader drops the
    # same frames, so labels made on one reader's frames fit the others'.
    st = demo["stamps_ns"]
    path = _write(tmp_path / "late.mcap", demo, joint_stamps_ns=st[2:],
                  joint_positions=demo["joint_positions"][2:])
    r = R.read_recording(path)
    assert r.frames == 28 and np.array_equal(r.frame_stamps_ns, st[2:])
    assert np.array_equal(r.rgb, demo["rgb"][2:])
    assert np.allclose(r.joint_positions, demo["joint_positions"][2:])
    assert np.array_equal(R.read_frame_stamps(path), st[2:])
    assert [i for i, _, _ in R.iter_frames(path)] == list(range(28))
    assert [t for _, t, _ in R.iter_frames(path)] == st[2:].tolist()
    # More than edge_trim_s (1 s) of frames without joint states is no start-up edge.
    path = _write(tmp_path / "late2.mcap", demo, joint_stamps_ns=st[15:],
                  joint_positions=demo["joint_positions"][15:])
    with pytest.raises(R.RecordingError, match=r"late2\.mcap: colour frame 0 .* no "
                                               r"/joint_states message"):
        R.read_recording(path)


def test_a_last_frame_without_its_depth_image_is_dropped_alike(tmp_path, demo):
    st = demo["stamps_ns"]
    path = _write(tmp_path / "d_end.mcap", demo, depth=demo["depth"][:-1],
                  depth_stamps_ns=st[:-1])
    r = R.read_recording(path)
    assert r.frames == 29 and np.array_equal(r.depth, demo["depth"][:-1])
    assert R.read_recording(path, images=False).frames == 29
    assert np.array_equal(R.read_frame_stamps(path), st[:-1])

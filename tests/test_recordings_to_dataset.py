"""recordings.to_dataset: hand-made recordings + labels files become data set episodes that
sil_common.dataset reads back as recorded; bad recordings are left out with their reasons; a
rerun skips what is done and refuses a changed or different recordings set. No ROS."""
import json
from pathlib import Path

import numpy as np
import pytest

from recordings import synth, to_dataset as TD
from sil_common import labels as L
from sil_common.dataset import Dataset

SYMS = "_" * 5 + "H" * 8 + "C" * 12 + "#" * 5
ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def cfg():
    return TD.config_from_perception_yaml(ROOT / "config" / "perception.yaml")


def _episode(dir_, name, d, syms=SYMS, task="C", label_stamps=None, by="auto", **kw):
    path = synth.write_recording(dir_ / f"{name}.mcap", d["stamps_ns"], d["rgb"],
                                 d["joint_positions"], depth=d["depth"],
                                 object_poses=d["object_poses"], **kw)
    stamps = tuple(int(t) for t in (d["stamps_ns"] if label_stamps is None else label_stamps))
    L.save(L.labels_path(path), L.Labels(path.name, task, stamps,
                                         L.segments_from_frames(syms, [by] * len(syms))))
    return path


def test_round_trip_through_dataset(tmp_path, cfg, capsys):
    d = synth.demo_arrays(T=30, size=16)
    rec = tmp_path / "rec"
    for k in range(3):
        _episode(rec, f"C-{k:04d}", d, by="person" if k == 0 else "auto")
    out = tmp_path / "out"
    assert TD.main([str(rec), "--out", str(out), "--perception-config",
                    str(ROOT / "config" / "perception.yaml")]) == 0
    line = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert line["sequences"] == 3 and line["frames"] == 90 and line["left_out"] == []
    assert line["out"] == str(out) and line["wall_s"] >= 0
    ds = Dataset(out)
    refs = ds.episodes()
    assert sorted(r.id for r in refs) == ["C-0000", "C-0001", "C-0002"]
    assert sorted(r.split for r in refs) == ["test", "train", "val"]  # 80/10/10 of 3
    ref = next(r for r in refs if r.id == "C-0000")
    ref.verify()
    assert ref.labels == SYMS and ref.info["label_source"] == "labels_file"
    assert ref.plan == ["C"] and ref.scenario == {}
    assert ref.meta["recording"] == "C-0000.mcap" and ref.meta["label_frames_by"]["person"] == 30
    assert len(ref.meta["recording_sha256"]) == 64
    rec_ = ref.load_record()
    assert np.array_equal(rec_.rgb, d["rgb"])
    assert np.allclose(rec_.depth, d["depth"], atol=1e-3)
    assert np.allclose(rec_.joint_positions, d["joint_positions"], atol=1e-6)
    assert np.allclose(rec_.stamps, d["stamps_ns"] * 1e-9)
    assert rec_.object_poses == {}  # no ground truth from a recording
    assert np.allclose(rec_.K, synth.default_K(16, 16))
    assert np.allclose(rec_.T_base_camera, cfg.T_base_camera())
    assert np.allclose(rec_.T_base_camera[:3, 3], cfg.camera_position)
    from dsp_primitives.kinematics import PandaKinematics
    p, _ = PandaKinematics().fk(d["joint_positions"][7, :7])
    assert np.allclose(rec_.ee_pose[7, :3], p, atol=1e-5)
    assert np.allclose(np.linalg.norm(rec_.ee_pose[:, 3:], axis=1), 1, atol=1e-5)
    assert (out / "stats.md").is_file() and (out / "figures" / "samples_C.png").is_file()


def test_plan_from_labels():
    assert TD.plan_from_labels("ABC", "__GGAA__HHBB_HHCC##") == ["A", "B", "C"]
    assert TD.plan_from_labels("BLOCKS", "_YY_GG__B_") == ["Y", "G", "B"]


def test_bad_recordings_left_out_with_reasons(tmp_path, cfg):
    d = synth.demo_arrays(T=30, size=16)
    rec = tmp_path / "rec"
    _episode(rec, "C-good", d)
    _episode(rec, "C-nojoints", d, skip_topics=("/joint_states",))
    st = d["stamps_ns"].copy()
    st[12:] += 300_000_000
    _episode(rec, "C-gap", {**d, "stamps_ns": st})
    _episode(rec, "C-shifted", d, label_stamps=d["stamps_ns"] + 1)
    _episode(rec, "C-short", d, syms=SYMS[:20], label_stamps=d["stamps_ns"][:20])
    synth.write_recording(rec / "C-nolabels.mcap", d["stamps_ns"], d["rgb"],
                          d["joint_positions"])
    p = _episode(rec, "C-cut", d, chunk_size=4096)
    p.write_bytes(p.read_bytes()[:p.stat().st_size // 2])
    res = TD.run(rec, tmp_path / "out", cfg, figures=False, progress=False)
    why = {x["recording"]: x["reason"] for x in res["left_out"]}
    assert res["sequences"] == 1 and set(why) == {"C-nojoints.mcap", "C-gap.mcap",
                                                  "C-shifted.mcap", "C-short.mcap",
                                                  "C-nolabels.mcap", "C-cut.mcap"}
    assert "C-nojoints.mcap: topic /joint_states" in why["C-nojoints.mcap"]
    assert "C-gap.mcap: camera gap of 0.400 s" in why["C-gap.mcap"]
    assert "C-shifted.labels.json does not match C-shifted.mcap: frame 0 stamp" in \
        why["C-shifted.mcap"]
    assert "C-short.labels.json does not match C-short.mcap: 20 frames, the recording has 30" \
        in why["C-short.mcap"]
    assert "no labels file C-nolabels.labels.json" in why["C-nolabels.mcap"]
    assert "C-cut.mcap: truncated MCAP" in why["C-cut.mcap"]
    assert [r.id for r in Dataset(tmp_path / "out").episodes()] == ["C-good"]


def test_resume_skips_done_and_refuses_changes(tmp_path, cfg):
    d = synth.demo_arrays(T=30, size=16)
    rec, out = tmp_path / "rec", tmp_path / "out"
    for k in range(4):
        _episode(rec, f"C-{k:04d}", d)
    first = TD.run(rec, out, cfg, figures=False, progress=False)
    assert (first["written"], first["skipped_done"]) == (4, 0)
    ds = Dataset(out)
    splits = {r.id: r.split for r in ds.episodes()}
    mtimes = {r.id: (r.path / "rgb.npz").stat().st_mtime_ns for r in ds.episodes()}
    # a killed writer's leftovers go away; finished episodes are kept untouched
    (out / "train" / ".tmp-C-0000-x").mkdir(parents=True)
    again = TD.run(rec, out, cfg, figures=False, progress=False)
    assert (again["written"], again["skipped_done"], again["sequences"]) == (0, 4, 4)
    assert not (out / "train" / ".tmp-C-0000-x").exists()
    assert {r.id: (r.path / "rgb.npz").stat().st_mtime_ns for r in ds.episodes()} == mtimes
    # splits depend on the ids alone: another OUT gets the same ones
    other = TD.run(rec, tmp_path / "out2", cfg, figures=False, progress=False)
    assert {r.id: r.split for r in Dataset(tmp_path / "out2").episodes()} == splits
    assert other["written"] == 4
    # a labels file edited after conversion: refused, never mixed
    lab = L.load(rec / "C-0001.labels.json")
    L.save(rec / "C-0001.labels.json",
           L.Labels(lab.recording, "C", lab.frame_stamps_ns,
                    L.segments_from_frames("_" * 30, ["person"] * 30)))
    with pytest.raises(TD.ConvertError, match=r"C-0001: made from other contents of "
                                              r"C-0001\.mcap or C-0001\.labels\.json"):
        TD.run(rec, out, cfg, figures=False, progress=False)
    # another recordings set into the same OUT: refused
    _episode(rec, "C-0009", d)
    with pytest.raises(TD.ConvertError, match=r"meta\.json belongs to another data set"):
        TD.run(rec, out, cfg, figures=False, progress=False)


def test_bad_output_and_config(tmp_path):
    with pytest.raises(TD.ConvertError, match=r"nope: no such recordings directory"):
        TD.run(tmp_path / "nope", tmp_path / "o", TD.ConvertConfig((0, 0, 1), (0, 0, 0, 1)))
    (tmp_path / "p.yaml").write_text("perception:\n  ros__parameters:\n    objects: [cup]\n")
    with pytest.raises(TD.ConvertError, match=r"p\.yaml: no perception camera_position"):
        TD.config_from_perception_yaml(tmp_path / "p.yaml")
    with pytest.raises(ValueError, match="camera_quat needs a unit quaternion"):
        TD.ConvertConfig((0, 0, 1), (0, 0, 0, 2))

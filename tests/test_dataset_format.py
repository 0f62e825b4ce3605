"""On-disk data set format: round trip, lazy refs, splits, atomic writes, clear errors."""
import json
import os
from collections import Counter

import numpy as np
import pytest

from sil_common.dataset import (FORMAT_VERSION, Dataset, DatasetError, EpisodeRecord,
                                assign_splits)


def make_record(task="ABC", T=12, seed=0, blocks=False, depth=True, hw=(16, 20)):
    """A small synthetic episode with every field filled (also used by the datagen tests)."""
    rng = np.random.default_rng(seed)
    H, W = hw
    if blocks:
        labels = ("_" * (T // 3) + "Y" * (T // 3)).ljust(T, "G")
        plan = ["Y", "G", "R", "P", "B"]
    else:
        labels = ("_" + "G" * (T // 3)).ljust(T - 1, "A") + "#"
        plan = ["A", "B", "C"] if task == "ABC" else ["C"]
    n_imu = T * 10
    return EpisodeRecord(
        task="BLOCKS" if blocks else task,
        scenario={"task": task, "door": "open", "seed": seed},
        plan=plan, labels=labels,
        rgb=rng.integers(0, 255, (T, H, W, 3), dtype=np.uint8),
        stamps=np.arange(T) / 10.0 + 0.1,
        joint_positions=rng.normal(size=(T, 9)),
        ee_pose=rng.normal(size=(T, 7)),
        object_poses={"cup": rng.normal(size=(T, 7)), "ball": rng.normal(size=(T, 7))},
        K=np.array([[100.0, 0, W / 2], [0, 100.0, H / 2], [0, 0, 1]]),
        T_base_camera=np.eye(4),
        depth=rng.uniform(0.3, 2.0, (T, H, W)).astype(np.float32) if depth else None,
        block_states={"block_yellow": rng.normal(size=(n_imu, 13)),
                      "block_green": rng.normal(size=(n_imu, 13))} if blocks else None,
        imu_hz=100.0 if blocks else None,
        imu_labels=labels if blocks else None,
        meta={"seed": seed, "success": True},
    )


@pytest.fixture
def ds(tmp_path):
    return Dataset.create(tmp_path / "set", {"seed": 3, "scale": "tiny", "config": {"a": 1}})


def test_round_trip(ds):
    rec = make_record(T=12)
    blk = make_record(T=9, blocks=True, depth=False, seed=1)
    ds.write("train", "ABC-0000", rec)
    ds.write("test", "BLOCKS-0000", blk)
    ds2 = Dataset(ds.root)
    assert ds2.meta["version"] == FORMAT_VERSION and ds2.meta["seed"] == 3
    (ref,) = ds2.episodes("train")
    assert (ref.id, ref.task, ref.length, ref.labels, ref.plan) == \
        ("ABC-0000", "ABC", 12, rec.labels, rec.plan)
    np.testing.assert_array_equal(ref.load_rgb(), rec.rgb)
    depth = ref.load_depth()
    assert depth.dtype == np.float16
    np.testing.assert_allclose(depth, rec.depth, rtol=1e-3)
    s = ref.load_states()
    np.testing.assert_allclose(s["stamps"], rec.stamps)
    np.testing.assert_allclose(s["object_poses"]["cup"], rec.object_poses["cup"], rtol=1e-6)
    np.testing.assert_allclose(s["K"], rec.K)
    # The joint positions alone (what the joint-state sequence models read), same values.
    np.testing.assert_array_equal(ref.load_joint_positions(), s["joint_positions"])
    np.testing.assert_allclose(ref.load_joint_positions(), rec.joint_positions, rtol=1e-6)
    back = ref.load_record()
    assert back.labels == rec.labels and back.scenario == rec.scenario
    ref.verify()
    (bref,) = ds2.episodes(task="BLOCKS")
    assert bref.imu_labels == blk.imu_labels and bref.labels == blk.imu_labels
    assert bref.info["label_source"] == "imu"
    bs = bref.load_states()
    assert bs["imu_hz"] == 100.0
    np.testing.assert_array_equal(bs["block_states"]["block_green"],
                                  blk.block_states["block_green"])
    with pytest.raises(DatasetError, match="without depth"):
        bref.load_depth()
    assert [r.id for r in ds2.episodes()] == ["ABC-0000", "BLOCKS-0000"]


def test_leftover_temp_dir_is_ignored_and_cleaned(ds):
    ds.write("train", "ABC-0000", make_record())
    half = ds.root / "train" / ".tmp-ABC-0001-xyz"
    half.mkdir()
    (half / "rgb.npz").write_bytes(b"half written")
    assert [r.id for r in ds.episodes("train")] == ["ABC-0000"]
    assert ds.clean_temp() == 1 and not half.exists()
    assert ds.has("train", "ABC-0000") and not ds.has("train", "ABC-0001")


def test_failed_write_leaves_nothing(ds, monkeypatch):
    def boom(*a, **k):
        raise OSError("disk full")
    monkeypatch.setattr(np, "savez_compressed", boom)
    with pytest.raises(OSError, match="disk full"):
        ds.write("val", "ABC-0002", make_record())
    assert list((ds.root / "val").iterdir()) == []


def test_corrupt_and_missing_files_name_the_file(ds):
    ref = ds.write("train", "ABC-0000", make_record())
    rgb = ref.path / "rgb.npz"
    data = rgb.read_bytes()
    rgb.write_bytes(data[: len(data) // 2])
    with pytest.raises(DatasetError, match=r"corrupt file .*rgb\.npz"):
        ref.load_rgb()
    rgb.write_bytes(b"x" * len(data))  # same size, garbage content
    with pytest.raises(DatasetError, match=r"corrupt file .*rgb\.npz"):
        ref.load_rgb()
    with pytest.raises(DatasetError, match="sha256"):
        ref.verify()
    os.remove(ref.path / "states.npz")
    with pytest.raises(DatasetError, match=r"missing file .*states\.npz"):
        ref.load_states()
    with pytest.raises(DatasetError, match=r"missing file .*states\.npz"):
        ref.load_joint_positions()
    (ref.path / "episode.json").write_text("{not json")
    with pytest.raises(DatasetError, match=r"corrupt file .*episode\.json"):
        ds.episodes()


def test_wrong_version_and_identity(ds, tmp_path):
    meta = json.loads((ds.root / "meta.json").read_text())
    meta["version"] = FORMAT_VERSION + 1
    (ds.root / "meta.json").write_text(json.dumps(meta))
    with pytest.raises(DatasetError, match="format version"):
        Dataset(ds.root)
    with pytest.raises(DatasetError, match=r"missing file .*meta\.json"):
        Dataset(tmp_path / "nothing")
    other = Dataset.create(tmp_path / "b", {"seed": 1, "scale": "tiny"})
    assert Dataset.create(other.root, {"seed": 1, "scale": "tiny"}).meta["seed"] == 1
    with pytest.raises(DatasetError, match="another data set"):
        Dataset.create(other.root, {"seed": 2, "scale": "tiny"})


def test_record_validation():
    with pytest.raises(ValueError, match="EpisodeRecord.rgb"):
        make_record().__class__(**{**make_record().__dict__, "rgb": np.zeros((3, 4, 4, 3))})
    with pytest.raises(ValueError, match=r"labels: symbols \['Z'\]"):
        EpisodeRecord(**{**make_record().__dict__, "labels": "Z" * 12})
    with pytest.raises(ValueError, match="ee_pose"):
        EpisodeRecord(**{**make_record().__dict__, "ee_pose": np.zeros((11, 7))})
    with pytest.raises(ValueError, match="plan"):
        EpisodeRecord(**{**make_record().__dict__, "plan": ["E"]})


def test_splits_are_deterministic_80_10_10():
    s = assign_splits(200, seed=5)
    assert Counter(s) == {"train": 160, "val": 20, "test": 20}
    assert s == assign_splits(200, seed=5) and s != assign_splits(200, seed=6)
    assert Counter(assign_splits(4, seed=0)) == {"train": 2, "val": 1, "test": 1}
    with pytest.raises(ValueError, match="fractions"):
        assign_splits(10, 0, (0.5, 0.5, 0.5))

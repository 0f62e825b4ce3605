"""Data generation driver with a fake episode generator (no simulator): sizes, splits,
resumability, determinism across 1 and 2 processes, discards, stats, figures, IMU wiring."""
import json
import shutil

import numpy as np
import pytest

from sil_common import contract
from sil_common.dataset import Dataset, DatasetError, EpisodeRecord
from sim_bridge.offline import datagen
from sim_bridge.offline.datagen import Backend, GenConfig, generate
from sim_bridge.imu import ImuConfig, label_from_states
from test_imu_labeller import block_motion

IMU_HZ = 100.0


def fake_sample_scenario(task, rng):
    region = {"C": "front", "ABC": "inside", "ABCD": "inside"}.get(task)
    regions = {n: region or str(rng.choice(["front", "inside"])) for n in ("cup", "ball")}
    door = "open" if task != "ABCDEF" else str(rng.choice(["open", "closed"]))
    objs = {} if task == "BLOCKS" else {n: {"region": r} for n, r in regions.items()}
    return {"task": task, "door": door, "objects": objs, "seed": int(rng.integers(1 << 30))}


def fake_record_episode(scenario, plan, seed, config):
    """Labels from the plan; BLOCKS get block states that really move during their labels."""
    rng = np.random.default_rng(seed)
    if rng.random() < 0.25:
        return None                      # a failed demonstration
    if rng.random() < 0.03:
        raise RuntimeError("simulated crash")
    task = scenario["task"]
    if task == "BLOCKS":
        labels = "_" * 8 + "".join(b * int(rng.integers(14, 20)) + "_" * 6 for b in plan)
    else:
        labels = "__" + "".join(contract.APPROACH_OF[a] * 3 + a * int(rng.integers(4, 8))
                                for a in plan) + "###"
    T = len(labels)
    stamps = (np.arange(T) + 1) / 10.0
    table = contract.symbol_table_for(task)
    rgb = np.zeros((T, 24, 32, 3), np.uint8)
    rgb[..., 0] = np.array([table.index(s) * 20 for s in labels], np.uint8)[:, None, None]
    block_states = None
    if task == "BLOCKS":
        block_states = {}
        for sym, colour in contract.BLOCK_COLOURS.items():
            frames = [k for k, s in enumerate(labels) if s == sym]
            t1, t2 = stamps[frames[0]] - 0.1, stamps[frames[-1]]
            block_states[f"block_{colour}"] = block_motion(
                stamps[-1] + 0.5, [(t1, t2, (0.0, 0.25, 0.0), 0.3)],
                p0=(0.4, 0.1 * len(block_states), 0.02), hz=IMU_HZ)
    return EpisodeRecord(
        task=task, scenario=scenario, plan=plan, labels=labels, rgb=rgb, stamps=stamps,
        joint_positions=np.zeros((T, 9)), ee_pose=np.zeros((T, 7)),
        object_poses={"cup": np.zeros((T, 7))}, K=np.eye(3), T_base_camera=np.eye(4),
        depth=None, block_states=block_states, imu_hz=IMU_HZ if block_states else None,
        meta={"seed": seed, "success": True})


FAKE = Backend(fake_record_episode, fake_sample_scenario)


def _labels(root):
    return {r.id: (r.split, r.labels, r.plan) for r in Dataset(root).episodes()}


def test_tiny_set_sizes_splits_stats_and_figures(tmp_path):
    tasks = ("C", "ABCDEF", "BLOCKS")
    head = generate(tmp_path / "d", GenConfig("tiny", seed=1, jobs=1, tasks=tasks), FAKE,
                    progress=False)
    n = sum(datagen.SCALES["tiny"][t] for t in tasks)
    assert head["sequences"] == n and head["left_out"] == 0
    ds = Dataset(tmp_path / "d")
    refs = ds.episodes()
    assert len(refs) == n and head["frames"] == sum(r.length for r in refs)
    assert head["discarded"] == sum(r.meta["discarded"] for r in refs) > 0
    assert head["frames_per_s"] > 0
    for task in tasks:
        assert sorted(r.split for r in ds.episodes(task=task)) == ["test", "train", "val"]
    for r in refs:                         # the plan drove the labels: it is a valid order
        assert r.meta["discarded"] == r.meta["attempt"]
    blocks = ds.episodes(task="BLOCKS")
    assert all(r.info["label_source"] == "imu" for r in blocks)
    assert head["blocks_label_agreement"] > 0.85
    # the stored IMU labels are reproducible from the states and the documented noise stream
    st = blocks[0].load_states()
    imu_rng = np.random.default_rng(np.random.SeedSequence(blocks[0].meta["episode_seed"])
                                    .spawn(3)[2])
    assert blocks[0].imu_labels == label_from_states(st["block_states"], st["imu_hz"],
                                                     st["stamps"], ImuConfig(), imu_rng)
    stats = json.loads((ds.root / "stats.json").read_text())
    assert stats["families"]["Manipulation"]["tasks"] == 2
    assert stats["families"]["Blocks"]["sequences"] == 3
    assert "| Manipulation | 2 |" in (ds.root / "stats.md").read_text()
    for task in tasks:
        assert (ds.root / "figures" / f"samples_{task}.png").stat().st_size > 5000
    assert len(list((ds.root / "figures").glob("imu_BLOCKS-*.png"))) == 1
    assert ds.meta["last_run"]["sequences"] == n


def test_resume_remakes_only_what_is_missing_identically(tmp_path):
    cfg = GenConfig("tiny", seed=2, jobs=1, tasks=("ABCDEF", "BLOCKS"))
    generate(tmp_path / "d", cfg, FAKE, figures=False, progress=False)
    before = _labels(tmp_path / "d")
    gone = Dataset(tmp_path / "d").episodes(task="ABCDEF")[1]
    shutil.rmtree(gone.path)
    (gone.path.parent / f".tmp-{gone.id}-killed").mkdir()    # what a kill mid-write leaves
    head = generate(tmp_path / "d", cfg, FAKE, figures=False, progress=False)
    assert head["new_frames"] == gone.length
    assert _labels(tmp_path / "d") == before
    assert not list(gone.path.parent.glob(".tmp-*"))
    from sim_bridge.offline import dataset_stats
    assert dataset_stats.main([str(tmp_path / "d"), "--verify", "--no-figures"]) == 0
    (gone.path / "rgb.npz").write_bytes(b"corrupt")
    assert dataset_stats.main([str(tmp_path / "d"), "--verify", "--no-figures"]) == 2
    with pytest.raises(DatasetError, match="another data set"):
        generate(tmp_path / "d", GenConfig("tiny", seed=3, jobs=1, tasks=cfg.tasks), FAKE,
                 figures=False, progress=False)


def test_two_spawned_workers_make_the_same_data(tmp_path):
    tasks = ("C", "BLOCKS")
    generate(tmp_path / "one", GenConfig("tiny", seed=4, jobs=1, tasks=tasks), FAKE,
             figures=False, progress=False)
    head = generate(tmp_path / "two", GenConfig("tiny", seed=4, jobs=2, tasks=tasks), FAKE,
                    figures=False, progress=False)
    assert head["sequences"] == 6
    assert _labels(tmp_path / "one") == _labels(tmp_path / "two")
    a = Dataset(tmp_path / "one").episodes(task="BLOCKS")[0]
    b = Dataset(tmp_path / "two").episodes(task="BLOCKS")[0]
    np.testing.assert_array_equal(a.load_rgb(), b.load_rgb())


def test_episode_ids_and_seeds_are_deterministic():
    cfg = GenConfig("small", seed=7)
    jobs = datagen.plan_jobs(cfg)
    assert len(jobs) == 110 and jobs == datagen.plan_jobs(GenConfig("small", seed=7))
    assert sum(j["split"] == "test" for j in jobs if j["task"] == "C") == 2
    seeds = {datagen.episode_seed(7, j["task"], j["index"], a) for j in jobs for a in range(3)}
    assert len(seeds) == 3 * len(jobs)
    full = sum(datagen.SCALES["full"][t] for t in contract.MANIP_TASKS)
    assert full >= 791 and datagen.SCALES["full"]["BLOCKS"] >= 287


def test_bad_config_is_a_clear_error():
    with pytest.raises(ValueError, match="GenConfig.scale"):
        GenConfig("huge")
    with pytest.raises(ValueError, match="GenConfig.jobs"):
        GenConfig(jobs=0)
    with pytest.raises(ValueError, match="unknown task"):
        GenConfig(tasks=("ABX",))
    assert datagen.main(["--scale", "tiny", "--out", "/nonexistent/x", "--tasks", "ABX"]) == 2


def test_figure_frames_cover_every_action_run():
    from sim_bridge.offline.dataset_stats import sample_frames
    labels = "__HHHHCCCCCC###"
    idx = sample_frames(labels, 6)
    assert idx == sorted(idx) and len(idx) == 6
    assert {labels[i] for i in idx} == {"H", "C"}
    labels = "_YY_GG_BB_RR_PP_" + "B" * 10
    # six action runs, five frames: the long blue run and the first four short ones
    assert "".join(labels[i] for i in sample_frames(labels, 5)) == "YGBRB"
    assert sample_frames("_____", 3) == [0, 2, 4]

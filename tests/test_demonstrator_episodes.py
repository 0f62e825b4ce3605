"""The scripted demonstrator: recorded episodes, their labels, discarding failures."""
import numpy as np
import pytest

from sil_common import contract
from sil_common.dataset import EpisodeRecord
from sim_bridge import goals, imu
from sim_bridge.demonstrator import DemoConfig, _demonstrator, record_episode
from sim_bridge.scenario import from_dict


def compact(labels: str) -> str:
    return "".join(c for i, c in enumerate(labels) if i == 0 or labels[i - 1] != c)


def c_scene():
    return from_dict({"task": "C", "seed": 5, "objects": {
        "cup": {"region": "front", "x": 0.42, "y": -0.15},
        "ball": {"region": "front", "x": 0.40, "y": 0.08}}})


def test_c_episode_is_recorded_with_consistent_labels_and_arrays():
    rec = record_episode(c_scene(), ["C"], seed=3)
    assert isinstance(rec, EpisodeRecord)
    T = rec.length
    assert 90 <= T <= 600
    assert compact(rec.labels) in ("_HC#", "_HC_#")
    assert rec.labels.endswith("#" * 8) and rec.labels.startswith("_" * 5)
    assert rec.rgb.shape[0] == T and rec.depth.dtype == np.float16
    np.testing.assert_allclose(np.diff(rec.stamps), 1 / contract.CAMERA_HZ, atol=1e-9)
    ball, cup = rec.object_poses["ball"], rec.object_poses["cup"]
    # Ground truth agrees with the labels: the ball ends in the cup, and it moved only during C.
    assert np.linalg.norm(ball[-1, :2] - cup[-1, :2]) < 0.02
    moved = np.linalg.norm(np.diff(ball[:, :3], axis=0), axis=1) > 1e-3
    assert set(np.array(list(rec.labels[1:]))[moved]) <= {"C"}
    # Different seeds give different (human-like) timing; the same seed the same episode,
    # whatever ran before in this process (resumable data generation relies on it).
    rec2 = record_episode(c_scene(), ["C"], seed=4)
    assert rec2 is not None and rec2.labels != rec.labels
    rec3 = record_episode(c_scene(), ["C"], seed=3)
    assert rec3.labels == rec.labels and np.array_equal(rec3.rgb, rec.rgb)
    assert rec.meta["success"] and rec.meta["seed"] == 3


def test_a_plan_that_misses_the_goal_is_discarded():
    sc = from_dict({"task": "ABC", "objects": {
        "cup": {"region": "inside", "x": 0.68, "y": -0.15},
        "ball": {"region": "inside", "x": 0.68, "y": 0.02}}})
    assert record_episode(sc, ["A"], seed=0) is None       # ball never reaches the cup
    with pytest.raises(ValueError, match="not in task ABC"):
        record_episode(sc, ["A", "E"], seed=0)


def test_blocks_stack_with_block_states_for_the_imu_labeller():
    sc = from_dict({"task": "BLOCKS", "objects": {
        "block_blue": {"region": "table", "x": 0.60, "y": 0.25},
        "block_red": {"region": "table", "x": 0.60, "y": -0.25},
        "block_yellow": {"region": "table", "x": 0.45, "y": -0.05},
        "block_green": {"region": "table", "x": 0.45, "y": 0.15},
        "block_pink": {"region": "table", "x": 0.40, "y": -0.25}}})
    d = _demonstrator(DemoConfig(), None)
    out = d.run(sc, ["Y", "G"], seed=2)
    assert out["error"] == "goal not reached"      # only one of the two stacks was asked for
    assert goals.stacked(d.w, "Y", "G")
    r = out["recorder"]
    labels = "".join(r.labels)
    assert compact(labels) == "_Y_G_"
    states = {n: np.stack(v) for n, v in r.blocks.items()}
    assert all(s.shape[1] == 13 for s in states.values())
    assert len(states["block_green"]) >= (len(labels) - 1) * 12   # 120 Hz vs 10 Hz frames
    imu_labels = imu.label_from_states(states, 120.0, np.array(r.stamps),
                                       rng=np.random.default_rng(0))
    assert imu.label_agreement(imu_labels, labels) > 0.9

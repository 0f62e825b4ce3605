"""Per-frame error analysis of the embedding CNN: distance to a label change, error breakdown,
and the CNN-only training + scoring path used by the embedding experiments."""
import json

import numpy as np
import pytest

from symbol_predictor.offline import eval_offline, train
from symbol_predictor import metrics as m
from symbol_predictor.checkpoint import load_checkpoint
from symbol_predictor.synthetic import SyntheticDataset


def test_boundary_distance_by_hand():
    # Changes between frames 2|3 and 4|5: the two frames beside each change are at distance 1.
    assert m.boundary_distance("AAABBC").tolist() == [3, 2, 1, 1, 1, 1]
    assert m.boundary_distance("ABBBBA").tolist() == [1, 1, 2, 2, 1, 1]
    assert m.boundary_distance(np.array([4, 4, 4])).tolist() == [4, 4, 4]   # no change
    with pytest.raises(ValueError, match="1-D"):
        m.boundary_distance(np.zeros((2, 2)))


def test_frame_errors_by_hand():
    r = m.frame_errors(["AABBCC", "AAA"], ["AAABBC", "ABA"], "ABC", near=(1, 2))
    # Wrong: frame 2 (B for A) and 4 (C for B) of the first, frame 1 (A for B) of the second.
    assert (r["frames"], r["errors"]) == (9, 3) and r["accuracy"] == pytest.approx(6 / 9)
    a = r["rows"]["all"]
    assert a["frames_near_1"] == 4 + 3 and a["errors_near_1"] == 3
    assert a["frames_near_2"] == 5 + 3 and a["errors_near_2"] == 3
    b = r["rows"]["B"]
    assert (b["frames"], b["errors"]) == (3, 2)
    assert r["confusion"] == [[4, 1, 0], [1, 1, 1], [0, 0, 1]]          # rows true
    assert sum(map(sum, r["confusion"])) == r["frames"]
    with pytest.raises(ValueError, match="not in the table"):
        m.frame_errors(["AX"], ["AA"], "AB")
    with pytest.raises(ValueError, match="length"):
        m.frame_errors(["A"], ["AA"], "AB")


def test_cnn_only_training_and_embedding_errors(tmp_path):
    ds = SyntheticDataset(tasks=("C", "ABC"), per_task=3, run=(2, 4))
    cfg = train.TrainConfig(tasks=("C", "ABC"), cnn=train.FitConfig(
        epochs=1, batch=32, frame_stride=2, label_smoothing=0.1),
        embedding=dict(channels=(8, 16), input_size=32))
    assert train._fit_embedding(ds, "manip", tmp_path, cfg, None, {}, False, False) is None
    _, meta = load_checkpoint(tmp_path / "embedding_manip.pt", "embedding")
    assert set(meta["metrics"]) == {"val_frame_accuracy"}      # nothing embedded, no test
    # A one-epoch fit of a few 32 px frames can take under a millisecond of CPU: the cost is
    # recorded (per phase, not negative), not required to be large.
    assert meta["fit"]["label_smoothing"] == 0.1
    assert set(meta["cpu_s"]) == {"cnn_cpu_s", "embed_cpu_s"}
    assert min(meta["cpu_s"].values()) >= 0
    res = eval_offline.embedding_errors(ds, tmp_path, None, ("test",))
    r = res["manip"]
    assert r["frames"] == sum(e.length for e in ds.episodes("test"))
    assert set(r["per_task"]) == {"C", "ABC"} and r["ms_per_frame_batch1"] > 0
    assert r["config"]["input_size"] == 32
    md = eval_offline.render_embedding_errors(res, "synthetic")
    assert "| **all** |" in md and "acc if forgiven" in md
    eval_offline.plot_confusion(res, tmp_path / "c.png")
    assert (tmp_path / "c.png").stat().st_size > 1000
    json.dumps(res)
    with pytest.raises(FileNotFoundError, match="embedding_manip.pt"):
        eval_offline.embedding_errors(ds, tmp_path / "none", None, ("test",))


def test_cli_overrides_are_checked():
    assert train._overrides(["input_size=96", "channels=[8,16]"], "--embedding") == {
        "input_size": 96, "channels": [8, 16]}
    with pytest.raises(ValueError, match="KEY=VALUE"):
        train._overrides(["input_size"], "--embedding")
    with pytest.raises(ValueError, match="not JSON"):
        train._overrides(["input_size=big"], "--embedding")
    with pytest.raises(ValueError, match="label_smoothing"):
        train.FitConfig(label_smoothing=1.0)

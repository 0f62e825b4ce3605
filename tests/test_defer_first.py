"""Deferred first action (data.defer_first_action, FitConfig.defer_first): the targets against
hand-worked labels, which scenes are choices, and a tiny training in which only the model
trained to defer waits before naming the first action."""
from dataclasses import replace
from types import SimpleNamespace

import numpy as np
import pytest
import torch

from sil_common.contract import MANIP_TABLE, NO_ACTION
from symbol_predictor.offline import train
from symbol_predictor.data import Episode, defer_first_action, first_actions, first_choices
from symbol_predictor.models import build
from symbol_predictor.streaming import predict_episodes

NA = MANIP_TABLE.index(NO_ACTION)


def _enc(s: str) -> np.ndarray:
    return np.array(MANIP_TABLE.encode(s), dtype=np.int64)


def test_defer_first_action_against_hand_worked_labels():
    labels = _enc("__GGGGGAH_")
    assert MANIP_TABLE.decode(defer_first_action(labels, NA, 3)) == "_____GGAH_"
    # Longer than the action: all but its last frame, so the action stays in the sequence.
    assert MANIP_TABLE.decode(defer_first_action(labels, NA, 10)) == "______GAH_"
    assert np.array_equal(defer_first_action(labels, NA, 0), labels)
    assert MANIP_TABLE.decode(labels) == "__GGGGGAH_"          # the input is not changed
    # Only the first action: later ones, and an episode that starts acting at frame 0.
    assert MANIP_TABLE.decode(defer_first_action(_enc("GGGH"), NA, 2)) == "__GH"
    assert MANIP_TABLE.decode(defer_first_action(_enc("____"), NA, 2)) == "____"
    with pytest.raises(ValueError, match="1-D"):
        defer_first_action(labels[None], NA, 3)
    with pytest.raises(ValueError, match="frames"):
        defer_first_action(labels, NA, -1)


def test_first_choices_from_the_scene():
    from sim_bridge.scenario import sample_scenario
    rng = np.random.default_rng(0)
    ref = lambda task: SimpleNamespace(task=task, scenario=sample_scenario(  # noqa: E731
        task, rng).to_dict())
    # ABC: the cup or the ball first, both valid in every scene; C: one plan.
    abc = ref("ABC")
    assert first_choices(abc) == 2 and len(first_actions(abc)) == 2
    assert first_choices(ref("C")) == 1
    counts = [first_choices(ref("ABCDEF")) for _ in range(30)]
    assert min(counts) == 1 and max(counts) >= 2        # some scenes force it, some not
    assert first_choices(SimpleNamespace(task="ABC")) == 1     # no scenario: no choice known


def _ambiguous_episodes(n, rng, choices):
    """The first action is visible from its first frame (the embedding encodes the label): a
    model trained on the labels names it at once; one trained to defer waits."""
    from symbol_predictor.synthetic import labels_for
    eps = []
    for i in range(n):
        y = _enc(labels_for("ABC", rng, (4, 8)))
        emb = np.eye(16, dtype=np.float32)[y] + rng.normal(0, 0.2, (len(y), 16)).astype(np.float32)
        eps.append(Episode(f"e{i}", "ABC", emb, y, first_choices=choices))
    return eps


def _onset_delay(model, eps) -> float:
    """Mean frames between the labels' first action and the first predicted one."""
    out = []
    for p, e in zip(predict_episodes(model, [e.emb for e in eps]), eps):
        true = int(np.nonzero(e.labels[1:] != NA)[0][0])
        pred = np.nonzero(p != NA)[0]
        out.append((int(pred[0]) if len(pred) else len(p)) - true)
    return float(np.mean(out))


def test_only_the_model_trained_to_defer_waits_and_only_in_choice_scenes():
    rng = np.random.default_rng(0)
    tr, va = _ambiguous_episodes(16, rng, 2), _ambiguous_episodes(4, rng, 2)
    cfg = train.FitConfig(epochs=5, batch=32, lr=1e-2, window_stride=1, sym_span=0.0)

    def fit(fcfg, eps):
        torch.manual_seed(0)
        model = build("seq2seq", n_symbols=12, hidden=32, window=6)
        train.fit_sequence(model, eps, va, fcfg, MANIP_TABLE)
        return model

    plain = _onset_delay(fit(cfg, tr), va)
    deferring = _onset_delay(fit(replace(cfg, defer_first=3), tr), va)
    assert plain <= 1.0 and deferring >= plain + 2.0
    # Scenes with one first action keep their labels: nothing to defer there.
    forced = [replace(e, first_choices=1) for e in tr]
    assert _onset_delay(fit(replace(cfg, defer_first=3), forced), va) <= 1.0


def test_defer_model_trained_named_and_scored_raw_only(tmp_path):
    from symbol_predictor.offline import eval_offline
    from symbol_predictor.checkpoint import load_checkpoint
    from symbol_predictor.postprocess import FlickerConfig
    from symbol_predictor.synthetic import SyntheticDataset
    ds = SyntheticDataset(tasks=("ABC",), per_task=4, run=(2, 4))
    cfg = train.TrainConfig(
        tasks=("ABC",), windows=(4,), kinds=("seq2seq",), headline_seeds=(0,), multitask=False,
        defer_models=(("ABC", "seq2seq", 4, 2),),
        cnn=train.FitConfig(epochs=2, batch=32, frame_stride=2),
        seq=train.FitConfig(epochs=2, batch=32, window_stride=2),
        embedding=dict(channels=(8, 16), input_size=32), seq_model=dict(hidden=16))
    models = tmp_path / "models"
    train.train_all(ds, models, cfg, tmp_path / "cache")
    _, meta = load_checkpoint(models / "ABC/seq2seq_defer_sl4.pt", "seq2seq")
    assert meta["fit"]["defer_first"] == 2
    assert meta["targets"] == "labels, first action deferred 2 frames"
    assert load_checkpoint(models / "ABC/seq2seq_sl4.pt")[1]["fit"]["defer_first"] == 0
    assert sorted((f, seed) for _, f, _, seed, _ in eval_offline._model_files(models)) == [
        ("seq2seq", None), ("seq2seq_defer", None)]
    res = eval_offline.evaluate_all(ds, models, FlickerConfig(), tmp_path / "cache")
    cells = res["cells"]["ABC"]
    # Its wait replaces the filter's first-action gate: no `+filter` cells of its own.
    assert set(cells["seq2seq"]) == {"raw", "filtered"} and set(cells["seq2seq_defer"]) == {"raw"}
    md = eval_offline.render_markdown(res, "synthetic")
    assert "| Seq2seq, deferred first action (ours) | Manipulation - ABC |" in md
    assert "deferred first action (ours) +filter" not in md

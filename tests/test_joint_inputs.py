"""The joint state as a second input of the sequence models (symbol_predictor.joints): the
features against hand-worked values, the offline and streaming paths against each other, the
stamp pairing, the in-model standardisation, checkpoints and a smoke training."""
import numpy as np
import pytest
import torch

from sil_common.contract import symbol_table_for
from symbol_predictor.offline import train
from symbol_predictor.checkpoint import load_checkpoint, save_checkpoint
from symbol_predictor.data import Episode, embed_episodes, model_inputs
from symbol_predictor.joints import (JOINT_FEATURES, JOINT_NAMES, JointBuffer, JointFeatures,
                                     joint_features)
from symbol_predictor.models import build
from symbol_predictor.streaming import StreamingPredictor, predict_episodes
from symbol_predictor.synthetic import SyntheticDataset

J = len(JOINT_NAMES)


def test_features_are_positions_then_velocities_per_camera_frame():
    q = np.zeros((3, J))
    q[:, 0] = [0.0, 0.1, 0.4]          # rad at 10 Hz: 1 rad/s, then 3 rad/s
    q[:, 8] = [0.04, 0.04, 0.03]       # a finger closing by 1 cm in 0.1 s
    f = joint_features(q)
    assert f.shape == (3, JOINT_FEATURES) and f.dtype == np.float32
    assert np.allclose(f[:, :J], q)
    assert np.allclose(f[:, J], [0.0, 1.0, 3.0])
    assert np.allclose(f[:, J + 8], [0.0, 0.0, -0.1])
    with pytest.raises(ValueError, match=r"\(T, 9\)"):
        joint_features(np.zeros((3, 7)))
    q[1, 2] = np.nan
    with pytest.raises(ValueError, match="non-finite"):
        joint_features(q)


def test_streaming_features_equal_the_offline_ones_and_scale_by_real_time():
    q = np.random.default_rng(0).normal(size=(12, J)).cumsum(0)
    stream = JointFeatures()
    online = np.stack([stream(qi, 3.0 + 0.1 * i) for i, qi in enumerate(q)])
    assert np.allclose(online, joint_features(q), atol=1e-5)
    # A camera frame lost on the way: the velocity over 0.2 s is still per second.
    stream.reset()
    stream(q[0], 0.0)
    assert np.allclose(stream(q[2], 0.2)[J:], (q[2] - q[0]) / 0.2, atol=1e-5)
    with pytest.raises(ValueError, match="increasing stamps"):
        stream(q[3], 0.2)
    stream.reset()
    assert np.all(stream(q[3], 0.0)[J:] == 0)      # a new episode starts at rest


def test_buffer_pairs_a_frame_with_the_nearest_joint_state():
    buf = JointBuffer(horizon_s=1.0)
    assert buf.at(0.0, 0.05) is None
    for k in range(120):                            # 60 Hz for 2 s
        buf.add(k / 60.0, np.full(J, float(k)))
    assert buf.at(1.5, 0.05)[0] == 90.0
    assert buf.at(1.504, 0.05)[0] == 90.0 and buf.at(1.51, 0.05)[0] == 91.0
    assert buf.at(2.5, 0.05) is None                # newer than anything received
    assert buf.at(0.5, 0.05) is None                # older than the horizon: forgotten
    buf.add(0.1, np.zeros(J))                       # the clock went back: only the new state
    assert buf.at(0.1, 0.01)[0] == 0.0 and buf.at(1.5, 0.05) is None
    with pytest.raises(ValueError, match="horizon_s"):
        JointBuffer(0.0)


def _joint_model(**kw):
    torch.manual_seed(0)
    return build("seq2seq", window=6, hidden=16, symbol_dim=8, joint_dim=JOINT_FEATURES, **kw)


def test_model_standardises_the_joint_columns_only():
    m = _joint_model().eval()
    x = torch.randn(2, 6, 16 + JOINT_FEATURES)
    sym = torch.full((2, 6), m.cfg.bos)
    base = m(x, sym)
    mean, std = np.linspace(-1, 1, JOINT_FEATURES), np.linspace(0.5, 2, JOINT_FEATURES)
    m.task_in.set_joint_norm(mean, std)
    shifted = x.clone()
    shifted[..., 16:] = x[..., 16:] * torch.tensor(std, dtype=torch.float32) + torch.tensor(
        mean, dtype=torch.float32)
    assert torch.allclose(m(shifted, sym), base, atol=1e-5)
    with pytest.raises(ValueError, match=r"\(18,\)"):
        m.task_in.set_joint_norm(mean[:3], std[:3])
    with pytest.raises(ValueError, match="positive spreads"):
        m.task_in.set_joint_norm(mean, 0 * std)
    with pytest.raises(ValueError, match="joint_dim"):
        build("seq2seq", joint_dim=-1)
    assert build("tcn", joint_dim=4).cfg.input_dim == 20


def test_checkpoint_keeps_the_joint_statistics(tmp_path):
    m = _joint_model()
    m.task_in.set_joint_norm(np.arange(JOINT_FEATURES), np.ones(JOINT_FEATURES) * 3)
    save_checkpoint(tmp_path / "m.pt", m, {"task": "C"})
    back, _ = load_checkpoint(tmp_path / "m.pt", "seq2seq")
    assert back.cfg.joint_dim == JOINT_FEATURES
    assert torch.equal(back.task_in.joint_mean, torch.arange(JOINT_FEATURES, dtype=torch.float32))
    assert torch.equal(back.task_in.joint_std, torch.full((JOINT_FEATURES,), 3.0))


def test_no_later_frame_or_joint_state_changes_a_prediction():
    m = _joint_model().eval()
    rng = np.random.default_rng(1)
    x = rng.normal(size=(30, 16 + JOINT_FEATURES)).astype(np.float32)
    later = x.copy()
    later[15:, 16:] += 5.0                          # the arm does something else from frame 15
    sp = StreamingPredictor(m, batch=2)
    probs = []
    for t in range(30):
        sp.step(np.stack([x[t], later[t]]))
        probs.append(sp.probs.copy())
    probs = np.stack(probs)                         # (T, 2, K)
    assert np.array_equal(probs[:15, 0], probs[:15, 1])
    assert not np.allclose(probs[15:, 0], probs[15:, 1])    # ... and the joints are read
    a, b = predict_episodes(m, [x, later])
    assert np.array_equal(a[:15], b[:15])
    sp = StreamingPredictor(m)
    with pytest.raises(ValueError, match="16-d embedding \\+ 18 joint features"):
        sp.step(x[0, :16])


def test_inputs_join_embeddings_and_joints_or_say_what_is_missing():
    emb = np.ones((4, 16), np.float32)
    j = np.full((4, JOINT_FEATURES), 2.0, np.float32)
    image_only, with_joints = build("seq2seq").cfg, _joint_model().cfg
    assert model_inputs(image_only, Episode("k", "C", emb, np.zeros(4, np.int64), j)) is emb
    both = model_inputs(with_joints, Episode("k", "C", emb, np.zeros(4, np.int64), j))
    assert both.shape == (4, 34) and np.all(both[:, 16:] == 2.0)
    with pytest.raises(ValueError, match="episode k: the model reads 18 joint features"):
        model_inputs(with_joints, Episode("k", "C", emb, np.zeros(4, np.int64)))


def test_smoke_training_reads_the_joints_and_learns(tmp_path):
    ds = SyntheticDataset(tasks=("ABC",), per_task=6, seed=3)
    cnn = build("embedding", channels=(8, 8, 16, 16))
    table = symbol_table_for("ABC")
    eps = {sp: embed_episodes(cnn, ds.episodes(sp), table, None) for sp in ("train", "val")}
    assert all(e.joints is not None and e.joints.shape == (len(e.labels), JOINT_FEATURES)
               for e in eps["train"])
    # The CNN is untrained, so its embeddings carry little; the synthetic joints move with
    # the symbol (synthetic.joint_path): only a model that reads them can learn the labels.
    cfg = train.FitConfig(epochs=6, batch=32, lr=1e-2, window_stride=1, sym_span=0.0)
    model = _joint_model(n_symbols=len(table))
    hist = train.fit_sequence(model, eps["train"], eps["val"], cfg, table)
    torch.manual_seed(0)
    blind = build("seq2seq", window=6, hidden=16, symbol_dim=8, n_symbols=len(table))
    blind_hist = train.fit_sequence(blind, eps["train"], eps["val"], cfg, table)
    assert hist["loss"][-1] < 0.5 * hist["loss"][0]
    assert hist["loss"][-1] < 0.85 * blind_hist["loss"][-1]
    joints = np.concatenate([e.joints for e in eps["train"]])
    assert np.allclose(model.task_in.joint_mean.numpy(), joints.mean(0), atol=1e-4)
    assert np.allclose(model.task_in.joint_std.numpy(), joints.std(0) + train.JOINT_STD_FLOOR,
                       atol=1e-4)
    m = train.stream_metrics(model, eps["val"], table)
    assert 0.0 <= m["symbol_error"] < 0.9

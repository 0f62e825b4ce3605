"""Shapes, causality and configuration of every model (symbol_predictor.models)."""
import numpy as np
import pytest
import torch

from symbol_predictor.models import (SEQ_KINDS, EmbeddingConfig, EmbeddingNet, ResNet50,
                                     Seq2SeqConfig, TCNConfig, build, resize_frames)
from symbol_predictor.postprocess import FlickerConfig, FlickerFilter
from symbol_predictor.streaming import FrameEmbedder, StreamingPredictor, predict_episodes


SMALL = dict(hidden=24, window=6)


def test_embedding_cnn_shapes_and_resize():
    net = EmbeddingNet(EmbeddingConfig(n_classes=12, input_size=32, channels=(8, 16)))
    frames = np.random.default_rng(0).integers(0, 256, (5, 128, 128, 3), dtype=np.uint8)
    x = net.preprocess(frames)
    assert x.shape == (5, 32, 32, 3) and x.dtype == torch.uint8
    assert net(x).shape == (5, 12)
    emb = net.embed_frames(frames, batch=2)
    assert emb.shape == (5, 16) and emb.dtype == np.float32 and np.abs(emb).max() <= 1
    # The resize is area averaging: a constant image stays constant.
    flat = np.full((1, 128, 128, 3), 77, np.uint8)
    assert (resize_frames(flat, 64) == 77).all()
    with pytest.raises(ValueError, match="uint8"):
        resize_frames(frames.astype(np.float32), 64)


def test_embedding_config_validation():
    with pytest.raises(ValueError, match="backbone"):
        EmbeddingConfig(backbone="vgg")
    with pytest.raises(ValueError, match="embed_dim"):
        EmbeddingConfig(embed_dim=0)
    with pytest.raises(ValueError, match="too small"):
        EmbeddingConfig(input_size=8, channels=(4, 4, 4, 4))
    with pytest.raises(ValueError, match="motion_lag"):
        EmbeddingConfig(motion_lag=-1)
    with pytest.raises(ValueError, match="needs backbone 'cnn'"):
        EmbeddingConfig(backbone="resnet50", motion_lag=2)


def test_motion_cnn_sees_the_lagged_frame_and_never_a_later_one():
    net = EmbeddingNet(EmbeddingConfig(n_classes=12, input_size=32, channels=(8, 16),
                                       motion_lag=3)).eval()
    frames = np.random.default_rng(3).integers(0, 256, (9, 48, 48, 3), dtype=np.uint8)
    x = net.preprocess(frames)
    assert x.shape == (9, 32, 32, 6)
    small = resize_frames(frames, 32)
    # Frame i beside frame max(i - 3, 0).
    assert (x[5, ..., 3:].numpy() == small[2]).all() and (x[1, ..., 3:].numpy() == small[0]).all()
    emb = net.embed_frames(frames, batch=4)
    later = frames.copy()
    later[6:] = 0
    emb2 = net.embed_frames(later, batch=4)
    np.testing.assert_allclose(emb[:6], emb2[:6], atol=1e-6)
    assert not np.allclose(emb[6], emb2[6])
    # The lagged frame matters: the same frame after another past embeds differently.
    past = frames.copy()
    past[2] = 255 - past[2]
    assert not np.allclose(net.embed_frames(past)[5], emb[5])


@pytest.mark.parametrize("lag", [0, 2])
def test_frame_embedder_one_frame_at_a_time_equals_the_whole_stream(lag):
    net = EmbeddingNet(EmbeddingConfig(n_classes=12, input_size=32, channels=(8, 16),
                                       motion_lag=lag))
    frames = np.random.default_rng(4).integers(0, 256, (7, 40, 40, 3), dtype=np.uint8)
    fe = FrameEmbedder(net)
    online = np.stack([fe(f) for f in frames])
    np.testing.assert_allclose(online, net.embed_frames(frames), atol=1e-5)
    # A reset starts a new episode: its first frames pair with its own first frame.
    fe.reset()
    np.testing.assert_allclose(np.stack([fe(f) for f in frames[3:]]),
                               net.embed_frames(frames[3:]), atol=1e-5)


def test_resnet50_loads_a_local_torchvision_layout_file(tmp_path):
    torch.manual_seed(0)
    src = ResNet50()
    state = {**src.state_dict(), "fc.weight": torch.zeros(1000, 2048), "fc.bias": torch.zeros(1000)}
    path = tmp_path / "resnet50.pth"
    torch.save(state, path)
    net = EmbeddingNet(EmbeddingConfig(backbone="resnet50", input_size=32,
                                       resnet_weights=str(path)))
    for k, v in src.state_dict().items():
        assert torch.equal(net.trunk.state_dict()[k], v), k
    net.eval()
    assert net.embedding(torch.zeros(2, 32, 32, 3, dtype=torch.uint8)).shape == (2, 16)
    with pytest.raises(FileNotFoundError, match="nope.pth"):
        EmbeddingNet(EmbeddingConfig(backbone="resnet50",
                                     resnet_weights=str(tmp_path / "nope.pth")))
    bad = tmp_path / "bad.pth"
    torch.save({"conv1.weight": torch.zeros(3)}, bad)
    with pytest.raises(ValueError, match="does not match a resnet50"):
        EmbeddingNet(EmbeddingConfig(backbone="resnet50", resnet_weights=str(bad)))


@pytest.mark.parametrize("kind", SEQ_KINDS)
def test_sequence_model_shapes(kind):
    m = build(kind, n_symbols=12, **SMALL).eval()
    x, sym = torch.randn(3, 6, 16), torch.randint(0, 13, (3, 6))
    assert m(x, sym).shape == (3, 6, 12)


@pytest.mark.parametrize("kind", ["attn_lstm", "tcn"])
def test_many_to_many_models_are_causal_inside_the_window(kind):
    torch.manual_seed(0)
    m = build(kind, n_symbols=12, **SMALL).eval()
    x = torch.randn(1, 6, 16)
    y = x.clone()
    y[0, 4] += 3.0                                   # perturb position 4 only
    with torch.no_grad():
        a, b = m(x), m(y)
    assert torch.allclose(a[0, :4], b[0, :4], atol=1e-6)
    assert not torch.allclose(a[0, 4:], b[0, 4:])


@pytest.mark.parametrize("kind", SEQ_KINDS)
def test_streaming_prediction_never_sees_a_future_frame(kind):
    torch.manual_seed(1)
    m = build(kind, n_symbols=12, **SMALL).eval()
    embs = np.random.default_rng(1).normal(size=(25, 16)).astype(np.float32)
    other = embs.copy()
    other[15:] += 2.0                                # change frames 15.. only
    p, q = predict_episodes(m, [embs, other])
    assert p.shape == (24,)                          # frames 1..24 predicted
    # The prediction for frame t+1 is made at frame t: frames 1..15 are unaffected.
    assert np.array_equal(p[:15], q[:15])
    probs, probs2 = _stream_probs(m, embs[:16]), _stream_probs(m, other[:16])
    assert np.allclose(probs[:15], probs2[:15], atol=1e-6)
    assert not np.allclose(probs[15], probs2[15])


def _stream_probs(model, embs):
    sp, out = StreamingPredictor(model), []
    for e in embs:
        sp.step(e[None])
        out.append(sp.probs[0].copy())
    return np.array(out)


def test_seq2seq_decoder_reads_its_own_previous_predictions():
    torch.manual_seed(2)
    m = build("seq2seq", n_symbols=5, hidden=16, window=4).eval()
    sp = StreamingPredictor(m)
    outs = [int(sp.step(np.random.default_rng(i).normal(size=(1, 16)))[0]) for i in range(6)]
    # After 6 frames (0..5) the decoder input holds the predictions for frames 2..5, made at
    # frames 1..4; BOS only where no prediction exists yet.
    assert sp.sym[0].tolist() == outs[1:5]
    fresh = StreamingPredictor(m)
    fresh.step(np.zeros((1, 16)))
    assert (fresh.sym == m.cfg.bos).all()


def test_multitask_model_needs_and_uses_the_task():
    torch.manual_seed(3)
    m = build("seq2seq", n_symbols=12, n_tasks=4, **SMALL).eval()
    x, sym = torch.randn(2, 6, 16), torch.randint(0, 12, (2, 6))
    with torch.no_grad():
        a = m(x, sym, torch.tensor([0, 0]))
        b = m(x, sym, torch.tensor([0, 3]))
    assert torch.allclose(a[0], b[0]) and not torch.allclose(a[1], b[1])
    with pytest.raises(ValueError, match="task"):
        m(x, sym)
    with pytest.raises(ValueError, match="needs task"):
        StreamingPredictor(m)
    with pytest.raises(ValueError, match="out of range"):
        StreamingPredictor(m, task=7)


def test_sequence_config_validation():
    with pytest.raises(ValueError, match="window"):
        Seq2SeqConfig(window=0)
    with pytest.raises(ValueError, match="dropout"):
        Seq2SeqConfig(dropout=1.5)
    with pytest.raises(ValueError, match="n_tasks"):
        Seq2SeqConfig(n_tasks=-1)
    with pytest.raises(ValueError, match="kernel"):
        TCNConfig(kernel=1)
    with pytest.raises(ValueError, match="unknown model kind"):
        build("gru")


def test_flicker_filter_suppresses_short_runs_causally():
    K = 3
    seq = [0, 0, 0, 1, 0, 0, 2, 2, 2, 2, 1, 1]
    probs = np.eye(K)[seq] * 0.8 + 0.2 / K
    f = FlickerFilter(FlickerConfig(threshold=0.5, min_len=3))
    out = f.apply(probs).tolist()
    # The lone 1 is dropped; the run of 2s is taken on its third frame; the trailing two 1s
    # are too short.
    assert out == [0, 0, 0, 0, 0, 0, 0, 0, 2, 2, 2, 2]
    # Causal: the output up to t depends only on inputs up to t.
    assert f.apply(probs[:7]).tolist() == out[:7]
    # Low confidence never switches.
    unsure = np.full((5, K), 1 / K)
    unsure[0] = [0.9, 0.05, 0.05]
    unsure[1:, 1] += 0.01
    assert FlickerFilter(FlickerConfig(0.5, 1)).apply(unsure).tolist() == [0] * 5
    # min_len 0 is no filter: every arg-max goes out as it comes, whatever the other fields say.
    off = FlickerConfig(0.99, 0, True, start_threshold=0.99, return_window=5)
    assert not off.enabled and FlickerConfig(min_len=1).enabled
    assert FlickerFilter(off).apply(probs).tolist() == seq
    with pytest.raises(ValueError, match="min_len"):
        FlickerConfig(min_len=-1)
    with pytest.raises(ValueError, match="threshold"):
        FlickerConfig(threshold=2.0)


def test_flicker_filter_start_threshold_gates_only_the_first_switch():
    K = 3
    # Frame 0 emits 0 (nothing held yet); then 1 at 0.8 for two frames, 1 at 0.97, then 2 and 0
    # at 0.8 each.
    rows = [(0, 0.9), (1, 0.8), (1, 0.8), (1, 0.97), (1, 0.8), (2, 0.8), (0, 0.8)]
    probs = np.full((len(rows), K), 0.0)
    for t, (k, p) in enumerate(rows):
        probs[t] = (1 - p) / (K - 1)
        probs[t, k] = p
    gated = FlickerFilter(FlickerConfig(0.5, 1, start_threshold=0.95)).apply(probs).tolist()
    # The first switch waits for 0.95; later ones need only 0.5.
    assert gated == [0, 0, 0, 1, 1, 2, 0]
    assert FlickerFilter(FlickerConfig(0.5, 1)).apply(probs).tolist() == [0, 1, 1, 1, 1, 2, 0]
    # Streams count their own switches.
    both = FlickerFilter(FlickerConfig(0.5, 1, start_threshold=0.95), batch=2)
    out = [both.step(np.stack([p, probs[3]])) for p in probs]
    assert [int(o[0]) for o in out] == gated and [int(o[1]) for o in out] == [1] * 7
    with pytest.raises(ValueError, match="start_threshold"):
        FlickerConfig(start_threshold=1.5)


def test_flicker_filter_return_window_refuses_only_a_quick_return():
    K = 4
    # 0 -> 1 at frame 2; back to 0 one and two frames later (refused within 3 frames, the 1
    # held); a switch to a third symbol goes through at once; returning to 1 four frames after
    # leaving it is allowed again.
    seq = [0, 0, 1, 0, 0, 1, 2, 2, 2, 2, 1, 1]
    probs = np.eye(K)[seq] * 0.9 + 0.1 / K
    f = FlickerFilter(FlickerConfig(0.0, 1, return_window=3))
    out = f.apply(probs).tolist()
    assert out == [0, 0, 1, 1, 1, 1, 2, 2, 2, 2, 1, 1]
    # Window 0 is the raw arg-max; and the filter stays causal.
    assert FlickerFilter(FlickerConfig(0.0, 1)).apply(probs).tolist() == seq
    assert f.apply(probs[:5]).tolist() == out[:5]
    # Window 2: the return on the second frame after the switch is already allowed.
    assert FlickerFilter(FlickerConfig(0.0, 1, return_window=2)).apply(probs).tolist()[:5] == \
        [0, 0, 1, 1, 0]
    # A refused return does not build up a pending run either: with min_len 2, two frames of
    # 0 inside the window and one after it are not a run of two after the window.
    slow = FlickerFilter(FlickerConfig(0.0, 2, return_window=3))
    assert slow.apply(np.eye(K)[[0, 1, 1, 0, 0, 0, 0]]).tolist() == [0, 0, 1, 1, 1, 1, 0]
    # Streams keep their own window; keep() truncates it with the rest of the state.
    both = FlickerFilter(FlickerConfig(0.0, 1, return_window=3), batch=2)
    got = [both.step(np.stack([p, np.eye(K)[0]])) for p in probs[:4]]
    both.keep(1)
    got += [both.step(p[None]) for p in probs[4:]]
    assert [int(o[0]) for o in got] == out
    with pytest.raises(ValueError, match="return_window"):
        FlickerConfig(return_window=-1)
    with pytest.raises(ValueError, match="return_window"):
        FlickerConfig(return_window=2.5)


@pytest.mark.parametrize("kind", SEQ_KINDS)
def test_batched_streaming_of_unequal_episodes_equals_one_at_a_time(kind):
    # predict_episodes retires each episode after its last frame (StreamingPredictor.keep);
    # every episode must still get exactly what streaming it alone gives.
    torch.manual_seed(4)
    m = build(kind, n_symbols=6, n_tasks=3, **SMALL).eval()
    rng = np.random.default_rng(4)
    lengths, tasks = [9, 31, 2, 17, 31, 5], [0, 2, 1, 1, 0, 2]
    embs = [rng.normal(size=(n, 16)).astype(np.float32) for n in lengths]
    fed = FlickerConfig(0.3, 2, feed_decoder=True)
    raw = predict_episodes(m, embs, tasks, None, batch=4)
    off = predict_episodes(m, embs, tasks, FlickerConfig(0.3, 0, feed_decoder=True), batch=4)
    assert all(a.tolist() == b.tolist() for a, b in zip(raw, off))     # min_len 0: no filter
    for flicker in (None, fed):
        batched = predict_episodes(m, embs, tasks, flicker, batch=4)
        for e, t, got in zip(embs, tasks, batched):
            sp = StreamingPredictor(m, 1, t, flicker)
            alone = [int(sp.step(x[None])[0]) for x in e[:-1]]
            assert got.tolist() == alone
    sp = StreamingPredictor(m, 2, 0)
    with pytest.raises(ValueError, match="keep"):
        sp.keep(3)
    with pytest.raises(ValueError, match="keep"):
        sp.keep(0)


def test_attention_last_output_alone_equals_the_whole_windows_last():
    torch.manual_seed(5)
    m = build("attn_lstm", n_symbols=7, n_tasks=2, **SMALL).eval()
    x, task = torch.randn(5, SMALL["window"], 16), torch.tensor([0, 1, 1, 0, 1])
    with torch.no_grad():
        full, last = m(x, None, task), m.forward_last(x, None, task)
    assert last.shape == (5, 7)
    assert torch.allclose(last, full[:, -1], atol=1e-5)
    assert not torch.allclose(last, full[:, -2], atol=1e-3)    # it is the last position's

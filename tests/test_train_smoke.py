"""Training windows, a tiny training that really learns, and train -> eval end to end on the
synthetic stand-in data set (symbol_predictor.synthetic)."""
import json
from dataclasses import asdict, replace
from types import SimpleNamespace

import numpy as np
import pytest
import torch

from sil_common.contract import MANIP_TABLE
from symbol_predictor.offline import eval_offline, train
from symbol_predictor.checkpoint import load_checkpoint
from symbol_predictor.data import Episode, Windows
from symbol_predictor.models import build
from symbol_predictor.postprocess import FlickerConfig
from symbol_predictor.streaming import StreamingPredictor, SymbolPipeline, predict_episodes
from symbol_predictor.synthetic import SyntheticDataset


IGN, BOS = Windows.IGNORE, 9


def test_windows_alignment_padding_and_bos():
    eps = [Episode("a", "C", np.arange(4, dtype=np.float32)[:, None] * np.ones((1, 2), np.float32),
                   np.array([0, 1, 1, 2])),
           Episode("b", "C", np.full((3, 2), 10, np.float32), np.array([3, 3, 4]))]
    w = Windows(eps, window=3)
    assert len(w) == 3 + 2                          # windows end at frames 0..T-2
    x, sym, tgt, _ = w.batch(torch.arange(5), BOS, lags=(1, 1))
    # Episode a, window ending at frame 0: edge-padded with frame 0, only the last position
    # scored (target = label of frame 1), decoder input BOS throughout.
    assert x[0, :, 0].tolist() == [0, 0, 0]
    assert tgt[0].tolist() == [IGN, IGN, 1] and sym[0].tolist() == [BOS] * 3
    # Window ending at frame 2: targets are the labels of frames 1..3; decoder inputs stand in
    # for the predictions of frames 0..2: BOS for frame 0, then labels lagged by one frame.
    assert x[2, :, 0].tolist() == [0, 1, 2]
    assert tgt[2].tolist() == [1, 1, 2] and sym[2].tolist() == [BOS, 0, 1]
    # Episode b never borrows frames of a.
    assert x[4, :, 0].tolist() == [10, 10, 10]
    assert tgt[4].tolist() == [IGN, 3, 4] and sym[4].tolist() == [BOS, BOS, 3]
    # A lag of 2 delays them by two frames (clamped at the episode's first frame).
    _, sym, _, _ = w.batch(torch.tensor([2]), BOS, lags=(2, 2))
    assert sym[0].tolist() == [BOS, 0, 0]


def _oracle_episodes(n, rng):
    """Embeddings that encode the label (plus noise): the sequence model must learn the timing."""
    from symbol_predictor.synthetic import labels_for
    eps = []
    for i in range(n):
        y = np.array(MANIP_TABLE.encode(labels_for("ABC", rng, (3, 6))))
        emb = np.eye(16, dtype=np.float32)[y] + rng.normal(0, 0.3, (len(y), 16)).astype(np.float32)
        eps.append(Episode(f"e{i}", "ABC", emb, y))
    return eps


def test_tiny_training_really_lowers_the_loss():
    rng = np.random.default_rng(0)
    tr, va = _oracle_episodes(12, rng), _oracle_episodes(3, rng)
    torch.manual_seed(0)
    model = build("seq2seq", n_symbols=12, hidden=32, window=5)
    cfg = train.FitConfig(epochs=4, batch=32, lr=1e-2, window_stride=1, sym_span=0.0)
    before = train.stream_metrics(model.eval(), va, MANIP_TABLE)["symbol_error"]
    hist = train.fit_sequence(model, tr, va, cfg, MANIP_TABLE)
    after = train.stream_metrics(model, va, MANIP_TABLE)["symbol_error"]
    assert hist["loss"][-1] < 0.5 * hist["loss"][0]
    assert after < 0.5 and after < before - 0.3


def test_decoder_fed_the_filtered_symbols():
    torch.manual_seed(0)
    model = build("seq2seq", n_symbols=4, hidden=8, window=4).eval()
    emb = [np.random.default_rng(1).normal(size=(12, 16)).astype(np.float32)]
    # A threshold nothing reaches: the first symbol is held, and the decoder reads only it
    # (and BOS), never its raw arg-max.
    never = FlickerConfig(threshold=1.0, min_len=1, feed_decoder=True)
    sp = StreamingPredictor(model, 1, None, never)
    out = [int(sp.step(e[None])[0]) for e in emb[0]]
    assert len(set(out)) == 1 and set(sp.sym[0].tolist()) <= {out[0], model.cfg.bos}
    assert predict_episodes(model, emb, None, never)[0].tolist() == out[:-1]
    # Still causal: other future frames leave every earlier prediction unchanged.
    fed = FlickerConfig(0.4, 1, True)
    other = emb[0].copy()
    other[7:] += 3.0
    a, b = predict_episodes(model, [emb[0], other], None, fed)
    assert np.array_equal(a[:7], b[:7])
    with pytest.raises(ValueError, match="feed_decoder"):
        FlickerConfig(feed_decoder=1)


def test_budgets_and_job_plan():
    cfg = train.TrainConfig()
    jobs = train.plan_jobs(cfg)
    # 5 tasks x 3 SL x 3 kinds, 2 more headline seeds, multi-task at 3 SL, the next-action
    # BLOCKS model, the joint-state ABCDEF and BLOCKS models, the deferring ABC, ABCD and
    # ABCDEF models; the shipped ones first.
    assert len(jobs) == 45 + 2 + 3 + 1 + 2 + 3
    assert [j[0] for j in jobs[:7]] == ["MULTI", "ABCDEF", "BLOCKS", "BLOCKS", "ABCD", "ABC",
                                        "C"]
    assert [j[5] for j in jobs].count(True) == 1 and jobs[3][5]
    assert all(j[1:3] == ("seq2seq", 20) for j in jobs[:14])
    assert not any(j[5] for j in train.plan_jobs(train.TrainConfig(windows=(10,))))
    joint = [j for j in jobs if j[6] == "joints"]
    assert [(j[0], j[3], j[5]) for j in joint] == [("ABCDEF", 0, False), ("BLOCKS", 0, False)]
    assert [train._job_name(j, cfg) for j in joint] == ["seq2seq_joints_sl20"] * 2
    assert not any(j[6] == "joints" for j in train.plan_jobs(train.TrainConfig(joint_models=())))
    defer = [j for j in jobs if j[6] == "defer"]
    assert sorted((j[0], j[3], j[5]) for j in defer) == [
        ("ABC", 0, False), ("ABCD", 0, False), ("ABCDEF", 0, False)]
    assert [train._job_name(j, cfg) for j in defer] == ["seq2seq_defer_sl20"] * 3
    assert {j[0]: cfg.defer_frames(j[0], "seq2seq", 20) for j in defer} == {
        "ABC": 30, "ABCD": 25, "ABCDEF": 15}
    assert not any(j[6] for j in train.plan_jobs(train.TrainConfig(
        joint_models=(), defer_models=(), next_action_targets=True)))
    with pytest.raises(ValueError, match="defer_models"):
        train.TrainConfig(defer_models=(("ABC", "seq2seq", 20),))
    with pytest.raises(ValueError, match="defer_models"):
        train.TrainConfig(defer_models=(("ABC", "seq2seq", 20, 0),))
    with pytest.raises(ValueError, match="defer_first"):
        train.FitConfig(defer_first=-1)
    with pytest.raises(ValueError, match="next_action_models"):
        train.TrainConfig(next_action_models=(("BLOCKS", "gru", 20),))
    with pytest.raises(ValueError, match="joint_models"):
        train.TrainConfig(joint_models=(("ABCDEF", "seq2seq"),))
    assert cfg.fit_for("attn_lstm", 30).max_steps_per_epoch == train.SEQ_BUDGET[
        "attn_lstm_sl30"][1]
    # the shipped models' budget; the seq2seq's last position carries half the loss
    assert cfg.fit_for("seq2seq", 20) == replace(cfg.seq, last_share=0.5)
    assert cfg.fit_for("attn_lstm", 20) == cfg.fit_for("tcn", 20) == cfg.seq
    assert train.TrainConfig(seq_budget={}).fit_for("tcn", 30) == cfg.seq
    assert train.TrainConfig(kind_fit={}).fit_for("seq2seq", 20) == cfg.seq
    with pytest.raises(ValueError, match="kind_fit"):
        train.TrainConfig(kind_fit={"gru": {"last_share": 0.5}})
    with pytest.raises(ValueError, match="kind_fit"):
        train.TrainConfig(kind_fit={"seq2seq": {"last_shar": 0.5}})
    with pytest.raises(ValueError, match="last_share"):
        train.TrainConfig(kind_fit={"seq2seq": {"last_share": 1.0}})
    # `train --seq last_share=0` reaches the seq2seq too
    assert train.kind_fit_under({"last_share": 0}) == {"seq2seq": {}}
    assert train.kind_fit_under({"own_history": 0}) == train.KIND_FIT
    # The decoder models train on their own history, the next-action model does not.
    assert cfg.seq.own_history == 0.5
    assert cfg.fit_for("seq2seq", 20, next_action=True) == replace(cfg.seq, own_history=0.0,
                                                                  last_share=0.5)
    with pytest.raises(ValueError, match="next_action_fit"):
        train.TrainConfig(next_action_fit={"own_hist": 0.0})
    with pytest.raises(ValueError, match="own_history"):
        train.TrainConfig(next_action_fit={"own_history": 1.5})
    with pytest.raises(ValueError, match="seq_budget"):
        train.TrainConfig(seq_budget={"gru_sl30": (8, 27)})
    with pytest.raises(ValueError, match="seq_budget"):
        train.TrainConfig(seq_budget={"tcn_sl30": (0, 27)})


def test_validation_subset_spreads_over_tasks():
    # A multi-task model's validation episodes come task by task (C, ABC, ABCD, ABCDEF x 20).
    eps = [t for t in ("C", "ABC", "ABCD", "ABCDEF") for _ in range(20)]
    sub = train.val_subset(eps)
    assert len(sub) == train.VAL_EPISODES and sub[0] == "C" and sub[-1] == "ABCDEF"
    assert {t: sub.count(t) for t in dict.fromkeys(eps)} == {"C": 16, "ABC": 16, "ABCD": 16,
                                                              "ABCDEF": 16}
    assert train.val_subset(eps[:20]) == eps[:20]      # a one-task model keeps all of them


def test_fit_config_validation():
    with pytest.raises(ValueError, match="epochs"):
        train.FitConfig(epochs=0)
    with pytest.raises(ValueError, match="sym_noise"):
        train.FitConfig(sym_noise=1.0)
    with pytest.raises(ValueError, match="tasks"):
        train.TrainConfig(tasks=("XYZ",))
    with pytest.raises(ValueError, match="kinds"):
        train.TrainConfig(kinds=("gru",))
    for bad in (1, -0.1, True, float("nan"), "0.5"):
        with pytest.raises(ValueError, match="last_share"):
            train.FitConfig(last_share=bad)


def test_sequence_loss_gives_the_last_position_its_share_against_hand_worked_values():
    # Two windows of 3 positions, 2 symbols; logits (0, log 3) give p(1) = 3/4.
    lg = torch.tensor([0.0, float(np.log(3.0))]).expand(2, 3, 2).clone()
    tgt = torch.tensor([[Windows.IGNORE, 0, 1], [1, 1, 0]])
    ce0, ce1 = -np.log(0.25), -np.log(0.75)        # targets 0 and 1
    # weight 1: the plain mean over the 5 scored positions, bit for bit F.cross_entropy's
    plain = train.sequence_loss(lg, tgt)
    assert plain.item() == pytest.approx((2 * ce0 + 3 * ce1) / 5, rel=1e-6)
    assert torch.equal(plain, torch.nn.functional.cross_entropy(
        lg.reshape(-1, 2), tgt.reshape(-1), ignore_index=Windows.IGNORE))
    # share 2/3 of a window of 3: the last column (targets 1 and 0) weighs (2/3) 2 / (1/3) = 4,
    # (ce0 + 2 ce1 + 4 ce1 + 4 ce0) / (3 + 8)
    w4 = train.sequence_loss(lg, tgt, 2 / 3)
    assert w4.item() == pytest.approx((5 * ce0 + 6 * ce1) / 11, rel=1e-6)
    # the ignored position contributes neither loss nor weight
    tgt2 = tgt.clone()
    tgt2[0, 1] = Windows.IGNORE
    assert train.sequence_loss(lg, tgt2, 2 / 3).item() == pytest.approx(
        (4 * ce0 + 6 * ce1) / 10, rel=1e-6)


def test_train_all_then_offline_eval_end_to_end(tmp_path):
    ds = SyntheticDataset(tasks=("C", "ABC"), per_task=4, run=(2, 4))
    cfg = train.TrainConfig(
        tasks=("C", "ABC"), windows=(4,), kinds=("seq2seq",), headline_seeds=(0,),
        cnn=train.FitConfig(epochs=2, batch=32, frame_stride=2),
        seq=train.FitConfig(epochs=2, batch=32, window_stride=2),
        embedding=dict(channels=(8, 16), input_size=32), seq_model=dict(hidden=16))
    summary = train.train_all(ds, tmp_path / "models", cfg, tmp_path / "cache")
    names = {p.relative_to(tmp_path / "models").as_posix()
             for p in (tmp_path / "models").rglob("*.pt")}
    assert names == {"embedding_manip.pt", "C/seq2seq_sl4.pt", "ABC/seq2seq_sl4.pt",
                     "MULTI/seq2seq_sl4.pt"}
    assert (tmp_path / "models/curves/C_seq2seq_sl4.png").stat().st_size > 1000
    _, meta = load_checkpoint(tmp_path / "models/MULTI/seq2seq_sl4.pt")
    assert set(meta["metrics"]) == {"C", "ABC"} and meta["data"]["seed"] == 0
    assert 0 <= summary["models"]["embedding_manip"]["test_frame_accuracy"] <= 1
    assert list((tmp_path / "cache").rglob("*.npz"))          # embeddings cached once
    # Resuming keeps every finished model file untouched.
    stamps = {p: p.stat().st_mtime_ns for p in (tmp_path / "models").rglob("*.pt")}
    again = train.train_all(ds, tmp_path / "models", cfg, tmp_path / "cache", resume=True)
    assert {p: p.stat().st_mtime_ns for p in stamps} == stamps
    assert again["models"]["C/seq2seq_sl4"]["C"]["edit_distance"] == \
        summary["models"]["C/seq2seq_sl4"]["C"]["edit_distance"]

    res = eval_offline.evaluate_all(ds, tmp_path / "models", FlickerConfig(), tmp_path / "cache")
    c = res["cells"]["C"]
    assert set(c) == {"seq2seq", "multitask"} and set(c["seq2seq"]) == {"raw", "filtered"}
    # The same model on the same data gives the same numbers as at training time.
    _, meta = load_checkpoint(tmp_path / "models/C/seq2seq_sl4.pt")
    assert c["seq2seq"]["raw"][4]["symbol_error"] == pytest.approx(meta["metrics"]["C"]
                                                                   ["symbol_error"])
    # The run-time pipeline from the same files gives the offline predictions frame by frame.
    ep = ds.episodes("test")[0]
    pipe = SymbolPipeline(tmp_path / "models", ep.task, window=4)
    online = [pipe.step(f)[0] for f in ep.load_rgb()[:-1]]
    model, _ = load_checkpoint(tmp_path / f"models/{ep.task}/seq2seq_sl4.pt")
    emb = pipe.cnn.embed_frames(ep.load_rgb())
    assert "".join(online) == MANIP_TABLE.decode(predict_episodes(model, [emb])[0])
    multi = SymbolPipeline(tmp_path / "models", "ABC", window=4, multitask=True)
    assert multi.predictor.task.tolist() == [1]
    md = eval_offline.render_markdown(res, "synthetic")
    assert "Manipulation - C" in md and "Multi-task" in md
    line = eval_offline.headline(res)
    assert line["cells_total"] == 0 and line["abcdef_sl20_symbol_error"] is None
    json.dumps(line)

    # The cost projection covers every planned model and stage; checkpoints carry CPU seconds.
    est = train.estimate_cost(ds, tmp_path / "models", cfg, tmp_path / "cache", probe=1)
    assert set(est["models"]) == {"C/seq2seq_sl4", "ABC/seq2seq_sl4", "MULTI/seq2seq_sl4"}
    assert all(v > 0 for c in est["models"].values() for v in c.values())
    assert set(est["stages"]) == {"cnn_manip", "embed_manip", "sequence_models"}
    assert est["total_cpu_s"] == pytest.approx(sum(est["stages"].values()))
    assert not any("own" in c for c in est["models"].values())
    # Own history adds the refresh streams of every decoder model, and only those.
    own = train.estimate_cost(ds, tmp_path / "models", replace(
        cfg, seq=replace(cfg.seq, own_history=0.5, own_from=1)), tmp_path / "cache", probe=1)
    assert all(c["own"] > 0 for c in own["models"].values())
    assert set(meta["cpu_s"]) == {"fit_cpu_s", "val_cpu_s", "test_cpu_s", "total_cpu_s"}
    # Filter tuning reads the validation split only and picks the best mean score.
    grid = (FlickerConfig(0.5, 3), FlickerConfig(0.9, 1, True))
    tune = eval_offline.tune_filter(ds, tmp_path / "models", tmp_path / "cache", grid,
                                   windows=(4,), jobs=2)
    assert {r["task"] for r in tune["rows"]} == {"C", "ABC"} and tune["split"] == "val"
    assert tune["best_mean_score"] == min(list(tune["mean_score"].values())[1:])
    # The multi-task model is tuned on each of its tasks on its own (its confidence is not the
    # one-task models'), and its rows stay out of the one-task models' choice.
    assert {(r["model"], r["task"]) for r in tune["rows"]} == {
        (m, t) for m in ("seq2seq", "multitask") for t in ("C", "ABC")}
    for family, key in (("seq2seq", "best_per_task"), ("multitask", "best_per_task_multitask")):
        for task, best in tune[key].items():
            mine = [r["score"] for r in tune["rows"]
                    if r["model"] == family and r["task"] == task and r["filter"]]
            assert [r["score"] for r in tune["rows"] if r["filter"] == best and
                    r["model"] == family and r["task"] == task] == [min(mine)]
    assert tune["best_mean_score"] == pytest.approx(min(
        np.mean([r["score"] for r in tune["rows"] if r["model"] == "seq2seq" and
                 r["filter"] == asdict(g)]) for g in grid))
    assert tune["best_per_task_mean_score"] <= tune["best_mean_score"] + 1e-12
    # Scored in two worker processes, the rows are those of one process.
    serial = eval_offline.tune_filter(ds, tmp_path / "models", tmp_path / "cache", grid,
                                      windows=(4,))
    key = lambda r: (r["model"], r["task"], r["window"], json.dumps(r["filter"]))
    assert sorted(map(key, serial["rows"])) == sorted(map(key, tune["rows"]))
    assert {key(r): r["score"] for r in serial["rows"]} == pytest.approx(
        {key(r): r["score"] for r in tune["rows"]})
    fed = eval_offline.evaluate_all(ds, tmp_path / "models", grid[1], tmp_path / "cache")
    assert fed["flicker"]["feed_decoder"] is True
    assert fed["cells"]["C"]["seq2seq"]["raw"][4]["edit_distance"] == \
        c["seq2seq"]["raw"][4]["edit_distance"]
    # One setting per task: each task's +filter cells are those of its own setting (a filter
    # that never switches against one that always does).
    never, always = FlickerConfig(1.0, 1, True), FlickerConfig(0.0, 1)
    per = eval_offline.evaluate_all(ds, tmp_path / "models", {"C": never, "ABC": always},
                                    tmp_path / "cache")
    runs = {f: eval_offline.evaluate_all(ds, tmp_path / "models", f, tmp_path / "cache")
            for f in (never, always)}

    def filtered(r, task):
        return {k: r["cells"][task]["seq2seq"]["filtered"][4][k]
                for k in ("symbol_error", "edit_distance_raw", "structure_error")}
    assert filtered(per, "C") == filtered(runs[never], "C")
    assert filtered(per, "ABC") == filtered(runs[always], "ABC") != filtered(runs[never], "ABC")
    assert per["flicker"]["C"] == asdict(never)
    assert "C thr 1.0, min 1, feed" in eval_offline.render_markdown(per, "per task")
    # The multi-task rows take their own settings; the one-task rows keep theirs.
    mt = eval_offline.evaluate_all(ds, tmp_path / "models", {"C": never, "ABC": always},
                                   tmp_path / "cache", flicker_multitask={"C": always,
                                                                          "ABC": never})

    def filtered_mt(r, task):
        return {k: r["cells"][task]["multitask"]["filtered"][4][k]
                for k in ("symbol_error", "edit_distance_raw", "structure_error")}
    assert filtered(mt, "ABC") == filtered(per, "ABC")
    assert filtered_mt(mt, "ABC") == filtered_mt(runs[never], "ABC") != \
        filtered_mt(runs[always], "ABC")
    assert mt["flicker_multitask"] == {"C": asdict(always), "ABC": asdict(never)}
    assert "multi-task model: its own setting per task: ABC thr 1.0" in \
        eval_offline.render_markdown(mt, "per task")

    # A folder holding only the multi-task model is scored too (its latency probe included).
    only = tmp_path / "only_multi"
    (only / "MULTI").mkdir(parents=True)
    for f in ("embedding_manip.pt", "MULTI/seq2seq_sl4.pt"):
        (only / f).write_bytes((tmp_path / "models" / f).read_bytes())
    alone = eval_offline.evaluate_all(ds, only, FlickerConfig(), tmp_path / "cache")
    assert set(alone["cells"]["ABC"]) == {"multitask"}
    assert alone["timing"]["predict_ms_per_step"] > 0

    # A data set of another seed was never trained on: every split of it is scored.
    assert eval_offline.splits_for(ds, tmp_path / "models", "auto") == ("test",)
    fresh = SyntheticDataset(tasks=("C", "ABC"), per_task=4, run=(2, 4), seed=5)
    splits = eval_offline.splits_for(fresh, tmp_path / "models", "auto")
    assert splits == ("train", "val", "test")
    res = eval_offline.evaluate_all(fresh, tmp_path / "models", FlickerConfig(), None, splits)
    assert res["test_episodes"]["C"] == sum(e.task == "C" for sp in splits
                                            for e in fresh.episodes(sp))
    assert "splits train+val+test" in eval_offline.render_markdown(res, "fresh")
    # Data written by other simulator code than the models' training data is named as such.
    assert meta["data"]["code_commit"] == "synthetic"
    other = SimpleNamespace(meta={"code_commit": "0123456789abcdef"})
    prov = eval_offline.data_provenance(other, tmp_path / "models")
    assert prov == {"code_commit": "0123456789abcdef", "models_trained_on": "synthetic",
                    "same_generator": False}
    assert eval_offline.data_provenance(fresh, tmp_path / "models")["same_generator"] is True
    assert eval_offline.data_provenance(SimpleNamespace(meta={}), tmp_path / "models")[
        "same_generator"] is None
    assert "Data generated by code at 0123456" in eval_offline.render_markdown(
        {**res, "data": prov}, "other code")
    assert "Data generated by code" not in eval_offline.render_markdown(res, "fresh")
    # A sequence model retrained on newer data beside the old CNN is named with its own data.
    mixed = tmp_path / "mixed"
    (mixed / "C").mkdir(parents=True)
    (mixed / "embedding_manip.pt").write_bytes((tmp_path / "models" / "embedding_manip.pt")
                                               .read_bytes())
    blob = torch.load(tmp_path / "models" / "C" / "seq2seq_sl4.pt", weights_only=True)
    blob["meta"]["data"]["code_commit"] = "fedcba9876543210"
    torch.save(blob, mixed / "C" / "seq2seq_sl4.pt")
    prov = eval_offline.data_provenance(fresh, mixed)
    assert prov["models_trained_on"] == "synthetic"
    assert prov["sequence_models_trained_on"] == ["fedcba9876543210"]
    assert prov["same_generator"] is False
    assert "the CNNs' training data at synthet, the sequence models' at fedcba9" in \
        eval_offline.render_markdown({**res, "data": prov}, "mixed")
    assert eval_offline.data_provenance(SimpleNamespace(meta={"code_commit": "fedcba9876543210"
                                                              }), mixed)["same_generator"] is False


def test_filter_tuning_scores_a_task_by_the_mean_over_its_models():
    # Two SLs of one task: a setting's task score is the mean of its two models' scores, so
    # the setting one model likes best can lose to one that suits both.
    f1, f2 = {"threshold": 0.5}, {"threshold": 0.9}
    rows = [{"model": "seq2seq", "task": "ABC", "window": w, "filter": f, "score": sc}
            for w, f, sc in ((10, f1, 0.10), (20, f1, 0.50), (10, f2, 0.20), (20, f2, 0.30))]
    got = eval_offline._task_scores(rows)
    assert got[("seq2seq", "ABC", json.dumps(f1))] == pytest.approx(0.30)
    assert got[("seq2seq", "ABC", json.dumps(f2))] == pytest.approx(0.25)


def test_eval_filter_flags_conflict_is_a_clear_error(tmp_path, capsys):
    with pytest.raises(SystemExit) as e:
        eval_offline.main(["--data", str(tmp_path), "--flicker-per-task",
                           "--flicker-threshold", "0.5"])
    assert e.value.code == 2 and "--no-flicker-per-task" in capsys.readouterr().err


def test_eval_without_models_is_a_clear_error(tmp_path):
    with pytest.raises(FileNotFoundError, match="no sequence model files"):
        eval_offline.evaluate_all(SyntheticDataset(per_task=1), tmp_path, FlickerConfig(), None)


def test_parallel_training_gives_the_same_models(tmp_path):
    """jobs=2 forks workers for the CNNs and the sequence models: each model is seeded on its
    own, so the files must match a serial run's."""
    ds = SyntheticDataset(tasks=("C", "BLOCKS"), per_task=3, run=(2, 3))
    cfg = train.TrainConfig(
        tasks=("C", "BLOCKS"), windows=(3,), kinds=("seq2seq", "tcn"), headline_seeds=(0,),
        cnn=train.FitConfig(epochs=1, batch=32, frame_stride=3),
        seq=train.FitConfig(epochs=2, batch=32, window_stride=3),
        embedding=dict(channels=(8, 16), input_size=32), seq_model=dict(hidden=8))
    serial = train.train_all(ds, tmp_path / "a", cfg, tmp_path / "cache_a")
    parallel = train.train_all(ds, tmp_path / "b", cfg, tmp_path / "cache_b", jobs=2)
    assert set(parallel["models"]) == set(serial["models"]) == {
        "embedding_manip", "embedding_blocks", "C/seq2seq_sl3", "C/tcn_sl3",
        "BLOCKS/seq2seq_sl3", "BLOCKS/tcn_sl3"}
    for name in ("embedding_blocks.pt", "C/tcn_sl3.pt", "BLOCKS/seq2seq_sl3.pt"):
        sa = torch.load(tmp_path / "a" / name, weights_only=True)["state_dict"]
        sb = torch.load(tmp_path / "b" / name, weights_only=True)["state_dict"]
        assert all(torch.equal(sa[k], sb[k]) for k in sa), name
    with pytest.raises(ValueError, match="cache"):
        train.train_all(ds, tmp_path / "c", cfg, None, jobs=2)


def test_span_corruption_ends_windows_in_one_wrong_symbol_and_keeps_targets():
    rng = np.random.default_rng(1)
    eps = _oracle_episodes(3, rng)
    w = Windows(eps, window=8)
    rows = torch.arange(len(w))
    gen = torch.Generator().manual_seed(0)
    _, clean, tgt0, _ = w.batch(rows, BOS, lags=(1, 1), n_symbols=12,
                                gen=torch.Generator().manual_seed(0))
    _, sym, tgt, _ = w.batch(rows, BOS, lags=(1, 1), n_symbols=12, gen=gen, sym_span=0.999)
    assert torch.equal(tgt, tgt0)                  # only the decoder's inputs are corrupted
    changed = 0
    for s, c in zip(sym, clean):
        diff = (s != c).nonzero().flatten()
        if len(diff):
            changed += 1
            # From the first changed input to the window's end: one symbol.
            assert len(set(s[diff[0]:].tolist())) == 1
    assert changed > 0.5 * len(rows)
    with pytest.raises(ValueError, match="sym_span"):
        train.FitConfig(sym_span=1.0)


def test_own_history_windows_read_the_streamed_predictions_at_run_time_positions():
    rng = np.random.default_rng(2)
    eps = _oracle_episodes(2, rng)
    w = Windows(eps, window=6)
    model = build("seq2seq", n_symbols=12, hidden=16, window=6).eval()
    preds = predict_episodes(model, [e.emb for e in eps])
    rows = torch.arange(len(w))
    with pytest.raises(ValueError, match="set_own"):
        w.batch(rows, BOS, own=0.5)
    with pytest.raises(ValueError, match="lengths"):
        w.set_own([preds[0][1:]] + preds[1:], BOS)
    w.set_own(preds, BOS)
    _, sym, tgt, _ = w.batch(rows, BOS, lags=(1, 1), n_symbols=12,
                             gen=torch.Generator().manual_seed(0), own=0.999)
    _, _, tgt0, _ = w.batch(rows, BOS, lags=(1, 1))
    assert torch.equal(tgt, tgt0)                   # targets stay the labels
    # Window ending at frame t of episode 0: position j reads the prediction for frame j that
    # the streaming predictor made at frame j-1 (preds[0][j-1]), BOS at frame 0 and padding.
    t = 8
    expect = [BOS if j <= 0 else int(preds[0][j - 1]) for j in range(t - 5, t + 1)]
    assert sym[t].tolist() == expect
    # Episode 1's first window: BOS throughout (frame 0 has no prediction).
    first1 = len(eps[0].labels) - 1
    assert sym[first1].tolist() == [BOS] * 6
    # Only episode 1 streamed: episode 0's windows read the lagged labels again.
    w2 = Windows(eps, window=6)
    w2.set_own(preds[1:], BOS, [1])
    _, sym2, _, _ = w2.batch(rows, BOS, lags=(1, 1), n_symbols=12,
                             gen=torch.Generator().manual_seed(0), own=0.999)
    _, clean, _, _ = w2.batch(rows, BOS, lags=(1, 1))
    assert torch.equal(sym2[:first1], clean[:first1])
    assert torch.equal(sym2[first1:], sym[first1:])


def test_own_history_training_runs_and_is_validated():
    rng = np.random.default_rng(3)
    tr, va = _oracle_episodes(6, rng), _oracle_episodes(2, rng)
    torch.manual_seed(0)
    model = build("seq2seq", n_symbols=12, hidden=16, window=5)
    cfg = train.FitConfig(epochs=3, batch=32, lr=1e-2, window_stride=1, own_history=0.5,
                          own_from=2, own_episodes=4)
    calls = []
    orig = Windows.set_own
    try:
        Windows.set_own = lambda self, p, b, i: (calls.append(len(p)), orig(self, p, b, i))[1]
        hist = train.fit_sequence(model, tr, va, cfg, MANIP_TABLE)
    finally:
        Windows.set_own = orig
    assert calls == [4, 4]           # a subset of 4 episodes before epochs 2 and 3
    assert np.isfinite(hist["loss"]).all()
    with pytest.raises(ValueError, match="own_history"):
        train.FitConfig(own_history=1.0)
    with pytest.raises(ValueError, match="own_from"):
        train.FitConfig(own_from=0)


def test_streaming_exclude_masks_a_symbol_and_feeds_the_choice_back():
    torch.manual_seed(0)
    model = build("seq2seq", n_symbols=12, hidden=16, window=4)
    emb = np.random.default_rng(0).normal(size=(3, 16)).astype(np.float32)
    free = StreamingPredictor(model, 3)
    first = free.step(emb)
    masked = StreamingPredictor(model, 3)
    got = masked.step(emb, np.array([first[0], -1, first[2]]))
    assert got[0] != first[0] and got[2] != first[2] and got[1] == first[1]
    # The masked stream's choice is the best of the rest, and what its decoder reads next.
    p = free.probs[0].copy()
    p[first[0]] = 0
    assert got[0] == p.argmax()
    assert masked.next_raw.tolist() == got.tolist()


def test_frame_samples_pair_each_sampled_frame_with_its_lagged_one():
    from symbol_predictor.data import frame_samples
    from symbol_predictor.models import stack_lagged

    rgb = (np.arange(12, dtype=np.uint8)[:, None, None, None] * np.ones((1, 4, 4, 3), np.uint8))
    ref = SimpleNamespace(id="C-0001", task="C", length=12, labels="AAAABBBBCCCC",
                          load_rgb=lambda: rgb)
    x1, y1 = frame_samples([ref], MANIP_TABLE, lambda f: f, 3, "t")
    x2, y2 = frame_samples([ref], MANIP_TABLE, lambda f: f, 3, "t", lag=5)
    assert x1.shape[-1] == 3 and x2.shape == x1.shape[:-1] + (6,)
    np.testing.assert_array_equal(y1, y2)
    frames = x2[:, 0, 0, 0]
    np.testing.assert_array_equal(x2[:, 0, 0, 3], np.maximum(frames.astype(int) - 5, 0))
    # The same pairs the run-time stacking makes over the whole episode.
    np.testing.assert_array_equal(x2, stack_lagged(rgb, 5)[frames])

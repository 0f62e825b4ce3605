"""DS learners: configs, input validation, save/load round trip and bad model files; LASA
metrics and a tiny LASA fit."""
import numpy as np
import pytest

from dsp_primitives import ds
from dsp_primitives.offline import lasa_bench
from test_ds_stability import curved_demos


@pytest.fixture(scope="module")
def model():
    return ds.fit_ds("lpv", curved_demos(), 0.02, K=3, iters=15)


@pytest.mark.parametrize("method,kw", [("lpv", {"K": 3}), ("clf", {"K": 3}),
                                       ("clf", {"K": 3, "warp_iters": 20}), ("diffeo", {}),
                                       ("diffeo", {"latent_line": "arrival"}), ("tube", {}),
                                       ("tube", {"follow": "demos", "lyapunov": "quadratic"})])
def test_save_load_round_trip(method, kw, tmp_path):
    model = ds.fit_ds(method, curved_demos(), 0.02, **({} if method == "tube" else {"iters": 15}), **kw)
    path = model.save(tmp_path / "m.npz")
    back = ds.load_ds(path, expect_kind=model.kind)
    x = np.random.default_rng(0).standard_normal((20, 3))
    assert back.config == model.config
    assert np.array_equal(back.velocity(x), model.velocity(x))
    assert np.array_equal(back.step(x, 0.05), model.step(x, 0.05))
    assert back.max_speed == model.max_speed and back.dim == 3


def test_bad_files_name_the_file(model, tmp_path):
    with pytest.raises(FileNotFoundError, match="nope.npz"):
        ds.load_ds(tmp_path / "nope.npz")
    bad = tmp_path / "corrupt.npz"
    bad.write_bytes(b"not a zip file at all")
    with pytest.raises(ValueError, match="corrupt.npz"):
        ds.load_ds(bad)
    good = model.save(tmp_path / "good.npz")
    raw = dict(np.load(good, allow_pickle=False))
    with pytest.raises(ValueError, match="expected 'diffeo'"):
        ds.load_ds(good, expect_kind="diffeo")
    for name, edit in (("missing.npz", lambda r: r.pop("A")),
                       ("nan.npz", lambda r: r["A"].__setitem__((0, 0, 0), np.nan)),
                       ("shape.npz", lambda r: r.__setitem__("P", np.eye(2))),
                       ("nometa.npz", lambda r: r.pop("__meta__"))):
        r = {k: v.copy() for k, v in raw.items()}
        edit(r)
        np.savez(tmp_path / name, **r)
        with pytest.raises(ValueError, match=name):
            ds.load_ds(tmp_path / name)
    assert np.array_equal(ds.load_ds(good).params["A"], raw["A"])   # the good file is untouched


def test_diffeo_file_breaking_the_diffeomorphism_bound_is_rejected(tmp_path):
    good = ds.fit_ds("diffeo", curved_demos(), 0.02, iters=15).save(tmp_path / "d.npz")
    r = dict(np.load(good, allow_pickle=False))
    r["shifts"] = r["shifts"] * 10.0          # |v| max|grad k| >= 1: phi may fold over
    np.savez(tmp_path / "fold.npz", **r)
    with pytest.raises(ValueError, match="fold.npz.*diffeomorphism"):
        ds.load_ds(tmp_path / "fold.npz")


def test_clf_file_with_a_folding_warp_is_rejected(tmp_path):
    good = ds.fit_ds("clf", curved_demos(), 0.02, K=3, iters=10, warp_iters=10).save(tmp_path / "c.npz")
    r = dict(np.load(good, allow_pickle=False))
    r["wv"] = r["wv"] * 50.0
    np.savez(tmp_path / "cfold.npz", **r)
    with pytest.raises(ValueError, match="cfold.npz.*diffeomorphism"):
        ds.load_ds(tmp_path / "cfold.npz")


def test_configs_reject_bad_values():
    for kw, field in (({"K": 0}, "K"), ({"eps": 0.0}, "eps"), ({"iters": -1}, "iters"),
                      ({"cos_weight": -1.0}, "cos_weight")):
        with pytest.raises(ValueError, match=field):
            ds.LPVDSConfig(**kw)
    for kw, field in (({"n_asym": -1}, "n_asym"), ({"kernel_width": -0.1}, "kernel_width"), ({"rho0": 1.5}, "rho0"), ({"v_floor": 0.0}, "v_floor"),
                      ({"warp_iters": -1}, "warp_iters"), ({"warp_contraction": 1.0}, "warp_contraction"),
                      ({"warp_radii": (0.1, -1.0)}, "warp_radii")):
        with pytest.raises(ValueError, match=field):
            ds.CLFDSConfig(**kw)
    for kw, field in (({"contraction": 1.0}, "contraction"), ({"radii": ()}, "radii"),
                      ({"k_min": 0.0}, "k_min"), ({"points": 2}, "points"),
                      ({"latent_line": "curve"}, "latent_line")):
        with pytest.raises(ValueError, match=field):
            ds.DiffeoDSConfig(**kw)
    with pytest.raises(ValueError, match="substeps"):
        ds.StepConfig(substeps=0)
    with pytest.raises(ValueError, match="smooth_window"):
        ds.PrepConfig(smooth_window=4)
    with pytest.raises(ValueError, match="method"):
        ds.fit_ds("nope", curved_demos(), 0.02)


def test_bad_demos_and_inputs(model):
    demos = curved_demos()
    with pytest.raises(ValueError, match="NaN"):
        ds.fit_ds("linear", [demos[0], np.full_like(demos[1], np.nan)], 0.02)
    with pytest.raises(ValueError, match="target"):
        ds.fit_ds("linear", [d + 1.0 for d in demos], 0.02)
    with pytest.raises(ValueError, match="dt"):
        ds.fit_ds("linear", demos, -0.1)
    with pytest.raises(ValueError, match="shape"):
        model.velocity(np.zeros(2))
    with pytest.raises(ValueError, match="NaN"):
        model.step(np.array([np.nan, 0, 0]), 0.05)
    with pytest.raises(ValueError, match="dt"):
        model.step(np.zeros(3), 0.0)


def test_metrics_on_known_paths():
    t = np.linspace(0, 1, 101)
    a = np.stack([10 * t, 0 * t], 1)
    assert lasa_bench.swept_error_area(a, a) == 0.0
    assert lasa_bench.swept_error_area(a, a + [0, 2.0]) == pytest.approx(20.0)
    assert lasa_bench.dtw_distance(a, a) == 0.0
    assert lasa_bench.dtw_distance(a, a + [0, 2.0]) == pytest.approx(2.0)
    warped = np.repeat(a, 3, axis=0)[::2]     # same path, different timing
    assert lasa_bench.dtw_distance(a, warped) == pytest.approx(0.0, abs=1e-12)


def test_tiny_lasa_fit_reduces_the_error():
    demos = lasa_bench.load_shape("Sine")
    train = [demos[i][0] for i in lasa_bench.TRAIN]
    dts = [demos[i][2] for i in lasa_bench.TRAIN]
    pos, vel, _ = demos[5]

    def rmse(m):
        return np.sqrt(np.mean(np.sum((m.velocity(pos, capped=False) - vel) ** 2, 1)))

    before = rmse(ds.fit_ds("lpv", train, dts, K=4, iters=0))
    after_model = ds.fit_ds("lpv", train, dts, K=4, iters=30)
    assert rmse(after_model) < 0.7 * before
    cfg = lasa_bench.BenchConfig(n_random=4, horizon=3.0)
    res = lasa_bench.evaluate_shape(after_model, demos, cfg, np.random.default_rng(0))
    assert res["diverged"] == 0 and res["not_converged"] == 0 and res["v_increases"] == 0
    assert res["sea_mm2"] < lasa_bench.evaluate_shape(
        ds.fit_ds("linear", train, dts), demos, cfg, np.random.default_rng(0))["sea_mm2"]

"""LASA reference floor (lasa_bench --reference): held-out demos scored against the training
demos themselves, with the bench's own metrics."""
import numpy as np

from dsp_primitives.offline import lasa_bench


def test_a_demo_scored_against_itself_is_zero_and_a_shift_is_not():
    pos, _, dt = lasa_bench.load_shape("Sine")[5]
    T = (len(pos) - 1) * dt
    sea, dtw = lasa_bench.score_path(pos, T, pos, dt, 200)
    assert sea < 1e-9 and dtw < 1e-9
    sea, dtw = lasa_bench.score_path(pos + [2.0, 0.0], T, pos, dt, 200)
    assert sea > 10 and 0 < dtw <= 2.0 + 1e-9   # DTW may match a point to a nearer one
    # a path that arrives early is held at its end on the demo's clock, so only SEA sees timing
    sea_fast, dtw_fast = lasa_bench.score_path(pos, 0.5 * T, pos, dt, 200)
    assert sea_fast > 10 and dtw_fast < 1e-9


def test_reference_floor_rows():
    rows = lasa_bench.reference_floor(["Sine"])
    r = rows["Sine"]
    assert set(r) == {"best_demo", "mean_demo", "mean_shifted"}
    for v in r.values():
        assert np.isfinite(v["sea_mm2"]) and v["sea_mm2"] > 0 and v["dtw_mm"] > 0
    # the oracle's best training demo beats (or ties) the mean demo on this near-parallel shape
    assert r["best_demo"]["sea_mm2"] <= r["mean_demo"]["sea_mm2"] + 1e-9

"""Tube-DS (dsp_primitives.ds.TubeDS): the tube Lyapunov function has the target as its only
critical point, the corrected field descends it for ANY nominal field (random parameters, in
continuous and 20 Hz time, starts far outside the tube), and on LASA it follows the demos."""
import numpy as np
import pytest

from dsp_primitives import ds
from dsp_primitives.offline import lasa_bench


def random_tube(d, seed, alpha=1e-3):
    """A TubeDS whose tube path is a random walk that winds and crosses itself, with a random
    nominal field (arbitrary samples, velocities and gains): only V and the correction are real."""
    rng = np.random.default_rng(seed)
    vc = np.cumsum(rng.standard_normal((60, d)), 0)
    vc -= vc[-1]
    params = {"c": 3 * rng.standard_normal((80, d)), "cd": 10 * rng.standard_normal((80, d)),
              "k": rng.uniform(0, 20, 80), "vc": vc}
    model = ds.TubeDS(ds.TubeDSConfig(width=0.3, alpha=alpha), params, 1.0, 1.0, 50.0)
    model._check_params()
    return model


@pytest.mark.parametrize("d,alpha", [(2, 1e-3), (2, 1.0), (3, 1e-2)])
def test_tube_lyapunov_has_the_target_as_its_only_critical_point(d, alpha):
    m = random_tube(d, seed=d, alpha=alpha)
    vc = m.params["vc"]
    # on the path itself (vertices and points between them) the minimiser lies ahead: G != 0
    t = np.random.default_rng(0).uniform(0, 1, (len(vc) - 1, 1))
    on = np.vstack([vc[:-1], vc[:-1] + t * np.diff(vc, axis=0)])
    x = np.vstack([on, 5 * np.random.default_rng(1).standard_normal((400, d))])
    V, G = ds._tube_lyapunov(vc, x, alpha)
    assert np.all(V > 0) and np.all(np.linalg.norm(G, axis=1) > 0)
    assert ds._tube_lyapunov(vc, np.zeros((1, d)), alpha)[0][0] < 1e-20       # rounding only
    assert np.all(V <= np.sum(x ** 2, 1) + 1e-12)                 # the target is on the path
    assert np.all(V >= ds._tube_lyapunov(vc, x, 0.0)[0] - 1e-12)  # >= dist^2: radially unbounded
    # G is V's gradient wherever V is smooth (central differences, off the path)
    h, xo = 1e-6, x[len(on):]
    fd = np.stack([(ds._tube_lyapunov(vc, xo + h * e, alpha)[0] - ds._tube_lyapunov(vc, xo - h * e, alpha)[0])
                   / (2 * h) for e in np.eye(d)], 1)
    assert np.mean(np.all(np.abs(fd - G[len(on):]) < 1e-4 * (1 + np.abs(G[len(on):])), 1)) > 0.98


@pytest.mark.parametrize("d", [2, 3])
def test_random_tube_parameters_descend_in_continuous_and_20hz_time(d):
    m = random_tube(d, seed=10 + d)
    x = 4 * np.random.default_rng(2).standard_normal((300, d))
    assert np.all(m.lyapunov_rate(x) < 0)
    V = m.lyapunov(x)
    for _ in range(60):
        x = m.step(x, 0.05)
        Vn = m.lyapunov(x)
        assert np.all(Vn < V)
        V = Vn


def test_tube_path_must_end_at_the_target(tmp_path):
    demos = lasa_bench.load_shape("Angle")
    m = ds.fit_ds("tube", [demos[i][0] for i in lasa_bench.TRAIN], [demos[i][2] for i in lasa_bench.TRAIN])
    r = dict(np.load(m.save(tmp_path / "t.npz"), allow_pickle=False))
    r["vc"] = r["vc"] + 1.0
    np.savez(tmp_path / "tshift.npz", **r)
    with pytest.raises(ValueError, match="tshift.npz.*end at the target"):
        ds.load_ds(tmp_path / "tshift.npz")
    for kw, field in (({"alpha": 0.0}, "alpha"), ({"follow": "nearest"}, "follow"),
                      ({"lyapunov": "wsaqf"}, "lyapunov"), ({"width": -1.0}, "width"), ({"points": 2}, "points")):
        with pytest.raises(ValueError, match=field):
            ds.TubeDSConfig(**kw)


def test_lasa_gshape_follows_the_demos_and_converges_from_far_outside_the_tube():
    # GShape winds round the target and its hook passes near its start: a V that is not built
    # from the tube (a quadratic, or the tube V with a large alpha) makes the correction cut
    # straight to the target from the start
    demos = lasa_bench.load_shape("GShape")
    train = [demos[i] for i in lasa_bench.TRAIN]
    cfg = lasa_bench.BenchConfig()

    def dtw_mm(m):
        return np.mean([lasa_bench.dtw_distance(lasa_bench.resample_time(lasa_bench.reproduce(m, pos, dt, cfg)[1], 200),
                                                lasa_bench.resample_time(pos, 200)) for pos, _, dt in train])
    m = ds.fit_ds("tube", [d[0] for d in train], [d[2] for d in train])
    quad = ds.fit_ds("tube", [d[0] for d in train], [d[2] for d in train], lyapunov="quadratic")
    tube_mm, quad_mm = dtw_mm(m), dtw_mm(quad)
    assert tube_mm < 1.5 and quad_mm > 3.0, (tube_mm, quad_mm)     # 0.86 / 4.35 when written
    lo, hi = np.min([d[0].min(0) for d in train], 0), np.max([d[0].max(0) for d in train], 0)
    x = np.random.default_rng(0).uniform(lo - (hi - lo), hi + (hi - lo), (30, 2))   # up to 3x the box
    duration = np.mean([(len(d[0]) - 1) * d[2] for d in train])
    V, seen = m.lyapunov(x), [x]
    for k in range(int(10 * duration / 0.05)):
        x = m.step(x, 0.05)
        Vn = m.lyapunov(x)
        assert np.all((Vn < V) | (V < 1e-24))
        V = Vn
        if k % 10 == 0:
            seen.append(x)
    assert np.linalg.norm(x, axis=1).max() < 1.0                              # mm
    seen = np.concatenate(seen)
    assert np.all(m.lyapunov_rate(seen[np.linalg.norm(seen, axis=1) > 1e-3]) < 0)   # continuous time too

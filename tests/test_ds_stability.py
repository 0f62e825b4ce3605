"""Stable DS learners (dsp_primitives.ds): stability by construction, in continuous and 20 Hz
discrete time, for fitted and for random parameters; re-targeting; orientation."""
import numpy as np
import pytest
import torch

from dsp_primitives import ds
from sil_common import contract

DT = 1.0 / contract.CONTROL_HZ


def assert_v_falls_every_20hz_step(model, x, steps=40):
    V = model.lyapunov(x)
    for _ in range(steps):
        x = model.step(x, 0.05)
        Vn = model.lyapunov(x)
        assert np.all(Vn < V)
        V = Vn

def curved_demos(d=3, n=5, T=120, seed=0):
    """Five curved 3-D (or 2-D) reaches that end at the origin, with varied starts."""
    rng = np.random.default_rng(seed)
    t = np.linspace(0, 1, T)[:, None]
    out = []
    for _ in range(n):
        start = np.array([0.3, 0.2, 0.25][:d]) + 0.03 * rng.standard_normal(d)
        bend = np.array([0.0, -0.15, 0.1][:d]) * np.sin(np.pi * t)
        out.append(start * (1 - t) ** 2 + bend * (1 - t))
    return out


@pytest.fixture(scope="module", params=["lpv", "clf", "clf-warp", "seds", "linear", "diffeo", "tube"])
def fitted(request):
    method, kw = (("clf", {"warp_iters": 15}) if request.param == "clf-warp"
                  else (request.param, {}))
    return ds.fit_ds(method, curved_demos(), 0.02, **({} if method == "tube" else {"iters": 25}), **kw)


def random_starts(n=60, scale=1.0, d=3, seed=1):
    return np.random.default_rng(seed).standard_normal((n, d)) * scale


def test_random_unconstrained_parameters_are_stable():
    g = torch.Generator().manual_seed(0)
    for d in (2, 3):
        for K in (1, 5):
            for learn_P in (True, False):
                raw = {k: 3.0 * torch.randn(*s, generator=g, dtype=torch.float64) for k, s in
                       {"L": (d, d), "B": (K, d, d), "W": (K, d, d), "mu": (K, d),
                        "Cg": (K, d, d), "logpi": (K,)}.items()}
                P, A, mu, Lg, logpi = ds._lpv_matrices(raw, 1e-3, learn_P)
                assert torch.linalg.eigvalsh(P).min() > 0
                Q = A.transpose(-1, -2) @ P + P @ A
                assert torch.linalg.eigvalsh(0.5 * (Q + Q.transpose(-1, -2))).max() < 0
                model = ds.LPVDS(ds.LPVDSConfig(K=K), {"P": P.numpy(), "A": A.numpy(),
                                 "mu": mu.numpy(), "Lg": Lg.numpy(), "logpi": logpi.numpy()},
                                 1.0, 1.0, 10.0)
                x = random_starts(300, 5.0, d)
                assert np.all(model.lyapunov_rate(x) < 0)
                V = model.lyapunov(x[:50])
                for _ in range(40):
                    x[:50] = model.step(x[:50], 0.05)
                    Vn = model.lyapunov(x[:50])
                    assert np.all(Vn < V)
                    V = Vn


def test_clf_with_random_parameters_is_stable():
    rng = np.random.default_rng(0)
    for d in (2, 3):
        K, L = 4, 3

        def pd(n):
            M = rng.standard_normal((n, d, d))
            return M @ M.transpose(0, 2, 1) + 1e-3 * np.eye(d)
        params = {"A": 3 * rng.standard_normal((K, d, d)), "b": 3 * rng.standard_normal((K, d)),
                  "mu": rng.standard_normal((K, d)), "Lg": np.linalg.cholesky(pd(K)),
                  "logpi": np.log(np.full(K, 1 / K)), "P0": pd(1)[0], "Pl": pd(L),
                  "ml": rng.standard_normal((L, d)),
                  "kc": rng.standard_normal((20, d)), "ka": 5 * rng.standard_normal((20, d))}
        for warp in (False, True):   # V = W(x), and V = W(phi(x)) for a random diffeomorphism
            w = {}
            if warp:
                r = random_diffeo(d, seed=d).params
                w = {"wc": r["centers"], "wr": r["radii"], "wv": r["shifts"], "wo": r["origin"]}
            model = ds.CLFDS(ds.CLFDSConfig(K=K, n_asym=L, kernel_width=0.3), {**params, **w}, 1.0, 1.0, 10.0)
            model._check_params()
            x = random_starts(300, 3.0, d)
            assert np.all(model.lyapunov_rate(x) < 0)
            assert_v_falls_every_20hz_step(model, x)


def random_diffeo(d, n=40, seed=0, contraction=0.95):
    """A DiffeoDS with random kernels at the largest shifts the diffeomorphism bound allows."""
    rng = np.random.default_rng(seed)
    radii = rng.uniform(0.05, 1.0, n)
    v = rng.standard_normal((n, d))
    v *= (contraction * radii / ds._GRAD_MAX / np.linalg.norm(v, axis=1))[:, None]
    params = {"centers": rng.standard_normal((n, d)), "radii": radii, "shifts": v,
              "origin": np.zeros(d), "k_r": np.array([0.0, 0.5, 1.0, 2.0]),
              "k_val": rng.uniform(0.2, 5.0, 4)}
    params["origin"] = ds._diffeo_apply(params["centers"], radii, v, np.zeros((1, d)), False)[0][0]
    model = ds.DiffeoDS(ds.DiffeoDSConfig(), params, 1.0, 1.0, 10.0)
    model._check_params()
    return model


def test_diffeo_with_random_parameters_is_stable():
    for d in (2, 3):
        model = random_diffeo(d, seed=d)
        assert np.allclose(model._phi(np.zeros((1, d)))[0], 0)      # the target stays the target
        x = random_starts(300, 2.0, d)
        assert np.all(model.lyapunov_rate(x) < 0)
        # the Jacobian is the derivative of phi (finite differences)
        y, J = model._phi(x[:20], True)
        for i in range(d):
            e = np.zeros(d)
            e[i] = 1e-6
            fd = (model._phi(x[:20] + e)[0] - model._phi(x[:20] - e)[0]) / 2e-6
            assert np.allclose(J[:, :, i], fd, atol=1e-5)
        assert np.all(np.linalg.det(J) > 0)
        assert_v_falls_every_20hz_step(model, x)


def test_continuous_time_lyapunov_decrease_along_rollouts(fitted):
    traj = fitted.rollout(random_starts(40, 0.5), DT, 80)
    pts = traj.reshape(-1, 3)
    pts = pts[np.linalg.norm(pts, axis=1) > 1e-6]
    assert np.all(fitted.lyapunov_rate(pts) < 0)


def test_discrete_20hz_lyapunov_decreases_every_step_and_converges(fitted):
    x = np.vstack([random_starts(40, 0.4), random_starts(10, 5.0, seed=2)])  # far starts too
    V = fitted.lyapunov(x)
    for _ in range(int(40 / DT)):
        x = fitted.step(x, DT)
        Vn = fitted.lyapunov(x)
        # below ~1e-24 (|x| ~ 1e-12 m) float rounding of V is the floor: the step holds there
        assert np.all((Vn < V) | ((Vn <= V) & (V < 1e-24))), "V must decrease every control step"
        V = Vn
    assert np.linalg.norm(x, axis=1).max() < 0.02


def test_speed_cap_and_coarse_steps_keep_the_decrease(fitted):
    x = random_starts(30, 1.0)
    for dt in (DT, 0.5, 3.0):   # coarse periods exercise the backtracking
        y = fitted.step(x, dt, max_speed=0.05)
        assert np.all(np.linalg.norm(y - x, axis=1) <= 0.05 * dt * (1 + 1e-9))
        assert np.all(fitted.lyapunov(y) < fitted.lyapunov(x))


def test_moved_target_moves_the_attractor(fitted):
    goal = np.array([0.5, 0.0, 0.3])
    p = goal + np.array([0.3, 0.2, 0.25])
    for k in range(int(30 / DT)):
        if k == int(2 / DT):
            goal = np.array([0.4, 0.3, 0.2])     # the object moved: next tick, new attractor
        p = goal + fitted.step(p - goal, DT)
    assert np.linalg.norm(p - goal) < 0.01


def test_fitted_velocity_follows_the_demos():
    demos = curved_demos()
    m = ds.fit_ds("lpv", demos, 0.02, iters=40)
    x = demos[0][:-10]
    v = np.gradient(demos[0], 0.02, axis=0)[:-10]
    cos = np.sum(m.velocity(x) * v, 1) / (np.linalg.norm(m.velocity(x), axis=1) * np.linalg.norm(v, axis=1))
    assert np.median(cos) > 0.95


def test_orientation_ds_converges_monotonically():
    rng = np.random.default_rng(0)
    o = ds.OrientationDS()
    for _ in range(20):
        R = ds.so3_exp(rng.standard_normal(3) * 1.5)
        G = ds.so3_exp(rng.standard_normal(3))
        ang = np.linalg.norm(o.error(R, G))
        for _ in range(200):
            R = o.step(R, G, DT)
            a = np.linalg.norm(o.error(R, G))
            assert a < ang or ang < 1e-9
            ang = a
            assert np.allclose(R.T @ R, np.eye(3), atol=1e-9)
        assert ang < 1e-3
    # the angle-pi case has no unique geodesic; any choice must still converge
    R = ds.so3_exp(np.array([np.pi, 0, 0]))
    for _ in range(200):
        R = o.step(R, np.eye(3), DT)
    assert np.linalg.norm(o.error(R, np.eye(3))) < 1e-3


def test_so3_log_exp_round_trip():
    rng = np.random.default_rng(3)
    for _ in range(50):
        w = rng.standard_normal(3)
        w *= rng.uniform(0, np.pi - 1e-3) / np.linalg.norm(w)
        assert np.allclose(ds.so3_log(ds.so3_exp(w)), w, atol=1e-6)

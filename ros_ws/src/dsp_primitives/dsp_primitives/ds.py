"""Stable first-order dynamical systems x_dot = f(x) learned from demonstrations (ROS-free).

Every DS lives in its target frame (the target is the origin) and is globally asymptotically
stable there *by construction*: each learner's parameterisation admits a Lyapunov function V
with dV/dt < 0 for every value of its unconstrained parameters, so the optimiser cannot break it.

- ``LPVDS``: f(x) = sum_k gamma_k(x) A_k x, V = x^T P x, P = L L^T + eps I,
  A_k = P^-1 (S_k - (B_k B_k^T + eps I)) with S_k skew: A_k^T P + P A_k = -2 (B_k B_k^T + eps I).
- ``SEDS`` (baseline): the same form with P = I (A_k + A_k^T < 0), gating from a GMM on [x, xdot].
- ``LinearDS`` (baseline): x_dot = A x, A = S - (B B^T + eps I), i.e. SEDS with one component.
- ``CLFDS``, ``DiffeoDS``: a regression corrected by a learned CLF; a learned diffeomorphism.
- ``TubeDS``: follows the tube of the mean demonstration, corrected by a Lyapunov function built
  from that tube (min over the path of alpha (remaining arc)^2 + squared distance).
- ``OrientationDS``: converges a rotation to its goal along the SO(3) geodesic.

All learners work in any dimension (2-D for LASA, 3-D for the robot). Models save to one
``.npz`` (arrays + a JSON meta entry, no pickle) and load with ``load_ds``. See docs/ds.md.
"""
from __future__ import annotations

import contextlib
import json
import math
import time
from dataclasses import asdict, dataclass, fields
from pathlib import Path
from typing import ClassVar, Sequence

import numpy as np
import torch
from scipy.signal import savgol_filter

FORMAT_VERSION = 1


def _require(cond: bool, cls: str, field: str, value, why: str) -> None:
    if not cond:
        raise ValueError(f"{cls}.{field}={value!r}: {why}")


# ----------------------------------------------------------------------------------------------
# Configs
# ----------------------------------------------------------------------------------------------

@dataclass(frozen=True)
class StepConfig:
    """Discrete-time safety shared by every DS (see ``StableDS.step``)."""

    speed_cap_factor: float = 1.5   # max |xdot| = factor * the fastest demonstrated speed
    substeps: int = 2               # Euler sub-steps per control step
    max_halvings: int = 30          # step-size backtracking until V decreases

    def __post_init__(self) -> None:
        n = type(self).__name__
        _require(self.speed_cap_factor > 0 and math.isfinite(self.speed_cap_factor), n,
                 "speed_cap_factor", self.speed_cap_factor, "must be a finite number > 0")
        _require(isinstance(self.substeps, int) and self.substeps >= 1, n, "substeps",
                 self.substeps, "must be an int >= 1")
        _require(isinstance(self.max_halvings, int) and self.max_halvings >= 0, n, "max_halvings",
                 self.max_halvings, "must be an int >= 0")


@dataclass(frozen=True)
class PrepConfig:
    """Demonstration preprocessing shared by every learner."""

    smooth_window: int = 15         # Savitzky-Golay window (samples, odd; 0 or 1 = off)
    samples_per_demo: int = 60      # training samples per demo (uniform in time)

    def __post_init__(self) -> None:
        n = type(self).__name__
        _require(isinstance(self.smooth_window, int) and self.smooth_window >= 0
                 and (self.smooth_window <= 1 or self.smooth_window % 2 == 1), n,
                 "smooth_window", self.smooth_window, "must be 0, 1 or an odd int >= 3")
        _require(isinstance(self.samples_per_demo, int) and self.samples_per_demo >= 4, n,
                 "samples_per_demo", self.samples_per_demo, "must be an int >= 4")


def _check_common(cfg) -> None:
    n = type(cfg).__name__
    _require(isinstance(cfg.step, StepConfig), n, "step", cfg.step, "must be a StepConfig")
    _require(isinstance(cfg.prep, PrepConfig), n, "prep", cfg.prep, "must be a PrepConfig")
    for f in ("eps",):
        v = getattr(cfg, f)
        _require(isinstance(v, float) and 0 < v < 1, n, f, v, "must be a float in (0, 1)")


@dataclass(frozen=True)
class LPVDSConfig:
    """LPV-DS with a learned quadratic Lyapunov function."""

    K: int = 7                      # GMM components
    eps: float = 1e-3               # margin of P and of every -(B B^T + eps I) (normalised units)
    iters: int = 60                 # L-BFGS iterations
    cos_weight: float = 0.5         # weight of the (1 - cos) direction term
    learn_lyapunov: bool = True     # learn P (False: P = I, the SEDS condition)
    learn_gating: bool = True       # refine the GMM gating jointly with the dynamics
    gating_on_velocity: bool = False  # initial GMM over [x, xdot] (SEDS) instead of x
    seed: int = 0
    step: StepConfig = StepConfig()
    prep: PrepConfig = PrepConfig()

    def __post_init__(self) -> None:
        n = type(self).__name__
        _require(isinstance(self.K, int) and 1 <= self.K <= 64, n, "K", self.K, "must be an int in [1, 64]")
        _require(isinstance(self.iters, int) and self.iters >= 0, n, "iters", self.iters, "must be an int >= 0")
        _require(self.cos_weight >= 0, n, "cos_weight", self.cos_weight, "must be >= 0")
        _check_common(self)


def seds_config(**kw) -> LPVDSConfig:
    """SEDS-style baseline: P = I (so A_k + A_k^T < 0), fixed GMM gating fitted on [x, xdot]."""
    return LPVDSConfig(**{"learn_lyapunov": False, "learn_gating": False,
                          "gating_on_velocity": True, "K": 6, **kw})


def linear_config(**kw) -> LPVDSConfig:
    """Linear baseline x_dot = A x with A + A^T < 0 (hence Hurwitz)."""
    return LPVDSConfig(**{"learn_lyapunov": False, "learn_gating": False, "K": 1, **kw})


def _config_to_json(cfg) -> dict:
    return asdict(cfg)


def _config_from_json(cls, d: dict):
    kw = dict(d)
    kw["step"] = StepConfig(**kw.get("step", {}))
    kw["prep"] = PrepConfig(**kw.get("prep", {}))
    names = {f.name for f in fields(cls)}
    unknown = set(kw) - names
    if unknown:
        raise ValueError(f"unknown {cls.__name__} fields {sorted(unknown)}")
    return cls(**kw)


# ----------------------------------------------------------------------------------------------
# Demonstrations
# ----------------------------------------------------------------------------------------------

@dataclass(frozen=True)
class Demos:
    """Preprocessed demonstrations in normalised units (x / pos_scale, t / time_scale)."""

    x: np.ndarray          # (N, d) training samples
    xdot: np.ndarray       # (N, d)
    paths: tuple           # per demo, the full smoothed normalised path (T_i, d)
    demo_id: np.ndarray    # (N,) which demo each sample came from
    pos_scale: float
    time_scale: float
    max_speed: float       # fastest demonstrated speed, physical units


def prepare_demos(demos: Sequence[np.ndarray], dt, prep: PrepConfig = PrepConfig()) -> Demos:
    """Check, smooth and subsample demonstrations given as (T_i, d) position arrays that end at
    the target (the origin); ``dt`` is one sample period or one per demo."""
    if isinstance(demos, np.ndarray) and demos.ndim == 2:
        demos = [demos]
    if len(demos) == 0:
        raise ValueError("demos: need at least one demonstration, got none")
    dts = np.broadcast_to(np.asarray(dt, float), (len(demos),))
    if not np.all(np.isfinite(dts)) or np.any(dts <= 0):
        raise ValueError(f"dt={dt!r}: sample periods must be finite and > 0")
    arrs = []
    for i, d in enumerate(demos):
        a = np.asarray(d, float)
        if a.ndim != 2 or a.shape[0] < 8 or a.shape[1] < 1:
            raise ValueError(f"demos[{i}]: expected a (T>=8, d) array, got shape {a.shape}")
        if not np.all(np.isfinite(a)):
            raise ValueError(f"demos[{i}]: contains NaN or inf")
        if a.shape[1] != np.asarray(demos[0]).shape[1]:
            raise ValueError(f"demos[{i}]: dimension {a.shape[1]} != {np.asarray(demos[0]).shape[1]}")
        ext = np.ptp(a, axis=0).max()
        if np.linalg.norm(a[-1]) > 0.1 * ext + 1e-12:
            raise ValueError(f"demos[{i}]: ends at {a[-1]}, not at the target (origin); express "
                             f"demonstrations in the target frame")
        arrs.append(a)
    pos_scale = float(np.sqrt(np.mean(np.concatenate(arrs) ** 2)))
    time_scale = float(np.mean([(len(a) - 1) * h for a, h in zip(arrs, dts)]))
    if pos_scale <= 0:
        raise ValueError("demos: all positions are at the origin; nothing to learn")
    xs, vs, ids, paths, vmax = [], [], [], [], 0.0
    for i, (a, h) in enumerate(zip(arrs, dts)):
        w = min(prep.smooth_window, len(a) - (1 - len(a) % 2))
        p = savgol_filter(a, w, 3 if w > 3 else max(w - 2, 0), axis=0) if w >= 3 else a.copy()
        p -= p[-1]  # smoothing must not move the attractor
        v = np.gradient(p, h, axis=0)
        vmax = max(vmax, float(np.linalg.norm(v, axis=1).max()))
        idx = np.unique(np.linspace(0, len(p) - 1, prep.samples_per_demo).round().astype(int))
        xs.append(p[idx] / pos_scale)
        vs.append(v[idx] * time_scale / pos_scale)
        ids.append(np.full(len(idx), i))
        paths.append(p / pos_scale)
    return Demos(np.concatenate(xs), np.concatenate(vs), tuple(paths), np.concatenate(ids),
                 pos_scale, time_scale, vmax)


# ----------------------------------------------------------------------------------------------
# Base class: evaluation in physical units, safe stepping, save/load
# ----------------------------------------------------------------------------------------------

class StableDS:
    """A learned DS in normalised units plus the scales that map it to physical units.

    Subclasses implement ``_f(z)`` (normalised velocity) and ``_v(z)`` (Lyapunov function) on
    (N, d) arrays. ``velocity``/``lyapunov``/``step`` take (d,) or (N, d) physical positions.
    """

    kind: ClassVar[str] = ""
    _registry: ClassVar[dict] = {}
    config_cls: ClassVar[type] = object

    def __init_subclass__(cls, **kw):
        super().__init_subclass__(**kw)
        if cls.kind:
            StableDS._registry[cls.kind] = cls

    def __init__(self, config, params: dict, pos_scale: float, time_scale: float, max_speed: float):
        self.config = config
        self.params = {k: np.asarray(v, float) for k, v in params.items()}
        self.pos_scale, self.time_scale = float(pos_scale), float(time_scale)
        self.max_speed = float(max_speed)  # already includes the cap factor
        self.fit_seconds = float("nan")       # wall time of the fit
        self.fit_cpu_seconds = float("nan")   # process CPU time of the fit (robust to busy cores)
        self.dim = int(self.params[self._dim_key].shape[-1])

    _dim_key: ClassVar[str] = ""

    # -- evaluation ------------------------------------------------------------------------
    @staticmethod
    def _as2d(x) -> tuple[np.ndarray, bool]:
        a = np.asarray(x, float)
        return (a[None], True) if a.ndim == 1 else (a, False)

    def _check_x(self, x: np.ndarray) -> None:
        if x.ndim != 2 or x.shape[1] != self.dim:
            raise ValueError(f"x: expected shape ({self.dim},) or (N, {self.dim}), got {x.shape}")
        if not np.all(np.isfinite(x)):
            raise ValueError("x: contains NaN or inf")

    def velocity(self, x, capped: bool = True) -> np.ndarray:
        """x_dot = f(x) in the target frame (physical units); capped at ``max_speed``."""
        z, one = self._as2d(x)
        self._check_x(z)
        v = self._f(z / self.pos_scale) * (self.pos_scale / self.time_scale)
        if capped:
            v = self._cap(v, self.max_speed)
        return v[0] if one else v

    def lyapunov(self, x) -> np.ndarray:
        z, one = self._as2d(x)
        self._check_x(z)
        v = self._v(z / self.pos_scale)
        return v[0] if one else v

    def lyapunov_rate(self, x) -> np.ndarray:
        """dV/dt along f (continuous time), by a central difference of V along x_dot.
        Uncapped f: capping only rescales by a positive factor and keeps the sign."""
        z, one = self._as2d(x)
        self._check_x(z)
        zn = z / self.pos_scale
        f = self._f(zn)
        h = 1e-6 / max(1e-12, float(np.abs(f).max()))
        r = (self._v(zn + h * f) - self._v(zn - h * f)) / (2 * h) / self.time_scale
        return r[0] if one else r

    @staticmethod
    def _cap(v: np.ndarray, vmax: float) -> np.ndarray:
        s = np.linalg.norm(v, axis=1, keepdims=True)
        return v * np.minimum(1.0, vmax / np.maximum(s, 1e-300))

    def step(self, x, dt: float, max_speed: float | None = None) -> np.ndarray:
        """One control period: ``substeps`` Euler sub-steps of the speed-capped DS, each halved
        until V strictly decreases (or, after ``max_halvings``, held: V never increases)."""
        if not (dt > 0 and math.isfinite(dt)):
            raise ValueError(f"dt={dt!r}: must be a finite number > 0")
        vmax = self.max_speed if max_speed is None else float(max_speed)
        if not vmax > 0:
            raise ValueError(f"max_speed={max_speed!r}: must be > 0")
        z, one = self._as2d(x)
        self._check_x(z)
        z = z.copy()
        sc = self.config.step
        h = dt / sc.substeps
        v0 = self._v(z / self.pos_scale)
        for _ in range(sc.substeps):
            f = self.velocity(z, capped=False)
            f = self._cap(f, vmax)
            hh = np.full(len(z), h)
            todo = v0 > 0
            for _ in range(sc.max_halvings + 1):
                if not todo.any():
                    break
                cand = z[todo] + hh[todo, None] * f[todo]
                vc = self._v(cand / self.pos_scale)
                ok = vc < v0[todo]
                idx = np.flatnonzero(todo)
                z[idx[ok]] = cand[ok]
                v0[idx[ok]] = vc[ok]
                todo[idx[ok]] = False
                hh[todo] *= 0.5
        return z[0] if one else z

    def rollout(self, x0, dt: float, n_steps: int) -> np.ndarray:
        """Positions (n_steps+1, N, d) (or (n_steps+1, d)) from ``step``."""
        z, one = self._as2d(x0)
        out = np.empty((n_steps + 1,) + z.shape)
        out[0] = z
        for i in range(n_steps):
            out[i + 1] = self.step(out[i], dt)
        return out[:, 0] if one else out

    # -- persistence -----------------------------------------------------------------------
    def save(self, path) -> Path:
        """Write parameters + config as one .npz (JSON meta entry; loadable without pickle)."""
        path = Path(path)
        meta = {"format": FORMAT_VERSION, "kind": self.kind, "dim": self.dim,
                "config": _config_to_json(self.config), "pos_scale": self.pos_scale,
                "time_scale": self.time_scale, "max_speed": self.max_speed,
                "fit_seconds": self.fit_seconds, "param_shapes": {k: list(v.shape) for k, v in self.params.items()}}
        path.parent.mkdir(parents=True, exist_ok=True)
        with open(path, "wb") as fh:
            np.savez(fh, __meta__=np.array(json.dumps(meta)), **self.params)
        return path

    def _check_params(self) -> None:
        """Subclass hook: raise ValueError on inconsistent parameter shapes."""


def load_ds(path, expect_kind: str | None = None) -> StableDS:
    """Load any DS saved by ``StableDS.save``; errors name the file and what is wrong."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"DS model file {path} does not exist")
    try:
        with np.load(path, allow_pickle=False) as z:
            arrays = {k: z[k] for k in z.files}
    except Exception as e:  # zip/npz/format errors all mean the same thing to the caller
        raise ValueError(f"DS model file {path} is not a readable .npz: {e}") from e
    try:
        meta = json.loads(str(arrays.pop("__meta__")))
        if meta.get("format") != FORMAT_VERSION:
            raise ValueError(f"format {meta.get('format')!r} != {FORMAT_VERSION}")
        cls = StableDS._registry.get(meta["kind"])
        if cls is None:
            raise ValueError(f"unknown DS kind {meta['kind']!r}")
        if expect_kind is not None and meta["kind"] != expect_kind:
            raise ValueError(f"holds a {meta['kind']!r} DS, expected {expect_kind!r}")
        shapes = meta["param_shapes"]
        if set(shapes) != set(arrays) or any(list(arrays[k].shape) != s for k, s in shapes.items()):
            raise ValueError("parameter arrays do not match the recorded shapes")
        if not all(np.all(np.isfinite(a)) for a in arrays.values()):
            raise ValueError("parameters contain NaN or inf")
        ds = cls(_config_from_json(cls.config_cls, meta["config"]), arrays, meta["pos_scale"],
                 meta["time_scale"], meta["max_speed"])
        ds._check_params()
        if ds.dim != meta["dim"]:
            raise ValueError(f"dimension {ds.dim} != recorded {meta['dim']}")
        ds.fit_seconds = float(meta.get("fit_seconds", float("nan")))
        return ds
    except (KeyError, TypeError, ValueError, json.JSONDecodeError) as e:
        raise ValueError(f"DS model file {path} is malformed: {e}") from e


# ----------------------------------------------------------------------------------------------
# GMM (EM) for the gating
# ----------------------------------------------------------------------------------------------

def _start_fit(config, expected: type, demos, dt):
    """Every learner's fit begins so: check the config type, start the wall and CPU clocks,
    normalise the demos. -> (t0 wall, c0 CPU, prepared demos)."""
    if not isinstance(config, expected):
        raise ValueError(f"config: expected a {expected.__name__}, got {type(config).__name__}")
    return time.perf_counter(), time.process_time(), prepare_demos(demos, dt, config.prep)


def fit_gmm(z: np.ndarray, demo_id: np.ndarray, K: int, iters: int = 40, reg: float = 1e-3):
    """EM for a full-covariance GMM; initialised by splitting every demo into K phases (the
    k-th segment of all demos seeds component k), which is deterministic and follows the flow."""
    n, d = z.shape
    resp = np.zeros((n, K))
    for i in np.unique(demo_id):
        m = np.flatnonzero(demo_id == i)
        resp[m, np.minimum((np.arange(len(m)) * K) // len(m), K - 1)] = 1.0
    for it in range(iters + 1):
        nk = resp.sum(0) + 1e-10
        pri = nk / n
        mu = resp.T @ z / nk[:, None]
        dz = z[None] - mu[:, None]
        cov = np.einsum("kn,kni,knj->kij", resp.T, dz, dz) / nk[:, None, None] + reg * np.eye(d)
        if it == iters:
            break
        logp = _gauss_logpdf(z, mu, cov) + np.log(pri)
        logp -= logp.max(1, keepdims=True)
        resp = np.exp(logp)
        resp /= resp.sum(1, keepdims=True)
    return pri, mu, cov


def _gauss_logpdf(z, mu, cov):
    Lc = np.linalg.cholesky(cov)
    dz = z[None] - mu[:, None]                                   # (K, N, d)
    sol = np.linalg.solve(Lc[:, None], dz[..., None])[..., 0]    # (K, N, d)
    logdet = 2 * np.log(np.diagonal(Lc, axis1=1, axis2=2)).sum(1)
    return (-0.5 * (sol ** 2).sum(-1) - 0.5 * logdet[:, None] - 0.5 * z.shape[1] * math.log(2 * math.pi)).T


# ----------------------------------------------------------------------------------------------
# Shared pieces of the GMM-gated learners
# ----------------------------------------------------------------------------------------------

def _gating(mu, Lg, logpi, x):
    """Posterior gamma_k(x) (K, N) of a GMM with Cholesky factors Lg."""
    dz = x[None] - mu[:, None]                                                    # (K, N, d)
    sol = torch.linalg.solve_triangular(Lg[:, None], dz[..., None], upper=False)[..., 0]
    logdet = torch.log(torch.diagonal(Lg, dim1=-2, dim2=-1)).sum(-1)
    return torch.softmax(-0.5 * (sol ** 2).sum(-1) - logdet[:, None] + logpi[:, None], 0)


def _chol(raw_c, eps: float = 0.0):
    """Unconstrained square tensor(s) -> lower-triangular factor with a positive diagonal."""
    return torch.tril(raw_c, -1) + torch.diag_embed(torch.exp(torch.diagonal(raw_c, dim1=-2, dim2=-1)) + eps)


def _gating_raw(D: Demos, K: int, on_velocity: bool) -> dict:
    """GMM (EM) initial gating; with ``on_velocity`` the GMM is fitted on [x, xdot] (SEDS) and
    the gating is its position marginal."""
    d = D.x.shape[1]
    pri, mu, cov = fit_gmm(np.hstack([D.x, D.xdot]) if on_velocity else D.x, D.demo_id, K)
    return {"mu": torch.from_numpy(mu[:, :d].copy()),
            "Cg": torch.from_numpy(_diag_embed_log(np.linalg.cholesky(cov[:, :d, :d]))),
            "logpi": torch.from_numpy(np.log(pri))}


def _lbfgs(raw: dict, learn: list, loss_of, iters: int) -> None:
    """Minimise loss_of() over raw[learn] with L-BFGS (strong Wolfe), single-threaded."""
    if iters <= 0:
        return
    for k in learn:
        raw[k].requires_grad_(True)
    opt = torch.optim.LBFGS([raw[k] for k in learn], lr=1.0, max_iter=iters, history_size=20,
                            line_search_fn="strong_wolfe", tolerance_grad=1e-9, tolerance_change=1e-12)

    def closure():
        opt.zero_grad()
        loss = loss_of()
        loss.backward()
        return loss

    with _one_thread():
        opt.step(closure)
    for k in learn:
        raw[k].requires_grad_(False)


def _velocity_loss(f, v, cos_weight: float):
    """Velocity MSE (relative to the mean squared speed) + cos_weight * mean(1 - cos)."""
    vn = v.norm(dim=1)
    loss = ((f - v) ** 2).sum(1).mean() / (vn ** 2).mean()
    if cos_weight > 0:
        m = vn > 1e-3 * vn.max()
        cos = (f * v).sum(1)[m] / (f.norm(dim=1)[m] * vn[m] + 1e-12)
        loss = loss + cos_weight * (1 - cos).mean()
    return loss


@contextlib.contextmanager
def _one_thread():
    """Tiny tensors: torch's intra-op threads only add overhead, and on busy cores a thread
    hand-off costs milliseconds (softmax of a 7x20 tensor: 2.6 ms vs 4 us single-threaded)."""
    n = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        yield
    finally:
        torch.set_num_threads(n)


def _check_shapes(params: dict, want: dict) -> None:
    for k, s in want.items():
        if k not in params or params[k].shape != s:
            got = params[k].shape if k in params else "missing"
            raise ValueError(f"parameter {k} has shape {got}, expected {s}")


# ----------------------------------------------------------------------------------------------
# LPV-DS (and its SEDS / linear special cases)
# ----------------------------------------------------------------------------------------------

def _lpv_matrices(raw: dict, eps: float, learn_lyapunov: bool):
    """Unconstrained raw tensors -> (P, A_k, gating mean, gating Cholesky, log prior).
    Stability holds for ANY raw values: A_k^T P + P A_k = -2 (B_k B_k^T + eps I)."""
    d = raw["B"].shape[-1]
    I = torch.eye(d, dtype=raw["B"].dtype)
    if learn_lyapunov:
        L = torch.tril(raw["L"])
        P = L @ L.T + eps * I
    else:
        P = I
    S = raw["W"] - raw["W"].transpose(-1, -2)
    N = raw["B"] @ raw["B"].transpose(-1, -2) + eps * I
    A = torch.linalg.solve(P, S - N)
    return P, A, raw["mu"], _chol(raw["Cg"]), torch.log_softmax(raw["logpi"], 0)


def _lpv_forward(P, A, mu, Lg, logpi, x):
    """f(x) = sum_k gamma_k(x) A_k x and V(x) = x^T P x for x (N, d) tensors."""
    f = torch.einsum("kn,kij,nj->ni", _gating(mu, Lg, logpi, x), A, x)
    return f, torch.einsum("ni,ij,nj->n", x, P, x)


class LPVDS(StableDS):
    """f(x) = sum_k gamma_k(x) A_k x with a learned P; SEDS / linear baselines are configs of it."""

    kind = "lpv"
    config_cls = LPVDSConfig
    _dim_key = "mu"

    def _check_params(self) -> None:
        K, d = self.params["mu"].shape
        _check_shapes(self.params, {"P": (d, d), "A": (K, d, d), "mu": (K, d), "Lg": (K, d, d),
                                    "logpi": (K,)})

    def _tensors(self):
        if not hasattr(self, "_t"):
            self._t = [torch.from_numpy(self.params[k]) for k in ("P", "A", "mu", "Lg", "logpi")]
        return self._t

    def _f(self, z):
        with torch.no_grad(), _one_thread():
            return _lpv_forward(*self._tensors(), torch.from_numpy(np.ascontiguousarray(z)))[0].numpy()

    def _v(self, z):
        return np.einsum("ni,ij,nj->n", z, self.params["P"], z)

    @classmethod
    def fit(cls, demos: Sequence[np.ndarray], dt, config: LPVDSConfig = LPVDSConfig()) -> "LPVDS":
        t0, c0, D = _start_fit(config, LPVDSConfig, demos, dt)
        d, K = D.x.shape[1], config.K
        g = torch.Generator().manual_seed(config.seed)
        raw = {"L": torch.eye(d, dtype=torch.float64),
               "B": torch.eye(d, dtype=torch.float64).repeat(K, 1, 1)
               + 0.01 * torch.randn(K, d, d, generator=g, dtype=torch.float64),
               "W": 0.01 * torch.randn(K, d, d, generator=g, dtype=torch.float64),
               **_gating_raw(D, K, config.gating_on_velocity)}
        learn = ["B", "W"] + (["L"] if config.learn_lyapunov else []) + \
                (["mu", "Cg", "logpi"] if config.learn_gating else [])
        xt, vt = torch.from_numpy(D.x), torch.from_numpy(D.xdot)
        _lbfgs(raw, learn, lambda: _velocity_loss(
            _lpv_forward(*_lpv_matrices(raw, config.eps, config.learn_lyapunov), xt)[0], vt,
            config.cos_weight), config.iters)
        with torch.no_grad():
            P, A, mu, Lg, logpi = _lpv_matrices(raw, config.eps, config.learn_lyapunov)
        params = {"P": P.numpy(), "A": A.numpy(), "mu": mu.numpy(), "Lg": Lg.numpy(),
                  "logpi": logpi.numpy()}
        ds = cls(config, params, D.pos_scale, D.time_scale, config.step.speed_cap_factor * D.max_speed)
        ds.fit_seconds, ds.fit_cpu_seconds = time.perf_counter() - t0, time.process_time() - c0
        return ds


# ----------------------------------------------------------------------------------------------
# CLF-DS: an unconstrained regression made stable by a learned control Lyapunov function
# ----------------------------------------------------------------------------------------------

def _wsaqf(P0, Pl, ml, x, grad: bool):
    """V(x) = x^T P0 x + sum_l relu(x^T P_l (x - m_l))^2 (a weighted sum of asymmetric
    quadratic functions, Khansari & Billard 2014) and its gradient. Works on numpy or torch.
    For P0, P_l positive definite: V > 0 and grad V . x > 0 for every x != 0 (see docs/ds.md),
    so V is radially unbounded with its only critical point at the target."""
    xp = torch if isinstance(x, torch.Tensor) else np
    g = xp.einsum("ni,lij,nlj->nl", x, Pl, x[:, None] - ml[None])
    r = g.clip(min=0)
    V = xp.einsum("ni,ij,nj->n", x, P0, x) + (r ** 2).sum(1)
    if not grad:
        return V, None
    # d g_l / dx = P_l (x - m_l) + P_l^T x
    dg = xp.einsum("lij,nlj->nli", Pl, x[:, None] - ml[None]) + xp.einsum("lji,nj->nli", Pl, x)
    G = 2 * xp.einsum("ij,nj->ni", P0, x) + 2 * (r[..., None] * dg).sum(1)
    return V, G


@dataclass(frozen=True)
class CLFDSConfig:
    """CLF-DS: f(x) = fh(x) - relu(grad V . fh + rho(x)) grad V / |grad V|^2 (Khansari & Billard
    2014, CLF-DM), fh an unconstrained GMM-gated regression, V a learned WSAQF."""

    K: int = 7                      # GMM components of the regression fh
    iters: int = 60                 # L-BFGS iterations for fh
    v_iters: int = 60               # L-BFGS iterations for V
    n_asym: int = 3                 # asymmetric quadratic terms in V
    margin: float = 0.35            # V is fitted so that cos(grad V, xdot_demo) <= -margin
    v_cond_weight: float = 0.01     # pulls log-eigenvalues of P0, P_l to 0: no thin valleys in V
    rho0: float = 0.05              # required decrease: grad V . f <= -|grad V| (rho0 |fh| + v_floor |x|)
    v_floor: float = 0.5            # floor on the approach rate: V decays at least like exp(-t / T_demo)
    bias_radius: float = 0.1        # fh's affine terms fade out inside this radius (normalised)
    terminal_radius: float = 0.25   # inside ~this radius (normalised) f blends into -terminal_gain x
    terminal_gain: float = 2.0
    cos_weight: float = 0.5
    # fh += a Gaussian-kernel ridge regression of the demos' residual velocities (width, in
    # normalised units; 0: off): follows the demo nearest the state, not the components' mean
    kernel_width: float = 0.07
    kernel_reg: float = 1.0         # ridge, relative to the kernel matrix's unit diagonal
    # V = W(phi(x)): a WSAQF W of a learned diffeomorphism phi that straightens every demo
    # (``warp_iters`` kernels, as DiffeoDS's; 0: V = W(x)), so V can follow curved demos
    warp_iters: int = 0
    warp_radii: tuple = (0.05, 0.08, 0.12, 0.2, 0.3, 0.5, 0.8)
    warp_contraction: float = 0.5
    eps: float = 1e-3
    seed: int = 0
    step: StepConfig = StepConfig()
    prep: PrepConfig = PrepConfig()

    def __post_init__(self) -> None:
        n = type(self).__name__
        r = tuple(self.warp_radii)
        _require(len(r) >= 1 and all(isinstance(x, (int, float)) and math.isfinite(x) and x > 0 for x in r),
                 n, "warp_radii", self.warp_radii, "must be a non-empty tuple of finite numbers > 0")
        object.__setattr__(self, "warp_radii", tuple(float(x) for x in r))
        _require(0 < self.warp_contraction < 1, n, "warp_contraction", self.warp_contraction,
                 "must be in (0, 1)")
        for f, lo, hi in (("K", 1, 64), ("iters", 0, 10**6), ("v_iters", 0, 10**6), ("n_asym", 0, 16),
                          ("warp_iters", 0, 10**4)):
            v = getattr(self, f)
            _require(isinstance(v, int) and lo <= v <= hi, n, f, v, f"must be an int in [{lo}, {hi}]")
        _require(self.terminal_radius > 0, n, "terminal_radius", self.terminal_radius, "must be > 0")
        _require(self.terminal_gain > 0, n, "terminal_gain", self.terminal_gain, "must be > 0")
        for f in ("margin", "bias_radius", "cos_weight", "v_cond_weight", "kernel_width",
                  "kernel_reg"):
            v = getattr(self, f)
            _require(isinstance(v, (int, float)) and math.isfinite(v) and v >= 0, n, f, v,
                     "must be a finite number >= 0")
        _require(0 < self.rho0 < 1, n, "rho0", self.rho0, "must be in (0, 1)")
        _require(self.v_floor > 0, n, "v_floor", self.v_floor, "must be > 0")
        _check_common(self)


def _kernel(x, c, width: float) -> np.ndarray:
    d2 = (x ** 2).sum(1)[:, None] + (c ** 2).sum(1)[None] - 2 * x @ c.T
    return np.exp(-np.maximum(d2, 0) / (2 * width ** 2))


def _clf_regression(A, b, mu, Lg, logpi, x, radius: float):
    """fh(x) = sum_k gamma_k(x) (A_k x + s(x) b_k), s = |x|^2 / (|x|^2 + radius^2): fh(0) = 0."""
    gam = _gating(mu, Lg, logpi, x)
    n2 = (x ** 2).sum(1, keepdim=True)
    return torch.einsum("kn,kij,nj->ni", gam, A, x) + n2 / (n2 + radius ** 2) * (gam.T @ b)


def _terminal_blend(fh, z, radius: float, gain: float):
    """Near the target a regression only extrapolates (every demo arrives from one side, at
    rest) and tends to circle it; blend into x_dot = -gain x there, before the correction, so
    the result descends V whatever V is."""
    w = np.exp(-np.einsum("ni,ni->n", z, z) / radius ** 2)[:, None]
    return (1 - w) * fh - w * gain * z


def _descend(fh, G, rho):
    """The CLF correction: fh minus just enough of grad V (G) that grad V . f <= -rho (rho > 0
    and G != 0 off the target for every V used here)."""
    g2 = np.einsum("ni,ni->n", G, G)
    viol = np.maximum(0.0, np.einsum("ni,ni->n", G, fh) + rho)
    return fh - (viol / np.where(g2 > 0, g2, 1.0))[:, None] * G


class CLFDS(StableDS):
    """Stable by construction for any fitted parameters: V is a WSAQF (positive, radially
    unbounded, grad V != 0 off the target) and the correction enforces grad V . f <= -rho < 0."""

    kind = "clf"
    config_cls = CLFDSConfig
    _dim_key = "mu"

    def _check_params(self) -> None:
        K, d = self.params["mu"].shape
        L = self.params["ml"].shape[0]
        _check_shapes(self.params, {"A": (K, d, d), "b": (K, d), "mu": (K, d), "Lg": (K, d, d),
                                    "logpi": (K,), "P0": (d, d), "Pl": (L, d, d), "ml": (L, d)})
        n = self.params.setdefault("wc", np.zeros((0, d))).shape[0]   # files from before the warp
        self.params.setdefault("wr", np.zeros(0)), self.params.setdefault("wv", np.zeros((0, d)))
        self.params.setdefault("wo", np.zeros(d))
        self.params.setdefault("kc", np.zeros((0, d))), self.params.setdefault("ka", np.zeros((0, d)))
        _check_shapes(self.params, {"ka": self.params["kc"].shape})   # no kernel in older files
        if len(self.params["kc"]) and not self.config.kernel_width > 0:
            raise ValueError(f"kernel centres need kernel_width > 0, config has {self.config.kernel_width!r}")
        _check_shapes(self.params, {"wc": (n, d), "wr": (n,), "wv": (n, d), "wo": (d,)})
        p = self.params
        if np.any(p["wr"] <= 0) or np.any(np.linalg.norm(p["wv"], axis=1) * _GRAD_MAX / p["wr"] >= 1):
            raise ValueError("warp kernels break radius > 0 or |v| max|grad k| < 1 (not a diffeomorphism)")
        for k in ("P0",):
            if np.linalg.eigvalsh(self.params[k]).min() <= 0:
                raise ValueError(f"parameter {k} is not positive definite")
        if L and np.linalg.eigvalsh(0.5 * (self.params["Pl"] + self.params["Pl"].transpose(0, 2, 1))).min() <= 0:
            raise ValueError("parameter Pl is not positive definite")

    def _tensors(self):
        if not hasattr(self, "_t"):
            self._t = [torch.from_numpy(self.params[k]) for k in ("A", "b", "mu", "Lg", "logpi")]
        return self._t

    def _warp(self, z, jac: bool = False):
        """y = phi(z) - phi(0) (the identity without warp kernels) and its Jacobian."""
        p = self.params
        if not len(p["wr"]):
            return z, (np.broadcast_to(np.eye(z.shape[1]), (len(z),) + (z.shape[1],) * 2) if jac else None)
        y, J = _diffeo_apply(p["wc"], p["wr"], p["wv"], z, jac)
        return y - p["wo"], J

    def _v(self, z):
        p = self.params
        return _wsaqf(p["P0"], p["Pl"], p["ml"], self._warp(z)[0], False)[0]

    def _f(self, z):
        with torch.no_grad(), _one_thread():
            fh = _clf_regression(*self._tensors(), torch.from_numpy(np.ascontiguousarray(z)),
                                 self.config.bias_radius).numpy()
        p, c = self.params, self.config
        if len(p["kc"]):
            fh = fh + _kernel(z, p["kc"], c.kernel_width) @ p["ka"]
        fh = _terminal_blend(fh, z, c.terminal_radius, c.terminal_gain)
        y, J = self._warp(z, True)
        G = np.einsum("nji,nj->ni", J, _wsaqf(p["P0"], p["Pl"], p["ml"], y, True)[1])
        g2 = np.einsum("ni,ni->n", G, G)
        rho = np.sqrt(g2) * (c.rho0 * np.linalg.norm(fh, axis=1) + c.v_floor * np.linalg.norm(z, axis=1))
        return _descend(fh, G, rho)

    @classmethod
    def fit(cls, demos: Sequence[np.ndarray], dt, config: CLFDSConfig = CLFDSConfig()) -> "CLFDS":
        t0, c0, D = _start_fit(config, CLFDSConfig, demos, dt)
        d, K, L = D.x.shape[1], config.K, config.n_asym
        g = torch.Generator().manual_seed(config.seed)
        f64 = dict(dtype=torch.float64)
        xt, vt = torch.from_numpy(D.x), torch.from_numpy(D.xdot)
        # 0) the warp phi of V's argument, 1) the Lyapunov function W(phi(x)), fitted to
        # decrease along the demos: grad V . xdot = grad W(y) . (J_phi xdot)
        wc, wr, wv = _fit_warp([_resample_unit(p, config.prep.samples_per_demo) for p in D.paths],
                               config.warp_iters, config.warp_radii, config.warp_contraction)
        wo = _diffeo_apply(wc, wr, wv, np.zeros((1, d)), False)[0][0]
        warp = {"wc": wc, "wr": wr, "wv": wv, "wo": wo}
        y, J = _diffeo_apply(wc, wr, wv, D.x, True)
        yt, ydt = torch.from_numpy(y - wo), torch.from_numpy(np.einsum("nij,nj->ni", J, D.xdot))
        starts = np.array([p[0] for p in D.paths]).mean(0)
        starts = _diffeo_apply(wc, wr, wv, starts[None], False)[0][0] - wo
        raw = {"L0": torch.eye(d, **f64), "Ll": 0.3 * torch.eye(d, **f64).repeat(L, 1, 1),
               "ml": torch.from_numpy(np.outer(np.linspace(0.2, 0.8, L), starts)) if L else torch.zeros(0, d, **f64)}
        vn = ydt.norm(dim=1)
        mov = vn > 1e-2 * vn.max()
        I = torch.eye(d, **f64)

        def lyap(r):
            L0 = torch.tril(r["L0"])
            Ll = torch.tril(r["Ll"])
            return L0 @ L0.T + config.eps * I, Ll @ Ll.transpose(-1, -2) + config.eps * I, r["ml"]

        def v_loss():
            _, G = _wsaqf(*lyap(raw), yt[mov], True)
            cos = (G * ydt[mov]).sum(1) / (G.norm(dim=1) * vn[mov] + 1e-12)
            # The cosine loss is blind to V's scale and conditioning; left free, L-BFGS made
            # condition numbers ~1e4 whose thin valleys stall 20 Hz steps (backtracking chatter).
            P0, Pl, _ = lyap(raw)
            ev = torch.linalg.eigvalsh(torch.cat([P0[None], Pl]))
            return (torch.relu(cos + config.margin) ** 2).mean() + config.v_cond_weight * (ev.log() ** 2).mean()

        _lbfgs(raw, ["L0", "Ll", "ml"] if L else ["L0"], v_loss, config.v_iters)
        with torch.no_grad():
            P0, Pl, ml = lyap(raw)
        # 2) the unconstrained regression
        rf = {"A": -torch.eye(d, **f64).repeat(K, 1, 1) + 0.01 * torch.randn(K, d, d, generator=g, **f64),
              "b": torch.zeros(K, d, **f64), **_gating_raw(D, K, False)}

        def parts():
            return rf["A"], rf["b"], rf["mu"], _chol(rf["Cg"]), torch.log_softmax(rf["logpi"], 0)

        _lbfgs(rf, ["A", "b", "mu", "Cg", "logpi"], lambda: _velocity_loss(
            _clf_regression(*parts(), xt, config.bias_radius), vt, config.cos_weight), config.iters)
        with torch.no_grad():
            A, b, mu, Lg, logpi = parts()
            res = (vt - _clf_regression(A, b, mu, Lg, logpi, xt, config.bias_radius)).numpy()
        kc, ka = np.zeros((0, d)), np.zeros((0, d))
        if config.kernel_width > 0:
            kc = D.x
            ka = np.linalg.solve(_kernel(kc, kc, config.kernel_width) + config.kernel_reg * np.eye(len(kc)), res)
        params = {"kc": kc, "ka": ka, "A": A.numpy(), "b": b.numpy(), "mu": mu.numpy(), "Lg": Lg.numpy(),
                  "logpi": logpi.numpy(), "P0": P0.numpy(), "Pl": Pl.numpy(), "ml": ml.numpy(), **warp}
        ds = cls(config, params, D.pos_scale, D.time_scale, config.step.speed_cap_factor * D.max_speed)
        ds.fit_seconds, ds.fit_cpu_seconds = time.perf_counter() - t0, time.process_time() - c0
        return ds


def _diag_embed_log(Lc: np.ndarray) -> np.ndarray:
    out = np.tril(Lc, -1)
    i = np.arange(Lc.shape[-1])
    out[:, i, i] = np.log(Lc[:, i, i])
    return out


# ----------------------------------------------------------------------------------------------
# Diffeomorphic DS: the pull-back of x_dot = -x through a learned diffeomorphism
# ----------------------------------------------------------------------------------------------

_GRAD_MAX = math.sqrt(2 / math.e)   # max over x of |grad exp(-|x|^2)|, for rho = 1


@dataclass(frozen=True)
class DiffeoDSConfig:
    """Perrin & Schlehuber-Caissier 2016: phi = a composition of locally weighted translations
    x -> x + exp(-|x - c_j|^2 / rho_j^2) v_j, fitted greedily so that phi maps the (time-aligned)
    mean demonstration onto the straight line from its start to the target; f is the pull-back of
    y_dot = -k(|y|) y, k > 0 a fitted speed profile."""

    iters: int = 150                # kernels (greedy iterations)
    radii: tuple = (0.05, 0.08, 0.12, 0.2, 0.3, 0.5, 0.8)  # candidate rho (normalised units)
    contraction: float = 0.5        # |v| max|grad k| <= this (< 1: a diffeomorphism; 0.9 stalled GShape rollouts)
    points: int = 120               # points of the mean demonstration
    speed_bins: int = 12            # speed profile k(r): knots uniform in latent radius r
    k_min: float = 0.5              # floor of k (1 / normalised time): bounds the time to converge
    k_max: float = 50.0
    # latent straight line: "start" (from the mean demo's start) or "arrival" (along its final
    # approach, as long as its arc: phi stays near the identity at the target). Training demos of
    # GShape/heee/Snake/Angle: mean SEA 879 vs 881 mm^2, better on Snake/GShape, worse on heee/Angle
    latent_line: str = "start"
    eps: float = 1e-3               # unused margin kept for the shared config checks
    step: StepConfig = StepConfig()
    prep: PrepConfig = PrepConfig()

    def __post_init__(self) -> None:
        n = type(self).__name__
        for f, lo in (("iters", 0), ("points", 8), ("speed_bins", 2)):
            v = getattr(self, f)
            _require(isinstance(v, int) and v >= lo, n, f, v, f"must be an int >= {lo}")
        r = tuple(self.radii)
        _require(len(r) >= 1 and all(isinstance(x, (int, float)) and math.isfinite(x) and x > 0 for x in r),
                 n, "radii", self.radii, "must be a non-empty tuple of finite numbers > 0")
        object.__setattr__(self, "radii", tuple(float(x) for x in r))
        _require(0 < self.contraction < 1, n, "contraction", self.contraction, "must be in (0, 1)")
        _require(0 < self.k_min < self.k_max and math.isfinite(self.k_max), n, "k_min/k_max",
                 (self.k_min, self.k_max), "need 0 < k_min < k_max < inf")
        _require(self.latent_line in ("arrival", "start"), n, "latent_line", self.latent_line,
                 "must be 'arrival' or 'start'")
        _check_common(self)


def _diffeo_apply(C, R, Vt, x, jac: bool):
    """psi(x) for (N, d) x and, with ``jac``, its Jacobian (N, d, d): composition of
    x <- x + exp(-|x - c_j|^2 / rho_j^2) v_j, each step's Jacobian I + v_j grad k_j^T."""
    x = x.copy()
    J = np.broadcast_to(np.eye(x.shape[1]), (len(x),) + (x.shape[1],) * 2).copy() if jac else None
    for c, a, v in zip(C, -1.0 / np.asarray(R) ** 2, Vt):
        dx = x - c
        k = np.exp(a * np.einsum("ni,ni->n", dx, dx))
        if jac:   # grad k = 2 a k dx; J <- (I + v grad k^T) J
            J += np.einsum("i,n,nk,nkj->nij", 2 * a * v, k, dx, J, optimize=False)
        x += np.multiply.outer(k, v)
    return x, J


def _resample_unit(p: np.ndarray, n: int) -> np.ndarray:
    """n points of a path uniform in its own (normalised) time."""
    u = np.linspace(0, 1, n)
    return np.stack([np.interp(u, np.linspace(0, 1, len(p)), c) for c in p.T], 1)


def _mean_path(paths, n: int) -> np.ndarray:
    """The time-aligned mean of paths that end at the origin (each resampled to n points
    uniform in its own time), re-anchored there."""
    X = np.mean([_resample_unit(p, n) for p in paths], 0)
    return X - X[-1]


def _fit_warp(paths, iters: int, radii, contraction: float, latent_line: str = "start"):
    """Greedy fit of a diffeomorphism (kernel centres, radii, shifts) that maps every path
    (ending at the origin) onto a straight line to the origin with the same arc-length fractions:
    each iteration takes the worst-matched point, tries every radius with its least-squares
    shift (clipped to |v| max|grad k| <= contraction < 1) and keeps the best."""
    Xs, Ys = [], []
    for X in paths:
        s = np.concatenate([[0], np.cumsum(np.linalg.norm(np.diff(X, axis=0), axis=1))])
        if latent_line == "start":
            Y = X[0] * (1 - s / max(s[-1], 1e-12))[:, None]
        else:   # the last tenth of the arc sets the direction of arrival
            tail = X[np.searchsorted(s, 0.9 * s[-1])]
            Y = (s[-1] - s)[:, None] * (tail / max(np.linalg.norm(tail), 1e-12))
        Xs.append(X), Ys.append(Y)
    P, Y = np.concatenate(Xs), np.concatenate(Ys)
    C, R, Vt = [], [], []
    radii = np.asarray(radii, float)
    vmax = contraction / _GRAD_MAX * radii                # |v| bound per radius
    for _ in range(iters):
        E = Y - P
        e2 = np.einsum("ni,ni->n", E, E)
        i = int(e2.argmax())
        if e2[i] < 1e-10:
            break
        d2 = np.einsum("ni,ni->n", P - P[i], P - P[i])
        Kc = np.exp(-d2[None] / radii[:, None] ** 2)                # (n_radii, M)
        v = (Kc @ E) / (Kc ** 2).sum(1)[:, None]                    # least-squares shift per radius
        v *= np.minimum(1, vmax / np.maximum(np.linalg.norm(v, axis=1), 1e-300))[:, None]
        gain = 2 * np.einsum("rn,ni,ri->r", Kc, E, v) - (Kc ** 2).sum(1) * (v ** 2).sum(1)
        j = int(gain.argmax())
        C.append(P[i].copy()), R.append(radii[j]), Vt.append(v[j])
        P += Kc[j][:, None] * v[j]
    d = P.shape[1]
    return np.array(C).reshape(-1, d), np.array(R, float), np.array(Vt).reshape(-1, d)


class DiffeoDS(StableDS):
    """x_dot = -k(|phi(x)|) J_phi(x)^-1 phi(x); V = |phi(x)|^2 gives dV/dt = -2 k |phi|^2 < 0
    for every x != 0 and ANY kernel parameters with |v_j| max|grad k_j| < 1 (each step then has
    det(I + v grad k^T) = 1 + grad k . v > 0 and is a diffeomorphism, so phi is one, with
    phi(0) = 0); far from the demos phi is the identity, V radially unbounded. phi^-1 is never
    needed."""

    kind = "diffeo"
    config_cls = DiffeoDSConfig
    _dim_key = "centers"

    def _check_params(self) -> None:
        n, d = self.params["centers"].shape
        _check_shapes(self.params, {"centers": (n, d), "radii": (n,), "shifts": (n, d), "origin": (d,),
                                    "k_r": (self.params["k_r"].shape[0],), "k_val": self.params["k_r"].shape})
        p = self.params
        if np.any(p["radii"] <= 0):
            raise ValueError("parameter radii must be > 0")
        if np.any(np.linalg.norm(p["shifts"], axis=1) * _GRAD_MAX / p["radii"] >= 1):
            raise ValueError("parameter shifts break |v| max|grad k| < 1 (not a diffeomorphism)")
        if np.any(p["k_val"] <= 0) or np.any(np.diff(p["k_r"]) <= 0):
            raise ValueError("speed profile needs k_val > 0 and increasing k_r")

    def _phi(self, z, jac=False):
        p = self.params
        y, J = _diffeo_apply(p["centers"], p["radii"], p["shifts"], z, jac)
        return y - p["origin"], J

    def _v(self, z):
        y, _ = self._phi(z)
        return np.einsum("ni,ni->n", y, y)

    def _f(self, z):
        y, J = self._phi(z, True)
        k = np.interp(np.linalg.norm(y, axis=1), self.params["k_r"], self.params["k_val"])
        return -k[:, None] * np.linalg.solve(J, y[..., None])[..., 0]

    @classmethod
    def fit(cls, demos: Sequence[np.ndarray], dt, config: DiffeoDSConfig = DiffeoDSConfig()) -> "DiffeoDS":
        t0, c0, D = _start_fit(config, DiffeoDSConfig, demos, dt)
        M = config.points
        # time-aligned mean demonstration (every demo resampled uniformly in its own time)
        u = np.linspace(0, 1, M)
        X = _mean_path(D.paths, M)
        C, R, Vt = _fit_warp([X], config.iters, config.radii, config.contraction, config.latent_line)
        d = X.shape[1]
        origin = _diffeo_apply(C, R, Vt, np.zeros((1, d)), False)[0][0]
        # speed profile: k at the mean demo's points so that |f| matches the mean demo speed
        Xd = np.gradient(X, u, axis=0)           # normalised time runs 0..1 over a demo (ish)
        y, J = _diffeo_apply(C, R, Vt, X, True)
        y -= origin
        pull = np.linalg.norm(np.linalg.solve(J, y[..., None])[..., 0], axis=1)
        r = np.linalg.norm(y, axis=1)
        ok = pull > 1e-9
        kr = np.clip(np.linalg.norm(Xd, axis=1)[ok] / pull[ok], config.k_min, config.k_max)
        knots = np.linspace(0, r.max(), config.speed_bins + 1)[1:]
        w = np.exp(-((r[ok][None] - knots[:, None]) / (knots[0])) ** 2)  # smooth binned mean
        k_val = (w @ kr) / np.maximum(w.sum(1), 1e-300)
        k_val = np.where(w.sum(1) > 1e-6, k_val, config.k_min)
        params = {"centers": C, "radii": R, "shifts": Vt, "origin": origin,
                  "k_r": np.concatenate([[0.0], knots]), "k_val": np.concatenate([[k_val[0]], k_val])}
        ds = cls(config, params, D.pos_scale, D.time_scale, config.step.speed_cap_factor * D.max_speed)
        ds.fit_seconds, ds.fit_cpu_seconds = time.perf_counter() - t0, time.process_time() - c0
        return ds


# ----------------------------------------------------------------------------------------------
# Tube-DS: follow the demonstrations' tube, made stable by a Lyapunov function of the tube itself
# ----------------------------------------------------------------------------------------------

@dataclass(frozen=True)
class TubeDSConfig:
    """f0(x) = sum_j w_j(x) (cdot_j + k_j (c_j - x)): the velocity of the nearby samples c_j of
    the time-aligned mean demonstration (soft closest point, Gaussian weights) plus a pull onto
    it that fades an offset out like the demos' own offsets do; made stable by the CLF
    correction of CLF-DS with the tube Lyapunov function V(x) = min_s alpha (S - s)^2 + |x - c(s)|^2
    over the mean path c (arc length s, ending at the target at s = S)."""

    points: int = 200               # samples per followed path, uniform in arc length
    follow: str = "mean"            # "mean": the time-aligned mean demo; "demos": every training demo
    width: float = 0.15             # width of the soft closest point (normalised units)
    fade: float = 1.0               # k = fade * speed / remaining arc (1: an offset fades linearly in arc)
    k_max: float = 20.0             # cap on k (1 / normalised time), reached at the target
    v_min: float = 0.1              # speed floor along the path, fraction of its mean speed (demos start at rest)
    lyapunov: str = "tube"          # "tube" (above) or "quadratic" (V = |x|^2)
    # tube V: weight of the remaining arc length (> 0); small, or a later part of a long winding
    # path that passes near an earlier one (GShape's hook) undercuts it and V shortcuts there
    alpha: float = 0.001
    rho0: float = 0.05              # required decrease: G . f <= -(rho0 |G| |f0| + v_floor V)
    v_floor: float = 0.5            # V decays at least like exp(-v_floor t / T_demo)
    terminal_radius: float = 0.25   # inside ~this radius (normalised) f0 blends into -terminal_gain x
    terminal_gain: float = 2.0
    eps: float = 1e-3               # unused margin kept for the shared config checks
    step: StepConfig = StepConfig()
    prep: PrepConfig = PrepConfig()

    def __post_init__(self) -> None:
        n = type(self).__name__
        _require(isinstance(self.points, int) and self.points >= 4, n, "points", self.points, "must be an int >= 4")
        _require(self.follow in ("mean", "demos"), n, "follow", self.follow, "must be 'mean' or 'demos'")
        _require(self.lyapunov in ("tube", "quadratic"), n, "lyapunov", self.lyapunov,
                 "must be 'tube' or 'quadratic'")
        for f in ("width", "k_max", "alpha", "terminal_radius", "terminal_gain", "v_floor"):
            v = getattr(self, f)
            _require(isinstance(v, (int, float)) and math.isfinite(v) and v > 0, n, f, v, "must be a finite number > 0")
        for f in ("fade", "v_min"):
            v = getattr(self, f)
            _require(isinstance(v, (int, float)) and math.isfinite(v) and v >= 0, n, f, v, "must be a finite number >= 0")
        _require(0 < self.rho0 < 1, n, "rho0", self.rho0, "must be in (0, 1)")
        _check_common(self)


def _arc(C: np.ndarray) -> np.ndarray:
    return np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(C, axis=0), axis=1))])


def _tube_samples(X: np.ndarray, T: float, cfg: TubeDSConfig):
    """A path X uniform in time over duration T -> (points c uniform in arc length, velocities
    cdot along the path with the path's speed profile, fade gains k)."""
    s = _arc(X)
    S = s[-1]
    q = np.linspace(0, S, cfg.points)
    C = np.stack([np.interp(q, s, x) for x in X.T], 1)
    speed = np.linalg.norm(np.gradient(X, T / (len(X) - 1), axis=0), axis=1)
    v = np.maximum(np.interp(q, s, speed), cfg.v_min * S / T)
    tan = np.gradient(C, axis=0)
    tan /= np.maximum(np.linalg.norm(tan, axis=1, keepdims=True), 1e-300)
    k = np.minimum(cfg.k_max, cfg.fade * v / np.maximum(S - q, 1e-12))
    return C, v[:, None] * tan, k


def _tube_lyapunov(C: np.ndarray, z: np.ndarray, alpha: float):
    """V(z) = min over the polyline C (ending at the origin, arc length s, total S) of
    alpha (S - s)^2 + |z - c(s)|^2, per segment in closed form, and G = 2 (z - c(s*)) at the
    minimiser s*. V's decrease along f is bounded by G . f: V <= that segment's smooth function,
    with equality at z. G != 0 for z != 0: if z = c(s*) with s* < S, moving s* forward along the
    polyline changes the function by -2 alpha (S - s*) ds + O(ds^2) < 0 (|dc| <= ds), so s* was
    no minimiser. V > 0 off the origin and V >= dist(z, C)^2 (radially unbounded)."""
    s = _arc(C)
    S, a, d = s[-1], C[:-1], np.diff(C, axis=0)
    L2 = np.einsum("mi,mi->m", d, d)
    L = np.sqrt(L2)
    dz = z[:, None] - a[None]                                                   # (N, M, d)
    t = (alpha * L * (S - s[:-1]) + np.einsum("nmi,mi->nm", dz, d)) / ((1 + alpha) * L2)
    t = np.clip(t, 0.0, 1.0)
    r = dz - t[..., None] * d[None]
    g = alpha * (S - s[:-1] - t * L) ** 2 + np.einsum("nmi,nmi->nm", r, r)
    j = g.argmin(1)
    i = np.arange(len(z))
    return g[i, j], 2 * r[i, j]


class TubeDS(StableDS):
    """Stable by construction: V (``_tube_lyapunov`` or |x|^2) is positive, radially unbounded
    and its (active) gradient G vanishes only at the target, and the CLF correction (``_descend``)
    enforces G . f <= -rho < 0 whatever the nominal field f0 is."""

    kind = "tube"
    config_cls = TubeDSConfig
    _dim_key = "c"

    def _check_params(self) -> None:
        p = self.params
        M, d = p["c"].shape
        _check_shapes(p, {"c": (M, d), "cd": (M, d), "k": (M,), "vc": (p["vc"].shape[0], d)})
        if len(p["vc"]) < 2 or np.linalg.norm(p["vc"][-1]) > 1e-12 or np.any(np.diff(_arc(p["vc"])) <= 0):
            raise ValueError("the tube path vc must end at the target with segments of length > 0")
        if np.any(p["k"] < 0):
            raise ValueError("fade gains k must be >= 0")

    def _grad(self, z):
        if self.config.lyapunov == "quadratic":
            return np.einsum("ni,ni->n", z, z), 2 * z
        return _tube_lyapunov(self.params["vc"], z, self.config.alpha)

    def _v(self, z):
        return self._grad(z)[0]

    def _f(self, z):
        p, c = self.params, self.config
        d2 = (z ** 2).sum(1)[:, None] + (p["c"] ** 2).sum(1)[None] - 2 * z @ p["c"].T
        w = np.exp(-(d2 - d2.min(1, keepdims=True)) / (2 * c.width ** 2))
        w /= w.sum(1, keepdims=True)
        f0 = w @ (p["cd"] + p["k"][:, None] * p["c"]) - (w @ p["k"])[:, None] * z
        f0 = _terminal_blend(f0, z, c.terminal_radius, c.terminal_gain)
        V, G = self._grad(z)
        # the floor is on V itself (dV/dt <= -v_floor V: exponential decay), not on the radial
        # speed as in CLF-DS: along the tube V falls with the remaining arc, not with |x|
        rho = c.rho0 * np.linalg.norm(G, axis=1) * np.linalg.norm(f0, axis=1) + c.v_floor * V
        return _descend(f0, G, rho)

    @classmethod
    def fit(cls, demos: Sequence[np.ndarray], dt, config: TubeDSConfig = TubeDSConfig()) -> "TubeDS":
        t0, c0, D = _start_fit(config, TubeDSConfig, demos, dt)
        dts = np.broadcast_to(np.asarray(dt, float), (len(D.paths),)) / D.time_scale
        # the time-aligned mean over the mean duration, which is 1 in normalised time
        X = _mean_path(D.paths, max(len(p) for p in D.paths))
        mean = _tube_samples(X, 1.0, config)
        parts = [mean] if config.follow == "mean" else [
            _tube_samples(p, (len(p) - 1) * h, config) for p, h in zip(D.paths, dts)]
        vc = mean[0]
        vc = vc[np.concatenate([np.linalg.norm(np.diff(vc, axis=0), axis=1) > 0, [True]])]
        vc[-1] = 0.0
        params = {"c": np.concatenate([q[0] for q in parts]), "cd": np.concatenate([q[1] for q in parts]),
                  "k": np.concatenate([q[2] for q in parts]), "vc": vc}
        ds = cls(config, params, D.pos_scale, D.time_scale, config.step.speed_cap_factor * D.max_speed)
        ds.fit_seconds, ds.fit_cpu_seconds = time.perf_counter() - t0, time.process_time() - c0
        return ds


# ----------------------------------------------------------------------------------------------
# Orientation
# ----------------------------------------------------------------------------------------------

def so3_log(R: np.ndarray) -> np.ndarray:
    """Rotation vector of a rotation matrix (angle in [0, pi])."""
    c = np.clip((np.trace(R) - 1) / 2, -1.0, 1.0)
    ang = math.acos(c)
    w = np.array([R[2, 1] - R[1, 2], R[0, 2] - R[2, 0], R[1, 0] - R[0, 1]])
    if ang < 1e-6:
        return 0.5 * w
    if math.pi - ang < 1e-4:
        # near pi the antisymmetric part vanishes: take the axis from the symmetric part
        B = (R + np.eye(3)) / 2
        axis = np.sqrt(np.clip(np.diag(B), 0, None))
        j = int(axis.argmax())
        axis = B[j] / max(axis[j], 1e-12)
        return ang * axis / np.linalg.norm(axis)
    return ang / (2 * math.sin(ang)) * w


def so3_exp(w: np.ndarray) -> np.ndarray:
    th = float(np.linalg.norm(w))
    K = np.array([[0, -w[2], w[1]], [w[2], 0, -w[0]], [-w[1], w[0], 0]])
    if th < 1e-9:
        return np.eye(3) + K
    return np.eye(3) + math.sin(th) / th * K + (1 - math.cos(th)) / th ** 2 * K @ K


@dataclass(frozen=True)
class OrientationDSConfig:
    gain: float = 2.0                 # 1/s: the rotation-vector error decays as exp(-gain t)
    max_angular_speed: float = 1.5    # rad/s cap

    def __post_init__(self) -> None:
        n = type(self).__name__
        _require(self.gain > 0 and math.isfinite(self.gain), n, "gain", self.gain, "must be finite > 0")
        _require(self.max_angular_speed > 0, n, "max_angular_speed", self.max_angular_speed, "must be > 0")


class OrientationDS:
    """r = log(R_goal^T R); body angular velocity w = -gain * r (capped). Along w the error stays
    on one axis, r_dot = -gain r, so the angle |r| (the Lyapunov function) decreases monotonically;
    the discrete step R <- R exp(-h r) gives r <- (1 - h) r exactly, decreasing for 0 < h < 2."""

    def __init__(self, config: OrientationDSConfig = OrientationDSConfig()):
        self.config = config

    def error(self, R, R_goal) -> np.ndarray:
        R, Rg = np.asarray(R, float), np.asarray(R_goal, float)
        if R.shape != (3, 3) or Rg.shape != (3, 3) or not (np.all(np.isfinite(R)) and np.all(np.isfinite(Rg))):
            raise ValueError(f"R, R_goal: expected finite 3x3 rotation matrices, got {R.shape}, {Rg.shape}")
        return so3_log(Rg.T @ R)

    def angular_velocity(self, R, R_goal) -> np.ndarray:
        """Body-frame angular velocity (rad/s)."""
        w = -self.config.gain * self.error(R, R_goal)
        s = np.linalg.norm(w)
        return w * min(1.0, self.config.max_angular_speed / max(s, 1e-300))

    def step(self, R, R_goal, dt: float) -> np.ndarray:
        if not (dt > 0 and math.isfinite(dt)):
            raise ValueError(f"dt={dt!r}: must be a finite number > 0")
        r = self.error(R, R_goal)
        ang = np.linalg.norm(r)
        h = min(self.config.gain * dt, 1.0, self.config.max_angular_speed * dt / max(ang, 1e-300))
        return np.asarray(R, float) @ so3_exp(-h * r)


#: Names the benchmark and the primitive library use to pick a learner.
LEARNERS = {
    "lpv": (LPVDS, LPVDSConfig),
    "seds": (LPVDS, seds_config),
    "linear": (LPVDS, linear_config),
    "clf": (CLFDS, CLFDSConfig),
    "diffeo": (DiffeoDS, DiffeoDSConfig),
    "tube": (TubeDS, TubeDSConfig),
}


def fit_ds(method: str, demos: Sequence[np.ndarray], dt, **config_kw) -> StableDS:
    """Fit a learner by name (``LEARNERS``) with config overrides."""
    if method not in LEARNERS:
        raise ValueError(f"method={method!r}: expected one of {sorted(LEARNERS)}")
    cls, make_cfg = LEARNERS[method]
    return cls.fit(demos, dt, make_cfg(**config_kw))

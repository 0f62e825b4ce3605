"""Learned DS models (ds.py) plug into the controller through library.load_primitives."""
import numpy as np
import pytest

from dsp_primitives import ds
from dsp_primitives.controller import Controller, Primitive, Status
from dsp_primitives.library import all_ds_names, load_primitives, places_from_layout
from test_controller_core import KinematicArm, obs, run


def curved_demos(n=5, T=60, seed=0):
    """Paths that arc above the straight line into the origin, like a reach from above."""
    rng = np.random.default_rng(seed)
    out = []
    for _ in range(n):
        start = np.array([-0.25, 0.0, 0.25]) + rng.uniform(-0.05, 0.05, 3)
        s = np.linspace(0, 1, T)[:, None]
        path = (1 - s) * start + np.array([0, 0, 0.08]) * np.sin(np.pi * s)
        out.append(path - path[-1])
    return out


@pytest.fixture(scope="module")
def model_dir(tmp_path_factory):
    d = tmp_path_factory.mktemp("primitives")
    model = ds.fit_ds("lpv", curved_demos(), 0.05, K=3, iters=40)
    for name in all_ds_names():
        model.save(d / f"{name}.npz")
    return d


def test_learned_primitives_drive_the_controller(model_dir):
    prims = load_primitives(model_dir)
    assert set(prims) == set(all_ds_names())
    assert all(isinstance(p, Primitive) for p in prims.values())
    ctrl = Controller(prims, places_from_layout())
    arm = KinematicArm()
    ball = np.array([0.45, 0.05, 0.021])
    ctrl.start("H")
    out, outs = run(ctrl, arm, lambda t: {"ball": obs(ball, t)}, max_s=30.0)
    assert out.status is Status.DONE, out.message
    errs = [o.error for o in outs if o.status is Status.RUNNING]
    assert errs[-1] < errs[0]


def test_missing_or_wrong_models_are_named(model_dir, tmp_path):
    with pytest.raises(FileNotFoundError, match="approach_ball.npz"):
        load_primitives(tmp_path, names=["approach_ball"])
    planar = ds.fit_ds("linear", [d[:, :2] for d in curved_demos()], 0.05, iters=5)
    planar.save(tmp_path / "lift.npz")
    with pytest.raises(ValueError, match="lift.npz.*2-D"):
        load_primitives(tmp_path, names=["lift"])
    (tmp_path / "carry.npz").write_bytes(b"not a zip")
    with pytest.raises(ValueError, match="carry.npz"):
        load_primitives(tmp_path, names=["carry"])

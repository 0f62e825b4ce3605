"""CLF-DS final approach at 20 Hz: a well-conditioned Lyapunov function lets every control step
make progress, so rollouts reach the target instead of chattering in a thin valley of V."""
import json

import numpy as np
import pytest

from dsp_primitives import ds
from dsp_primitives.offline import lasa_bench


def test_clf_rollouts_from_lasa_spoon_reach_the_target():
    # Spoon: with V free to become ill-conditioned (v_cond_weight=0) these rollouts stalled
    # mm away from the target (checked when the penalty was introduced)
    demos = lasa_bench.load_shape("Spoon")
    train = [demos[i] for i in lasa_bench.TRAIN]
    m = ds.fit_ds("clf", [d[0] for d in train], [d[2] for d in train])
    P = np.concatenate([m.params["P0"][None], m.params["Pl"]])
    ev = np.linalg.eigvalsh(P)
    rng = np.random.default_rng(0)
    lo, hi = np.min([d[0].min(0) for d in demos], 0), np.max([d[0].max(0) for d in demos], 0)
    x = np.vstack([[d[0][0] for d in demos], rng.uniform(lo, hi, (12, 2))])
    duration = np.mean([(len(d[0]) - 1) * d[2] for d in train])
    x = m.rollout(x, 0.05, int(10 * duration / 0.05))[-1]
    assert np.linalg.norm(x, axis=1).max() < 1.0, (np.linalg.norm(x, axis=1).max(), ev[:, -1] / ev[:, 0])  # mm


def test_v_cond_weight_is_validated():
    with pytest.raises(ValueError, match="v_cond_weight"):
        ds.CLFDSConfig(v_cond_weight=-1.0)


def test_kernel_residual_follows_the_training_demos_closer():
    # heee: the 7 GMM components alone leave about half the demo speed unexplained (RMSE 3.6
    # vs mean speed 7.7, normalised units); the kernel residual is what lets fh follow them
    demos = lasa_bench.load_shape("heee")
    train = [demos[i] for i in lasa_bench.TRAIN]
    err = {}
    for w in (0.0, ds.CLFDSConfig().kernel_width):
        m = ds.fit_ds("clf", [d[0] for d in train], [d[2] for d in train], kernel_width=w)
        assert (len(m.params["kc"]) == 0) == (w == 0)
        pos, vel = np.concatenate([d[0] for d in train]), np.concatenate([d[1] for d in train])
        err[w] = np.sqrt(np.mean(np.sum((m.velocity(pos) - vel) ** 2, axis=1)))
    assert err[ds.CLFDSConfig().kernel_width] < 0.8 * err[0.0], err


def test_clf_file_with_kernel_centres_but_no_width_is_rejected(tmp_path):
    demos = lasa_bench.load_shape("Angle")
    m = ds.fit_ds("clf", [demos[i][0] for i in lasa_bench.TRAIN], [demos[i][2] for i in lasa_bench.TRAIN])
    path = m.save(tmp_path / "k.npz")
    r = dict(np.load(path, allow_pickle=False))
    meta = json.loads(str(r["__meta__"]))
    meta["config"]["kernel_width"] = 0.0
    r["__meta__"] = np.array(json.dumps(meta))
    np.savez(tmp_path / "k0.npz", **r)
    with pytest.raises(ValueError, match="k0.npz.*kernel_width"):
        ds.load_ds(tmp_path / "k0.npz")

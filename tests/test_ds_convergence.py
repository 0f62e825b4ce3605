"""CLF-DS final approach at 20 Hz: a well-conditioned Lyapunov function lets every control step
make progress, so rollouts reach the target instead of chattering in a thin valley of V."""
import numpy as np
import pytest

from dsp_primitives import ds, lasa_bench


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

"""The shipped learned primitives (models/primitives) and their demonstrations' file format."""
import json
import shutil
from pathlib import Path

import numpy as np
import pytest

from dsp_primitives.offline.demos import Demo, load_demos, save_demos, select_diverse
from dsp_primitives.offline.fit_primitives import complete_demo
from dsp_primitives.library import all_ds_names, load_primitives
from sim_bridge.offline.teach import TeachConfig, record_demos

MODELS = Path(__file__).resolve().parents[1] / "models" / "primitives"


@pytest.fixture(scope="module")
def shipped():
    return load_primitives(MODELS)


def test_every_primitive_ships_with_its_config_and_metrics(shipped):
    assert set(shipped) == set(all_ds_names())
    for name in shipped:
        rec = json.loads((MODELS / f"{name}.json").read_text())
        assert rec["learner"] == "clf" and rec["demos"]["count"] == 5
        assert rec["metrics"]["fit_s"] > 0 and np.isfinite(rec["metrics"]["path_err_mm"])
    assert all(n in (MODELS / "README.md").read_text() for n in shipped)


def test_lyapunov_decreases_along_20hz_rollouts_from_random_starts(shipped):
    rng = np.random.default_rng(0)
    for name, ds in shipped.items():
        for x0 in rng.uniform(-0.6, 0.6, (6, 3)):
            V = ds.lyapunov(ds.rollout(x0, 0.05, 30))
            assert np.all(np.diff(V) < 0), f"{name}: V rose along a rollout from {x0}"


def test_a_missing_or_corrupt_primitive_file_is_named(tmp_path):
    shutil.copytree(MODELS, tmp_path / "m")
    (tmp_path / "m" / "slide.npz").write_bytes(b"\x00garbage")
    with pytest.raises(ValueError, match="slide.npz"):
        load_primitives(tmp_path / "m")
    (tmp_path / "m" / "slide.npz").unlink()
    with pytest.raises(FileNotFoundError, match="slide.npz"):
        load_primitives(tmp_path / "m")


def _demo(rng, T=12):
    x = np.linspace(rng.uniform(-0.3, 0.3, 3), 0, T)
    t = np.arange(T) * 0.05
    q = np.tile([0.0, 0.0, 0.0, 1.0], (T, 1))
    return Demo(t, x, np.gradient(x, t, axis=0), q, {"episode": 0, "symbol": "H"})


def test_demos_round_trip_and_bad_files_are_named(tmp_path):
    rng = np.random.default_rng(1)
    demos = {"grasp": [_demo(rng) for _ in range(3)], "lift": [_demo(rng, 9)]}
    save_demos(demos, tmp_path, TeachConfig())
    back = load_demos(tmp_path)
    assert set(back) == {"grasp", "lift"}
    for n in demos:
        for a, b in zip(demos[n], back[n]):
            for k in ("t", "x", "v", "quat"):
                np.testing.assert_array_equal(getattr(a, k), getattr(b, k))
            assert a.meta == b.meta
    (tmp_path / "lift.npz").write_bytes(b"not an npz")
    with pytest.raises(ValueError, match="lift.npz"):
        load_demos(tmp_path)
    with pytest.raises(FileNotFoundError, match="index.json"):
        load_demos(tmp_path / "nowhere")


def test_demos_of_make_data_are_readable_when_present():
    found = sorted((Path(__file__).resolve().parents[1] / "data").glob("*/primitive_demos/index.json"))
    if not found:
        pytest.skip("no demos generated here (make data)")
    for index in found:
        demos = load_demos(index.parent)
        assert set(demos) == set(all_ds_names()) and all(len(v) == 5 for v in demos.values())


def test_one_teaching_episode_in_the_world_records_demos_that_reach_their_attractor():
    # Regression: with the controller's hybrid switch on, every phase's last 15 cm went to the
    # linear DS, no run reached x = 0 and `make data` recorded no demonstration at all.
    used_by_c = ("approach_ball", "carry", "grasp", "home", "lift", "retreat")
    demos = record_demos(TeachConfig(tasks=("C",), max_episodes=1, n_demos=1, candidates=1,
                                     names=used_by_c), progress=False)
    assert set(demos) == set(used_by_c)
    for name, (d,) in demos.items():
        r = np.linalg.norm(d.x, axis=1)
        assert r[0] > 0.03 and r[-1] <= 0.035, name
        assert len(d.t) == len(d.x) == len(d.v) == len(d.quat) >= 8 and np.all(np.diff(d.t) > 0)
        assert d.meta["task"] == "C" and d.meta["symbol"] in "CH#", name


def test_completed_demo_reaches_the_attractor_monotonically():
    x = np.linspace([0.0, 0.0, 0.1], [0.0, 0.0, 0.02], 10)
    c = complete_demo(x)
    np.testing.assert_array_equal(c[:10], x)
    assert np.all(c[-1] == 0) and np.all(np.diff(np.linalg.norm(c, axis=1)) <= 0)


def test_diverse_selection_takes_distinct_demos_covering_each_direction():
    rng = np.random.default_rng(2)
    up = [_demo(rng)._replace(x=np.linspace([0, 0, -0.08], 0, 10)) for _ in range(4)]
    back = _demo(rng)._replace(x=np.linspace([0.2, 0, -0.06], 0, 10))
    pick = select_diverse(up + [back], 2)
    assert len(pick) == 2 and any(p is back for p in pick)
    assert len({id(p) for p in select_diverse(up, 3)}) == 3


def test_teach_config_rejects_bad_values():
    with pytest.raises(ValueError, match="n_demos"):
        TeachConfig(n_demos=0)
    with pytest.raises(ValueError, match="tasks"):
        TeachConfig(tasks=("XYZ",))
    with pytest.raises(ValueError, match="names"):
        TeachConfig(names=("fly",))


def test_fit_all_fits_the_learner_its_config_names(tmp_path):
    from dsp_primitives.ds import StepConfig, TubeDSConfig, load_ds
    from dsp_primitives.offline.fit_primitives import fit_all
    rng = np.random.default_rng(2)
    save_demos({"lift": [_demo(rng) for _ in range(5)]}, tmp_path / "d", TeachConfig())
    recs = fit_all(tmp_path / "d", tmp_path / "m", TubeDSConfig(), progress=False)
    assert recs["lift"]["learner"] == "tube"
    assert "Tube-DS" in (tmp_path / "m" / "README.md").read_text()
    ds = load_ds(tmp_path / "m" / "lift.npz", "tube")
    V = ds.lyapunov(ds.rollout(np.array([0.25, -0.1, 0.15]), 0.05, 80))
    assert np.all(np.diff(V) <= 0) and V[-1] < 1e-2 * V[0]
    with pytest.raises(ValueError, match="no learner's config"):
        fit_all(tmp_path / "d", tmp_path / "x", StepConfig(), progress=False)

"""The per-frame ceiling probe (symbol_predictor.offline.label_ceiling): its features are causal, it
reads block poses at the camera's stamps, and it tells a label a single state determines from
one only the motion determines."""
import numpy as np
import pytest

from symbol_predictor.offline.label_ceiling import fit_and_score, state_features, with_context


def _states(T, blocks=False):
    rng = np.random.default_rng(0)
    s = {"joint_positions": rng.normal(size=(T, 9)).astype(np.float32),
         "ee_pose": rng.normal(size=(T, 7)).astype(np.float32),
         "object_poses": {"ball": rng.normal(size=(T, 7)).astype(np.float32)},
         "stamps": 0.1 * np.arange(T), "block_states": {}, "imu_hz": None, "block_t0": None}
    if blocks:
        # 100 Hz block states from t0 = 0.05 s: camera frame i (0.1 i s) is row 10 i - 5.
        b = np.zeros((10 * T, 13))
        b[:, 0] = np.arange(10 * T)
        s.update(block_states={"red": b}, imu_hz=100.0, block_t0=0.05)
    return s


def test_state_features_stack_poses_and_resample_blocks_at_frame_stamps():
    x = state_features(_states(6), 6)
    assert x.shape == (6, 9 + 7 + 7) and x.dtype == np.float32
    xb = state_features(_states(6, blocks=True), 6)
    assert xb.shape == (6, 9 + 7 + 7 + 7)
    assert xb[:, 23].tolist() == [0, 5, 15, 25, 35, 45]         # clamped at row 0 for frame 0
    with pytest.raises(ValueError, match="6 frames, the labels 5"):
        state_features(_states(6), 5)


@pytest.mark.parametrize("kind", ["state", "state+vel", "state+hist"])
def test_features_never_see_a_later_frame(kind):
    x = np.random.default_rng(1).normal(size=(30, 4)).astype(np.float32)
    y = x.copy()
    y[12:] += 100.0
    fx, fy = with_context(x, kind), with_context(y, kind)
    np.testing.assert_array_equal(fx[:12], fy[:12])
    assert not np.allclose(fx[12], fy[12])
    with pytest.raises(ValueError, match="unknown feature set"):
        with_context(x, "future")


def test_a_label_of_the_motion_is_out_of_one_states_reach_but_not_two_frames():
    # Position goes up then down along the same path; the label is the direction of motion.
    # One frame's position cannot tell it (chance, 50 %); position + change can (~100 %).
    rng = np.random.default_rng(2)
    eps_x, eps_y = [], []
    for _ in range(40):
        p = np.concatenate([np.linspace(0, 1, 50), np.linspace(1, 0, 50)])
        p = (p + rng.normal(0, 0.002, p.shape)).astype(np.float32)[:, None]
        eps_x.append(p)
        eps_y.append(np.r_[np.zeros(50), np.ones(50)].astype(np.int64))
    tr, te = (eps_x[:30], eps_y[:30]), (eps_x[30:], eps_y[30:])
    one = fit_and_score(([with_context(x, "state") for x in tr[0]], tr[1]),
                        ([with_context(x, "state") for x in te[0]], te[1]), 2, 8, 0)
    two = fit_and_score(([with_context(x, "state+vel") for x in tr[0]], tr[1]),
                        ([with_context(x, "state+vel") for x in te[0]], te[1]), 2, 8, 0)
    assert one["test_accuracy"] < 0.7
    assert two["test_accuracy"] > 0.95
    assert two["train_frames"] == 3000 and two["test_frames"] == 1000


def test_first_action_floor_counts_the_scenes_where_the_first_action_is_a_coin_flip():
    from types import SimpleNamespace

    from sim_bridge.scenario import sample_scenario
    from symbol_predictor.offline.label_ceiling import first_action_floor
    rng = np.random.default_rng(0)
    refs = lambda task, n: [SimpleNamespace(task=task, scenario=sample_scenario(  # noqa: E731
        task, rng).to_dict()) for _ in range(n)]
    # ABC: the cup (A) or the ball (B) first, always both valid; C: one action.
    assert first_action_floor(refs("ABC", 6)) == {"episodes": 6, "choice_scenes": 6,
                                                  "expected_first_action_error": 0.5}
    assert first_action_floor(refs("C", 4))["expected_first_action_error"] == 0.0
    abcdef = first_action_floor(refs("ABCDEF", 40))
    # Some scenes force the first action (e.g. the cup sits behind the shut door), some not.
    assert 0 < abcdef["choice_scenes"] < 40
    assert abcdef["expected_first_action_error"] == pytest.approx(
        0.5 * abcdef["choice_scenes"] / 40)

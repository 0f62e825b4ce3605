"""Which teaching episodes `make data` records for the motion primitives
(sim_bridge.offline.teach): the task / door choice covers every DS for any seed,
deterministically; no physics here."""
from collections import Counter

import numpy as np
import pytest

from sil_common import task_model
from dsp_primitives.library import all_ds_names
from sim_bridge.offline import teach as D

CFG = D.TeachConfig()
DOOR_DS = ("approach_handle", "slide")


def _symbolic_episode(cfg, ep, task, door):
    """A start state the task's scenes can have (door forced as chosen) and a plan from it,
    drawn from [seed, ep]: the teaching episode's symbolic content without sampling
    placements (which costs milliseconds a scene)."""
    rng = np.random.default_rng([cfg.seed, ep])
    states = [s for s in D._start_states(task, door)
              if door is not None or _startable(task, s)]
    state = states[int(rng.integers(len(states)))]
    return state, task_model.plan(task, state, rng)


def _startable(task, state):
    try:
        task_model.valid_orders(task, state)
        return True
    except ValueError:
        return False


def _teach(cfg, draw, rng, p_fail=0.05, p_drop=0.1):
    """The record_demos loop with the recording replaced: every phase of the plan may fail
    (ending the episode, as a failed phase does) or leave an unusable demo. Returns the
    candidates per DS, the episodes run and the (task, door) choices."""
    have, run = Counter(), []
    for ep in range(cfg.max_episodes):
        choice = D.next_teaching(cfg, have, run[-1][0] if run else None)
        if choice is None:
            break
        run.append(choice)
        state, plan = draw(cfg, ep, *choice)
        for _sym, ds in D.taught_by(choice[0], plan, state):
            if rng.random() < p_fail:
                break
            if rng.random() >= p_drop:
                have[ds] += 1
    return have, run


def test_every_ds_gets_its_demonstrations_for_200_seeds_within_the_budget():
    # seeds spread over the whole range (not the small ones the project used)
    seeds = np.random.default_rng(20240607).integers(0, 2**31 - 1, 200)
    episodes = []
    for seed in seeds:
        cfg = D.TeachConfig(seed=int(seed))
        have, run = _teach(cfg, _symbolic_episode, np.random.default_rng(int(seed) + 1))
        assert all(have[n] >= cfg.want for n in cfg.names), (int(seed), dict(have), len(run))
        assert len(run) < cfg.max_episodes, int(seed)
        episodes.append(len(run))
        # while the door primitives are short every ABCDEF episode closes the door
        for task, door in run:
            assert task in cfg.tasks and door in (None, "closed")
    # the budget leaves room: a typical seed needs well under it
    assert np.median(episodes) < 0.75 * CFG.max_episodes


def test_real_scene_draws_follow_the_choice_and_repeat_for_the_same_seed():
    cfg = D.TeachConfig(seed=918273)
    have, run = Counter(), []
    for ep in range(12):
        choice = D.next_teaching(cfg, have, run[-1].task if run else None)
        e = D.teaching_episode(cfg, ep, *choice)
        again = D.teaching_episode(cfg, ep, *choice)
        assert e.plan == again.plan and e.scenario == again.scenario
        np.testing.assert_array_equal(e.start_q, again.start_q)
        assert e.task == choice[0] and e.scene_seed == [cfg.seed, ep]
        if choice[1] is not None:
            assert e.scenario.door == choice[1]
        state = task_model.state_from_scenario(e.scenario.to_dict())
        assert task_model.is_plausible(e.task, state, e.plan)
        for _sym, ds in D.taught_by(e.task, e.plan, state):
            have[ds] += 1
        run.append(e)
    assert {e.task for e in run} == set(cfg.tasks)
    assert any(e.task == "ABCDEF" and e.scenario.door == "closed" for e in run)
    other = D.teaching_episode(D.TeachConfig(seed=918274), 0, "ABCDEF")
    assert other.scenario != run[0].scenario


def test_next_teaching_targets_what_is_short():
    full = {n: CFG.want for n in all_ds_names()}
    assert D.next_teaching(CFG, full) is None
    # from scratch the tasks come in turn; ABCDEF with the door closed (both door DS twice)
    assert D.next_teaching(CFG, {}) == ("ABCDEF", "closed")
    assert D.next_teaching(CFG, {}, "ABCDEF") == ("BLOCKS", None)
    assert D.next_teaching(CFG, {}, "C") == ("ABCDEF", "closed")
    # only a block DS short: BLOCKS whatever came before
    for prev in CFG.tasks:
        assert D.next_teaching(CFG, {**full, "approach_block": 3}, prev) == ("BLOCKS", None)
    # only the door short: ABCDEF, door closed
    assert D.next_teaching(CFG, {**full, "slide": 0}, "ABCDEF") == ("ABCDEF", "closed")
    # short of what every scene teaches: the next task in turn, its scene's own door
    assert D.next_teaching(CFG, {**full, "home": 0}, "ABCDEF") == ("BLOCKS", None)
    assert D.next_teaching(CFG, {**full, "carry": 0}, "BLOCKS") == ("ABC", None)
    # the cabinet entry is sure only where the objects start inside
    assert D.next_teaching(CFG, {**full, "enter": 0}, "ABCDEF") == ("ABC", None)


def test_sure_yield_and_taught_by_follow_the_library():
    closed, drawn = D.sure_yield("ABCDEF", "closed"), D.sure_yield("ABCDEF")
    assert [closed[n] for n in DOOR_DS] == [2, 2] and [drawn[n] for n in DOOR_DS] == [1, 1]
    assert D.sure_yield("C")["enter"] == 0 and D.sure_yield("ABC")["enter"] == 2
    assert D.sure_yield("BLOCKS")["approach_block"] == 5
    with pytest.raises(ValueError, match="ABC"):
        D.sure_yield("ABC", "closed")
    state = task_model.ManipState(door="closed", cup="inside", ball="inside")
    taught = D.taught_by("ABCDEF", ["E", "A", "B", "C", "D", "F"], state)
    assert taught[:4] == [("I", "approach_handle"), ("E", "grasp"), ("E", "slide"),
                          ("E", "retreat")]
    # the cup and ball stand inside, so their approaches first enter the cabinet; the cup's
    # second approach (before D, the cup outside by then) does not
    assert [s for s, ds in taught if ds == "enter"] == ["G", "H"]
    assert taught[-1] == ("#", "home")


def test_config_refuses_tasks_that_cannot_teach_every_ds():
    with pytest.raises(ValueError, match="slide"):
        D.TeachConfig(tasks=("C", "BLOCKS"))
    D.TeachConfig(tasks=("C",), names=("grasp", "home"))


def test_demos_command_refuses_a_bad_config_with_one_line_and_writes_nothing(tmp_path, capsys):
    assert D.main(["--out", str(tmp_path / "p"), "--demos", "0"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "n_demos" in err[0]
    assert not (tmp_path / "p").exists()

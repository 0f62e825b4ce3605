"""The closed-loop episode classifier (sil_tools.episode_eval) on hand-made traces."""
import itertools
import json

import pytest

from sil_common import task_model as tm
from sil_tools import episode_eval as ee

INSIDE = tm.ManipState(door="open", cup="inside", ball="inside")


def trace(spec: str, dt: float = 3.0, failed: dict | None = None):
    """'HBGAHC' -> actions starting every dt s; failed: {index: status}."""
    failed = failed or {}
    return tuple(ee.ExecutedAction(s, i * dt, i * dt + dt - 0.1, failed.get(i, "done"))
                 for i, s in enumerate(spec))


def episode(spec="HBGAHC", task="ABC", initial=INSIDE, goal_at=20.0, reached=True, limit=60.0,
            **kw):
    return ee.Episode(task=task, initial=initial, actions=trace(spec, failed=kw.pop("failed", {})),
                      goal_reached=reached, goal_at=goal_at, time_limit=limit, **kw)


def test_clean_plan_is_a_success():
    v = ee.classify(episode())
    assert v.outcome == "success" and v.reasons == () and v.plausible
    assert v.actions == ("B", "A", "C")


def test_goal_not_reached_or_too_late_is_a_failure():
    assert ee.classify(episode(reached=False, goal_at=None)).outcome == "failure"
    late = ee.classify(episode(goal_at=70.0, limit=60.0))
    assert late.outcome == "failure" and "after the 60 s limit" in late.reasons[0]


def test_implausible_action_then_goal_is_recovered():
    # C before the cup is out: its precondition fails; the robot then does it right.
    v = ee.classify(episode("HCHBGAHC", goal_at=30.0))
    assert v.outcome == "recovered" and not v.plausible
    assert any("precondition fails" in r for r in v.reasons)


def test_action_of_another_task_is_recovered():
    v = ee.classify(episode("IEHBGAHC", goal_at=30.0))
    assert v.outcome == "recovered" and any("not an action of task ABC" in r for r in v.reasons)


def test_stray_approach_and_failed_primitive_are_recovered():
    stray = ee.classify(episode("GHBGAHC", goal_at=25.0))
    assert stray.outcome == "recovered" and stray.plausible
    assert "approach G" in stray.reasons[0]
    # A missed grasp under B is repeated: plausible (B is applied once), but a recovery.
    retry = ee.classify(episode("HBHBGAHC", goal_at=30.0, failed={1: "failed_grasp_missed"}))
    assert retry.outcome == "recovered" and retry.plausible
    assert retry.reasons == ("B failed at 5.9 s (failed_grasp_missed)",)


def test_forced_wrong_symbol_counts_only_before_the_goal():
    assert ee.classify(episode(forced=((4.0, "J"),))).outcome == "recovered"
    assert ee.classify(episode(forced=((25.0, "J"),))).outcome == "success"


def test_actions_after_the_goal_do_not_count():
    assert ee.classify(episode("HBGAHCIE", goal_at=17.0)).outcome == "success"


def test_premature_terminal_is_recovered():
    v = ee.classify(episode("HB#GAHC", goal_at=20.0))
    assert v.outcome == "recovered" and "# (home)" in v.reasons[0]


def test_perturbation_makes_a_repeated_fetch_plausible():
    # Fig. 6: the ball is put back into the cabinet while the arm carries the cup out (A).
    ball_back = ee.SceneEvent(9.5, {"ball": "inside"}, "ball -> inside")
    v = ee.classify(episode("HBGAHBHC", goal_at=23.0, events=(ball_back,)))
    assert v.outcome == "success" and v.plausible and v.recovery_s == 13.5
    # Without the event the same trace re-fetches a ball that is already out: implausible.
    assert ee.classify(episode("HBGAHBHC", goal_at=23.0)).outcome == "recovered"


def test_door_event_needs_the_door_reopened():
    start = tm.ManipState(door="open", cup="inside", ball="inside")
    shut = ee.SceneEvent(13.0, {"door": "closed"})
    ok = ee.classify(episode("HBGAHCIEGDJF", task="ABCDEF", initial=start, goal_at=36.0,
                             events=(shut,)))
    assert ok.outcome == "success", ok.reasons
    bad = ee.classify(episode("HBGAHCGDJF", task="ABCDEF", initial=start, goal_at=30.0,
                              events=(shut,)))
    assert bad.outcome == "recovered" and "precondition fails" in bad.reasons[0]


def test_walk_agrees_with_is_plausible_without_events():
    # Every 3-action sequence from ABCD's alphabet, from two scenes: the walk's plausibility
    # verdict is task_model.is_plausible(complete=False).
    for initial in (INSIDE, tm.ManipState(door="open", cup="outside", ball="outside")):
        for seq in itertools.product("ABCD", repeat=3):
            ep = ee.Episode("ABCD", initial, trace("".join(seq)), False, None, 60.0)
            assert ee.walk(ep, float("inf"))[1] == tm.is_plausible("ABCD", initial, seq,
                                                                   complete=False), seq


def test_blocks_precedence():
    ok = ee.classify(episode("YGRPB", task="BLOCKS", initial=tm.BlockState(), goal_at=14.0))
    assert ok.outcome == "success"
    bad = ee.classify(episode("GYGRPB", task="BLOCKS", initial=tm.BlockState(), goal_at=17.0,
                              failed={0: "failed_no_progress"}))
    assert bad.outcome == "recovered" and "precondition fails" in bad.reasons[0]


def test_trace_from_controller_states():
    states = [(0.2, {"symbol": "H", "status": "running", "executed": ["H"]}),
              (3.0, {"symbol": "H", "status": "done", "executed": ["H"]}),
              (3.1, {"symbol": "C", "status": "running", "message": "started",
                     "executed": ["H", "C"]}),
              (5.0, {"symbol": "C", "status": "failed_grasp_lost", "executed": ["H", "C"]}),
              (5.1, {"symbol": "C", "status": "running", "executed": ["H", "C", "C"]}),
              (6.0, {"symbol": "C", "status": "hold_stale_input", "executed": ["H", "C", "C"]})]
    got = ee.trace_from_controller(states)
    assert [(a.symbol, a.start, a.end, a.status) for a in got] == [
        ("H", 0.2, 3.0, "done"), ("C", 3.1, 5.0, "failed_grasp_lost"), ("C", 5.1, None, "running")]


def test_goal_from_status_takes_the_final_stretch():
    s = [(1, {"goal_reached": False, "sim_time": 1.0}), (2, {"goal_reached": True, "sim_time": 2.0}),
         (3, {"goal_reached": False, "sim_time": 3.0}), (4, {"goal_reached": True, "sim_time": 4.0}),
         (5, {"goal_reached": True, "sim_time": 5.0})]
    assert ee.goal_from_status(s) == (True, 4.0)
    assert ee.goal_from_status(s[:3]) == (False, None)


def test_scene_events_from_the_simulator_record():
    evs = ee.scene_events([{"t": 4.0, "on_action": "A", "move": "ball", "to": "inside"},
                           {"t": 9.0, "at": 9.0, "door": "closed"}])
    assert [(e.t, dict(e.change)) for e in evs] == [(4.0, {"ball": "inside"}),
                                                    (9.0, {"door": "closed"})]
    assert evs[0].label == "ball -> inside (on A)"


def test_tally_and_bad_input(tmp_path):
    t = ee.tally(["success", "recovered", "failure", "success"])
    assert t.to_dict() == {"success": 2, "recovered": 1, "failure": 1, "n": 4, "goal_rate": 0.75}
    assert ee.tally([]).goal_rate is None
    with pytest.raises(ValueError, match="outcome must be one of"):
        t.add("maybe")
    with pytest.raises(ValueError, match="time_limit must be > 0"):
        episode(limit=0.0)
    with pytest.raises(ValueError, match="unknown symbol 'Z'"):
        episode("HZ")
    bad = tmp_path / "s.json"
    bad.write_text("{not json")
    with pytest.raises(ValueError, match="not valid JSON"):
        ee.load_json(bad)
    with pytest.raises(FileNotFoundError, match="does not exist"):
        ee.load_json(tmp_path / "missing.json")
    (tmp_path / "l.json").write_text(json.dumps([1]))
    with pytest.raises(ValueError, match="JSON object"):
        ee.load_json(tmp_path / "l.json")


def test_blocks_recovery_home_is_classified_not_rejected():
    # BLOCKS-006: the queue's recovery home `#` ran between block grasps
    v = ee.classify(episode("YG#G#GPB", task="BLOCKS", initial=tm.BlockState(), goal_at=23.0,
                            failed={1: "failed_grasp", 3: "failed_grasp"}))
    assert v.outcome == "recovered" and any("# (home)" in r for r in v.reasons)
    with pytest.raises(ValueError, match="unknown symbol 'A'"):
        episode("YA", task="BLOCKS", initial=tm.BlockState())

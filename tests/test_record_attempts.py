"""scripts/record.py's bookkeeping without ROS (record_one stubbed): a graph that fails to start
or dies is a failed attempt with the launcher's first error line in its failed/ note and the run
goes on; the same episode's graph failing to start twice in a row stops the run with that line."""
import json
import sys

import pytest

from ros_fixtures.graph import REPO

sys.path.insert(0, str(REPO / "scripts"))
import record  # noqa: E402

sys.path.pop(0)


def _info(name, task, seed, start_error=None, launch_error=None, ok=True):
    return {"name": name, "task": task, "seed": seed, "scenario": {}, "plan": [task],
            "start_error": start_error, "launch_error": launch_error,
            "goal_reached": ok and not start_error, "goal_first_reached_s": None,
            "sim_time_s": 10.0, "stop_reason": "", "operator_done": ok and not start_error,
            "operator_error": None, "frames": 0 if start_error else 100, "wall_s": 1.0,
            "blocked_waypoints": 0, "mcap_ok": not start_error and launch_error is None,
            "log": f"{name}/launch.log"}


def _run(tmp_path, monkeypatch, outcomes, episodes=2):
    """record.main with record_one answering ``outcomes`` in turn: "ok", "start" (the graph did
    not start) or "died" (the launcher ended mid-episode)."""
    calls = []

    def fake(a, task, seed, name, domain, bar):
        kind = outcomes[len(calls)]
        calls.append((name, seed))
        if kind == "start":
            return _info(name, task, seed, start_error="the graph did not start: the launcher "
                         "ended (code 1)", launch_error="sim_bridge failed (exit code 2): boom")
        if kind == "died":
            return _info(name, task, seed, launch_error="perception died (exit code -11)",
                         ok=False)
        return _info(name, task, seed)
    monkeypatch.setattr(record, "record_one", fake)
    rc = record.main(["--tasks", "C", "--episodes", str(episodes), "--out", str(tmp_path),
                      "--no-score", "--domain-id", "77"])
    return rc, calls


def test_a_graph_that_does_not_start_once_is_a_failed_attempt_and_the_run_goes_on(
        tmp_path, monkeypatch, capsys):
    rc, calls = _run(tmp_path, monkeypatch, ["start", "ok", "died", "ok"])
    assert rc == 0 and len(calls) == 4
    assert calls[0][1] != calls[1][1]                      # the next attempt's scene seed
    note = json.loads((tmp_path / "failed" / "s0-C-0000.scene.json").read_text())
    assert note["launch_error"] == "sim_bridge failed (exit code 2): boom"
    assert note["attempt"] == 0 and note["start_error"].startswith("the graph did not start")
    note = json.loads((tmp_path / "failed" / "s0-C-0001.scene.json").read_text())
    assert note["launch_error"] == "perception died (exit code -11)"
    out = capsys.readouterr()
    assert "attempt 0: the graph did not start: sim_bridge failed (exit code 2): boom" in out.out
    assert json.loads(out.out.strip().splitlines()[-1])["episodes"] == 2


def test_the_same_episode_failing_to_start_twice_stops_the_run(tmp_path, monkeypatch, capsys):
    rc, calls = _run(tmp_path, monkeypatch, ["start", "start", "ok", "ok"])
    assert rc == 3 and len(calls) == 2                     # the second episode never ran
    err = capsys.readouterr().err
    assert ("record: the graph of s0-C-0000 failed to start twice in a row: sim_bridge failed "
            "(exit code 2): boom") in err


def test_a_start_failure_after_a_failed_recording_does_not_stop_the_run(tmp_path, monkeypatch):
    rc, calls = _run(tmp_path, monkeypatch, ["died", "start", "ok"])
    assert rc == 1 and len(calls) == 3                     # episode 0 lost, episode 1 recorded
    assert (tmp_path / "s0-C-0001.scene.json").is_file()

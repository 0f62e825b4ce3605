"""Closed loop, task C, through the main job script (scripts/run_episode.py) and the whole graph
in sim time.

- With the SHIPPED trained models the learned predictor chooses every action and must reach the
  goal (ball in cup); skipped until `make train` has produced them.
- Without them, a forced plan (H then C, predictions kept out of the queue, random model files,
  linear DS baseline) must still reach the goal: pixels -> perception -> controller -> physics
  grasp through the ROS graph, and the run outputs must be written. This checks the loop's
  plumbing, not the learned symbols."""
import json
import subprocess
import sys

import pytest

from ros_fixtures.graph import REPO, ros_env, unique_domain_id
from ros_fixtures.graph_models import write_random_models

pytestmark = [pytest.mark.ros, pytest.mark.slow]

NEEDED = [REPO / "models" / "embedding_manip.pt", REPO / "models" / "C" / "seq2seq_sl20.pt",
          REPO / "models" / "primitives"]


def run_episode(tmp_path, name, *args):
    domain = unique_domain_id(name)
    r = subprocess.run([sys.executable, str(REPO / "scripts" / "run_episode.py"), "--task", "C",
                        "--run-dir", str(tmp_path / "run"), "--domain-id", str(domain), *args],
                       env=ros_env(domain), cwd=REPO, capture_output=True, text=True,
                       timeout=280)
    assert r.returncode == 0, r.stdout[-3000:] + r.stderr[-3000:]
    for f in ("run.mcap", "camera.mp4", "timeline.png", "summary.json"):
        assert (tmp_path / "run" / f).is_file(), f
    return json.loads(r.stdout.strip().splitlines()[-1]), r.stdout


def test_forced_plan_reaches_the_goal_through_the_graph(tmp_path):
    m = write_random_models(tmp_path / "models")
    result, out = run_episode(tmp_path, "forced_plan_c", "--seed", "1", "--rtf", "2.0",
                              "--time-limit", "60", "--embedding", str(m["embedding"]),
                              "--predictor", str(m["predictor"]), "--primitives",
                              "linear_baseline", "--force", "HC", "--ignore-predictions")
    assert result["goal_reached"] and result["symbols"] == "HC", out[-3000:]
    assert 3.0 < result["duration_s"] < 60.0
    summary = json.loads((tmp_path / "run" / "summary.json").read_text())
    assert summary["stop_reason"] == "goal reached" and summary["n_frames"] > 20


@pytest.mark.skipif(not all(p.exists() for p in NEEDED),
                    reason="needs trained models: " + ", ".join(
                        str(p.relative_to(REPO)) for p in NEEDED if not p.exists()) +
                    " (make train)")
def test_task_c_episode_reaches_its_goal(tmp_path):
    result, out = run_episode(tmp_path, "closed_loop_c", "--seed", "11", "--rtf", "3.0",
                              "--time-limit", "120")
    assert result["goal_reached"], out[-3000:]
    assert "C" in result["symbols"]

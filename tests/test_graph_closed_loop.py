"""Closed loop, task C, with the SHIPPED trained models: the whole graph in sim time, the learned
predictor choosing every action, must reach the goal (ball in cup). Skipped until `make train`
has produced the models this needs."""
import json
import subprocess
import sys

import pytest

from ros_fixtures.graph import REPO, ros_env, unique_domain_id

pytestmark = [pytest.mark.ros, pytest.mark.slow]

NEEDED = [REPO / "models" / "embedding_manip.pt", REPO / "models" / "C" / "seq2seq_sl20.pt",
          REPO / "models" / "primitives"]


@pytest.mark.skipif(not all(p.exists() for p in NEEDED),
                    reason="needs trained models: " + ", ".join(
                        str(p.relative_to(REPO)) for p in NEEDED if not p.exists()) +
                    " (make train)")
def test_task_c_episode_reaches_its_goal(tmp_path):
    domain = unique_domain_id("closed_loop_c")
    r = subprocess.run([sys.executable, str(REPO / "scripts" / "run_episode.py"), "--task", "C",
                        "--seed", "11", "--rtf", "3.0", "--time-limit", "120",
                        "--run-dir", str(tmp_path / "run"), "--domain-id", str(domain)],
                       env=ros_env(domain), cwd=REPO, capture_output=True, text=True,
                       timeout=280)
    assert r.returncode == 0, r.stdout[-3000:] + r.stderr[-3000:]
    result = json.loads(r.stdout.strip().splitlines()[-1])
    assert result["goal_reached"], r.stdout[-3000:]
    assert "C" in result["symbols"]
    for name in ("run.mcap", "camera.mp4", "timeline.png", "summary.json"):
        assert (tmp_path / "run" / name).is_file(), name

"""The closed-loop evaluation script through the real graph (scripts/eval_closed_loop.py).

One short evaluation, two episodes in parallel (each its own ROS domain): task C from a sampled
scene (suite main) and task C from the shipped perturbation scenario "cup moved while reaching"
(suite perturb, the cup is moved when action C starts). The plan H C is forced and predictions
are kept out of the queue (random model files, linear DS baseline): this checks the plumbing
and the perturbation, not the learned symbols. Checked: every output file; the event fired when
C started and the cup really moved there (simulator ground truth in the recording); a second
invocation runs nothing (resume)."""
import json
import shutil
import subprocess
import sys

import numpy as np
import pytest

from ros_fixtures.graph import REPO, ros_env, unique_domain_id
from ros_fixtures.graph_models import write_random_models
from sil_tools import episode_eval as ee
from sil_tools.report import read_run

pytestmark = [pytest.mark.ros, pytest.mark.slow]
SCENARIO = REPO / "scenarios" / "cup_moved_while_reaching.yaml"


def evaluate(tmp_path, domain, timeout):
    cmd = [sys.executable, str(REPO / "scripts" / "eval_closed_loop.py"), "--suite",
           "main,perturb", "--tasks", "C", "--runs", "1", "--perturb-runs", "1", "--jobs", "2", "--rtf", "3.0",
           "--time-scale", "0.2", "--models", str(tmp_path / "models"), "--scenarios",
           str(tmp_path / "scenarios"), "--out", str(tmp_path / "out"), "--runs-dir",
           str(tmp_path / "runs"), "--domain-base", str(domain),
           "--episode-args=--force HC --ignore-predictions --primitives linear_baseline"]
    r = subprocess.run(cmd, env=ros_env(domain), cwd=REPO, capture_output=True, text=True,
                       timeout=timeout)
    assert r.returncode == 0, r.stdout[-3000:] + r.stderr[-3000:]
    return json.loads(r.stdout.strip().splitlines()[-1]), r.stdout


@pytest.mark.timeout(420)      # two graph start-ups; minutes on a loaded 2-core machine
def test_short_evaluation_writes_every_output_and_fires_the_event(tmp_path):
    write_random_models(tmp_path / "models")
    (tmp_path / "scenarios").mkdir()
    shutil.copy(SCENARIO, tmp_path / "scenarios")
    domain = min(unique_domain_id("eval_closed_loop"), 100)
    head, out = evaluate(tmp_path, domain, 300)
    assert set(head) >= {"success_rate", "perturbed_success_rate", "wall_s"}
    assert head["episodes"] == 2 and head["errors"] == 0, out[-3000:]
    assert set(head["success_rate"]) == {"C"}

    res = tmp_path / "out"
    for f in ("table2.md", "table2.json", "bars_C.png", "perturbations.png"):
        assert (res / f).is_file() and (res / f).stat().st_size > 0, f
    assert len(list((res / "timelines").glob("*.png"))) == 2
    assert len(list((res / "mcap").glob("*.mcap"))) == 2
    recs = [json.loads(p.read_text()) for p in sorted((res / "episodes").rglob("*.json"))]
    assert {(r["suite"], r["task"]) for r in recs} == {("main", "C"), ("perturb", "C")}
    assert all(r["outcome"] in ee.OUTCOMES and r["executed"].startswith("H") for r in recs)
    table = json.loads((res / "table2.json").read_text())
    assert table["main"]["C"]["n"] == 1 and table["main"]["C"]["paper"]["goal_rate"] == 0.9
    assert table["perturb"]["cup_moved_while_reaching"]["runs"] == 1
    assert "| Manipulation C |" in (res / "table2.md").read_text()

    # The event fired when C started, and the cup really stands at the event's target.
    pert = next(r for r in recs if r["suite"] == "perturb")
    run = tmp_path / "runs" / "perturb" / "cup_moved_while_reaching" / "C" / "000"
    scene = json.loads((run / "scenario.json").read_text())
    log = read_run(run / "run.mcap", images=False)
    c_start = next(a.start for a in ee.trace_from_controller(log.controller) if a.symbol == "C")
    fired = log.goal[-1][1]["events"]
    assert len(fired) == 1 and fired[0]["on_action"] == "C" and fired[0]["move"] == "cup"
    assert abs(fired[0]["t"] - c_start) < 0.3, (fired, c_start)
    assert pert["events"] and abs(pert["events"][0]["t"] - fired[0]["t"]) < 1e-6
    before = [s["objects"]["cup"] for t, s in log.goal if t < fired[0]["t"]]
    after = next(s["objects"]["cup"] for t, s in log.goal if s["sim_time"] > fired[0]["t"])
    target = scene["events"][0]["to"]
    start = scene["objects"]["cup"]
    assert np.allclose(before[-1][:2], [start["x"], start["y"]], atol=0.01)
    assert np.allclose(after[:2], [target["x"], target["y"]], atol=0.01)
    assert np.hypot(target["x"] - start["x"], target["y"] - start["y"]) >= 0.06

    # Resumable: finished episodes are not run again.
    head2, out2 = evaluate(tmp_path, domain, 90)
    assert "0 to run (2 done before)" in out2 and head2["episodes"] == 2

"""The main job's failures reach its user: a run dir that already holds a run is refused, and a
corrupt model file ends the episode at once with the failing node's own error line (not a
startup timeout, with the cause left in launch.log)."""
import subprocess
import sys
import time

import pytest

from ros_fixtures.graph import REPO, ros_env, unique_domain_id
from ros_fixtures.graph_models import write_random_models

RUN_EPISODE = [sys.executable, str(REPO / "scripts" / "run_episode.py"), "--task", "C"]


def test_a_run_dir_holding_a_run_is_refused_and_overwrite_replaces_it(tmp_path):
    run = tmp_path / "run"
    run.mkdir()
    (run / "launch.log").write_text("an earlier run\n")
    (run / "scenario.json").write_text("{}\n")
    r = subprocess.run(RUN_EPISODE + ["--run-dir", str(run), "--primitives", "linear_baseline"],
                       capture_output=True, text=True, timeout=60, cwd=REPO)
    assert r.returncode == 2
    assert f"run dir {run} already holds a run (launch.log)" in r.stderr, r.stderr
    assert (run / "launch.log").read_text() == "an earlier run\n"

    sys.path.insert(0, str(REPO / "scripts"))
    try:
        import run_episode
    finally:
        sys.path.pop(0)
    (run / "logs").mkdir()
    (run / "logs" / "sim_bridge.log").write_text("old\n")
    run_episode.clear_run(run)    # what --overwrite does before the graph starts
    assert sorted(p.name for p in run.iterdir()) == ["scenario.json"]   # not its own: kept


@pytest.mark.ros
@pytest.mark.slow
def test_a_corrupt_predictor_file_fails_fast_naming_the_cause(tmp_path):
    models = write_random_models(tmp_path / "models")
    bad = tmp_path / "models" / "C" / "seq2seq_sl20.pt"
    bad.parent.mkdir(parents=True, exist_ok=True)
    bad.write_bytes(b"\x80\x02 not a checkpoint " * 50)
    domain = unique_domain_id("corrupt_predictor")
    t0 = time.monotonic()
    r = subprocess.run(RUN_EPISODE + [
        "--run-dir", str(tmp_path / "run"), "--domain-id", str(domain), "--rtf", "2.0",
        "--embedding", str(models["embedding"]), "--predictor", str(bad),
        "--primitives", "linear_baseline", "--startup-timeout", "150"],
        env=ros_env(domain), cwd=REPO, capture_output=True, text=True, timeout=200)
    wall = time.monotonic() - t0
    out = r.stdout + r.stderr
    assert r.returncode != 0, out[-3000:]
    assert "no /clock" not in out and wall < 120, out[-3000:]
    assert "the graph did not start" in r.stderr, out[-3000:]
    assert "symbol_predictor failed (exit code 2): cannot load the model" in r.stderr, out[-3000:]
    assert str(bad) in r.stderr
    log = (tmp_path / "run" / "launch.log").read_text()
    assert log.count("started symbol_predictor") == 1 and "not respawned" in log

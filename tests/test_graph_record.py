"""`scripts/record.py` through the real record graph (launch/record.yaml: sim bridge, perception,
teleop node, scripted operator, recorder): one short C episode leaves a complete MCAP with the
topics training needs and no simulator truth, the scene sidecar and the operator's labels."""
import json
import subprocess
import sys

import pytest
from mcap.reader import make_reader

from ros_fixtures.graph import REPO, ros_env, unique_domain_id
from sim_bridge.operator import load_operator_record

pytestmark = [pytest.mark.ros, pytest.mark.slow]

NEEDED = {"/camera/color/image_raw", "/camera/depth/image_raw", "/camera/color/camera_info",
          "/joint_states", "/arm_controller/joint_trajectory", "/gripper_controller/command",
          "/teleop/twist", "/teleop/gripper", "/perception/object_poses", "/clock"}


def test_record_one_c_episode(tmp_path):
    domain = unique_domain_id("graph_record")
    r = subprocess.run([sys.executable, str(REPO / "scripts" / "record.py"), "--tasks", "C",
                        "--episodes", "1", "--seed", "7", "--out", str(tmp_path), "--no-score",
                        "--max-attempts", "1", "--domain-id", str(domain)],
                       env=ros_env(domain), cwd=REPO, capture_output=True, text=True,
                       timeout=300)
    summary = json.loads(r.stdout.strip().splitlines()[-1])
    assert r.returncode == 0, r.stdout[-2000:] + r.stderr[-2000:]
    name = "s7-C-0000"
    assert summary["episodes"] == 1 and summary["label_frame_agreement"] is None
    files = sorted(p.name for p in tmp_path.iterdir() if not p.name.startswith("."))
    assert files == [f"{name}.mcap", f"{name}.operator.json", f"{name}.scene.json"]
    with open(tmp_path / f"{name}.mcap", "rb") as f:
        reader = make_reader(f)
        stats = reader.get_summary().statistics
        channels = reader.get_summary().channels
        counts = {channels[cid].topic: n for cid, n in stats.channel_message_counts.items()}
    assert NEEDED <= set(counts), f"missing {NEEDED - set(counts)}"
    assert not any(t.startswith("/sim/") for t in counts)            # no simulator truth
    frames = counts["/camera/color/image_raw"]
    assert frames > 80                                               # > 8 s of 10 Hz camera
    op = load_operator_record(tmp_path / f"{name}.operator.json")
    assert op["done"] and op["error"] is None
    assert len(op["symbols"]) >= frames - 5
    assert op["symbols"].startswith("_") and "H" in op["symbols"] and "C" in op["symbols"]
    scene = json.loads((tmp_path / f"{name}.scene.json").read_text())
    assert scene["task"] == "C" and scene["plan"] == ["C"] and scene["goal_reached"]
    # A rerun finds the episode finished and records nothing.
    r2 = subprocess.run([sys.executable, str(REPO / "scripts" / "record.py"), "--tasks", "C",
                         "--episodes", "1", "--seed", "7", "--out", str(tmp_path), "--no-score",
                         "--domain-id", str(domain)], env=ros_env(domain), cwd=REPO,
                        capture_output=True, text=True, timeout=60)
    assert r2.returncode == 0 and json.loads(r2.stdout.strip().splitlines()[-1])["episodes"] == 1
    assert "attempt" not in r2.stdout + r2.stderr                   # no episode was run

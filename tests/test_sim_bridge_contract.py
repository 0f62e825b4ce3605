"""The sim bridge, the reference arm + camera driver, behaves as docs/interfaces.md says: one
bridge process alone (no graph), probed by a test node that reads what it publishes and sends
the commands whose handling the contract defines. The rules themselves are unit-tested in
test_arm_driver.py; this checks the node applies them to real messages."""
import json
import os
import signal
import subprocess
import sys

import pytest

from ros_fixtures.graph import FIXTURES, REPO, ros_env, unique_domain_id
from sil_common import contract

pytestmark = [pytest.mark.ros, pytest.mark.slow]


def test_sim_bridge_messages_and_command_handling(tmp_path):
    env = ros_env(unique_domain_id("sim_bridge_contract"))
    bridge = subprocess.Popen(
        [sys.executable, "-m", "sim_bridge.sim_bridge_node", "--ros-args", "-p", "task:=C",
         "-p", "seed:=0", "-p", "rtf:=1.0"], env=env, cwd=REPO, stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT, text=True, start_new_session=True)
    try:
        probe = subprocess.run([sys.executable, str(FIXTURES / "driver_probe.py"),
                                str(tmp_path / "seen.json")], env=env, cwd=REPO,
                               capture_output=True, text=True, timeout=150)
    finally:
        if bridge.poll() is None:
            bridge.send_signal(signal.SIGINT)
        try:
            log, _ = bridge.communicate(timeout=20)
        except subprocess.TimeoutExpired:
            os.killpg(bridge.pid, signal.SIGKILL)
            log, _ = bridge.communicate()
    assert probe.returncode == 0, probe.stdout + probe.stderr + log
    seen = json.loads((tmp_path / "seen.json").read_text())

    info = seen["camera_info"]
    assert info["frame_ids"] == [contract.CAMERA_FRAME]          # the frame's three messages
    assert info["distortion_model"] == "plumb_bob" and info["d"] == [0.0] * 5
    assert (info["width"], info["height"]) == (128, 128) and info["binning"] == [0, 0]
    k = info["k"]
    assert k[0] > 0 and k[0] == k[4] and k[8] == 1.0 and k[1] == k[3] == k[6] == k[7] == 0.0
    assert info["p"] == k[0:3] + [0.0] + k[3:6] + [0.0] + k[6:9] + [0.0]
    assert info["r"] == [1.0, 0, 0, 0, 1.0, 0, 0, 0, 1.0]
    depth = seen["depth"]
    assert depth["encoding"] == "32FC1" and depth["zeros"] > 100       # no return = 0
    assert 0.3 < depth["min_nonzero"] and depth["max"] < 2.5
    js = seen["joint_states"]
    assert js["frame_id"] == "" and js["names"] == list(contract.ARM_JOINTS +
                                                        contract.FINGER_JOINTS)

    assert seen["huge_moved"] < 1e-3, seen
    assert seen["with_fingers_moved"] < 1e-3, seen
    assert seen["width_after_minus"] < 0.003                       # -0.5 m clamped: closed
    assert seen["width_after_nan"] == pytest.approx(seen["width_after_minus"], abs=5e-4)
    assert seen["width_after_big"] > contract.GRIPPER_MAX_WIDTH - 0.003   # 1.0 m: open
    assert "Traceback" not in log, log
    assert "dropped arm command (holding the last target): targets outside the joint range" in log
    assert "finger joints are commanded on /gripper_controller/command" in log
    assert "dropped gripper command nan is not a finite width" in log
    assert "gripper command -0.5 m outside 0..0.08 m: executed as 0.0 m" in log
    assert "gripper command 1.0 m outside 0..0.08 m: executed as 0.08 m" in log

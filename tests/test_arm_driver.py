"""The reference driver's command rules (sim_bridge.driver), as docs/interfaces.md states them:
joint targets checked against the arm model's joint range, joint speed capped at the Panda's
velocity limits, gripper widths clamped or dropped, depth without a return marked 0, the scene a
driver builds for a task and seed, and sim_bridge importable for a driver that reuses the World."""
import os
import subprocess
import sys
import xml.etree.ElementTree as ET

import numpy as np
import pybullet_data
import pytest
import yaml

from sil_common import contract
from sim_bridge.driver import (ArmDriver, ArmDriverConfig, JointLimits, arm_target, gripper_width,
                               mark_no_return, scene_for)
from sim_bridge.scenario import sample_scenario
from sim_bridge.world import World

ARM = list(contract.ARM_JOINTS)
# The Panda's joint ranges as pybullet_data's panda.urdf states them (rad).
LOWER = (-2.9671, -1.8326, -2.9671, -3.1416, -2.9671, -0.0873, -2.9671)
UPPER = (2.9671, 1.8326, 2.9671, 0.0, 2.9671, 3.8223, 2.9671)
LIMITS = JointLimits(LOWER, UPPER, (2.175,) * 4 + (2.61,) * 3)
CAP = np.array([2.175] * 4 + [2.61] * 3)      # Franka Emika Panda datasheet, rad/s


@pytest.fixture(scope="module")
def world():
    w = World()
    yield w
    w.close()


@pytest.fixture()
def driver(world):
    world.reset(scene_for("C", 0))
    return ArmDriver(world)


def run(world, seconds: float) -> np.ndarray:
    """Step the world; the peak |joint velocity| of each arm joint meanwhile."""
    peak = np.zeros(7)
    for _ in range(int(round(seconds * world.config.physics_hz))):
        world.step(1)
        peak = np.maximum(peak, np.abs(world.joint_velocities()[:7]))
    return peak


def test_limits_are_the_loaded_urdfs_and_the_cap_the_datasheets(world):
    urdf = ET.parse(pybullet_data.getDataPath() + "/franka_panda/panda.urdf").getroot()
    joints = {j.get("name"): j.find("limit") for j in urdf.iter("joint")}
    lim = world.arm_joint_limits()
    for i, name in enumerate(ARM):
        assert lim.lower[i] == pytest.approx(float(joints[name].get("lower")))
        assert lim.upper[i] == pytest.approx(float(joints[name].get("upper")))
        assert lim.velocity[i] == pytest.approx(float(joints[name].get("velocity")))
    assert lim.lower == pytest.approx(LOWER) and lim.upper == pytest.approx(UPPER)
    assert ArmDriverConfig().max_joint_velocity == pytest.approx(tuple(CAP))
    with pytest.raises(ValueError, match="max_joint_velocity"):
        ArmDriverConfig(max_joint_velocity=(2.0,) * 6)
    with pytest.raises(ValueError, match="limit_tolerance"):
        ArmDriverConfig(limit_tolerance=-0.01)
    with pytest.raises(ValueError, match="below its upper"):
        JointLimits(UPPER, LOWER, LIMITS.velocity)


def test_arm_target_reorders_clamps_within_tolerance_and_refuses_the_rest():
    q = np.array([0.1, -0.2, 0.3, -1.0, 0.5, 1.0, -0.7])
    assert arm_target(ARM[::-1], q[::-1], LIMITS, 0.005) == pytest.approx(q)
    # A hair beyond a limit (a joint resting on it reads so) is taken, clamped onto the limit.
    edge = q.copy()
    edge[3], edge[5] = 0.004, -0.0913
    out = arm_target(ARM, edge, LIMITS, 0.005)
    assert out[3] == 0.0 and out[5] == pytest.approx(-0.0873) and out[0] == pytest.approx(0.1)
    cases = {
        "panda_joint4 0.006": (ARM, np.r_[q[:3], 0.006, q[4:]]),
        "panda_joint1 1e\\+308.*panda_joint7 1e\\+308": (ARM, [1e308] * 7),
        "panda_joint2 -2": (ARM, np.r_[q[0], -2.0, q[2:]]),
        "finger joints are commanded on /gripper_controller/command":
            (ARM + list(contract.FINGER_JOINTS), np.r_[q, 0.04, 0.04]),
        "missing \\['panda_joint7'\\]": (ARM[:6], q[:6]),
        "repeated \\['panda_joint1'\\]": (ARM + ["panda_joint1"], np.r_[q, 0.1]),
        "not 7 finite": (ARM, np.r_[q[:6], np.nan]),
        "not 7 finite values": (ARM, q[:6]),
    }
    for why, (names, pos) in cases.items():
        with pytest.raises(ValueError, match=why):
            arm_target(names, pos, LIMITS, 0.005)


def test_gripper_nan_is_dropped_and_out_of_range_clamped():
    assert gripper_width(0.03) == (0.03, None)
    assert gripper_width(0.0) == (0.0, None)
    for bad in (float("nan"), float("inf"), -float("inf")):
        with pytest.raises(ValueError, match="not a finite width"):
            gripper_width(bad)
    for value, width in ((0.5, 0.08), (1e308, 0.08), (-0.01, 0.0)):
        w, warning = gripper_width(value)
        assert w == width and f"executed as {width}" in warning


def test_huge_trajectory_moves_no_joint(world, driver):
    q0 = world.joint_positions()[:7]
    with pytest.raises(ValueError, match="outside the joint range"):
        driver.command_arm(ARM, [1e308] * 7)
    run(world, 0.5)
    assert np.abs(world.joint_positions()[:7] - q0).max() < 1e-4
    # One joint out of range refuses the whole point: the others do not move either.
    with pytest.raises(ValueError, match="panda_joint4"):
        driver.command_arm(ARM, np.r_[q0[:3] + 0.3, 0.5, q0[4:]])
    run(world, 0.3)
    assert np.abs(world.joint_positions()[:7] - q0).max() < 1e-4


def test_joint_speed_is_capped_and_the_target_still_reached(world, driver):
    q0 = world.joint_positions()[:7]
    target = np.array([-1.5, -0.5, 1.5, -1.2, 1.5, 3.0, -1.5])   # every joint > 0.5 rad away
    driver.command_arm(ARM, target)
    peak = run(world, 0.25)
    moved = np.abs(world.joint_positions()[:7] - q0)
    assert np.all(peak <= CAP * 1.05), peak / CAP
    # The cap, not the motors, sets the pace (uncapped, the servos reach 20-70 rad/s).
    assert np.all(moved <= CAP * 0.25 * 1.05) and np.all(moved >= CAP * 0.25 * 0.8), \
        moved / (CAP * 0.25)
    run(world, 2.0)
    assert world.joint_positions()[:7] == pytest.approx(target, abs=0.002)


def test_a_new_point_replaces_the_target_and_moves_from_the_measured_position(world, driver):
    q0 = world.joint_positions()[:7]
    driver.command_arm(ARM, np.r_[-1.5, q0[1:]])        # 2.5 rad away: still moving at 0.2 s
    run(world, 0.2)
    q = world.joint_positions()[:7]
    assert 0.3 < q0[0] - q[0] < 0.5
    # The controller's next point is a small step from the measured joints, back the other way.
    step = q.copy()
    step[0] += 0.05
    driver.command_arm(ARM, step)
    run(world, 0.25)
    assert world.joint_positions()[0] == pytest.approx(step[0], abs=0.002)


def test_gripper_commands_in_the_world(world, driver):
    assert "executed as 0.0" in driver.command_gripper(-0.5)
    run(world, 1.0)
    closed = world.gripper_width()
    assert closed < 0.002
    with pytest.raises(ValueError):
        driver.command_gripper(float("nan"))
    run(world, 0.5)
    assert world.gripper_width() == pytest.approx(closed, abs=1e-4)    # last command stands
    assert "executed as 0.08" in driver.command_gripper(1.0)
    run(world, 1.0)
    assert world.gripper_width() == pytest.approx(contract.GRIPPER_MAX_WIDTH, abs=0.002)


def test_depth_without_a_return_is_zero(world):
    world.reset(scene_for("C", 0))
    f = world.render()
    far = world.config.camera.far
    d = mark_no_return(f.depth, far)
    background = f.depth >= far - 1e-3
    assert d.dtype == np.float32 and background.sum() > 100        # the view has background
    assert np.all(d[background] == 0.0)
    assert np.array_equal(d[~background], f.depth[~background])
    assert d.max() < 2.5                                           # everything else is the scene
    assert mark_no_return(np.array([0.6, 2.9, 2.9999, 3.0]), 3.0) == pytest.approx([0.6, 2.9, 0, 0])


def test_scene_for_is_the_bridges_choice(tmp_path):
    assert scene_for("C", 5) == sample_scenario("C", np.random.default_rng(5))
    assert scene_for("C", 5) != scene_for("C", 6)
    path = tmp_path / "abc.yaml"
    path.write_text(yaml.safe_dump(scene_for("ABC", 2).to_dict()))
    assert scene_for("ABC", 99, str(path)) == scene_for("ABC", 2)
    with pytest.raises(ValueError, match="is for task ABC, the bridge runs task C"):
        scene_for("C", 0, str(path))


def test_sim_bridge_imports_from_the_venv_outside_the_repo(tmp_path):
    env = {k: v for k, v in os.environ.items() if k != "PYTHONPATH"}
    r = subprocess.run([sys.executable, "-c", "import sim_bridge, sim_bridge.world, "
                        "sim_bridge.driver, sim_bridge.scenario; print(sim_bridge.__file__)"],
                       cwd=tmp_path, env=env, capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    assert "ros_ws/src/sim_bridge/sim_bridge/__init__.py" in r.stdout.replace(os.sep, "/")

"""The PyBullet world: loading, camera geometry, physical grasping, the door (sim_bridge)."""
import numpy as np
import pybullet as p
import pytest

from sil_common import contract
from sim_bridge import assets, goals
from sim_bridge.camera import CameraConfig, backproject, project
from sim_bridge.demonstrator import READY_Q, Demonstrator, Recorder
from sim_bridge.scenario import from_dict
from sim_bridge.world import World, WorldConfig


@pytest.fixture(scope="module")
def world():
    w = World()
    yield w
    w.close()


@pytest.fixture(scope="module")
def demo(world):
    return Demonstrator(world)


def scene(task="ABCDEF", door="open", cup=("front", 0.40, -0.20), ball=("front", 0.42, 0.05)):
    return from_dict({"task": task, "door": door, "objects": {
        "cup": dict(zip(("region", "x", "y"), cup), yaw=0.0),
        "ball": dict(zip(("region", "x", "y"), ball), yaw=0.0)}})


def test_world_loads_with_the_contract_joints(world):
    world.reset(scene())
    assert world.joint_positions().shape == (9,) and world.joint_velocities().shape == (9,)
    np.testing.assert_allclose(world.joint_positions()[:7], assets.HOME_Q, atol=0.02)
    assert world.sim_time == 0.0
    world.step(24)
    assert world.sim_time == pytest.approx(24 / contract.PHYSICS_HZ)
    pos, _ = world.object_pose("cup")
    np.testing.assert_allclose(pos[:2], (0.40, -0.20), atol=0.005)   # resting, not drifting
    assert world.grasped_object() is None and world.door_position() > assets.DOOR_TRAVEL - 0.01


def test_render_is_aligned_rgbd_with_intrinsics(world):
    world.reset(scene())
    f = world.render()
    assert f.rgb.shape == (128, 128, 3) and f.rgb.dtype == np.uint8
    assert f.depth.shape == (128, 128) and f.depth.dtype == np.float32
    assert 0.2 < float(f.depth.min()) and float(f.depth.max()) <= world.config.camera.far + 1e-3
    assert f.K[0, 0] == f.K[1, 1] and f.K[0, 2] == 63.5
    R = f.T_base_camera[:3, :3]
    np.testing.assert_allclose(R.T @ R, np.eye(3), atol=1e-9)
    assert R[2, 1] < 0          # optical y (down in the image) points down in the world


def test_backprojection_reproduces_a_known_object(world):
    world.reset(scene())
    f = world.render()
    ball, _ = world.object_pose("ball")
    u, v, z = project(ball, f.K, f.T_base_camera)
    ui, vi = int(round(u)), int(round(v))
    hit = backproject(ui, vi, f.depth[vi, ui], f.K, f.T_base_camera)
    # The ray through the ball's centre hits its near surface: one radius from the centre.
    assert abs(np.linalg.norm(hit - ball) - assets.BALL_RADIUS) < 0.006
    assert f.depth[vi, ui] == pytest.approx(z - assets.BALL_RADIUS, abs=0.006)
    # The table top back-projects onto z = 0 anywhere in the lower image.
    pts = backproject(np.array([64.0, 110.0]), np.array([124.0, 120.0]),
                      f.depth[[124, 120], [64, 110]], f.K, f.T_base_camera)
    np.testing.assert_allclose(pts[:, 2], 0.0, atol=0.004)
    with pytest.raises(ValueError, match="depth must be finite"):
        backproject(1, 1, 0.0, f.K, f.T_base_camera)


def test_closing_on_nothing_or_beside_an_object_grasps_nothing(world, demo):
    world.reset(scene())
    demo.rng = np.random.default_rng(0)
    demo.rec = Recorder(world, False, None)
    demo.q_cmd = np.array(assets.HOME_Q)
    g, R = demo.grasp_pose("ball")
    demo.route(g + (0, 0.07, 0.0), R)          # ball beside one finger only
    world.set_gripper(0.0)
    demo.wait(0.8)
    assert world.grasped_object() is None
    assert world.gripper_width() < 0.005       # the fingers closed fully: nothing between them


def test_ball_dropped_into_the_cup_stays_in_while_the_cup_is_carried(world, demo):
    sc = scene("C")
    out = demo.run(sc, ["C"], seed=1)
    assert out["success"], out["error"]
    assert goals.ball_in_cup(world)
    demo.rec.labels.clear()
    demo.action = "A"
    g, R = demo.approach("cup")
    demo.pick("cup", g, R)
    assert world.grasped_object() == "cup"
    demo.carry_to("cup", g, R, g + (0.0, 0.12, 0.1), z_in=0.2)
    cup, _ = world.object_pose("cup")
    assert cup[2] > 0.1 and goals.ball_in_cup(world)       # lifted and carried, ball inside
    demo.release()
    assert world.grasped_object() is None


def test_door_slides_by_its_handle_and_hides_the_interior(world, demo):
    sc = scene(door="closed", cup=("inside", 0.68, -0.10))
    world.reset(sc)
    f_closed = world.render()
    cup, _ = world.object_pose("cup")
    u, v, z = project(cup + (0, 0, 0.06), f_closed.K, f_closed.T_base_camera)
    ui, vi = int(round(u)), int(round(v))
    assert f_closed.depth[vi, ui] < z - 0.08            # the door is in front of the cup
    demo.run(sc, [], seed=0)                             # sets up recorder and pose
    demo.action = "E"
    demo.joint_move(READY_Q, 1.0)
    demo.act_door(True)
    assert world.door_position() > assets.DOOR_TRAVEL - 0.03
    assert world.grasped_object() is None
    left = world.door_position()
    demo.wait(1.0)
    assert world.door_position() == pytest.approx(left, abs=0.003)   # stays where left
    f_open = world.render()
    assert abs(f_open.depth[vi, ui] - z) < assets.CUP_OUTER    # now the (hollow) cup is seen
    orange = lambda rgb: rgb[0] > 150 and rgb[2] < 60                      # noqa: E731
    assert orange(f_open.rgb[vi, ui]) and not orange(f_closed.rgb[vi, ui])


def test_world_config_and_api_reject_bad_input(world):
    with pytest.raises(ValueError, match="camera_hz"):
        WorldConfig(camera_hz=7.0)
    with pytest.raises(ValueError, match="CameraConfig.width"):
        CameraConfig(width=3)
    with pytest.raises(ValueError, match="7 finite"):
        world.set_arm_joint_targets([0.0] * 6)
    with pytest.raises(ValueError, match="gripper width"):
        world.set_gripper(0.2)
    with pytest.raises(ValueError, match="unknown object 'mug'"):
        world.object_pose("mug")

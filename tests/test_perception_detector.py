"""The detector on frames rendered by the real PyBullet world: accuracy against ground truth,
not-visible behind the closed door and under occlusion, garbage images, bad inputs, and that
the detector never touches the simulator."""
import math
import subprocess
import sys

import numpy as np
import pytest

from perception.calibration import default_calibration
from perception.detector import (ALL_OBJECTS, REASONS, Detector, ObjectEstimate,
                                 PerceptionConfig)

SCENES = {
    "front": {"task": "C", "door": "open", "objects": {
        "cup": {"region": "front", "x": 0.42, "y": -0.20, "yaw": 0.25},
        "ball": {"region": "front", "x": 0.40, "y": 0.05}}},
    "inside_open": {"task": "ABC", "door": "open", "objects": {
        "cup": {"region": "inside", "x": 0.68, "y": -0.15, "yaw": -0.2},
        "ball": {"region": "inside", "x": 0.69, "y": 0.02}}},
    "ball_shut_in": {"task": "ABCDEF", "door": "closed", "objects": {
        "cup": {"region": "front", "x": 0.40, "y": -0.15},
        "ball": {"region": "inside", "x": 0.68, "y": -0.05}}},
    "blocks": {"task": "BLOCKS", "door": "open", "objects": {
        "block_blue": {"region": "table", "x": 0.40, "y": -0.20, "yaw": 0.3},
        "block_red": {"region": "table", "x": 0.55, "y": -0.18, "yaw": -0.4},
        "block_yellow": {"region": "table", "x": 0.42, "y": 0.02, "yaw": 0.6},
        "block_green": {"region": "table", "x": 0.57, "y": 0.05, "yaw": 2.0},
        "block_pink": {"region": "table", "x": 0.45, "y": 0.22, "yaw": -1.2}}},
}


def _yaw(q):
    return 2 * math.atan2(q[2], q[3])


@pytest.fixture(scope="module")
def frames():
    from sim_bridge.scenario import from_dict
    from sim_bridge.world import World

    out = {}
    with World() as w:
        for key, d in SCENES.items():
            w.reset(from_dict(d))
            w.step(24)
            f = w.render()
            out[key] = (f, {n: w.object_pose(n) for n in w.object_names()})
    return out


@pytest.fixture(scope="module")
def det():
    return Detector()


def test_manipulation_objects_within_1cm(frames, det):
    for key in ("front", "inside_open", "ball_shut_in"):
        f, truth = frames[key]
        est = det.detect_frame(f)
        for name in ("cup", "ball", "handle"):
            if key == "ball_shut_in" and name == "ball":
                continue
            e = est[name]
            assert e.visible, (key, name, e)
            assert np.linalg.norm(e.pos - truth[name][0]) < 0.01, (key, name, e.pos, truth[name])
            assert e.stamp == f.stamp and e.pixels >= det.config.min_pixels and e.reason == ""
            assert 0 < e.confidence <= 1
        # Upright cup: its yaw is reported modulo its 90 degree symmetry.
        d = (_yaw(est["cup"].quat) - _yaw(truth["cup"][1]) + math.pi / 4) % (math.pi / 2) \
            - math.pi / 4
        assert abs(d) < math.radians(3)
        # No blocks in a manipulation scene.
        assert not any(est[b].visible for b in ALL_OBJECTS if b.startswith("block_"))


def test_ball_in_closed_cabinet_is_not_visible(frames, det):
    f, _ = frames["ball_shut_in"]
    e = det.detect_frame(f)["ball"]
    assert not e.visible and e.pixels == 0 and e.reason == "few pixels"
    assert np.all(np.isnan(e.pos)) and np.all(np.isnan(e.quat))


def test_blocks_pose_and_yaw(frames, det):
    from perception.geometry import symmetry_period
    f, truth = frames["blocks"]
    est = det.detect_frame(f)
    for name, (pos, quat) in truth.items():
        e = est[name]
        assert e.visible and np.linalg.norm(e.pos - pos) < 0.01, (name, e)
        period = symmetry_period(det.config.block_cells[name])
        d = (_yaw(e.quat) - _yaw(quat) + period / 2) % period - period / 2
        assert abs(d) < math.radians(3), (name, math.degrees(d))
    assert not any(est[n].visible for n in ("cup", "ball", "handle"))


#: Arm posture (found by IK once) that puts the closed hand on the camera's line of sight to
#: the ball of the "front" scene, 7 cm above the ray so the hand body covers it.
HIDING_POSTURE = (0.181, -0.534, -0.662, -2.871, -0.471, 2.378, 0.728)


def test_arm_occlusion_is_reported_not_guessed(det):
    """The hand moves in front of the ball: while the detector calls it visible it is within
    1 cm; once hidden it is not visible (no stale or invented pose)."""
    from sim_bridge.scenario import from_dict
    from sim_bridge.world import World

    from perception.offline.truth import object_masks
    seen = []
    with World() as w:
        w.reset(from_dict(SCENES["front"]))
        w.set_arm_joint_targets(HIDING_POSTURE)
        w.set_gripper(0.0)
        for _ in range(12):
            w.step(20)
            f = w.render()
            e = det.detect_frame(f)["ball"]
            px = int(object_masks(w, f, det.config.calibration)["ball"].sum())
            seen.append((px, e.visible))
            if e.visible:
                assert np.linalg.norm(e.pos - w.object_pose("ball")[0]) < 0.01
            if px == 0:
                assert not e.visible and np.all(np.isnan(e.pos))
    assert seen[0] == (seen[0][0], True) and seen[0][0] > 15, seen     # seen at first
    assert seen[-1] == (0, False), seen                                 # hidden at the end


def test_blank_and_garbage_images_give_all_not_visible(det, frames):
    f, _ = frames["front"]
    rng = np.random.default_rng(0)
    cases = [
        (np.zeros_like(f.rgb), np.zeros_like(f.depth)),                       # no returns
        (np.full_like(f.rgb, 255), np.ones_like(f.depth)),                    # white wall
        (rng.integers(0, 256, f.rgb.shape, dtype=np.uint8),
         rng.uniform(0.2, 3.0, f.depth.shape).astype(np.float32)),            # noise
        (f.rgb, np.zeros_like(f.depth)),                                      # colour, no depth
    ]
    for rgb, depth in cases:
        est = det.detect(rgb, depth, f.K, f.T_base_camera, 3.0)
        assert set(est) == set(ALL_OBJECTS)
        assert not any(e.visible for e in est.values()), {n: e.pixels for n, e in est.items()}
        assert all(e.reason in REASONS for e in est.values())
        assert all(isinstance(e, ObjectEstimate) and e.stamp == 3.0 for e in est.values())


def test_bad_inputs_raise_clear_errors(det, frames):
    f = frames["front"][0]
    nan_depth = f.depth.copy()
    nan_depth[5, 5] = np.nan
    cases = [
        ((f.rgb[..., 0], f.depth, f.K, f.T_base_camera), "rgb must be"),
        ((f.rgb.astype(np.float32), f.depth, f.K, f.T_base_camera), "uint8"),
        ((f.rgb, f.depth[:-1], f.K, f.T_base_camera), "depth must be"),
        ((f.rgb, nan_depth, f.K, f.T_base_camera), "NaN"),
        ((f.rgb, -f.depth, f.K, f.T_base_camera), "negative"),
        ((f.rgb, f.depth, np.zeros((3, 3)), f.T_base_camera), "singular"),
        ((f.rgb, f.depth, np.eye(3)[:2], f.T_base_camera), "3x3"),
        ((f.rgb, f.depth, f.K, np.eye(3)), "4x4"),
        ((f.rgb, f.depth, f.K, 2 * np.eye(4)), "rigid"),
    ]
    for args, msg in cases:
        with pytest.raises(ValueError, match=msg):
            det.detect(*args)
    # The bad call changed nothing: the next good frame is detected as before.
    assert det.detect_frame(f)["cup"].visible


def test_config_validation():
    bad = [dict(objects=("cup", "spoon")), dict(objects=()), dict(ball_radius=0.0),
           dict(ball_radius=float("nan")), dict(min_pixels=2), dict(close_kernel=-1),
           dict(cup_wall=0.05), dict(handle_size=(0.1, 0.02)),
           dict(min_area_cm2={"ball": 1.0}), dict(calibration="calibration.json")]
    for kw in bad:
        key = next(iter(kw))
        with pytest.raises(ValueError, match=key):
            PerceptionConfig(**kw)
    assert PerceptionConfig(objects=("ball",)).objects == ("ball",)


def test_detector_never_imports_the_simulator():
    code = ("import sys, perception.detector, perception.smoothing, perception.calibration;"
            "bad=[m for m in sys.modules if m.split('.')[0] in ('pybullet','sim_bridge','rclpy')];"
            "print(bad); sys.exit(1 if bad else 0)")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert r.returncode == 0, r.stdout + r.stderr


def test_calibration_file_errors(tmp_path):
    from perception.calibration import load_calibration
    with pytest.raises(ValueError, match="does not exist"):
        load_calibration(tmp_path / "none.json")
    p = tmp_path / "bad.json"
    p.write_text("{not json")
    with pytest.raises(ValueError, match="not valid JSON"):
        load_calibration(p)
    p.write_text('{"version": 99}')
    with pytest.raises(ValueError, match="version"):
        load_calibration(p)
    p.write_text('{"version": 1, "colours": {"cup": {"hue": 13}}}')
    with pytest.raises(ValueError, match="malformed"):
        load_calibration(p)
    # Round trip of the shipped file.
    cal = default_calibration()
    cal.save(tmp_path / "copy.json")
    assert load_calibration(tmp_path / "copy.json") == cal


def _blocks(**where):
    return {"task": "BLOCKS", "door": "open", "objects": {
        n: {"region": "table", "x": x, "y": y, "yaw": yaw} for n, (x, y, yaw) in where.items()}}


#: Closed-loop BLOCKS arm postures where the hand hid part of a block from the camera: episode
#: 017 at 100 s, the open gripper over the red L's end cell (its three visible cells fitted
#: turned by pi, 2.1 cm off); episode 1000 at 18.3 s, the wrist in front of pink but a sliver
#: (fitted 2.3 cm and 0.68 rad off; P then grasped it there). Both passed the coverage gate.
HIDDEN_PART = {
    "red_end_cell": ((0.4522, 0.4391, 0.0809, -2.1436, -0.0686, 2.591, 1.289), "block_red",
                     _blocks(block_blue=(0.523, 0.0, 0.12), block_red=(0.5255, 0.295, 0.08),
                             block_yellow=(0.37, -0.28, -0.38), block_green=(0.39, -0.1, 0.2),
                             block_pink=(0.497, 0.139, -0.11))),
    "pink_sliver": ((-0.0395, -0.0618, -0.3138, -2.7985, -0.0344, 2.7574, 1.9384), "block_pink",
                    _blocks(block_blue=(0.50, 0.0, -0.16), block_red=(0.508, -0.185, -0.131),
                            block_yellow=(0.37, -0.15, 0.08), block_green=(0.417, 0.075, 0.092),
                            block_pink=(0.612, 0.285, -0.208))),
}


@pytest.mark.parametrize("case", sorted(HIDDEN_PART))
def test_block_partly_hidden_by_the_hand_is_not_fitted_elsewhere(det, case):
    """The block must be reported within 1 cm or not at all (then "top face hidden")."""
    from sim_bridge.scenario import from_dict
    from sim_bridge.world import World
    posture, name, scene = HIDDEN_PART[case]
    reasons = []
    with World() as w:
        w.reset(from_dict(scene))
        w.set_arm_joint_targets(posture)
        w.set_gripper(0.08)
        for _ in range(7):
            w.step(20)
            e = det.detect_frame(w.render())[name]
            reasons.append(e.reason)
            if e.visible:
                assert np.linalg.norm(e.pos - w.object_pose(name)[0]) < 0.01, e
    assert reasons[0] == "" and reasons[-1] == "top face hidden", reasons   # seen, then hidden

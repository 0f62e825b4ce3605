"""Ground truth about what the camera sees, from the simulator: for calibration, the benchmark and
the tests ONLY. The detector never imports this module (a test checks that).

Segmentation masks give per-body pixels; the door handle shares its link with the door panel, so
its pixels are the door-link pixels whose back-projected point lies inside the handle's box.
"""
from __future__ import annotations

import numpy as np
import pybullet as p

from sim_bridge import assets
from sim_bridge.camera import CameraFrame

from ..geometry import backproject, block_boxes, cup_boxes


def _seg_image(world) -> np.ndarray:
    c = world.camera.cfg
    view = p.computeViewMatrix(c.eye, c.target, (0, 0, 1))
    proj = p.computeProjectionMatrixFOV(c.fov_deg, c.width / c.height, c.near, c.far)
    _, _, _, _, seg = p.getCameraImage(
        c.width, c.height, view, proj, renderer=p.ER_TINY_RENDERER, shadow=0,
        flags=p.ER_SEGMENTATION_MASK_OBJECT_AND_LINKINDEX, physicsClientId=world.cid)
    return np.asarray(seg, np.int64).reshape(c.height, c.width)


def object_masks(world, frame: CameraFrame, calibration=None) -> dict[str, np.ndarray]:
    """{object name: (H, W) bool mask of its truly visible pixels} for the world's objects.

    ``calibration`` (a perception Calibration) removes the renderer's depth and principal-point
    bias, a few mm, as large as the handle test's tolerance."""
    seg = _seg_image(world)
    body, link = seg & ((1 << 24) - 1), (seg >> 24) - 1
    out = {name: (body == b) & (seg >= 0) for name, b in world.bodies.items()}
    if world.cabinet is not None:
        door = (body == world.cabinet) & (link == 0) & (seg >= 0)
        v, u = np.nonzero(door)
        mask = np.zeros_like(door)
        if len(u):
            d, K = frame.depth[v, u].astype(float), frame.K
            if calibration is not None:
                d = 1.0 / (1.0 / d + calibration.depth_inv_offset)
                K = calibration.corrected_K(K)
            pts = backproject(u, v, d, K, frame.T_base_camera)
            pos, quat = world.object_pose("handle")
            R = np.array(p.getMatrixFromQuaternion(quat)).reshape(3, 3)
            loc = (pts - pos) @ R
            half = np.array([0.5 * (assets.HANDLE_X[1] - assets.HANDLE_X[0]),
                             *(0.5 * np.array(assets.HANDLE_SIZE_YZ))])
            # 1.5 mm of slack, except on the end face: it is flush with the panel, whose own
            # pixels there are not handle pixels.
            inside = (np.all(np.abs(loc[:, 1:]) <= half[1:] + 0.0015, axis=1)
                      & (loc[:, 0] >= -half[0] - 0.0015) & (loc[:, 0] <= half[0] - 0.001))
            mask[v[inside], u[inside]] = True
        out["handle"] = mask
    return out


def object_boxes(world, name: str) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The exact box-made shape of a cup or block from the world's own geometry constants:
    (centres (B, 3), half extents (B, 3) in its body frame, 4x4 true pose). Boxes render
    without tessellation error, unlike the ball, so they make sharp calibration targets."""
    pos, quat = world.object_pose(name)
    T = np.eye(4)
    T[:3, :3] = np.array(p.getMatrixFromQuaternion(quat)).reshape(3, 3)
    T[:3, 3] = pos
    if name == "cup":
        centres, halves = cup_boxes(assets.CUP_OUTER, assets.CUP_WALL, assets.CUP_HEIGHT)
    elif name.startswith("block_"):
        centres, halves = block_boxes(assets.BLOCK_SHAPES[name[len("block_"):]].cells,
                                      assets.BLOCK_UNIT, assets.BLOCK_HEIGHT)
    else:
        raise ValueError(f"object_boxes: {name!r} is not made of boxes")
    return centres, halves, T


def table_pixels(world) -> np.ndarray:
    """(H, W) bool: pixels showing the table top (the plane z = 0), for depth calibration."""
    seg = _seg_image(world)
    return ((seg & ((1 << 24) - 1)) == world.table) & (seg >= 0)


#: Arm postures that put the hand over the table or in front of the cabinet, so random
#: perturbations of them occlude objects some of the time.
_POSTURES = np.array([
    (0.0, 0.3, 0.0, -2.0, 0.0, 2.3, 0.785),
    (-0.4, 0.5, 0.0, -1.8, 0.0, 2.3, 0.785),
    (0.3, 0.2, 0.0, -2.2, 0.0, 2.4, 0.785),
    (0.0, -0.2, 0.0, -2.5, 0.0, 2.3, 0.785),
])


def random_arm_posture(world, rng: np.random.Generator, steps: int = 120) -> None:
    """Drive the arm (through physics, so it may push things) to a random working posture."""
    q = _POSTURES[rng.integers(len(_POSTURES))] + rng.normal(0, 0.25, 7) * (1, 1, 1, 1, 1, 1, 0)
    world.set_arm_joint_targets(q)
    world.step(steps)


def sample_scene(task: str, rng: np.random.Generator, tries: int = 20):
    """sim_bridge.scenario.sample_scenario, retried: its rejection sampler may give up on a
    crowded region, which says nothing about perception."""
    from sim_bridge.scenario import sample_scenario
    for _ in range(tries - 1):
        try:
            return sample_scenario(task, rng)
        except ValueError:
            continue
    return sample_scenario(task, rng)

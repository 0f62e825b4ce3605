"""The builders of every body in the simulated world, and how the bodies look (ROS-free).

Where everything is and how big it is comes from ``sil_common.scene_layout``, the one definition
of the layout, which the controller reads without the simulator; its names are also available
here (``assets.CAB_FRONT``) for the world's modules.
"""
from __future__ import annotations

import hashlib
import os
import re
import tempfile
from pathlib import Path

import numpy as np
import pybullet as p

from sil_common.scene_layout import (  # noqa: F401 (the layout, read as assets.* by the world)
    BALL_RADIUS, BLOCK_HEIGHT, BLOCK_SHAPES, BLOCK_UNIT, CAB_BACK, CAB_FRONT, CAB_HEIGHT,
    CAB_INTERIOR, CAB_WALL, CAB_Y, CUP_HEIGHT, CUP_OUTER, CUP_WALL, DOOR_HEIGHT, DOOR_TRAVEL,
    DOOR_WIDTH, DOOR_X, DOOR_Y_CLOSED, FOOTPRINT, HANDLE_DY, HANDLE_GRASP_X, HANDLE_SIZE_YZ,
    HANDLE_X, HANDLE_Z, HOME_Q, REGIONS, REST_Z, TABLE, TABLE_THICKNESS, BlockShape, Box2)

# Physical properties the simulator needs beyond the layout.
DOOR_FRICTION = 25.0         # N of joint friction: the door stays where left
CUP_MASS = 0.12
BALL_MASS = 0.03
BLOCK_MASS = 0.08

COLOURS = {
    "table": (0.62, 0.52, 0.40, 1), "cabinet": (0.55, 0.36, 0.20, 1), "door": (0.78, 0.68, 0.52, 1),
    "handle": (0.12, 0.12, 0.14, 1), "cup": (1.0, 0.45, 0.0, 1), "ball": (0.0, 0.75, 0.9, 1),
    "robot": (0.92, 0.92, 0.95, 1), "robot_dark": (0.3, 0.3, 0.32, 1),
}

# ------------------------------------------------------------------------------------------------
# Builders
# ------------------------------------------------------------------------------------------------


def fast_panda_urdf(cache_dir: str | None = None) -> str:
    """Path to a copy of pybullet_data's Panda whose visual meshes are the collision meshes.

    The stock visual meshes make TinyRenderer ~4x slower; the collision meshes look close enough
    for a 128x128 camera. Written once per pybullet_data version into the cache dir.
    """
    from dsp_primitives.kinematics import default_urdf_path   # the controller's model: one file

    src = Path(default_urdf_path())
    text = src.read_text()
    mesh_dir = src.parent / "meshes"
    text = re.sub(r"package://meshes/visual/", "package://meshes/collision/", text)
    text = text.replace("package://meshes/", f"{mesh_dir.as_posix()}/")
    digest = hashlib.sha1(text.encode()).hexdigest()[:12]
    base = Path(cache_dir or os.environ.get("SIL_CACHE", Path.home() / ".cache" / "sil"))
    out = base / f"panda_fast_{digest}.urdf"
    if not out.exists():
        base.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(dir=base, suffix=".urdf")
        with os.fdopen(fd, "w") as f:
            f.write(text)
        os.replace(tmp, out)            # atomic: parallel workers never read a half file
    return str(out)


def _boxes(cid: int, boxes, rgba):
    """Compound collision + visual shape of boxes given as (half_extents, centre)."""
    he = [list(b[0]) for b in boxes]
    pos = [list(b[1]) for b in boxes]
    col = p.createCollisionShapeArray([p.GEOM_BOX] * len(boxes), halfExtents=he,
                                      collisionFramePositions=pos, physicsClientId=cid)
    vis = p.createVisualShapeArray([p.GEOM_BOX] * len(boxes), halfExtents=he,
                                   visualFramePositions=pos, rgbaColors=[rgba] * len(boxes),
                                   physicsClientId=cid)
    return col, vis


def _box(lo, hi):
    lo, hi = np.asarray(lo, float), np.asarray(hi, float)
    return tuple((hi - lo) / 2), tuple((hi + lo) / 2)


def build_table(cid: int) -> int:
    col, vis = _boxes(cid, [_box((TABLE.x[0], TABLE.y[0], -TABLE_THICKNESS),
                                 (TABLE.x[1], TABLE.y[1], 0.0))], COLOURS["table"])
    return p.createMultiBody(0, col, vis, physicsClientId=cid)


def build_cabinet(cid: int) -> int:
    """Static cabinet (base) with the sliding door + handle as its one prismatic link."""
    w, h = CAB_WALL, CAB_HEIGHT
    walls = [
        _box((CAB_FRONT, CAB_Y[0] - w, 0), (CAB_BACK, CAB_Y[0], h)),            # side -y
        _box((CAB_FRONT, CAB_Y[1], 0), (CAB_BACK, CAB_Y[1] + w, h)),            # side +y
        _box((CAB_BACK - w, CAB_Y[0], 0), (CAB_BACK, CAB_Y[1], h)),             # back
        _box((CAB_FRONT, CAB_Y[0] - w, h), (CAB_BACK, CAB_Y[1] + w, h + 0.02)),  # roof
    ]
    col, vis = _boxes(cid, walls, COLOURS["cabinet"])
    # The door link frame sits at the closed panel's centre; shapes are relative to it.
    panel = _box((DOOR_X[0], -DOOR_WIDTH / 2, 0.006), (DOOR_X[1], DOOR_WIDTH / 2, DOOR_HEIGHT))
    hy, hz = HANDLE_SIZE_YZ
    handle = _box((HANDLE_X[0], HANDLE_DY - hy / 2, HANDLE_Z - hz / 2),
                  (HANDLE_X[1], HANDLE_DY + hy / 2, HANDLE_Z + hz / 2))
    shapes = [panel, handle]
    dcol = p.createCollisionShapeArray([p.GEOM_BOX] * 2, halfExtents=[list(s[0]) for s in shapes],
                                       collisionFramePositions=[list(s[1]) for s in shapes],
                                       physicsClientId=cid)
    dvis = p.createVisualShapeArray([p.GEOM_BOX] * 2, halfExtents=[list(s[0]) for s in shapes],
                                    visualFramePositions=[list(s[1]) for s in shapes],
                                    rgbaColors=[COLOURS["door"], COLOURS["handle"]],
                                    physicsClientId=cid)
    body = p.createMultiBody(
        0, col, vis, basePosition=(0, 0, 0),
        linkMasses=[2.0], linkCollisionShapeIndices=[dcol], linkVisualShapeIndices=[dvis],
        linkPositions=[(0, DOOR_Y_CLOSED, 0)], linkOrientations=[(0, 0, 0, 1)],
        linkInertialFramePositions=[(sum(DOOR_X) / 2, 0, DOOR_HEIGHT / 2)],
        linkInertialFrameOrientations=[(0, 0, 0, 1)],
        linkParentIndices=[0], linkJointTypes=[p.JOINT_PRISMATIC], linkJointAxis=[(0, 1, 0)],
        physicsClientId=cid)
    p.changeDynamics(body, 0, jointLowerLimit=0.0, jointUpperLimit=DOOR_TRAVEL,
                     linearDamping=0.5, physicsClientId=cid)
    return body


def build_cup(cid: int) -> int:
    o, t, hgt = CUP_OUTER / 2, CUP_WALL, CUP_HEIGHT
    parts = [
        _box((-o, -o, 0), (o, o, t)),                  # bottom
        _box((-o, -o, t), (-o + t, o, hgt)), _box((o - t, -o, t), (o, o, hgt)),
        _box((-o + t, -o, t), (o - t, -o + t, hgt)), _box((-o + t, o - t, t), (o - t, o, hgt)),
    ]
    col, vis = _boxes(cid, parts, COLOURS["cup"])
    # The body frame (and centre of mass: a low one keeps the cup upright) is the bottom centre.
    body = p.createMultiBody(CUP_MASS, col, vis, basePosition=(0.4, 0, 0), physicsClientId=cid)
    p.changeDynamics(body, -1, lateralFriction=0.9, physicsClientId=cid)
    return body


def build_ball(cid: int) -> int:
    col = p.createCollisionShape(p.GEOM_SPHERE, radius=BALL_RADIUS, physicsClientId=cid)
    vis = p.createVisualShape(p.GEOM_SPHERE, radius=BALL_RADIUS, rgbaColor=COLOURS["ball"],
                              physicsClientId=cid)
    body = p.createMultiBody(BALL_MASS, col, vis, basePosition=(0.4, 0.1, BALL_RADIUS),
                             physicsClientId=cid)
    # Rolling friction keeps a released ball from rolling off the table forever.
    p.changeDynamics(body, -1, lateralFriction=0.8, rollingFriction=0.002, spinningFriction=0.002,
                     restitution=0.0, physicsClientId=cid)
    return body


def build_block(cid: int, colour: str) -> int:
    shape = BLOCK_SHAPES[colour]
    # Cells of a row merge into one box: fewer boxes, fewer contact points, faster physics.
    centre = np.asarray(shape.cells, float).mean(axis=0)
    parts = []
    for row in sorted({c[1] for c in shape.cells}):
        xs = sorted(c[0] for c in shape.cells if c[1] == row)
        assert xs == list(range(xs[0], xs[-1] + 1)), "block rows must be contiguous"
        half = ((len(xs)) * BLOCK_UNIT / 2, BLOCK_UNIT / 2, BLOCK_HEIGHT / 2)
        mid = ((xs[0] + xs[-1]) / 2 - centre[0], row - centre[1])
        parts.append((half, (mid[0] * BLOCK_UNIT, mid[1] * BLOCK_UNIT, 0.0)))
    col, vis = _boxes(cid, parts, shape.rgba)
    body = p.createMultiBody(BLOCK_MASS, col, vis, basePosition=(0.4, 0, BLOCK_HEIGHT / 2),
                             physicsClientId=cid)
    p.changeDynamics(body, -1, lateralFriction=0.9, physicsClientId=cid)
    return body

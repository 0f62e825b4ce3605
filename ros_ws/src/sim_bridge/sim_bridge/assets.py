"""Scene geometry and the builders of every body in the world (ROS-free).

All positions are in the robot base frame (contract.BASE_FRAME = panda_link0); the table top is
z = 0. The numbers here are the one place the scene's layout is defined: the scenario validator,
the goal predicates and the demonstrator read them from here.
"""
from __future__ import annotations

import hashlib
import os
import re
import tempfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pybullet as p
import pybullet_data

# ------------------------------------------------------------------------------------------------
# Layout
# ------------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class Box2:
    """An axis-aligned rectangle on the table (x, y ranges in metres)."""

    x: tuple[float, float]
    y: tuple[float, float]

    def contains(self, x: float, y: float, margin: float = 0.0) -> bool:
        return (self.x[0] + margin <= x <= self.x[1] - margin
                and self.y[0] + margin <= y <= self.y[1] - margin)

    def sample(self, rng: np.random.Generator) -> tuple[float, float]:
        return float(rng.uniform(*self.x)), float(rng.uniform(*self.y))


TABLE = Box2((-0.25, 1.0), (-0.75, 0.75))
TABLE_THICKNESS = 0.05

# Cabinet: an open-front box standing on the table, its opening (plane x = CAB_FRONT) facing the
# robot. The Panda cannot hold its hand horizontal near table height, so every grasp is
# top-down: the hand enters the opening low, the wrist stays just inside it, and the roof is
# high enough for the forearm. The interior is shallow for the same reason.
CAB_FRONT, CAB_BACK = 0.60, 0.80
CAB_Y = (-0.30, 0.14)              # interior width (opening)
CAB_HEIGHT = 0.50                  # interior height; the roof slab lies above
CAB_WALL = 0.015
CAB_INTERIOR = Box2((CAB_FRONT, CAB_BACK - CAB_WALL), CAB_Y)

# Door: a panel just in front of the opening, sliding along +y on a prismatic joint.
DOOR_X = (CAB_FRONT - 0.022, CAB_FRONT - 0.008)
DOOR_WIDTH = CAB_Y[1] - CAB_Y[0] + 0.02
DOOR_HEIGHT = CAB_HEIGHT + 0.02
DOOR_Y_CLOSED = 0.5 * (CAB_Y[0] + CAB_Y[1])     # panel centre when closed
DOOR_TRAVEL = CAB_Y[1] - CAB_Y[0]              # joint value when fully open
DOOR_FRICTION = 25.0                            # N of joint friction: the door stays where left
# Handle: a bar sticking out of the panel toward the robot, near its +y edge (the side the door
# opens to), grasped from above across its width; long enough that the hand clears the panel.
HANDLE_DY = 0.5 * DOOR_WIDTH - 0.06            # handle centre relative to the panel centre (y)
HANDLE_X = (DOOR_X[0] - 0.085, DOOR_X[0])
HANDLE_SIZE_YZ = (0.02, 0.025)
HANDLE_Z = 0.25
HANDLE_GRASP_X = DOOR_X[0] - 0.06              # where the fingers close on the bar

# Where objects may start: in front of the cabinet (on the table, between robot and cabinet)
# and inside it. Margins keep the hand (0.2 m across the fingers) clear of the cabinet walls.
REGIONS = {
    "front": Box2((0.36, 0.48), (-0.30, 0.14)),
    "inside": Box2((CAB_FRONT + 0.06, CAB_FRONT + 0.11), (CAB_Y[0] + 0.11, CAB_Y[1] - 0.11)),
    "table": Box2((0.36, 0.64), (-0.30, 0.30)),   # block stacking (no cabinet in that scene)
}

# Cup: square, really hollow (four thin walls and a bottom); the ball fits with room to spare.
CUP_OUTER = 0.066
CUP_WALL = 0.004
CUP_HEIGHT = 0.08
CUP_MASS = 0.12
BALL_RADIUS = 0.021
BALL_MASS = 0.03

# Blocks: one layer of cubes (Tetris-like), each shape unique; grasp = top-down at the given cell
# centre (in cell units) with the fingers closing along the given axis ("x" or "y").
BLOCK_UNIT = 0.03
BLOCK_HEIGHT = 0.035
BLOCK_MASS = 0.08


@dataclass(frozen=True)
class BlockShape:
    cells: tuple[tuple[int, int], ...]
    grasp_cell: tuple[float, float]
    grasp_axis: str
    rgba: tuple[float, float, float, float]

    def cell_offsets(self) -> np.ndarray:
        """Cell centres relative to the block's centre of mass (the body origin)."""
        c = np.asarray(self.cells, float)
        return (c - c.mean(axis=0)) * BLOCK_UNIT

    def grasp_offset(self) -> np.ndarray:
        c = np.asarray(self.cells, float)
        return (np.asarray(self.grasp_cell) - c.mean(axis=0)) * BLOCK_UNIT


BLOCK_SHAPES = {
    "blue": BlockShape(((0, 0), (1, 0), (2, 0)), (1, 0), "y", (0.1, 0.25, 0.95, 1)),         # I
    "red": BlockShape(((0, 0), (1, 0), (2, 0), (2, 1)), (1, 0), "y", (0.9, 0.1, 0.1, 1)),     # L
    "yellow": BlockShape(((0, 0), (1, 0), (0, 1), (1, 1)), (0.5, 0.5), "y",
                         (0.95, 0.85, 0.1, 1)),                                          # O
    "green": BlockShape(((0, 0), (1, 0), (2, 0), (1, 1)), (1, 1), "x", (0.1, 0.75, 0.2, 1)),  # T
    "pink": BlockShape(((0, 0), (1, 0), (1, 1), (2, 1)), (1, 0.5), "y", (1.0, 0.45, 0.75, 1)),  # S
}

#: Approximate footprint radius per object, for overlap checks (hand clearance included).
FOOTPRINT = {"cup": 0.075, "ball": 0.065, **{f"block_{c}": 0.055 for c in BLOCK_SHAPES}}
REST_Z = {"cup": 0.0, "ball": BALL_RADIUS, **{f"block_{c}": BLOCK_HEIGHT / 2 for c in BLOCK_SHAPES}}

COLOURS = {
    "table": (0.62, 0.52, 0.40, 1), "cabinet": (0.55, 0.36, 0.20, 1), "door": (0.78, 0.68, 0.52, 1),
    "handle": (0.12, 0.12, 0.14, 1), "cup": (1.0, 0.45, 0.0, 1), "ball": (0.0, 0.75, 0.9, 1),
    "robot": (0.92, 0.92, 0.95, 1), "robot_dark": (0.3, 0.3, 0.32, 1),
}

HOME_Q = (1.0, -1.0, 0.0, -2.7, 0.0, 1.75, 0.785)   # arm joints: tucked, turned out of the view

# ------------------------------------------------------------------------------------------------
# Builders
# ------------------------------------------------------------------------------------------------


def fast_panda_urdf(cache_dir: str | None = None) -> str:
    """Path to a copy of pybullet_data's Panda whose visual meshes are the collision meshes.

    The stock visual meshes make TinyRenderer ~4x slower; the collision meshes look close enough
    for a 128x128 camera. Written once per pybullet_data version into the cache dir.
    """
    src = Path(pybullet_data.getDataPath()) / "franka_panda" / "panda.urdf"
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

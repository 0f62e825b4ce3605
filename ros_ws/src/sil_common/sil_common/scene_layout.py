"""The scene's layout: where the table, cabinet, door and handle are, the objects' sizes, and
the arm's rest pose (ROS-free, no simulator).

All positions are in the robot base frame (contract.BASE_FRAME = panda_link0); the table top is
z = 0. These numbers are the one place the layout is defined. The simulator builds its bodies
from them (sim_bridge.assets), the scenario validator, goal predicates and demonstrator check
against them, and the controller takes its fixed frames from them
(dsp_primitives.library.places_from_layout) without needing the simulator installed: a real cell
with the same furniture uses this module as it is, another cell writes its own numbers.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np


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
BALL_RADIUS = 0.021

# Blocks: one layer of cubes (Tetris-like), each shape unique; grasp = top-down at the given cell
# centre (in cell units) with the fingers closing along the given axis ("x" or "y").
BLOCK_UNIT = 0.03
BLOCK_HEIGHT = 0.035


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
HOME_Q = (1.0, -1.0, 0.0, -2.7, 0.0, 1.75, 0.785)   # arm joints: tucked, turned out of the view

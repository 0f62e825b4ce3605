"""Goal predicates computed from the physical state of a World only (ROS-free)."""
from __future__ import annotations

import numpy as np
import pybullet as p

from sil_common import contract

from . import assets


def _local(world, name: str, point) -> np.ndarray:
    pos, quat = world.object_pose(name)
    R = np.array(p.getMatrixFromQuaternion(quat)).reshape(3, 3)
    return R.T @ (np.asarray(point) - pos)


def _upright(quat, max_tilt_deg: float = 25.0) -> bool:
    z = np.array(p.getMatrixFromQuaternion(quat)).reshape(3, 3)[:, 2]
    return float(z[2]) >= np.cos(np.radians(max_tilt_deg))


def ball_in_cup(world) -> bool:
    """The ball's centre lies in the cup's cavity (cup frame), and the cup stands upright."""
    ball, _ = world.object_pose("ball")
    loc = _local(world, "cup", ball)
    inner = assets.CUP_OUTER / 2 - assets.CUP_WALL
    return bool(_upright(world.object_pose("cup")[1]) and abs(loc[0]) < inner
                and abs(loc[1]) < inner and assets.CUP_WALL < loc[2] < assets.CUP_HEIGHT)


def object_inside_cabinet(world, name: str) -> bool:
    pos, _ = world.object_pose(name)
    return bool(assets.CAB_INTERIOR.contains(pos[0], pos[1]) and -0.01 < pos[2] < assets.CAB_HEIGHT)


def cup_in_cabinet(world) -> bool:
    return object_inside_cabinet(world, "cup") and _upright(world.object_pose("cup")[1])


def door_closed(world, tol: float = 0.02) -> bool:
    return world.door_position() < tol


def _resting_on(world, top: str, bottom: str) -> bool:
    """``top`` lies on ``bottom``: touching, one block height above it, centres roughly aligned."""
    pt, qt = world.object_pose(top)
    pb, _ = world.object_pose(bottom)
    dz = pt[2] - pb[2]
    return bool(world.in_contact(top, bottom) and _upright(qt, 15.0)
                and abs(dz - assets.BLOCK_HEIGHT) < 0.01
                and np.hypot(*(pt[:2] - pb[:2])) < 1.5 * assets.BLOCK_UNIT)


def _block(letter: str) -> str:
    return f"block_{contract.BLOCK_COLOURS[letter]}"


def stacked(world, bottom: str, top: str) -> bool:
    """Block letter ``top`` rests on block letter ``bottom``, which stands on the table."""
    b, t = _block(bottom), _block(top)
    return _resting_on(world, t, b) and world.in_contact(b, "table")


def alone(world, letter: str) -> bool:
    """The block stands on the table touching no other block."""
    me = _block(letter)
    others = [n for n in contract.BLOCK_OBJECTS if n != me]
    return bool(world.in_contact(me, "table") and not any(world.in_contact(me, o) for o in others)
                and _upright(world.object_pose(me)[1], 15.0))


def goal_reached(task: str, world) -> bool:
    contract.task_spec(task)
    if task == "BLOCKS":
        return all(stacked(world, b, t) for b, t in contract.BLOCK_STACKS) and \
            alone(world, contract.BLOCK_ALONE)
    if task == "C":
        return ball_in_cup(world)
    if task == "ABC":
        return ball_in_cup(world) and not object_inside_cabinet(world, "cup")
    if task == "ABCD":
        return ball_in_cup(world) and cup_in_cabinet(world)
    return ball_in_cup(world) and cup_in_cabinet(world) and door_closed(world)

"""The fixed RGB-D head camera: intrinsics, extrinsics, rendering and back-projection (ROS-free).

Conventions: the camera's optical frame (contract.CAMERA_FRAME) has x right, y down, z forward;
pixel (u, v) has its centre at integer coordinates, u along columns, v along rows; depth is the
metric z of the optical frame (not the ray length), aligned to colour because both come from the
same render.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import pybullet as p

from sil_common import contract


@dataclass(frozen=True)
class CameraConfig:
    width: int = contract.CAMERA_WIDTH      # another size is dropped by the graph's nodes
    height: int = contract.CAMERA_HEIGHT
    fov_deg: float = 52.0                      # vertical field of view
    eye: tuple[float, float, float] = (0.10, -0.55, 0.85)
    target: tuple[float, float, float] = (0.62, 0.05, 0.05)
    near: float = 0.1
    far: float = 3.0

    def __post_init__(self) -> None:
        for name in ("width", "height"):
            v = getattr(self, name)
            if not isinstance(v, int) or not 16 <= v <= 1024:
                raise ValueError(f"CameraConfig.{name} must be an int in 16..1024, got {v!r}")
        if not 10.0 <= self.fov_deg <= 120.0:
            raise ValueError(f"CameraConfig.fov_deg must be in 10..120, got {self.fov_deg!r}")
        if not 0 < self.near < self.far:
            raise ValueError(f"CameraConfig needs 0 < near < far, got near={self.near!r}, "
                             f"far={self.far!r}")
        for name in ("eye", "target"):
            if len(getattr(self, name)) != 3:
                raise ValueError(f"CameraConfig.{name} must have 3 values, got "
                                 f"{getattr(self, name)!r}")
        if np.linalg.norm(np.subtract(self.target, self.eye)) < 1e-6:
            raise ValueError("CameraConfig.eye and CameraConfig.target must differ")


@dataclass(frozen=True)
class CameraFrame:
    rgb: np.ndarray            # (H, W, 3) uint8
    depth: np.ndarray          # (H, W) float32 metres (optical z)
    K: np.ndarray              # (3, 3)
    T_base_camera: np.ndarray  # (4, 4): maps optical-frame points into the base frame
    stamp: float               # sim seconds


def intrinsics(cfg: CameraConfig) -> np.ndarray:
    f = 0.5 * cfg.height / math.tan(math.radians(cfg.fov_deg) / 2)
    # Pixel centres sit at integers, so the principal point is half a pixel off W/2, H/2.
    return np.array([[f, 0, cfg.width / 2 - 0.5], [0, f, cfg.height / 2 - 0.5], [0, 0, 1]])


def extrinsics(cfg: CameraConfig) -> np.ndarray:
    eye, target = np.asarray(cfg.eye, float), np.asarray(cfg.target, float)
    z = target - eye
    z /= np.linalg.norm(z)
    x = np.cross(z, (0.0, 0.0, 1.0))
    if np.linalg.norm(x) < 1e-6:
        raise ValueError("camera looks straight down/up: choose another target")
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    T = np.eye(4)
    T[:3, 0], T[:3, 1], T[:3, 2], T[:3, 3] = x, y, z, eye
    return T


class Camera:
    """Renders CameraFrames from a pybullet client with TinyRenderer."""

    def __init__(self, cfg: CameraConfig, client: int):
        self.cfg, self.client = cfg, client
        self.K = intrinsics(cfg)
        self.T_base_camera = extrinsics(cfg)
        self._view = p.computeViewMatrix(cfg.eye, cfg.target, (0, 0, 1))
        self._proj = p.computeProjectionMatrixFOV(cfg.fov_deg, cfg.width / cfg.height,
                                                  cfg.near, cfg.far)

    def render(self, stamp: float) -> CameraFrame:
        c = self.cfg
        _, _, rgba, zbuf, _ = p.getCameraImage(
            c.width, c.height, self._view, self._proj, renderer=p.ER_TINY_RENDERER,
            shadow=0, flags=p.ER_NO_SEGMENTATION_MASK, physicsClientId=self.client)
        rgb = np.asarray(rgba, np.uint8).reshape(c.height, c.width, 4)[:, :, :3].copy()
        zbuf = np.asarray(zbuf, np.float32).reshape(c.height, c.width)
        depth = (c.far * c.near / (c.far - (c.far - c.near) * zbuf)).astype(np.float32)
        return CameraFrame(rgb, depth, self.K, self.T_base_camera, float(stamp))


def backproject(u, v, depth, K: np.ndarray, T_base_camera: np.ndarray) -> np.ndarray:
    """Pixel(s) (u, v) with metric depth -> point(s) in the base frame, shape (..., 3)."""
    u, v, d = (np.asarray(a, float) for a in (u, v, depth))
    if np.any(~np.isfinite(d)) or np.any(d <= 0):
        raise ValueError("backproject: depth must be finite and > 0")
    pc = np.stack([(u - K[0, 2]) / K[0, 0] * d, (v - K[1, 2]) / K[1, 1] * d, d], axis=-1)
    return pc @ T_base_camera[:3, :3].T + T_base_camera[:3, 3]


def project(points, K: np.ndarray, T_base_camera: np.ndarray) -> np.ndarray:
    """Base-frame point(s) (..., 3) -> (..., 3) array of (u, v, depth)."""
    pts = np.asarray(points, float)
    T_cb = np.linalg.inv(T_base_camera)
    pc = pts @ T_cb[:3, :3].T + T_cb[:3, 3]
    z = pc[..., 2]
    return np.stack([K[0, 0] * pc[..., 0] / z + K[0, 2], K[1, 1] * pc[..., 1] / z + K[1, 2], z],
                    axis=-1)

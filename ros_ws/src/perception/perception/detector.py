"""Object poses from one RGB-D frame, in the robot base frame (ROS-free, OpenCV + numpy).

Input is only what a real RGB-D camera driver plus its calibration gives: colour, aligned depth,
intrinsics K and the extrinsics T_base_camera. Per object: colour segmentation in HSV with the
calibrated ranges, morphological closing to group the pixels of one object, the best connected
component, back-projection of its raw colour pixels, then a fit of the object's exact shape:

- ball: sphere of known radius -> its centre;
- cup: hollow square cup (bottom + four walls) -> the bottom centre (the world's cup frame),
  yaw modulo 90 degrees (the cup is square); started from a square-outline fit in xy;
- handle: the bar (a box of known size, the cabinet's yaw) -> its centre; along the bar from
  its tip, which the faces along it cannot fix;
- blocks: the exact one-layer model -> centre (body origin) and yaw modulo the shape's
  rotational symmetry; started from the top face's centroid and a footprint chamfer match.

Upright cup and handle are assumed (the cup is only ever carried upright). An object is
reported NOT visible, with NaN pose (no guess), when its pixels are too few, its visible area
too small, its fit poor or unconstrained, or the part that fixes its pose hidden (the bar's
tip, the cup's rim, part of a block's top): e.g. the ball behind the closed door or under the
gripper. docs/perception.md has the details and the measured accuracy.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from types import MappingProxyType
from typing import Mapping

import cv2
import numpy as np

from sil_common import contract

from . import geometry as geo
from .calibration import Calibration, default_calibration

ALL_OBJECTS: tuple[str, ...] = contract.MANIP_OBJECTS + contract.BLOCK_OBJECTS

#: One-layer block footprints (cell coordinates), the blocks' CAD model. Must match the world's.
BLOCK_CELLS = MappingProxyType({
    "block_blue": ((0, 0), (1, 0), (2, 0)),
    "block_red": ((0, 0), (1, 0), (2, 0), (2, 1)),
    "block_yellow": ((0, 0), (1, 0), (0, 1), (1, 1)),
    "block_green": ((0, 0), (1, 0), (2, 0), (1, 1)),
    "block_pink": ((0, 0), (1, 0), (1, 1), (2, 1)),
})


@dataclass(frozen=True)
class PerceptionConfig:
    calibration: Calibration = field(default_factory=default_calibration)
    objects: tuple[str, ...] = ALL_OBJECTS
    # Known geometry (metres): the objects' models, as a real system would have them from CAD.
    ball_radius: float = 0.021
    cup_outer: float = 0.066
    cup_wall: float = 0.004
    cup_height: float = 0.08
    handle_size: tuple[float, float, float] = (0.085, 0.02, 0.025)   # x (depth), y, z
    handle_yaw: float = 0.0            # the cabinet's yaw in the base frame (it faces the robot)
    block_unit: float = 0.03
    block_height: float = 0.035
    block_cells: Mapping[str, tuple] = field(default_factory=lambda: BLOCK_CELLS)
    # Segmentation and visibility.
    close_kernel: int = 3              # px; closing groups an object split by a thin occluder
    min_pixels: int = 6
    max_pixels: int = 20000
    #: Smallest visible area (cm^2, pixel footprints at their depth) per object kind for it to
    #: count as seen; about a third of what each shows unoccluded.
    min_area_cm2: Mapping[str, float] = field(default_factory=lambda: MappingProxyType(
        {"ball": 4.0, "cup": 12.0, "handle": 4.0, "block": 6.0}))
    #: m; a worse shape fit means a wrong or mangled blob, or a tipped-over cup (upright is
    #: assumed). Widened by twice the expected point noise (depth_noise).
    max_fit_rms: float = 0.0025
    #: The depth sensor's noise sd at 1 m (m), growing with range squared; 0 for the noise-free
    #: simulator. Widens the robust-loss scale and the fit-rms gate.
    depth_noise: float = 0.0
    max_range: float = 2.5             # m; farther returns are ignored
    fit_scale: float = 0.002           # m; robust-loss scale of the shape fits
    #: Largest position standard deviation a fit may have (for 1 mm point noise): beyond it the
    #: visible faces do not pin the pose down (e.g. the handle bar without its end face).
    max_pos_sigma: float = 0.004
    #: The handle bar must show at least this fraction of its length (else mostly hidden).
    min_extent: float = 0.6
    #: The bar's tip must show free space this far beyond it (m): an arm in front of the tip
    #: would otherwise pass for the tip.
    tip_clearance: float = 0.012
    #: Blocks: mean distance from the footprint's samples to the nearest top-face point, in
    #: pixel footprints (about 0.5 when the whole top face shows), above which a part of the
    #: top face is hidden, so its centroid would be off.
    max_uncovered_px: float = 0.9
    top_tol: float = 0.003             # m below the highest points that count as a top face

    def __post_init__(self) -> None:
        if not isinstance(self.calibration, Calibration):
            raise ValueError(f"PerceptionConfig.calibration must be a Calibration, got "
                             f"{type(self.calibration).__name__}")
        bad = [o for o in self.objects if o not in ALL_OBJECTS]
        if bad or not self.objects:
            raise ValueError(f"PerceptionConfig.objects has unknown names {bad or '(empty)'}; "
                             f"expected some of {', '.join(ALL_OBJECTS)}")
        missing = [o for o in self.objects if o not in self.calibration.colours]
        if missing:
            raise ValueError(f"PerceptionConfig.calibration has no colour range for {missing}")
        for k in ("ball_radius", "cup_outer", "cup_height", "block_unit", "block_height",
                  "max_fit_rms", "max_range", "fit_scale", "top_tol", "max_pos_sigma",
                  "min_extent", "max_uncovered_px", "tip_clearance"):
            v = getattr(self, k)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
                raise ValueError(f"PerceptionConfig.{k} must be a positive number, got {v!r}")
        if not 0 < self.cup_wall < self.cup_outer / 2:
            raise ValueError(f"PerceptionConfig.cup_wall must be in (0, cup_outer/2), got "
                             f"{self.cup_wall!r}")
        if len(self.handle_size) != 3 or min(self.handle_size) <= 0:
            raise ValueError(f"PerceptionConfig.handle_size needs 3 positive values, got "
                             f"{self.handle_size!r}")
        if not (isinstance(self.close_kernel, int) and 0 <= self.close_kernel <= 15):
            raise ValueError(f"PerceptionConfig.close_kernel must be an int in 0..15, got "
                             f"{self.close_kernel!r}")
        if not (isinstance(self.min_pixels, int) and 3 <= self.min_pixels < self.max_pixels):
            raise ValueError(f"PerceptionConfig needs 3 <= min_pixels < max_pixels, got "
                             f"{self.min_pixels!r}, {self.max_pixels!r}")
        if not (isinstance(self.depth_noise, (int, float)) and 0 <= self.depth_noise < 0.05):
            raise ValueError(f"PerceptionConfig.depth_noise must be in [0, 0.05) m, got "
                             f"{self.depth_noise!r}")
        for kind in ("ball", "cup", "handle", "block"):
            v = self.min_area_cm2.get(kind)
            if not (isinstance(v, (int, float)) and v >= 0):
                raise ValueError(f"PerceptionConfig.min_area_cm2[{kind!r}] must be >= 0, got "
                                 f"{v!r}")
        for o in self.objects:
            if o.startswith("block_") and not self.block_cells.get(o):
                raise ValueError(f"PerceptionConfig.block_cells lacks {o!r}")


@dataclass(frozen=True)
class ObjectEstimate:
    """One object's pose in contract.BASE_FRAME. Not visible -> pos and quat are NaN."""

    name: str
    pos: np.ndarray            # (3,) metres
    quat: np.ndarray           # (4,) xyzw
    visible: bool
    pixels: int                # colour pixels of the chosen blob (0 if none)
    stamp: float               # the source frame's stamp
    confidence: float = 0.0    # 0..1: visible area relative to the threshold, times fit quality
    fit_rms: float = float("nan")   # metres
    sigma: float = float("nan")     # metres: the fit's largest position standard deviation
    reason: str = ""                # why not visible (one of REASONS), "" when visible

    @classmethod
    def unseen(cls, name: str, stamp: float, reason: str, pixels: int = 0,
               fit_rms: float = float("nan"), sigma: float = float("nan")) -> "ObjectEstimate":
        """Not visible; the rejected fit's rms and sigma stay for diagnostics."""
        return cls(name, np.full(3, np.nan), np.full(4, np.nan), False, int(pixels), stamp,
                   0.0, fit_rms, sigma, reason)


#: Why an object is reported not visible, in the order the gates are checked.
REASONS = ("few pixels", "small area", "bar end hidden", "rim hidden", "top face hidden",
           "poor fit", "pose unconstrained")


def _occluded(point: np.ndarray, depth: np.ndarray, K: np.ndarray, T: np.ndarray,
              margin: float = 0.02) -> bool:
    """Whether something stands in front of a base-frame point (3x3 pixels around its
    projection nearer than its depth by ``margin``), or it falls outside the image: then what
    is seen of an object there may end at the occluder, not at the object's true end."""
    Tc = np.linalg.inv(T)
    pc = Tc[:3, :3] @ point + Tc[:3, 3]
    if pc[2] <= 0:
        return True
    u = int(round(K[0, 0] * pc[0] / pc[2] + K[0, 2]))
    v = int(round(K[1, 1] * pc[1] / pc[2] + K[1, 2]))
    h, w = depth.shape
    if not (1 <= u < w - 1 and 1 <= v < h - 1):
        return True
    patch = depth[v - 1:v + 2, u - 1:u + 2]
    return bool(np.any((patch > 0) & (patch < pc[2] - margin)))


def _kind(name: str) -> str:
    return "block" if name.startswith("block_") else name


class Detector:
    """Stateless per-frame detector; ``detect`` may be called from any thread on any frame."""

    def __init__(self, config: PerceptionConfig | None = None):
        self.config = config or PerceptionConfig()
        c = self.config
        self._kernel = (cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (c.close_kernel,) * 2)
                        if c.close_kernel > 1 else None)
        self._period = {n: geo.symmetry_period(c.block_cells[n])
                        for n in c.objects if n.startswith("block_")}
        self._boxes = {n: geo.block_boxes(c.block_cells[n], c.block_unit, c.block_height)
                       for n in self._period}
        self._boxes["cup"] = geo.cup_boxes(c.cup_outer, c.cup_wall, c.cup_height)
        self._boxes["handle"] = (np.zeros((1, 3)), np.asarray(c.handle_size, float)[None] / 2)

    # -- input checks ------------------------------------------------------------------------

    @staticmethod
    def _check(rgb, depth, K, T_base_camera):
        rgb, depth = np.asarray(rgb), np.asarray(depth)
        if rgb.ndim != 3 or rgb.shape[2] != 3 or rgb.dtype != np.uint8:
            raise ValueError(f"rgb must be an (H, W, 3) uint8 image, got shape {rgb.shape}, "
                             f"dtype {rgb.dtype}")
        if depth.shape != rgb.shape[:2]:
            raise ValueError(f"depth must be (H, W) = {rgb.shape[:2]} like rgb, got "
                             f"{depth.shape}")
        if not np.issubdtype(depth.dtype, np.floating):
            raise ValueError(f"depth must be float metres, got dtype {depth.dtype}")
        if not np.all(np.isfinite(depth)):
            raise ValueError(f"depth has {int(np.sum(~np.isfinite(depth)))} NaN/inf pixels; "
                             f"mark missing returns with 0")
        if np.any(depth < 0):
            raise ValueError("depth has negative values; mark missing returns with 0")
        return rgb, depth.astype(np.float64), geo.check_intrinsics(K), \
            geo.check_extrinsics(T_base_camera)

    # -- per frame ---------------------------------------------------------------------------

    def detect(self, rgb, depth, K, T_base_camera, stamp: float = 0.0
               ) -> dict[str, ObjectEstimate]:
        rgb, depth, K, T = self._check(rgb, depth, K, T_base_camera)
        c = self.config
        depth = geo.correct_depth(depth, c.calibration.depth_inv_offset)
        K = c.calibration.corrected_K(K)
        valid = (depth > 0) & (depth < c.max_range)
        hsv = cv2.cvtColor(rgb, cv2.COLOR_RGB2HSV)
        eye = T[:3, 3]
        out = {}
        for name in c.objects:
            mask = c.calibration.colours[name].mask(hsv) & valid
            v, u = self._blob(mask)
            if len(u) < c.min_pixels:
                out[name] = ObjectEstimate.unseen(name, stamp, "few pixels", len(u))
                continue
            d = depth[v, u]
            area_cm2 = float(np.sum((d / K[0, 0]) * (d / K[1, 1]))) * 1e4
            pts = geo.backproject(u, v, d, K, T)
            dm = float(np.median(d))
            noise = c.depth_noise * dm * dm          # this blob's expected point noise
            pos, quat, rms, sigma, why = self._estimate(name, pts, (depth, K, T), dm / K[0, 0],
                                                        max(c.fit_scale, noise))
            need, max_rms = c.min_area_cm2[_kind(name)], c.max_fit_rms + 2 * noise
            why = ("small area" if area_cm2 < need else why or
                   ("poor fit" if not rms <= max_rms else
                    "pose unconstrained" if not (sigma <= c.max_pos_sigma
                                                 and np.all(np.isfinite(pos))) else ""))
            if why:
                out[name] = ObjectEstimate.unseen(name, stamp, why, len(u), rms, sigma)
                continue
            conf = min(1.0, area_cm2 / (3.0 * max(need, 1e-6))) * max(0.0, 1 - rms / max_rms)
            out[name] = ObjectEstimate(name, pos, quat, True, len(u), stamp, conf, rms, sigma)
        return out

    def detect_frame(self, frame) -> dict[str, ObjectEstimate]:
        """Convenience for anything with rgb, depth, K, T_base_camera, stamp attributes."""
        return self.detect(frame.rgb, frame.depth, frame.K, frame.T_base_camera, frame.stamp)

    def _blob(self, mask: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Rows and columns of the colour pixels in the largest grouped component."""
        if np.count_nonzero(mask) < self.config.min_pixels:
            return np.empty(0, int), np.empty(0, int)
        m8 = mask.astype(np.uint8)
        grouped = cv2.morphologyEx(m8, cv2.MORPH_CLOSE, self._kernel) if self._kernel is not None \
            else m8
        n, labels, stats, _ = cv2.connectedComponentsWithStats(grouped, connectivity=8)
        if n <= 1:
            return np.empty(0, int), np.empty(0, int)
        # Count only true colour pixels per component: closing may add background pixels.
        counts = np.bincount(labels[mask], minlength=n)
        counts[0] = 0
        counts[counts > self.config.max_pixels] = 0
        best = int(np.argmax(counts))
        if counts[best] == 0:
            return np.empty(0, int), np.empty(0, int)
        return np.nonzero((labels == best) & mask)

    def _cell_hidden(self, name: str, x: np.ndarray, view, top: np.ndarray) -> bool:
        """Whether a cell of the fitted block shows none of its top face (no top-face point
        within half a cell of its centre) or has something in front of its top centre (or
        falls outside the image). The visible cells then fit as well in a pose with the hidden
        cell elsewhere: the red block, its end cell under the gripper, was fitted turned by pi
        and 2.1 cm off, with a perfect rms, in 1085 frames of closed-loop BLOCKS 017 (and the
        blue bar one cell off along itself); in BLOCKS 1000 a pink sliver above the wrist was
        fitted 2.3 cm and 0.68 rad off, and P grasped it there. The coverage gate (a mean)
        passed them all."""
        centres = self._boxes[name][0]
        cy, sy = math.cos(x[3]), math.sin(x[3])
        R = np.array([[cy, -sy, 0.0], [sy, cy, 0.0], [0.0, 0.0, 1.0]])
        tops = x[:3] + centres @ R.T + [0.0, 0.0, self.config.block_height / 2]
        near = np.linalg.norm(tops[:, None, :2] - top[None, :, :2], axis=2).min(axis=1)
        return bool(np.any(near > self.config.block_unit / 2)) or \
            any(_occluded(t, *view) for t in tops)

    def _estimate(self, name: str, pts: np.ndarray, view, pixel_m: float, scale: float):
        """(pos, quat, fit rms, position sigma, reason not to trust it or "") from the blob's
        base-frame points: a closed-form or searched start, then a robust fit of the object's
        exact shape to all its visible points."""
        c = self.config
        eye = view[2][:3, 3]
        if name == "ball":
            centre, rms, sigma = geo.fit_sphere(pts, c.ball_radius, eye, scale)
            return centre, np.array([0.0, 0.0, 0.0, 1.0]), rms, sigma, ""
        z_top = float(np.percentile(pts[:, 2], 98))
        # Noise blurs the top face's height: widen the band by about two sd.
        top = pts[pts[:, 2] > z_top - c.top_tol - 2 * max(0.0, scale - c.fit_scale)]
        free, why = (True, True, True, True), ""
        if name == "cup":
            xy, yaw, _ = geo.fit_square_xy(pts[:, :2], (c.cup_outer - c.cup_wall) / 2, scale)
            x0, period = (xy[0], xy[1], z_top - c.cup_height, yaw), math.pi / 2
            # Its height rests on the rim: seen whole from rim to foot, or with free space
            # above the highest point seen (else that point may be where an occluder begins).
            if (z_top - pts[:, 2].min() < c.cup_height - pixel_m
                    and _occluded(np.array([*xy, z_top + c.tip_clearance]), *view)):
                why = "rim hidden"
        elif name == "handle":
            # The bar's faces along its length leave it free to slide along itself; its tip
            # (the end toward the robot, the panel holds the other) pins that down.
            axis = np.array([math.cos(c.handle_yaw), math.sin(c.handle_yaw), 0.0])
            along = pts @ axis
            mean = pts.mean(axis=0)
            ray = (mean - eye) / np.linalg.norm(mean - eye)
            centre = mean + 0.5 * min(c.handle_size) * ray
            centre += (along.min() + c.handle_size[0] / 2 - centre @ axis) * axis
            x0, period = (*centre, c.handle_yaw), None
            # Only an axis-aligned bar has its length along a single coordinate to hold fixed.
            free = (abs(axis[0]) < 0.5, abs(axis[0]) >= 0.5, True, False)
            tip = centre - 0.5 * c.handle_size[0] * axis
            # Seen whole (extent = length, to a pixel), or its tip has free space beyond it.
            extent = np.ptp(along)
            if extent < c.min_extent * c.handle_size[0] or (
                    extent < c.handle_size[0] - 0.8 * pixel_m
                    and _occluded(tip - c.tip_clearance * axis, *view)):
                why = "bar end hidden"
        else:
            period = self._period[name]
            yaw, _, coverage = geo.fit_footprint_yaw(top[:, :2], c.block_cells[name],
                                                     c.block_unit, period)
            xy = top[:, :2].mean(axis=0)
            x0 = (xy[0], xy[1], z_top - c.block_height / 2, yaw)
            if coverage > c.max_uncovered_px * pixel_m:
                why = "top face hidden"
        x, rms, sigma = geo.fit_boxes(pts, *self._boxes[name], x0, free=free, scale=scale,
                                      hops=c.cup_wall if name == "cup" else 0.0)
        if name.startswith("block_") and not why and self._cell_hidden(name, x, view, top):
            why = "top face hidden"
        yaw = x[3] if period is None else (x[3] + period / 2) % period - period / 2
        return x[:3], geo.yaw_quat(yaw), rms, sigma, why

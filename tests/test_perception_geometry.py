"""Perception geometry and the detector on synthetic RGB-D images (no simulator): a numpy
ray caster paints a sphere and boxes of known pose on a table plane, so every expected value
is known exactly."""
import math

import numpy as np
import pytest

from perception import geometry as geo
from perception.calibration import Calibration, ColourRange, default_calibration
from perception.detector import Detector, PerceptionConfig

W = H = 128
F = 131.2
K = np.array([[F, 0, W / 2 - 0.5], [0, F, H / 2 - 0.5], [0, 0, 1]])
EYE = np.array([0.10, -0.55, 0.85])


def look_at(eye, target):
    z = np.subtract(target, eye, dtype=float)
    z /= np.linalg.norm(z)
    x = np.cross(z, (0, 0, 1.0))
    x /= np.linalg.norm(x)
    T = np.eye(4)
    T[:3, 0], T[:3, 1], T[:3, 2], T[:3, 3] = x, np.cross(z, x), z, eye
    return T


T_BC = look_at(EYE, (0.62, 0.05, 0.05))


def rays():
    u, v = np.meshgrid(np.arange(W, dtype=float), np.arange(H, dtype=float))
    d_cam = np.stack([(u - K[0, 2]) / F, (v - K[1, 2]) / F, np.ones_like(u)], -1)  # z = 1
    return d_cam @ T_BC[:3, :3].T          # base-frame direction with unit optical z


def render(shapes):
    """shapes: list of (kind, params, rgb). Returns rgb, depth (optical z) of the nearest hit;
    the table (z = 0) fills the rest."""
    dirs = rays()
    t_best = np.full((H, W), np.inf)
    rgb = np.zeros((H, W, 3), np.uint8)
    t_tab = -EYE[2] / dirs[..., 2]
    hit = t_tab > 0
    t_best[hit] = t_tab[hit]
    rgb[hit] = (158, 133, 102)
    for kind, prm, colour in shapes:
        if kind == "sphere":
            c, r = prm
            oc = EYE - c
            a = np.sum(dirs * dirs, -1)
            b = 2 * dirs @ oc
            disc = b * b - 4 * a * (oc @ oc - r * r)
            t = np.where(disc >= 0, (-b - np.sqrt(np.maximum(disc, 0))) / (2 * a), np.inf)
        else:                                   # axis-aligned box (lo, hi), slab method
            lo, hi = (np.asarray(x, float) for x in prm)
            with np.errstate(divide="ignore", invalid="ignore"):
                t1, t2 = (lo - EYE) / dirs, (hi - EYE) / dirs
            tn = np.max(np.minimum(t1, t2), -1)
            tf = np.min(np.maximum(t1, t2), -1)
            t = np.where((tn <= tf) & (tn > 0), tn, np.inf)
        closer = t < t_best
        t_best[closer] = t[closer]
        rgb[closer] = colour
    depth = np.where(np.isfinite(t_best), t_best, 0.0).astype(np.float32)   # optical z = t
    return rgb, depth


def test_backproject_inverts_projection():
    rng = np.random.default_rng(0)
    pts = rng.uniform((0.3, -0.3, 0.0), (0.8, 0.3, 0.3), (50, 3))
    Tc = np.linalg.inv(T_BC)
    pc = pts @ Tc[:3, :3].T + Tc[:3, 3]
    u, v = F * pc[:, 0] / pc[:, 2] + K[0, 2], F * pc[:, 1] / pc[:, 2] + K[1, 2]
    np.testing.assert_allclose(geo.backproject(u, v, pc[:, 2], K, T_BC), pts, atol=1e-12)


def test_sphere_fit_on_ray_cast_ball():
    c = np.array([0.45, -0.05, 0.021])
    rgb, depth = render([("sphere", (c, 0.021), (0, 172, 230))])
    v, u = np.nonzero(np.all(rgb == (0, 172, 230), -1))
    pts = geo.backproject(u, v, depth[v, u], K, T_BC)
    centre, rms, sigma = geo.fit_sphere(pts, 0.021, EYE)
    assert np.linalg.norm(centre - c) < 5e-4 and rms < 1e-4 and sigma < 2e-3
    # A visible cap of a few pixels is still resolved along the viewing ray by the radius.
    part = pts[: len(pts) // 3]
    centre, _, _ = geo.fit_sphere(part, 0.021, EYE)
    assert np.linalg.norm(centre - c) < 2e-3


def test_box_fit_and_unobservable_slide():
    lo, hi = np.array([0.45, 0.0, 0.2375]), np.array([0.535, 0.02, 0.2625])
    rgb, depth = render([("box", (lo, hi), (20, 20, 24))])
    v, u = np.nonzero(np.all(rgb == (20, 20, 24), -1))
    pts = geo.backproject(u, v, depth[v, u], K, T_BC)
    centres, halves = np.zeros((1, 3)), ((hi - lo) / 2)[None]
    start = np.append((lo + hi) / 2 + 0.01, 0.0)
    x, rms, sigma = geo.fit_boxes(pts, centres, halves, start, free=(True, True, True, False))
    assert np.linalg.norm(x[:3] - (lo + hi) / 2) < 1e-3 and rms < 1e-4
    # Drop the points of the end faces: the bar may now slide along x, and sigma says so.
    side = pts[(pts[:, 0] > lo[0] + 5e-3) & (pts[:, 0] < hi[0] - 5e-3)]
    _, _, sigma_side = geo.fit_boxes(side, centres, halves, start, free=(True, True, True, False))
    assert sigma < 0.004 < sigma_side


def test_cup_wall_ambiguity_is_resolved():
    """Outer faces also fit inner faces one wall away; hops find the right minimum."""
    cen, hal = geo.cup_boxes(0.066, 0.004, 0.08)
    T = geo.upright_pose(0.42, -0.25, 0.0, 0.2)
    rng = np.random.default_rng(1)
    # Points on the two near outer walls and the far inner walls + rim, as the camera sees them.
    pts = []
    for _ in range(400):
        loc = rng.uniform((-0.033, -0.033, 0.0), (0.033, 0.033, 0.08))
        k = rng.integers(4)
        loc[k % 2] = (-0.033, -0.033, 0.029, 0.029)[k]
        pts.append(T[:3, :3] @ loc + T[:3, 3])
    pts = np.array(pts)
    start = (0.42 - 0.004, -0.25, 0.0, 0.2)          # one wall thickness off
    x, _, _ = geo.fit_boxes(pts, cen, hal, start, hops=0.004)
    assert np.linalg.norm(x[:2] - (0.42, -0.25)) < 5e-4


@pytest.mark.parametrize("cells,period", [
    (((0, 0), (1, 0), (2, 0)), math.pi), (((0, 0), (1, 0), (0, 1), (1, 1)), math.pi / 2),
    (((0, 0), (1, 0), (2, 0), (2, 1)), 2 * math.pi), (((0, 0), (1, 0), (1, 1), (2, 1)), math.pi)])
def test_symmetry_period_and_footprint_yaw(cells, period):
    assert geo.symmetry_period(cells) == pytest.approx(period)
    yaw = 0.7 if period > 1.6 else 0.5
    samples = geo.footprint_samples(cells, 0.03, step=0.006)
    c, s = math.cos(yaw), math.sin(yaw)
    xy = samples @ np.array([[c, -s], [s, c]]).T + (0.5, 0.1)
    est, to_fp, to_obs = geo.fit_footprint_yaw(xy, cells, 0.03, period)
    d = (est - yaw + period / 2) % period - period / 2
    # An initialiser for the exact box fit (which the world tests check to a degree): on a
    # pixel-like 6 mm lattice the chamfer is good to a few degrees, never a symmetry off.
    assert abs(d) < math.radians(6) and to_fp < 1e-3 and to_obs < 4e-3
    # Half the top face hidden: the footprint is no longer covered.
    half = xy[xy[:, 0] < np.median(xy[:, 0])]
    assert geo.fit_footprint_yaw(half, cells, 0.03, period)[2] > 2 * to_obs


def test_bad_intrinsics_and_extrinsics():
    with pytest.raises(ValueError, match="singular"):
        geo.check_intrinsics(np.zeros((3, 3)))
    with pytest.raises(ValueError, match="3x3"):
        geo.check_intrinsics(np.eye(4))
    bad = T_BC.copy()
    bad[:3, :3] *= 2
    with pytest.raises(ValueError, match="rigid"):
        geo.check_extrinsics(bad)


def synthetic_detector():
    """The shipped colour ranges, but none of the renderer's pixel-centre correction: the ray
    caster here has its principal point exactly where K says."""
    return Detector(PerceptionConfig(
        calibration=Calibration(default_calibration().colours), objects=("ball", "cup")))


def test_detector_on_synthetic_ball_and_occluder():
    c = np.array([0.44, -0.02, 0.021])
    rgb, depth = render([("sphere", (c, 0.021), (0, 172, 230))])
    est = synthetic_detector().detect(rgb, depth, K, T_BC, stamp=1.5)
    assert est["ball"].visible and est["ball"].stamp == 1.5
    assert np.linalg.norm(est["ball"].pos - c) < 1e-3
    assert not est["cup"].visible and np.all(np.isnan(est["cup"].pos))
    # A wall in front of the ball hides it: not visible, no guess.
    wall = ("box", ((0.30, -0.3, 0.0), (0.32, 0.3, 0.5)), (200, 200, 200))
    rgb, depth = render([("sphere", (c, 0.021), (0, 172, 230)), wall])
    est = synthetic_detector().detect(rgb, depth, K, T_BC)
    assert not est["ball"].visible and est["ball"].pixels == 0


def test_colour_range_wraps_hue():
    red = ColourRange(178.0, 4.0, (100, 255), (50, 255))
    hsv = np.array([[[1, 200, 200], [176, 200, 200], [8, 200, 200], [178, 50, 200]]], np.uint8)
    assert red.mask(hsv).tolist() == [[True, True, False, False]]


def test_detector_handle_needs_its_tip():
    """The handle's position along the bar comes from its tip: seen whole it is exact; with an
    occluder in front of the tip it is not visible (the occluder's edge is no tip)."""
    det = Detector(PerceptionConfig(calibration=Calibration(default_calibration().colours),
                                    objects=("handle",)))
    size = np.array(det.config.handle_size)
    centre = np.array([0.5355, 0.09, 0.25])
    bar = ("box", (centre - size / 2, centre + size / 2), (20, 20, 24))
    rgb, depth = render([bar])
    e = det.detect(rgb, depth, K, T_BC)["handle"]
    assert e.visible and np.linalg.norm(e.pos - centre) < 2e-3, e
    tip = centre - (size[0] / 2, 0, 0)
    p = EYE + 0.8 * (tip - EYE) + (0.01, 0, 0)       # covers the tip and 2 cm of the bar
    cover = ("box", (p - 0.02, p + 0.02), (230, 230, 230))
    rgb, depth = render([bar, cover])
    e = det.detect(rgb, depth, K, T_BC)["handle"]
    assert not e.visible and e.reason == "bar end hidden" and e.pixels > 0, e

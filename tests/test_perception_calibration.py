"""The shipped perception calibration still matches the world's renderer and colours (if the
camera model or an object colour changes, re-run `python -m perception.offline.calibrate`), and the
calibration procedure's pieces behave."""
import colorsys

import cv2
import numpy as np
import pytest

from perception.offline.calibrate import colour_range, geometric_calibration
from perception.calibration import ColourRange, default_calibration


def test_shipped_colours_contain_the_world_colours():
    from sim_bridge import assets
    cal = default_calibration()
    declared = {"cup": assets.COLOURS["cup"], "ball": assets.COLOURS["ball"],
                "handle": assets.COLOURS["handle"],
                **{f"block_{c}": s.rgba for c, s in assets.BLOCK_SHAPES.items()}}
    for name, rgba in declared.items():
        h, s, _ = colorsys.rgb_to_hsv(*rgba[:3])
        hsv = np.array([[[round(h * 180) % 180, round(s * 255), cal.colours[name].val[1]]]],
                       np.uint8)
        assert cal.colours[name].mask(hsv)[0, 0], (name, hsv, cal.colours[name])
    # ... and no range accepts the colours of the scenery.
    for scenery in ("table", "cabinet", "door", "robot", "robot_dark"):
        r, g, b = assets.COLOURS[scenery][:3]
        for shade in (0.3, 0.6, 1.0):
            rgb = np.array([[[r * shade * 255, g * shade * 255, b * shade * 255]]], np.uint8)
            hsv = cv2.cvtColor(rgb, cv2.COLOR_RGB2HSV)
            hits = [n for n, c in cal.colours.items() if c.mask(hsv)[0, 0]]
            assert not hits, (scenery, shade, hits)


def test_shipped_geometry_matches_the_renderer():
    """Re-fit the depth offset and principal-point offset on two fresh frames."""
    from sim_bridge.scenario import from_dict
    from sim_bridge.world import World

    from perception.offline.truth import object_boxes, object_masks, table_pixels
    scenes = [
        {"task": "C", "objects": {"cup": {"region": "front", "x": 0.42, "y": -0.2},
                                  "ball": {"region": "front", "x": 0.40, "y": 0.05}}},
        {"task": "BLOCKS", "seed": 4, "objects": {
            "block_blue": {"region": "table", "x": 0.40, "y": -0.20},
            "block_red": {"region": "table", "x": 0.55, "y": -0.18},
            "block_yellow": {"region": "table", "x": 0.42, "y": 0.02},
            "block_green": {"region": "table", "x": 0.57, "y": 0.05},
            "block_pink": {"region": "table", "x": 0.45, "y": 0.22}}}]
    targets = []
    with World() as w:
        for d in scenes:
            w.reset(from_dict(d))
            w.step(24)
            f = w.render()
            for name, m in [("table", table_pixels(w))] + list(object_masks(w, f).items()):
                if name in ("ball", "handle") or m.sum() < 10:
                    continue
                v, u = np.nonzero(m)
                targets.append(("table" if name == "table" else "boxes", u, v,
                                f.depth[v, u].astype(float), f.K, f.T_base_camera,
                                None if name == "table" else object_boxes(w, name)))
    offset, pp, rms = geometric_calibration(targets)
    shipped = default_calibration()
    assert abs(offset - shipped.depth_inv_offset) < 1e-4
    assert np.allclose(pp, shipped.principal_offset, atol=0.05), (pp, shipped.principal_offset)
    assert max(rms.values()) < 5e-4


def test_colour_range_margins_shrink_on_conflict():
    obj = np.array([[100, 200, 150]] * 50 + [[100, 210, 180]] * 50, np.uint8)
    free, leak = colour_range(obj, np.array([[30, 200, 150]] * 100, np.uint8))
    assert leak == 0 and free.sat[0] < 200 and free.val[1] > 180
    near = np.array([[100, 190, 150]] * 100, np.uint8)        # inside the default margin
    tight, leak = colour_range(obj, near)
    assert leak == 0 and tight.sat[0] > 190
    # Other pixels of exactly the object's own colour are label noise, not a conflict.
    same, leak = colour_range(obj, obj[:3])
    assert leak == 0 and same == free


def test_colour_range_validation():
    for kw, field in [(dict(hue=180.0), "hue"), (dict(hue_tol=-1.0), "hue_tol"),
                      (dict(sat=(10, 5)), "sat"), (dict(val=(0, 300)), "val")]:
        args = dict(hue=10.0, hue_tol=3.0, sat=(0, 255), val=(0, 255)) | kw
        with pytest.raises(ValueError, match=field):
            ColourRange(**args)


def test_known_geometry_matches_the_world():
    """The detector's object models (its 'CAD data') are the world's own dimensions."""
    from sim_bridge import assets

    from perception.detector import PerceptionConfig
    c = PerceptionConfig()
    assert c.ball_radius == assets.BALL_RADIUS
    assert (c.cup_outer, c.cup_wall, c.cup_height) == (
        assets.CUP_OUTER, assets.CUP_WALL, assets.CUP_HEIGHT)
    assert np.allclose(c.handle_size, (assets.HANDLE_X[1] - assets.HANDLE_X[0],
                                       *assets.HANDLE_SIZE_YZ))
    assert (c.block_unit, c.block_height) == (assets.BLOCK_UNIT, assets.BLOCK_HEIGHT)
    assert {n: tuple(map(tuple, v)) for n, v in c.block_cells.items()} == {
        f"block_{k}": tuple(map(tuple, s.cells)) for k, s in assets.BLOCK_SHAPES.items()}

"""Calibrate perception from rendered, labelled images: HSV ranges per object and the depth
sensor's inverse-depth offset. Ground truth (segmentation) is used here as a calibration target
would be with a real camera; the detector itself only reads the resulting JSON.

    python -m perception.offline.calibrate [--scenes 40] [--seed 0] [--out PATH]
"""
from __future__ import annotations

import argparse
import json

import cv2
import numpy as np
from tqdm import tqdm

from sil_common import contract

from ..calibration import DEFAULT_PATH, Calibration, ColourRange
from ..detector import ALL_OBJECTS
from ..geometry import backproject, boxes_sdf, correct_depth

MARGIN_H, MARGIN_S, MARGIN_V = 3, 12, 30


def _circ(h: np.ndarray, centre: float) -> np.ndarray:
    d = np.abs(h - centre)
    return np.minimum(d, 180 - d)


def colour_range(obj: np.ndarray, others: np.ndarray) -> tuple[ColourRange, float]:
    """Tightest range around an object's HSV samples widened by margins, the margins shrunk until
    (almost) no other pixel falls in. Returns (range, fraction of other pixels inside).

    Other pixels of exactly one of the object's own colours are label noise (where two faces
    meet, the renderer may take colour from one and depth from the other), not a conflict."""
    def key(a):
        return a[:, 0].astype(np.int32) << 16 | a[:, 1].astype(np.int32) << 8 | a[:, 2]
    others = others[~np.isin(key(others), np.unique(key(obj)))]
    h = obj[:, 0].astype(float)
    ang = h * np.pi / 90
    centre = float(np.round((np.arctan2(np.sin(ang).mean(), np.cos(ang).mean()) * 90 / np.pi)
                            % 180, 1)) % 180
    dev = float(np.percentile(_circ(h, centre), 99.9))
    s_lo, s_hi = np.percentile(obj[:, 1], (0.1, 99.9))
    v_lo, v_hi = np.percentile(obj[:, 2], (0.1, 99.9))
    for shrink in (1.0, 0.5, 0.25, 0.0):
        ms, mv = shrink * MARGIN_S, shrink * MARGIN_V
        r = ColourRange(centre, min(90.0, dev + shrink * MARGIN_H),
                        (max(0, int(s_lo - ms)), min(255, int(s_hi + ms))),
                        (max(0, int(v_lo - mv)), min(255, int(v_hi + mv))))
        leak = float(r.mask(others[None])[0].mean()) if len(others) else 0.0
        if leak < 1e-5:
            break
    return r, leak


def geometric_calibration(targets, max_pixels: int = 300
                          ) -> tuple[float, tuple[float, float], dict[str, float]]:
    """Fit the inverse-depth offset and the principal point's offset (du, dv) in pixels so that
    back-projected target pixels land on their known surfaces (the table plane alone cannot
    tell a cy shift from a depth offset: the box-made cup and blocks can; the ball cannot be a
    target, its rendered mesh lies up to ~1 mm inside the true sphere). Returns (offset, (du, dv),
    {target kind: residual rms m}).

    A renderer's pixel-centre convention and z-buffer mapping are exactly what a real camera's
    intrinsics and depth calibration absorb; with two target kinds both are observable."""
    from scipy.optimize import least_squares

    # A few hundred pixels per target pin three parameters down as well as thousands do.
    rng = np.random.default_rng(0)
    thin = []
    for kind, u, v, d, K, T, ref in targets:
        k = rng.permutation(len(u))[:max_pixels]
        thin.append((kind, u[k], v[k], d[k], K, T, ref))
    targets = thin

    def resid(x, split=False):
        out = []
        for kind, u, v, d, K, T, ref in targets:
            Kc = K.copy()
            Kc[0, 2] += x[1]
            Kc[1, 2] += x[2]
            pts = backproject(u, v, correct_depth(d, x[0]), Kc, T)
            if kind == "table":
                out.append(pts[:, 2])
            else:
                out.append(boxes_sdf(pts, *ref))
        return out if split else np.concatenate(out)

    if not targets:
        raise SystemExit("calibration found no table or ball pixels")
    # The box SDFs are not smooth at edges: a few starts avoid the local minima.
    r = min((least_squares(resid, (0.0, du, dv), loss="soft_l1", f_scale=0.001,
                           x_scale=(1e-3, 0.1, 0.1))
             for du in (-0.5, 0.0, 0.5) for dv in (-0.5, 0.0, 0.5)), key=lambda r: r.cost)
    rms = {}
    for t, res in zip(targets, resid(r.x, split=True)):
        rms.setdefault(t[0], []).append(res)
    rms = {k: float(np.sqrt(np.mean(np.concatenate(v) ** 2))) for k, v in rms.items()}
    return float(r.x[0]), (float(r.x[1]), float(r.x[2])), rms


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--scenes", type=int, default=40)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", default=str(DEFAULT_PATH))
    a = ap.parse_args(argv)
    if a.scenes < 5:
        raise SystemExit("--scenes must be >= 5")
    from sim_bridge.world import World

    from .truth import (object_boxes, object_masks, random_arm_posture, sample_scene,
                        table_pixels)

    def scenes():
        """The same random scenes on every call (fixed seed), so two passes see equal frames."""
        rng = np.random.default_rng(a.seed)
        tasks = contract.MANIP_TASKS + ("BLOCKS",)
        with World() as w:
            for i in tqdm(range(a.scenes), desc="calibration scenes"):
                w.reset(sample_scene(tasks[i % len(tasks)], rng))
                if rng.random() < 0.5:
                    random_arm_posture(w, rng)
                else:
                    w.step(24)
                yield w, w.render()

    # Pass 1, geometry: table pixels lie on the plane z = 0, cup and block pixels on their boxes.
    targets = []
    for w, f in scenes():
        masks = object_masks(w, f)
        for name, m in [("table", table_pixels(w))] + list(masks.items()):
            if name in ("handle", "ball") or m.sum() < 10:
                continue
            v, u = np.nonzero(m)
            kind = "table" if name == "table" else "boxes"
            ref = object_boxes(w, name) if kind == "boxes" else None
            targets.append((kind, u, v, f.depth[v, u].astype(float), f.K, f.T_base_camera, ref))
    inv_offset, pp, rms = geometric_calibration(targets)
    geometric = Calibration({}, inv_offset, pp)
    # Pass 2, colours: per-object HSV samples under the corrected geometry (the handle's truth
    # mask is geometric).
    pix: dict[str, list] = {n: [] for n in ALL_OBJECTS}
    others = []
    for w, f in scenes():
        hsv = cv2.cvtColor(f.rgb, cv2.COLOR_RGB2HSV)
        anyobj = np.zeros(hsv.shape[:2], bool)
        for n, m in object_masks(w, f, geometric).items():
            pix[n].append(hsv[m])
            anyobj |= m
        others.append(hsv[~anyobj])
    others = np.concatenate(others)
    colours, notes = {}, {"scenes": a.scenes, "seed": a.seed, "leak": {}, "pixels": {},
                          "geometric_rms_m": rms}
    for n in ALL_OBJECTS:
        obj = np.concatenate(pix[n]) if pix[n] else np.empty((0, 3), np.uint8)
        if len(obj) < 50:
            raise SystemExit(f"calibration saw only {len(obj)} pixels of {n}; use more scenes")
        colours[n], leak = colour_range(obj, others)
        notes["leak"][n], notes["pixels"][n] = leak, int(len(obj))
    cal = Calibration(colours, inv_offset, pp, notes)
    cal.save(a.out)
    for n, r in colours.items():
        print(f"{n:13s} hue {r.hue:5.1f}+-{r.hue_tol:4.1f} sat {r.sat} val {r.val} "
              f"leak {notes['leak'][n]:.2e} ({notes['pixels'][n]} px)")
    print(f"depth inverse offset {inv_offset:.6f} 1/m, principal point offset "
          f"({pp[0]:+.3f}, {pp[1]:+.3f}) px, residual rms (mm) "
          f"{ {k: round(v * 1000, 2) for k, v in rms.items()} }; written to {a.out}")
    print(json.dumps({"objects": len(colours), "depth_inv_offset": inv_offset,
                      "principal_offset_px": list(pp),
                      "geometric_rms_mm": {k: v * 1000 for k, v in rms.items()},
                      "max_leak": max(notes["leak"].values())}))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

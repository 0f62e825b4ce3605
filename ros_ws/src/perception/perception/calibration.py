"""The perception calibration file: per-object colour ranges in HSV and the depth correction.

Written by ``python -m perception.offline.calibrate`` from rendered, labelled images (as one would
calibrate colours with a real camera), shipped as ``calibration.json`` beside this module, read
as plain JSON (no pickle). Hues are OpenCV's 0..179; a range is a centre and a tolerance, so red
wrapping around 0/179 needs no special case.
"""
from __future__ import annotations

import json
import math
from dataclasses import asdict, dataclass, field
from functools import lru_cache
from pathlib import Path
from types import MappingProxyType
from typing import Mapping

import numpy as np

CALIBRATION_VERSION = 1
DEFAULT_PATH = Path(__file__).with_name("calibration.json")


@dataclass(frozen=True)
class ColourRange:
    hue: float                    # centre, OpenCV units 0..179
    hue_tol: float                # accepted circular distance from the centre
    sat: tuple[int, int]          # inclusive 0..255
    val: tuple[int, int]          # inclusive 0..255

    def __post_init__(self) -> None:
        if not (math.isfinite(self.hue) and 0 <= self.hue < 180):
            raise ValueError(f"ColourRange.hue must be in 0..179, got {self.hue!r}")
        if not (math.isfinite(self.hue_tol) and 0 <= self.hue_tol <= 90):
            raise ValueError(f"ColourRange.hue_tol must be in 0..90, got {self.hue_tol!r}")
        for k in ("sat", "val"):
            lo_hi = getattr(self, k)
            if len(lo_hi) != 2 or not 0 <= lo_hi[0] <= lo_hi[1] <= 255:
                raise ValueError(f"ColourRange.{k} must be (lo, hi) with 0 <= lo <= hi <= 255, "
                                 f"got {lo_hi!r}")
        object.__setattr__(self, "sat", tuple(int(x) for x in self.sat))
        object.__setattr__(self, "val", tuple(int(x) for x in self.val))

    def mask(self, hsv: np.ndarray) -> np.ndarray:
        h = hsv[..., 0].astype(np.int16)
        dh = np.abs(h - self.hue)
        dh = np.minimum(dh, 180 - dh)
        s, v = hsv[..., 1], hsv[..., 2]
        return ((dh <= self.hue_tol) & (s >= self.sat[0]) & (s <= self.sat[1])
                & (v >= self.val[0]) & (v <= self.val[1]))


@dataclass(frozen=True)
class Calibration:
    colours: Mapping[str, ColourRange]
    depth_inv_offset: float = 0.0     # 1/d_true = 1/d_measured + offset (1/m)
    principal_offset: tuple[float, float] = (0.0, 0.0)   # px added to K's (cx, cy)
    notes: Mapping[str, object] = field(default_factory=dict)

    def __post_init__(self) -> None:
        if not math.isfinite(self.depth_inv_offset) or abs(self.depth_inv_offset) > 0.1:
            raise ValueError(f"Calibration.depth_inv_offset must be finite and |x| <= 0.1 1/m, "
                             f"got {self.depth_inv_offset!r}")
        if len(self.principal_offset) != 2 or not all(
                math.isfinite(x) and abs(x) <= 5 for x in self.principal_offset):
            raise ValueError(f"Calibration.principal_offset must be 2 finite values within 5 px, "
                             f"got {self.principal_offset!r}")
        object.__setattr__(self, "principal_offset", tuple(float(x) for x in self.principal_offset))
        object.__setattr__(self, "colours", MappingProxyType(dict(self.colours)))
        object.__setattr__(self, "notes", MappingProxyType(dict(self.notes)))

    def to_dict(self) -> dict:
        return {"version": CALIBRATION_VERSION, "depth_inv_offset": self.depth_inv_offset,
                "principal_offset": list(self.principal_offset),
                "colours": {k: asdict(v) for k, v in self.colours.items()},
                "notes": dict(self.notes)}

    def corrected_K(self, K: np.ndarray) -> np.ndarray:
        K = np.array(K, float)
        K[0, 2] += self.principal_offset[0]
        K[1, 2] += self.principal_offset[1]
        return K

    def save(self, path: str | Path) -> None:
        path = Path(path)
        tmp = path.with_suffix(path.suffix + ".tmp")
        tmp.write_text(json.dumps(self.to_dict(), indent=1) + "\n")
        tmp.replace(path)      # atomic: a killed run never leaves half a calibration


def load_calibration(path: str | Path = DEFAULT_PATH) -> Calibration:
    path = Path(path)
    if not path.is_file():
        raise ValueError(f"perception calibration {path} does not exist; run "
                         f"`python -m perception.offline.calibrate` to make it")
    try:
        d = json.loads(path.read_text())
    except (OSError, json.JSONDecodeError) as e:
        raise ValueError(f"perception calibration {path} is not valid JSON: {e}") from None
    version = d.get("version") if isinstance(d, dict) else None
    if version != CALIBRATION_VERSION:
        raise ValueError(f"perception calibration {path}: expected version "
                         f"{CALIBRATION_VERSION}, got {version!r}")
    try:
        colours = {k: ColourRange(float(v["hue"]), float(v["hue_tol"]), tuple(v["sat"]),
                                  tuple(v["val"])) for k, v in d["colours"].items()}
        return Calibration(colours, float(d.get("depth_inv_offset", 0.0)),
                           tuple(d.get("principal_offset", (0.0, 0.0))), d.get("notes", {}))
    except (KeyError, TypeError, AttributeError) as e:
        raise ValueError(f"perception calibration {path} is malformed: {e!r}") from None


@lru_cache(maxsize=4)
def default_calibration() -> Calibration:
    return load_calibration(DEFAULT_PATH)

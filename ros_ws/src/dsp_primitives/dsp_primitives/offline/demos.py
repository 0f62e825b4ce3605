"""Motion-primitive demonstrations as data: the ``Demo`` record, the files that hold them and the
choice of the most diverse among recorded candidates. Recording them needs the simulated world
and lives with it (``sim_bridge.offline.teach``); fitting (``fit_primitives``) needs only these
files, so it reads them without the simulator.

Files: ``<out>/<ds name>.npz`` (per demo i: ``t{i}`` (T,), ``x{i}`` (T, 3), ``v{i}`` (T, 3),
``quat{i}`` (T, 4) xyzw) and ``<out>/index.json`` (seed, config, per demo its episode, task,
scene seed, symbol and phase). ``load_demos`` reads them back, checked.
"""
from __future__ import annotations

import json
import os
import tempfile
from dataclasses import asdict
from pathlib import Path
from typing import Mapping, NamedTuple

import numpy as np


class Demo(NamedTuple):
    t: np.ndarray       # (T,) s from the phase's start
    x: np.ndarray       # (T, 3) tool position in the target frame, relative to the attractor
    v: np.ndarray       # (T, 3) its velocity (m/s)
    quat: np.ndarray    # (T, 4) tool orientation in the target frame, xyzw
    meta: dict          # episode, task, scene seed, symbol, phase


def select_diverse(demos: list, n: int) -> list:
    """``n`` demos whose starts differ most (farthest-point sampling on the start direction and
    log distance), so a DS that serves several phases (a retreat up, off the door handle, out
    of the cabinet) is taught from each, as a teacher would show the typical cases."""
    x0 = np.array([d.x[0] for d in demos])
    r = np.linalg.norm(x0, axis=1)
    feat = np.column_stack([x0 / r[:, None], 0.5 * np.log(r)])
    pick = [int(np.argmax(r))]
    while len(pick) < min(n, len(demos)):
        d = np.linalg.norm(feat[:, None] - feat[pick][None], axis=2).min(axis=1)
        d[pick] = -1.0
        pick.append(int(np.argmax(d)))
    return [demos[i] for i in sorted(pick)]


def save_demos(demos: dict, out, config, extra: Mapping | None = None) -> Path:
    """Write ``demos`` to ``out``; index.json records the recording's ``config`` (a dataclass)
    and the ``extra`` entries. Each file lands whole (temp file + rename) and the index last, so
    a killed write never leaves an index that names a half-written file."""
    from sil_common.dataset import TEMP_PREFIX, atomic_write_json
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    index = {"format": 1, "config": asdict(config), **(extra or {}), "demos": {}}
    for name, ds in demos.items():
        arrays = {f"{k}{i}": getattr(d, k) for i, d in enumerate(ds) for k in ("t", "x", "v", "quat")}
        fd, tmp = tempfile.mkstemp(prefix=TEMP_PREFIX, dir=out)
        try:
            with os.fdopen(fd, "wb") as f:
                np.savez(f, **arrays)
            os.replace(tmp, out / f"{name}.npz")
        except BaseException:
            Path(tmp).unlink(missing_ok=True)
            raise
        index["demos"][name] = [d.meta for d in ds]
    atomic_write_json(out / "index.json", index)
    return out


def load_demos(directory, names=None) -> dict:
    """{ds name: [Demo, ...]} from ``save_demos`` output; errors name the bad file."""
    directory = Path(directory)
    idx_path = directory / "index.json"
    if not idx_path.is_file():
        raise FileNotFoundError(f"{idx_path}: no demonstrations index (run `make data` or "
                                f"python -m sim_bridge.offline.teach)")
    try:
        index = json.loads(idx_path.read_text())
        metas = index["demos"]
    except (ValueError, KeyError, TypeError) as e:
        raise ValueError(f"{idx_path}: not a demonstrations index ({e})") from None
    out = {}
    for name in names or sorted(metas):
        path = directory / f"{name}.npz"
        if name not in metas:
            raise ValueError(f"{idx_path}: no demonstrations of {name!r}")
        try:
            with np.load(path, allow_pickle=False) as z:
                arr = {k: z[k] for k in z.files}
        except FileNotFoundError:
            raise FileNotFoundError(f"{path}: missing demonstrations file") from None
        except Exception as e:
            raise ValueError(f"{path}: unreadable demonstrations file ({e})") from None
        ds = []
        for i, meta in enumerate(metas[name]):
            try:
                t, x, v, q = (np.asarray(arr[f"{k}{i}"], float) for k in ("t", "x", "v", "quat"))
            except KeyError as e:
                raise ValueError(f"{path}: demo {i} lacks array {e}") from None
            T = len(t)
            if T < 8 or x.shape != (T, 3) or v.shape != (T, 3) or q.shape != (T, 4) or \
                    not all(np.all(np.isfinite(a)) for a in (t, x, v, q)) or np.any(np.diff(t) <= 0):
                raise ValueError(f"{path}: demo {i} is malformed (shapes {t.shape}, {x.shape}, "
                                 f"{v.shape}, {q.shape}, finite increasing times needed)")
            ds.append(Demo(t, x, v, q, meta))
        out[name] = ds
    return out

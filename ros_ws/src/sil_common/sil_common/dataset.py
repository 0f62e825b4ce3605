"""The on-disk demonstration data set: a versioned, lazily loaded, atomically written format.

Layout (docs/dataset_format.md is the full description)::

    root/meta.json                       format name + version, seed, scale, camera, created, commit
    root/stats.json, stats.md, figures/  written by sil_common.dataset_stats
    root/<split>/<episode_id>/episode.json   task, labels, plan, scenario, meta, file checksums
    root/<split>/<episode_id>/rgb.npz        rgb (T,H,W,3) uint8
    root/<split>/<episode_id>/depth.npz      depth (T,H,W) float16 metres (optional)
    root/<split>/<episode_id>/states.npz     stamps, joints, ee pose, K, T_base_camera,
                                             object poses, block IMU states

An episode directory appears only complete: it is written under ``<split>/.tmp-*`` and renamed
into place, so a killed writer leaves at most a temp dir, which readers ignore and
``Dataset.clean_temp`` removes. Readers touch only episode.json until asked for arrays.
"""
from __future__ import annotations

import datetime as _dt
import hashlib
import json
import os
import shutil
import tempfile
import zipfile
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Mapping

import numpy as np

from sil_common import contract

FORMAT_NAME = "sil-demonstrations"
FORMAT_VERSION = 1
SPLITS = ("train", "val", "test")
TEMP_PREFIX = ".tmp-"
_ARRAY_FILES = ("rgb.npz", "depth.npz", "states.npz")
LABEL_SOURCES = ("demonstrator", "imu", "labels_file")


class DatasetError(ValueError):
    """A data set file is missing, corrupt, of another version, or does not match its record."""


# ----------------------------------------------------------------------------------------------
# The record
# ----------------------------------------------------------------------------------------------


def _shape_error(name: str, arr, want: str) -> ValueError:
    got = getattr(arr, "shape", type(arr).__name__)
    return ValueError(f"EpisodeRecord.{name}: expected shape {want}, got {got}")


@dataclass(frozen=True, eq=False)
class EpisodeRecord:
    """One demonstration, everything per camera frame (T frames at contract.CAMERA_HZ).

    ``labels`` are the demonstrator's own; ``imu_labels`` (BLOCKS) come from sim_bridge.imu.
    ``object_poses`` are ground truth, for evaluation only. ``block_states[name][i]`` is the
    block's (pos, quat xyzw, linvel, angvel) in the world frame at sim time
    ``block_t0 + i / imu_hz``, on the same clock as ``stamps``.
    """

    task: str
    scenario: dict
    plan: list
    labels: str
    rgb: np.ndarray
    stamps: np.ndarray
    joint_positions: np.ndarray
    ee_pose: np.ndarray
    object_poses: dict
    K: np.ndarray
    T_base_camera: np.ndarray
    depth: np.ndarray | None = None
    block_states: dict | None = None
    imu_hz: float | None = None
    imu_labels: str | None = None
    block_t0: float = 0.0
    meta: dict = field(default_factory=dict)
    #: Where ``labels`` come from when not the demonstrator's: "labels_file" for episodes made
    #: from recordings (recordings.to_dataset); None = "imu" with imu_labels, else "demonstrator".
    label_source: str | None = None

    def __post_init__(self) -> None:
        spec = contract.task_spec(self.task)
        if self.label_source not in (None,) + LABEL_SOURCES:
            raise ValueError(f"EpisodeRecord.label_source: {self.label_source!r} is not one of "
                             f"{LABEL_SOURCES}")
        if not isinstance(self.labels, str) or not self.labels:
            raise ValueError(f"EpisodeRecord.labels: expected a non-empty str, got {self.labels!r:.60}")
        bad = sorted(set(self.labels) - set(spec.table.symbols))
        if bad:
            raise ValueError(f"EpisodeRecord.labels: symbols {bad} are not in the {spec.table.name} "
                             f"table {''.join(spec.table.symbols)}")
        bad = [a for a in self.plan if a not in spec.actions]
        if bad:
            raise ValueError(f"EpisodeRecord.plan: {bad} are not actions of task {self.task!r} "
                             f"({''.join(spec.actions)})")
        if not isinstance(self.scenario, Mapping) or not isinstance(self.meta, Mapping):
            raise ValueError("EpisodeRecord.scenario and .meta must be dicts")
        T = len(self.labels)
        rgb = self.rgb
        if not (isinstance(rgb, np.ndarray) and rgb.ndim == 4 and rgb.shape[0] == T
                and rgb.shape[3] == 3 and rgb.dtype == np.uint8):
            raise ValueError(f"EpisodeRecord.rgb: expected uint8 ({T},H,W,3), got "
                             f"{getattr(rgb, 'dtype', type(rgb).__name__)} "
                             f"{getattr(rgb, 'shape', '')}")
        if self.depth is not None:
            d = self.depth
            if not (isinstance(d, np.ndarray) and d.shape == rgb.shape[:3]
                    and np.issubdtype(d.dtype, np.floating)):
                raise _shape_error("depth", d, f"float {rgb.shape[:3]}")
        for name, width in (("stamps", None), ("joint_positions", 9), ("ee_pose", 7)):
            a = np.asarray(getattr(self, name))
            want = (T,) if width is None else (T, width)
            if a.shape != want:
                raise _shape_error(name, a, str(want))
        if T > 1 and not np.all(np.diff(self.stamps) > 0):
            raise ValueError("EpisodeRecord.stamps: must be strictly increasing")
        for name, a in self.object_poses.items():
            if np.asarray(a).shape != (T, 7):
                raise _shape_error(f"object_poses[{name!r}]", a, f"({T}, 7)")
        if np.asarray(self.K).shape != (3, 3):
            raise _shape_error("K", self.K, "(3, 3)")
        if np.asarray(self.T_base_camera).shape != (4, 4):
            raise _shape_error("T_base_camera", self.T_base_camera, "(4, 4)")
        if self.block_states is not None:
            if self.imu_hz is None or not float(self.imu_hz) > 0:
                raise ValueError(f"EpisodeRecord.imu_hz: must be > 0 with block_states, "
                                 f"got {self.imu_hz!r}")
            lengths = {np.asarray(a).shape for a in self.block_states.values()}
            if len(lengths) != 1 or next(iter(lengths))[1:] != (13,):
                raise ValueError(f"EpisodeRecord.block_states: expected one (N, 13) array per "
                                 f"block, got shapes {sorted(lengths)}")
        if self.imu_labels is not None:
            if len(self.imu_labels) != T or set(self.imu_labels) - set(contract.BLOCK_SYMBOLS):
                raise ValueError(f"EpisodeRecord.imu_labels: expected {T} symbols from "
                                 f"{''.join(contract.BLOCK_SYMBOLS)}, got {self.imu_labels!r:.60}")

    @property
    def length(self) -> int:
        return len(self.labels)


# ----------------------------------------------------------------------------------------------
# Splits
# ----------------------------------------------------------------------------------------------


def assign_splits(n: int, seed: int, fractions: tuple[float, float, float] = (0.8, 0.1, 0.1)
                  ) -> list[str]:
    """Split names for episodes 0..n-1: exact 80/10/10 counts, positions permuted by ``seed``.

    With n >= 3 each split gets at least one episode, so even a tiny set has val and test.
    """
    if n < 0:
        raise ValueError(f"assign_splits: n must be >= 0, got {n}")
    if len(fractions) != 3 or any(f < 0 for f in fractions) or abs(sum(fractions) - 1) > 1e-9:
        raise ValueError(f"assign_splits: fractions must be 3 non-negative numbers summing to 1, "
                         f"got {fractions}")
    n_val, n_test = (int(round(n * f)) for f in fractions[1:])
    if n >= 3:
        n_val, n_test = max(n_val, 1), max(n_test, 1)
    n_train = max(n - n_val - n_test, 0)
    names = ["train"] * n_train + ["val"] * n_val + ["test"] * n_test
    names = names[:n]
    order = np.random.default_rng(seed).permutation(n)
    return [names[i] for i in order]


# ----------------------------------------------------------------------------------------------
# Writing
# ----------------------------------------------------------------------------------------------


def _fsync_dir(path: Path) -> None:
    fd = os.open(path, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def _write_file(path: Path, write) -> dict:
    with open(path, "wb") as f:
        write(f)
        f.flush()
        os.fsync(f.fileno())
    digest = hashlib.sha256(path.read_bytes()).hexdigest()
    return {"bytes": path.stat().st_size, "sha256": digest}


def _json_safe(obj: Any) -> Any:
    if isinstance(obj, Mapping):
        return {str(k): _json_safe(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_json_safe(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    if isinstance(obj, np.generic):
        return obj.item()
    return obj


def atomic_write_json(path: Path, obj: Any) -> None:
    path = Path(path)
    fd, tmp = tempfile.mkstemp(prefix=TEMP_PREFIX, dir=path.parent)
    with os.fdopen(fd, "w") as f:
        json.dump(_json_safe(obj), f, indent=1)
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, path)


def _states_arrays(rec: EpisodeRecord) -> dict[str, np.ndarray]:
    arrays = {
        "stamps": np.asarray(rec.stamps, np.float64),
        "joint_positions": np.asarray(rec.joint_positions, np.float32),
        "ee_pose": np.asarray(rec.ee_pose, np.float32),
        "K": np.asarray(rec.K, np.float64),
        "T_base_camera": np.asarray(rec.T_base_camera, np.float64),
    }
    for name, a in rec.object_poses.items():
        arrays[f"object_poses.{name}"] = np.asarray(a, np.float32)
    for name, a in (rec.block_states or {}).items():
        # float64: the IMU labeller differentiates velocities; float32 would add noise.
        arrays[f"block_states.{name}"] = np.asarray(a, np.float64)
    return arrays


# ----------------------------------------------------------------------------------------------
# Reading
# ----------------------------------------------------------------------------------------------


def _read_json(path: Path, what: str) -> dict:
    if not path.is_file():
        raise DatasetError(f"missing file {path} (expected {what})")
    try:
        obj = json.loads(path.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as e:
        raise DatasetError(f"corrupt file {path}: not valid JSON ({e}); expected {what}") from None
    if not isinstance(obj, dict):
        raise DatasetError(f"corrupt file {path}: expected a JSON object ({what})")
    return obj


def _check_format(path: Path, obj: dict) -> None:
    if obj.get("format") != FORMAT_NAME:
        raise DatasetError(f"{path}: format {obj.get('format')!r} is not {FORMAT_NAME!r}")
    if obj.get("version") != FORMAT_VERSION:
        raise DatasetError(f"{path}: format version {obj.get('version')!r}, this code reads "
                           f"version {FORMAT_VERSION} (regenerate the data set or use the "
                           f"matching code)")


@dataclass(frozen=True, eq=False)
class EpisodeRef:
    """A light handle on one stored episode; arrays are read only on request.

    ``labels`` are the labels to train and evaluate on: the IMU labels for BLOCKS (as in the
    paper), the demonstrator's for manipulation. ``demo_labels`` are always the demonstrator's.
    """

    path: Path
    info: dict

    @property
    def id(self) -> str:
        return self.info["id"]

    @property
    def split(self) -> str:
        return self.info["split"]

    @property
    def task(self) -> str:
        return self.info["task"]

    @property
    def length(self) -> int:
        return self.info["length"]

    @property
    def labels(self) -> str:
        return self.info["labels"]

    @property
    def demo_labels(self) -> str:
        return self.info["demo_labels"]

    @property
    def imu_labels(self) -> str | None:
        return self.info.get("imu_labels")

    @property
    def plan(self) -> list[str]:
        return list(self.info["plan"])

    @property
    def scenario(self) -> dict:
        return self.info["scenario"]

    @property
    def meta(self) -> dict:
        return self.info["meta"]

    def _npz(self, name: str, keys: tuple[str, ...] | None = None) -> dict[str, np.ndarray]:
        """The arrays of ``name`` (only ``keys`` when given: the others are not decompressed)."""
        path = self.path / name
        expected = self.info["files"].get(name)
        if expected is None:
            raise DatasetError(f"{self.path / 'episode.json'} lists no {name}")
        if not path.is_file():
            raise DatasetError(f"missing file {path} (expected {expected['bytes']} bytes)")
        if path.stat().st_size != expected["bytes"]:
            raise DatasetError(f"corrupt file {path}: {path.stat().st_size} bytes, "
                               f"episode.json expects {expected['bytes']}")
        try:
            with np.load(path, allow_pickle=False) as z:
                return {k: z[k] for k in z.files if keys is None or k in keys}
        except (zipfile.BadZipFile, ValueError, OSError, EOFError, KeyError) as e:
            raise DatasetError(f"corrupt file {path}: cannot read npz ({e})") from None

    def _array(self, name: str, key: str, shape_head: tuple) -> np.ndarray:
        a = self._npz(name, (key,)).get(key)
        if a is None or a.shape[:len(shape_head)] != shape_head:
            raise DatasetError(f"corrupt file {self.path / name}: expected array {key!r} with "
                               f"leading shape {shape_head}, got "
                               f"{None if a is None else a.shape}")
        return a

    def load_rgb(self) -> np.ndarray:
        """(T,H,W,3) uint8."""
        return self._array("rgb.npz", "rgb", (self.length,))

    def load_joint_positions(self) -> np.ndarray:
        """(T, 9) the 7 arm and 2 finger joint positions at the camera frames, read from
        states.npz without the rest of it (the block states of BLOCKS are large)."""
        return self._array("states.npz", "joint_positions", (self.length,))

    def load_depth(self) -> np.ndarray:
        """(T,H,W) float16 metres; DatasetError if the episode has no depth."""
        if "depth.npz" not in self.info["files"]:
            raise DatasetError(f"{self.path}: this episode was written without depth")
        return self._array("depth.npz", "depth", (self.length,))

    def load_states(self) -> dict[str, Any]:
        """stamps, joint_positions, ee_pose, K, T_base_camera, object_poses {name: (T,7)},
        block_states {name: (N,13)} (BLOCKS), imu_hz, block_t0."""
        raw = self._npz("states.npz")
        out: dict[str, Any] = {"object_poses": {}, "block_states": {},
                               "imu_hz": self.info.get("imu_hz"),
                               "block_t0": self.info.get("block_t0", 0.0)}
        for k, v in raw.items():
            group, _, name = k.partition(".")
            if name:
                out[group][name] = v
            else:
                out[k] = v
        if out.get("stamps") is None or out["stamps"].shape != (self.length,):
            raise DatasetError(f"corrupt file {self.path / 'states.npz'}: expected stamps of "
                               f"shape ({self.length},)")
        return out

    def load_record(self) -> EpisodeRecord:
        """The whole episode back as the EpisodeRecord it was written from."""
        s = self.load_states()
        return EpisodeRecord(
            task=self.task, scenario=self.scenario, plan=self.plan, labels=self.demo_labels,
            rgb=self.load_rgb(), stamps=s["stamps"], joint_positions=s["joint_positions"],
            ee_pose=s["ee_pose"], object_poses=s["object_poses"], K=s["K"],
            T_base_camera=s["T_base_camera"],
            depth=self.load_depth() if "depth.npz" in self.info["files"] else None,
            block_states=s["block_states"] or None, imu_hz=s["imu_hz"],
            imu_labels=self.imu_labels, block_t0=s["block_t0"], meta=self.meta,
            label_source=self.info.get("label_source"))

    def verify(self) -> None:
        """Check every array file against the sha256 recorded in episode.json."""
        for name, expected in self.info["files"].items():
            path = self.path / name
            if not path.is_file():
                raise DatasetError(f"missing file {path}")
            if hashlib.sha256(path.read_bytes()).hexdigest() != expected["sha256"]:
                raise DatasetError(f"corrupt file {path}: sha256 differs from episode.json")


class Dataset:
    """A data set root. ``Dataset(root)`` opens an existing one; ``Dataset.create`` makes one."""

    def __init__(self, root: str | os.PathLike):
        self.root = Path(root)
        meta_path = self.root / "meta.json"
        self.meta = _read_json(meta_path, f"the {FORMAT_NAME} meta file; is {self.root} a "
                                          f"data set root?")
        _check_format(meta_path, self.meta)

    @classmethod
    def create(cls, root: str | os.PathLike, meta: Mapping[str, Any],
               identity: tuple[str, ...] = ("seed", "scale", "config")) -> "Dataset":
        """Create ``root`` with ``meta``, or reopen it if it exists with the same identity keys
        (resuming); a data set made with other identity values is an error, never overwritten."""
        root = Path(root)
        meta_path = root / "meta.json"
        full = {"format": FORMAT_NAME, "version": FORMAT_VERSION,
                "created": _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds"),
                **_json_safe(dict(meta))}
        if meta_path.exists():
            ds = cls(root)
            diff = {k: (ds.meta.get(k), full.get(k)) for k in identity
                    if ds.meta.get(k) != full.get(k)}
            if diff:
                raise DatasetError(f"{meta_path} belongs to another data set (existing vs new: "
                                   f"{diff}); choose another output directory")
            return ds
        root.mkdir(parents=True, exist_ok=True)
        atomic_write_json(meta_path, full)
        return cls(root)

    def update_meta(self, **entries) -> None:
        self.meta.update(_json_safe(entries))
        atomic_write_json(self.root / "meta.json", self.meta)

    def episode_dir(self, split: str, episode_id: str) -> Path:
        if split not in SPLITS:
            raise ValueError(f"split {split!r} is not one of {SPLITS}")
        if not episode_id or "/" in episode_id or episode_id.startswith("."):
            raise ValueError(f"bad episode id {episode_id!r}")
        return self.root / split / episode_id

    def has(self, split: str, episode_id: str) -> bool:
        return (self.episode_dir(split, episode_id) / "episode.json").is_file()

    def write(self, split: str, episode_id: str, record: EpisodeRecord,
              extra: Mapping[str, Any] | None = None) -> EpisodeRef:
        """Write one episode atomically: to a temp dir, fsync, rename into place.

        An existing episode with the same id is kept (a resumed run re-made it identically)."""
        if not isinstance(record, EpisodeRecord):
            raise ValueError(f"Dataset.write: expected an EpisodeRecord, got "
                             f"{type(record).__name__}")
        final = self.episode_dir(split, episode_id)
        final.parent.mkdir(parents=True, exist_ok=True)
        tmp = Path(tempfile.mkdtemp(prefix=f"{TEMP_PREFIX}{episode_id}-", dir=final.parent))
        try:
            files = {"rgb.npz": _write_file(tmp / "rgb.npz",
                                            lambda f: np.savez_compressed(f, rgb=record.rgb))}
            if record.depth is not None:
                depth = np.asarray(record.depth, np.float16)
                files["depth.npz"] = _write_file(tmp / "depth.npz",
                                                 lambda f: np.savez_compressed(f, depth=depth))
            files["states.npz"] = _write_file(
                tmp / "states.npz", lambda f: np.savez_compressed(f, **_states_arrays(record)))
            labels = record.imu_labels if record.imu_labels is not None else record.labels
            info = {
                "format": FORMAT_NAME, "version": FORMAT_VERSION, "id": episode_id,
                "split": split, "task": record.task, "length": record.length,
                "labels": labels, "label_source": record.label_source
                or ("imu" if record.imu_labels else "demonstrator"),
                "demo_labels": record.labels, "imu_labels": record.imu_labels,
                "plan": list(record.plan), "scenario": record.scenario,
                "image_shape": list(record.rgb.shape[1:]), "has_depth": record.depth is not None,
                "objects": sorted(record.object_poses), "imu_hz": record.imu_hz,
                "block_t0": float(record.block_t0),
                "blocks": sorted(record.block_states or {}),
                "meta": {**record.meta, **(extra or {})}, "files": files,
            }
            _write_file(tmp / "episode.json",
                        lambda f: f.write(json.dumps(_json_safe(info), indent=1).encode()))
            _fsync_dir(tmp)
            try:
                os.rename(tmp, final)
            except OSError:
                if not (final / "episode.json").is_file():
                    raise
                shutil.rmtree(tmp)
            _fsync_dir(final.parent)
        except BaseException:
            shutil.rmtree(tmp, ignore_errors=True)
            raise
        return self._ref(final)

    def _ref(self, path: Path) -> EpisodeRef:
        info_path = path / "episode.json"
        info = _read_json(info_path, "an episode written by sil_common.dataset")
        _check_format(info_path, info)
        missing = [k for k in ("id", "split", "task", "length", "labels", "files") if k not in info]
        if missing or len(info.get("labels", "")) != info.get("length"):
            raise DatasetError(f"corrupt file {info_path}: missing keys {missing} or labels "
                               f"length differs from length")
        return EpisodeRef(path, info)

    def episodes(self, split: str | None = None, task: str | None = None) -> list[EpisodeRef]:
        """Refs of the complete episodes of ``split`` (all splits if None: train, val, test),
        sorted by id within a split; temp dirs of interrupted writes are skipped."""
        splits = SPLITS if split is None else (split,)
        if split is not None and split not in SPLITS:
            raise ValueError(f"split {split!r} is not one of {SPLITS}")
        refs = []
        for s in splits:
            d = self.root / s
            if not d.is_dir():
                continue
            for p in sorted(d.iterdir()):
                if p.name.startswith(TEMP_PREFIX) or not p.is_dir():
                    continue
                ref = self._ref(p)
                if task is None or ref.task == task:
                    refs.append(ref)
        return refs

    def clean_temp(self) -> int:
        """Remove temp dirs left by killed writers; call only while no writer runs."""
        n = 0
        for s in SPLITS:
            d = self.root / s
            for p in (d.glob(f"{TEMP_PREFIX}*") if d.is_dir() else ()):
                shutil.rmtree(p, ignore_errors=True) if p.is_dir() else p.unlink()
                n += 1
        for p in self.root.glob(f"{TEMP_PREFIX}*"):
            p.unlink()
            n += 1
        return n

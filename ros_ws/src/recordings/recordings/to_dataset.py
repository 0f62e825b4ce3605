"""Recordings + their labels files -> the demonstration data set format (docs/dataset_format.md).

    python -m recordings.to_dataset RECORDINGS_DIR --out data/recorded-NAME

Every ``<id>.mcap`` with its ``<id>.labels.json`` becomes the episode ``<id>``, written by
``sil_common.dataset.Dataset.write`` (the one writer). What an episode holds comes from the
recording and the labels only: frames, depth, joint positions, the tool pose by forward
kinematics, K from camera_info, T_base_camera from perception's hand-eye calibration
(config/perception.yaml, what the recorded perception used). The scene sidecar
(``<id>.scene.json``) and the operator's file (``<id>.operator.json``) are never read: they
are evaluation truth. So ``scenario`` is empty (nothing about the scene is known without the
simulator), ``object_poses`` is empty (there is no ground truth), and ``plan`` is the order of
the actions in the labels.

A recording that cannot be converted is left out with its reason, each one listed; nothing is
skipped silently. Rerunning skips episodes already written from the same recording and labels
bytes (sha256 in the episode's meta); a data set made from another recordings set, or from
recordings or labels that changed since, is refused.
"""
from __future__ import annotations

import argparse
import hashlib
import json
import sys
import time
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from sil_common import contract, labels as L
from sil_common.dataset import SPLITS, Dataset, DatasetError, EpisodeRecord, assign_splits

from perception.geometry import check_camera_pose, pose_matrix
from recordings.reader import ReadConfig, RecordingError, read_recording

CONVERTER_VERSION = 1
LABEL_SOURCE = "labels_file"
DEFAULT_PERCEPTION_CONFIG = Path("config/perception.yaml")


class ConvertError(ValueError):
    """The run cannot go on (bad output directory, config); one line naming the file."""


@dataclass(frozen=True)
class ConvertConfig:
    camera_position: tuple[float, ...]
    camera_quat: tuple[float, ...]      # xyzw, optical frame in contract.BASE_FRAME
    depth: bool = True
    joint_tolerance_s: float = ReadConfig.joint_tolerance_s
    depth_tolerance_s: float = ReadConfig.depth_tolerance_s

    def __post_init__(self) -> None:
        check_camera_pose("ConvertConfig", self.camera_position, self.camera_quat)
        object.__setattr__(self, "camera_position", tuple(map(float, self.camera_position)))
        object.__setattr__(self, "camera_quat", tuple(map(float, self.camera_quat)))

    def identity(self) -> dict:
        return {"converter_version": CONVERTER_VERSION, **asdict(self)}

    def read_config(self) -> ReadConfig:
        return ReadConfig(joint_tolerance_s=self.joint_tolerance_s,
                          depth_tolerance_s=self.depth_tolerance_s)

    def T_base_camera(self) -> np.ndarray:
        return pose_matrix(self.camera_position, self.camera_quat)


def config_from_perception_yaml(path: Path, **kw) -> ConvertConfig:
    """The camera pose perception was run with (its node's ``ros__parameters``)."""
    import yaml
    path = Path(path)
    try:
        doc = yaml.safe_load(path.read_text())
        params = next(v["ros__parameters"] for v in doc.values()
                      if isinstance(v, dict) and "ros__parameters" in v)
        return ConvertConfig(tuple(params["camera_position"]), tuple(params["camera_quat"]), **kw)
    except OSError as e:
        raise ConvertError(f"{path}: cannot read ({e.strerror or e})") from None
    except (yaml.YAMLError, StopIteration, KeyError, TypeError, AttributeError, ValueError) as e:
        raise ConvertError(f"{path}: no perception camera_position/camera_quat under "
                           f"ros__parameters ({type(e).__name__}: {e})") from None


def sha256(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def plan_from_labels(task: str, per_frame: str) -> list[str]:
    """The task's actions in the order their runs appear (approaches, idle, done dropped)."""
    actions = set(contract.task_spec(task).actions)
    plan = []
    for i, s in enumerate(per_frame):
        if s in actions and (i == 0 or per_frame[i - 1] != s):
            plan.append(s)
    return plan


def split_of_ids(ids_by_task: dict[str, list[str]]) -> dict[str, str]:
    """Per task the make-data proportions (``assign_splits``' counts: 80/10/10, at least one
    val and test from 3 episodes), given out in the order of each id's sha256: the split is
    a function of the set of ids alone, the same on every rerun."""
    out = {}
    for task, ids in ids_by_task.items():
        ranked = sorted(ids, key=lambda i: hashlib.sha256(i.encode()).hexdigest())
        names = sorted(assign_splits(len(ranked), 0), key=SPLITS.index)
        out.update(zip(ranked, names))
    return out


class _Kinematics:
    def __init__(self):
        from dsp_primitives.kinematics import PandaKinematics
        from scipy.spatial.transform import Rotation
        self.k, self.R = PandaKinematics(), Rotation

    def ee_pose(self, joints: np.ndarray) -> np.ndarray:
        out = np.empty((len(joints), 7))
        for i, q in enumerate(joints):
            p, R = self.k.fk(q[:len(contract.ARM_JOINTS)])
            out[i, :3], out[i, 3:] = p, self.R.from_matrix(R).as_quat()
        return out


@dataclass
class Candidate:
    id: str
    mcap: Path
    labels_path: Path
    labels: L.Labels | None = None
    reason: str | None = None


def _candidates(rec_dir: Path) -> list[Candidate]:
    out = []
    for mcap in sorted(rec_dir.glob("*.mcap")):
        c = Candidate(mcap.name.removesuffix(".mcap"), mcap, L.labels_path(mcap))
        if c.id.startswith(".") or not c.id:
            c.reason = "file name is not an episode id"
        elif not c.labels_path.is_file():
            c.reason = f"no labels file {c.labels_path.name} (run the automatic labeller)"
        else:
            try:
                c.labels = L.load(c.labels_path)
                if not c.labels.segments:
                    c.reason = f"{c.labels_path.name}: not labelled (no segments)"
                elif c.labels.recording != mcap.name:
                    c.reason = (f"{c.labels_path.name} was made for {c.labels.recording!r}, "
                                f"not {mcap.name!r}")
            except L.LabelsError as e:
                c.reason = str(e)
        out.append(c)
    return out


def convert_one(c: Candidate, cfg: ConvertConfig, kin: _Kinematics, T_bc: np.ndarray
                ) -> EpisodeRecord:
    """Raises RecordingError / L.LabelsError with the reason to leave it out."""
    rec = read_recording(c.mcap, images=True, depth=cfg.depth, config=cfg.read_config())
    lab = c.labels
    stamps = tuple(int(t) for t in rec.frame_stamps_ns)
    if lab.frame_stamps_ns != stamps:
        if lab.frames != rec.frames:
            what = f"{lab.frames} frames, the recording has {rec.frames}"
        else:
            i = next(k for k, (a, b) in enumerate(zip(lab.frame_stamps_ns, stamps)) if a != b)
            what = f"frame {i} stamp {lab.frame_stamps_ns[i]} ns, the recording's is {stamps[i]} ns"
        raise L.LabelsError(f"{c.labels_path.name} does not match {c.mcap.name}: {what} "
                            f"(labelled before the recording changed? label it again)")
    if rec.task is not None and rec.task != lab.task:
        raise L.LabelsError(f"{c.labels_path.name} says task {lab.task}, the recording's "
                            f"metadata says {rec.task}")
    per_frame = "".join(lab.per_frame())
    sources = lab.sources()
    return EpisodeRecord(
        task=lab.task, scenario={}, plan=plan_from_labels(lab.task, per_frame), labels=per_frame,
        rgb=rec.rgb, stamps=rec.stamps_s, joint_positions=rec.joint_positions,
        ee_pose=kin.ee_pose(rec.joint_positions), object_poses={}, K=rec.camera_info.K,
        T_base_camera=T_bc, depth=rec.depth, label_source=LABEL_SOURCE,
        meta={"source": "recording", "recording": c.mcap.name,
              "labels_file": c.labels_path.name,
              "label_frames_by": {s: sources.count(s) for s in L.SOURCES},
              "camera_frame_id": rec.camera_info.frame_id,
              "recorded_topics": sorted(rec.topics),
              "perceived_pose_frames": int(np.sum(np.isfinite(
                  np.stack([p[:, 0] for p in rec.object_poses.values()])).any(0))),
              "converter_version": CONVERTER_VERSION})


def _existing(ds: Dataset) -> dict[str, object]:
    return {ref.id: ref for ref in ds.episodes()}


def run(rec_dir: Path, out: Path, cfg: ConvertConfig, figures: bool = True,
        progress: bool = True) -> dict:
    t_start = time.monotonic()
    rec_dir, out = Path(rec_dir), Path(out)
    if not rec_dir.is_dir():
        raise ConvertError(f"{rec_dir}: no such recordings directory")
    cands = _candidates(rec_dir)
    if not cands:
        raise ConvertError(f"{rec_dir}: no *.mcap recordings")
    meta = {"seed": None, "scale": "recorded", "source": "recordings",
            "recordings": sorted(c.id for c in cands), "config": cfg.identity()}
    try:
        ds = Dataset.create(out, meta, identity=("source", "recordings", "config"))
    except DatasetError as e:
        raise ConvertError(f"{e} (this directory holds a data set of another recordings set "
                           f"or conversion config)") from None
    ds.clean_temp()
    by_task: dict[str, list[str]] = {}
    for c in cands:
        if c.labels is not None:
            by_task.setdefault(c.labels.task, []).append(c.id)
    splits = split_of_ids(by_task)
    done = _existing(ds)
    kin, T_bc = None, cfg.T_base_camera()
    left_out, written, skipped = [], 0, 0
    from tqdm import tqdm
    for c in tqdm(cands, desc="recordings", unit="rec", file=sys.stderr, disable=not progress):
        if c.reason is not None:
            left_out.append({"recording": c.mcap.name, "reason": c.reason})
            continue
        sums = {"recording_sha256": sha256(c.mcap), "labels_sha256": sha256(c.labels_path)}
        ref = done.get(c.id)
        if ref is not None:
            have = {k: ref.meta.get(k) for k in sums}
            if have != sums or ref.split != splits[c.id]:
                raise ConvertError(
                    f"{ref.path}: made from other contents of {c.mcap.name} or "
                    f"{c.labels_path.name} than are there now (sha256 differs): convert into a "
                    f"new --out, or delete that episode directory to convert it again")
            skipped += 1
            continue
        try:
            kin = kin or _Kinematics()
            record = convert_one(c, cfg, kin, T_bc)
        except (RecordingError, L.LabelsError, ValueError) as e:
            left_out.append({"recording": c.mcap.name, "reason": str(e)})
            continue
        ds.write(splits[c.id], c.id, record, extra=sums)
        written += 1

    from sil_common import dataset_stats
    stats = dataset_stats.compute_stats(ds)
    dataset_stats.write_stats(ds, stats)
    figs = dataset_stats.write_figures(ds) if figures and ds.episodes() else []
    total = stats.get("total", {})
    result = {"sequences": total.get("sequences", 0), "frames": total.get("frames", 0),
              "written": written, "skipped_done": skipped, "left_out": left_out,
              "splits": total.get("splits", {}), "out": str(out),
              "wall_s": round(time.monotonic() - t_start, 2)}
    ds.update_meta(last_run=result)
    result["stats_markdown"] = dataset_stats.stats_markdown(stats)
    result["figures"] = [str(f) for f in figs]
    return result


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description="Recordings + labels files -> a demonstration "
                                             "data set (docs/dataset_format.md).")
    ap.add_argument("recordings", type=Path, help="folder of <id>.mcap + <id>.labels.json")
    ap.add_argument("--out", type=Path, required=True)
    ap.add_argument("--perception-config", type=Path, default=DEFAULT_PERCEPTION_CONFIG,
                    help="perception's YAML with the camera pose (hand-eye calibration)")
    ap.add_argument("--no-depth", action="store_true")
    ap.add_argument("--no-figures", action="store_true")
    a = ap.parse_args(argv)
    try:
        cfg = config_from_perception_yaml(a.perception_config, depth=not a.no_depth)
        res = run(a.recordings, a.out, cfg, figures=not a.no_figures)
    except (ConvertError, ValueError) as e:
        print(f"to_dataset: {e}", file=sys.stderr)
        return 2
    print(res.pop("stats_markdown"))
    for f in res.pop("figures"):
        print(f"figure: {f}")
    for lo in res["left_out"]:
        print(f"left out {lo['recording']}: {lo['reason']}")
    print(json.dumps({k: res[k] for k in ("sequences", "frames", "left_out", "out", "wall_s",
                                          "written", "skipped_done", "splits")}))
    return 0


if __name__ == "__main__":
    sys.exit(main())

"""Automatic per-frame action labels of a recording, from what the robot records (ROS-free).

Inputs per colour frame: the joint positions (the tool point by forward kinematics, the gripper
width from the finger joints) and the object poses perception reported (NaN when not seen). No
simulator, no scene file, no operator notes.

The rules reproduce the scripted demonstrator's labelling (sim_bridge.demonstrator):

* Manipulation (C, ABC, ABCD, ABCDEF). Every closing of the gripper on something is one action.
  Which action: the object whose grasp point the tool is nearest when the fingers close (last
  perceived pose before the closing; the gripper width is the fallback when none was seen), and
  where it is taken: the cup released inside the cabinet is D, elsewhere A; the ball released
  over the cup is C, elsewhere B; the handle pulled toward +y (the door's opening direction) is
  E, the other way F. The action's symbol starts where its final descent to the grasp starts
  (the slowest frame at about the pre-grasp height while the tool is above the grasp point:
  the pause there may be too short to be still), and lasts through grasp, carry, release and
  the retreat (up, and out of the cabinet when released inside it). The approach symbol
  (contract.APPROACH_OF) covers the frames before: from the end of the previous action's
  retreat, or for the first action from the arm's first motion. Frames before that are ``_``;
  after the last action ``#`` if the task's goal holds on the perceived scene, else ``_``.
* BLOCKS. The block's letter from the moment the lift starts after the fingers closed on it until
  the hand starts to rise after letting it go; ``_`` otherwise. Which block: the one nearest the
  tool when the fingers close.

The goal is judged on a memory of the scene: each object's last perceived pose, since a shut
door or a cup's walls hide objects; a ball released over the cup and not seen again since lies
in the cup, and travels with it when the cup is carried.

    python -m recordings.autolabel RECORDINGS_DIR [--task T]

labels every ``*.mcap`` under the directory into its ``<name>.labels.json``, keeping every frame
a person labelled (sil_common.labels.merge_auto), and prints one JSON line.
"""
from __future__ import annotations

import argparse
import json
import sys
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from sil_common import contract
from sil_common import labels as L
from sil_common import scene_layout as S


@dataclass(frozen=True)
class LabellerConfig:
    #: Width drop below the fully open width that counts as the fingers closing (m).
    close_drop: float = 0.004
    #: Width rise above the closed width that counts as the fingers opening (m).
    open_rise: float = 0.004
    #: A grasp that closes below this width holds nothing (m).
    empty_width: float = 0.005
    #: Tool displacement from rest that marks the start of a motion (m).
    onset_m: float = 0.002
    #: Tool speed below which the tool counts as still (m/s).
    still_speed: float = 0.01
    #: Height above the grasp point where the final, vertical descent onto it begins (m).
    pre_grasp: float = 0.06
    #: Horizontal distance from the grasp point within which the tool counts as above it (m).
    column_radius: float = 0.02
    #: Speed under which a retreat has come to its end (m/s).
    stop_speed: float = 0.03
    #: How far the tool must have risen after a release before its retreat can end (m).
    retreat_rise: float = 0.04
    #: A grasp point farther than this from the tool is not the object grasped (m).
    grasp_radius: float = 0.06
    #: Horizontal distance tool - cup within which a released ball goes into the cup (m).
    over_cup: float = 0.03
    #: Sideways handle travel that tells opening from closing (m).
    door_travel: float = 0.02
    #: Door closed: handle within this distance (y) of its closed position (m).
    door_closed_tol: float = 0.02

    def __post_init__(self) -> None:
        for name, value in self.__dict__.items():
            if not (isinstance(value, (int, float)) and np.isfinite(value) and value > 0):
                raise ValueError(f"LabellerConfig.{name} must be a finite number > 0, got "
                                 f"{value!r}")


# ----------------------------------------------------------------------------------------------
# Signals
# ----------------------------------------------------------------------------------------------


def gripper_width(joint_positions) -> np.ndarray:
    """(T,) finger opening: the sum of the two finger joints (contract.FINGER_JOINTS)."""
    q = np.asarray(joint_positions, float)
    if q.ndim != 2 or q.shape[1] != len(contract.ARM_JOINTS) + len(contract.FINGER_JOINTS):
        raise ValueError(f"joint_positions must be (T, 9), got {q.shape}")
    return q[:, 7] + q[:, 8]


_KIN = None


def tool_positions(joint_positions) -> np.ndarray:
    """(T, 3) tool point (contract.EE_FRAME) in the base frame by forward kinematics."""
    global _KIN
    if _KIN is None:
        from dsp_primitives.kinematics import PandaKinematics
        _KIN = PandaKinematics()
    q = np.asarray(joint_positions, float)
    return np.array([_KIN.fk(row[:7])[0] for row in q]).reshape(-1, 3)


def _speed(P: np.ndarray, t: np.ndarray) -> np.ndarray:
    """Backward-difference tool speed per frame (m/s); frame 0 is still."""
    v = np.zeros(len(P))
    if len(P) > 1:
        dt = np.maximum(np.diff(t), 1e-6)
        v[1:] = np.linalg.norm(np.diff(P, axis=0), axis=1) / dt
    return v


@dataclass(frozen=True)
class Grasp:
    close: int              # first frame of the closing
    open: int | None        # first frame of the opening (None: still closed at the end)
    width: float            # the width the fingers closed to (m)


def find_grasps(width, cfg: LabellerConfig = LabellerConfig()) -> list[Grasp]:
    """Closings of the fingers on something, each with its opening."""
    w = np.asarray(width, float)
    out, i, T = [], 1, len(w)
    while i < T:
        ref = np.max(w[max(0, i - 3):i])
        if w[i] < ref - cfg.close_drop:
            c = i
            # the closed width: where the fingers stop moving
            j = c
            while j + 1 < T and abs(w[j + 1] - w[j]) > 2e-4:
                j += 1
            closed = float(np.min(w[c:j + 1]))
            k = j
            while k < T and w[k] <= closed + cfg.open_rise:
                closed = min(closed, float(w[k]))
                k += 1
            opened = k if k < T else None
            if closed >= cfg.empty_width:
                out.append(Grasp(c, opened, closed))
            if opened is None:
                break
            # past the opening, once the fingers stop
            i = opened
            while i + 1 < T and w[i + 1] > w[i] + 2e-4:
                i += 1
            i += 1
        else:
            i += 1
    return out


def _onset(P: np.ndarray, rest: int, cfg: LabellerConfig, stop: int | None = None) -> int:
    """First frame of the motion that leaves the rest position at frame ``rest``: the frame
    before the tool is first ``onset_m`` away (the motion began between the two)."""
    stop = len(P) if stop is None else stop
    d = np.linalg.norm(P[rest:stop] - P[rest], axis=1)
    moved = np.flatnonzero(d > cfg.onset_m)
    if not len(moved):
        return stop
    return max(rest, rest + int(moved[0]) - 1)


def _descent_start(P: np.ndarray, v: np.ndarray, close: int, lo: int,
                   cfg: LabellerConfig) -> int:
    """The frame the final move onto the grasp begins: the slowest frame at about the
    pre-grasp height while the tool stays above the grasp point (the last still one, where it
    pauses). The pause there can be shorter than a frame (or absent, when the last leg of the
    approach already goes down), so its speed need not fall under ``still_speed``; going only
    by speed would then run back through the whole approach. Without such a column (the tool
    came in sideways) the speed minimum before the descent decides."""
    dz = P[:close + 1, 2] - P[close, 2]
    horiz = np.linalg.norm(P[:close + 1, :2] - P[close, :2], axis=1)
    k = close
    while k > lo and horiz[k - 1] <= cfg.column_radius and dz[k - 1] <= 1.5 * cfg.pre_grasp:
        k -= 1
    top = np.arange(k, close + 1)
    top = top[dz[top] >= 0.5 * cfg.pre_grasp]
    if len(top):
        still = top[v[top] < cfg.still_speed]
        return int(still[-1] if len(still) else top[np.argmin(v[top])])
    return _speed_minimum_before(v, close, lo, cfg)


def _speed_minimum_before(v: np.ndarray, close: int, lo: int, cfg: LabellerConfig) -> int:
    """Going back from the closing, past the pause at the grasp point and through the
    descent, to the speed minimum before it."""
    j = close
    while j > lo and v[j] < cfg.still_speed:
        j -= 1
    peak = v[j]
    while j > lo and v[j - 1] >= v[j]:
        j -= 1
        peak = max(peak, v[j])
    while j > lo and v[j] >= cfg.still_speed and (v[j - 1] < v[j] or v[j] > 0.3 * peak):
        j -= 1
    return j


def _retreat_end(P: np.ndarray, v: np.ndarray, opened: int, hi: int,
                 cfg: LabellerConfig) -> int:
    """The first frame after the retreat from a release: the tool has risen, is out of the
    cabinet, and has stopped (or slowed to a speed minimum before the next motion)."""
    z0 = P[opened, 2]
    out_x = S.CAB_FRONT - 0.02
    j = opened + 1
    while j < hi:
        up = P[j, 2] - z0 >= cfg.retreat_rise and P[j, 0] <= out_x
        if up and (v[j] < cfg.stop_speed or (j + 1 < hi and v[j + 1] > v[j])):
            return j
        j += 1
    return hi


# ----------------------------------------------------------------------------------------------
# The scene as perceived, with memory
# ----------------------------------------------------------------------------------------------


def _clean_poses(object_poses, T: int) -> dict[str, np.ndarray]:
    out = {}
    for name, arr in (object_poses or {}).items():
        a = np.asarray(arr, float)
        if a.ndim != 2 or a.shape[0] != T or a.shape[1] < 3:
            raise ValueError(f"object_poses[{name!r}] must be (T={T}, 7), got {a.shape}")
        a = a[:, :3].copy()
        a[~np.all(np.isfinite(a), axis=1)] = np.nan
        out[name] = a
    return out


def _last_seen(pos: np.ndarray | None, before: int, after: int = 0) -> np.ndarray | None:
    """The last finite position in frames [after, before), or None."""
    if pos is None:
        return None
    seen = np.flatnonzero(np.isfinite(pos[after:before, 0]))
    return pos[after + seen[-1]].copy() if len(seen) else None


def _median_seen(pos: np.ndarray | None, start: int, stop: int) -> np.ndarray | None:
    if pos is None:
        return None
    w = pos[start:stop]
    w = w[np.isfinite(w[:, 0])]
    return np.median(w, axis=0) if len(w) else None


def _grasp_point(name: str, pos: np.ndarray) -> np.ndarray:
    """Where the tool closes on ``name`` lying at ``pos`` (perception's reference point)."""
    if name == "cup":       # the cup pose is its bottom centre; it is grasped near the rim
        return pos + (0.0, 0.0, S.CUP_HEIGHT - 0.02)
    if name == "handle":    # the handle pose is the bar's centre; the fingers close nearer
        return np.array([S.HANDLE_GRASP_X, pos[1], pos[2]])
    if name.startswith("block_"):
        return pos + (0.0, 0.0, S.BLOCK_HEIGHT / 2 - 0.015)
    return pos


#: The width the fingers close to on each manipulation object (m): the fallback identity when
#: perception saw none of them near the tool.
CLOSED_WIDTH = {"ball": 2 * S.BALL_RADIUS, "cup": S.CUP_OUTER, "handle": S.HANDLE_SIZE_YZ[0]}


def _first_seen(pos: np.ndarray | None, after: int) -> np.ndarray | None:
    if pos is None:
        return None
    seen = np.flatnonzero(np.isfinite(pos[after:, 0]))
    return pos[after + seen[0]].copy() if len(seen) else None


def _grasped_object(candidates, poses, P, g: Grasp, lo: int, cfg: LabellerConfig,
                    use_width: bool) -> str | None:
    """The object held: its grasp point at the tool where the fingers closed (as last seen
    before), or where they opened (as first seen after: the hand hid it on the way there)."""
    dist, unseen = {}, []
    for name in candidates:
        pos = poses.get(name)
        before = _last_seen(pos, g.close + 1, lo)
        if before is None:
            before = _last_seen(pos, g.close + 1)
        after = _first_seen(pos, g.open) if g.open is not None else None
        ds = [float(np.linalg.norm(_grasp_point(name, before) - P[g.close]))] \
            if before is not None else []
        if after is not None:
            ds.append(float(np.linalg.norm(_grasp_point(name, after) - P[g.open])))
        if ds:
            dist[name] = min(ds)
        if before is None:
            unseen.append(name)
    best = min(dist, key=dist.get) if dist else None
    if best is not None and dist[best] <= cfg.grasp_radius:
        return best
    if use_width:
        return min(candidates, key=lambda n: abs(CLOSED_WIDTH.get(n, np.inf) - g.width))
    if len(unseen) == 1:    # nothing seen there, and one object never seen before: that one
        return unseen[0]
    return best


# ----------------------------------------------------------------------------------------------
# Labelling
# ----------------------------------------------------------------------------------------------


def _check_inputs(task, stamps_s, joint_positions, width):
    contract.task_spec(task)
    t = np.asarray(stamps_s, float).ravel()
    q = np.asarray(joint_positions, float)
    w = np.asarray(width, float).ravel()
    T = len(t)
    if T == 0:
        raise ValueError("no frames")
    if q.shape != (T, 9):
        raise ValueError(f"joint_positions must be (T={T}, 9), got {q.shape}")
    if w.shape != (T,):
        raise ValueError(f"gripper_width must be (T={T},), got {w.shape}")
    if not (np.all(np.isfinite(t)) and np.all(np.isfinite(q)) and np.all(np.isfinite(w))):
        raise ValueError("stamps, joint positions and gripper width must be finite")
    if np.any(np.diff(t) <= 0):
        raise ValueError("stamps must increase")
    return t, q, w


def label_episode(task: str, stamps_s, joint_positions, gripper_width, object_poses,
                  config: LabellerConfig = LabellerConfig()) -> list[str]:
    """One symbol per frame (contract.MANIP_SYMBOLS, or contract.BLOCK_SYMBOLS for BLOCKS)."""
    t, q, w = _check_inputs(task, stamps_s, joint_positions, gripper_width)
    return label_tool_path(task, t, tool_positions(q), w, object_poses, config)


def label_tool_path(task: str, stamps_s, tool, gripper_width, object_poses,
                    config: LabellerConfig = LabellerConfig()) -> list[str]:
    """As label_episode, from the tool point path (T, 3) instead of the joint positions."""
    t = np.asarray(stamps_s, float).ravel()
    P = np.asarray(tool, float).reshape(-1, 3)
    w = np.asarray(gripper_width, float).ravel()
    if not len(t) == len(P) == len(w):
        raise ValueError(f"stamps ({len(t)}), tool path ({len(P)}) and gripper width ({len(w)}) "
                         f"must have one row per frame")
    poses = _clean_poses(object_poses, len(t))
    if task == "BLOCKS":
        return _label_blocks(t, P, w, poses, config)
    return _label_manip(task, t, P, w, poses, config)


def _label_blocks(t, P, w, poses, cfg) -> list[str]:
    T = len(t)
    out = [contract.NO_ACTION] * T
    letter_of = {f"block_{c}": k for k, c in contract.BLOCK_COLOURS.items()}
    lo = 0
    for g in find_grasps(w, cfg):
        name = _grasped_object(contract.BLOCK_OBJECTS, poses, P, g, lo, cfg, use_width=False)
        stop = T if g.open is None else g.open
        start = _onset(P, g.close, cfg, stop)
        end = T if g.open is None else _onset(P, g.open, cfg)
        if name is not None and start < end:
            out[start:end] = [letter_of[name]] * (end - start)
        lo = end
    return out


def _label_manip(task, t, P, w, poses, cfg) -> list[str]:
    T = len(t)
    spec = contract.task_spec(task)
    v = _speed(P, t)
    grasps = find_grasps(w, cfg)
    objects = [n for n in contract.MANIP_OBJECTS
               if n != "handle" or any(a in spec.actions for a in "EF")]
    out = [contract.NO_ACTION] * T
    scene = _Scene(poses, T)
    prev_end = None
    for k, g in enumerate(grasps):
        lo = 0 if prev_end is None else prev_end
        name = _grasped_object(objects, poses, P, g, lo, cfg, use_width=True)
        if name is None:
            continue
        hi = T if k + 1 == len(grasps) else grasps[k + 1].close
        release = g.open if g.open is not None else T - 1
        symbol = _which_action(name, spec.actions, P, g, release, scene, cfg)
        start = _descent_start(P, v, g.close, lo, cfg)
        end = T if g.open is None else _retreat_end(P, v, g.open, hi, cfg)
        scene.moved(name, P, g, release)
        if prev_end is None:
            first = _onset(P, 0, cfg, start)
            prev_end = min(first, start)
        out[prev_end:start] = [contract.APPROACH_OF[symbol]] * (start - prev_end)
        out[start:end] = [symbol] * (end - start)
        prev_end = end
    if prev_end is not None and prev_end < T and scene.goal(task, cfg):
        out[prev_end:] = [contract.TERMINAL] * (T - prev_end)
    return out


def _which_action(name, allowed, P, g: Grasp, release: int, scene: "_Scene",
                  cfg: LabellerConfig) -> str:
    if name == "cup":
        x, y, _ = P[release]
        options = ("D", "A") if S.CAB_INTERIOR.contains(x, y) else ("A", "D")
    elif name == "ball":
        cup = scene.position("cup", release)
        over = cup is not None and np.hypot(*(P[release, :2] - cup[:2])) <= cfg.over_cup
        options = ("C", "B") if over else ("B", "C")
    else:
        dy = P[release, 1] - P[g.close, 1]
        if abs(dy) >= cfg.door_travel:
            options = ("E", "F") if dy > 0 else ("F", "E")
        else:
            handle = scene.position("handle", g.close)
            mid = S.DOOR_Y_CLOSED + S.HANDLE_DY + 0.5 * S.DOOR_TRAVEL
            options = ("F", "E") if handle is not None and handle[1] > mid else ("E", "F")
    return next((a for a in options if a in allowed), options[0])


class _Scene:
    """Each object's position as last perceived, plus what releases imply for unseen objects."""

    def __init__(self, poses: dict, T: int):
        self.poses, self.T = poses, T
        self.ball_in_cup_since: int | None = None     # release frame of the ball into the cup
        self.ball_moved_after: int | None = None      # the cup moved with the ball in it

    def position(self, name: str, before: int) -> np.ndarray | None:
        return _last_seen(self.poses.get(name), before + 1)

    def moved(self, name: str, P: np.ndarray, g: Grasp, release: int) -> None:
        if name == "ball":
            cup = self.position("cup", release)
            inside = cup is not None and np.hypot(*(P[release, :2] - cup[:2])) <= 0.03
            self.ball_in_cup_since = release if inside else None
        elif name == "cup" and self.ball_in_cup_since is not None:
            self.ball_moved_after = release

    def goal(self, task: str, cfg: LabellerConfig) -> bool:
        T = self.T
        cup = _last_seen(self.poses.get("cup"), T)
        cup_inside = cup is not None and bool(S.CAB_INTERIOR.contains(cup[0], cup[1])) \
            and -0.01 < cup[2] < S.CAB_HEIGHT
        ball_in_cup = self._ball_in_cup(cup)
        if task == "C":
            return ball_in_cup
        if task == "ABC":
            return ball_in_cup and cup is not None and not cup_inside
        if task == "ABCD":
            return ball_in_cup and cup_inside
        handle = _last_seen(self.poses.get("handle"), T)
        closed = handle is not None and \
            abs(handle[1] - (S.DOOR_Y_CLOSED + S.HANDLE_DY)) <= cfg.door_closed_tol
        return ball_in_cup and cup_inside and closed

    def _ball_in_cup(self, cup) -> bool:
        if cup is None:
            return False
        ball_pos = self.poses.get("ball")
        since = self.ball_in_cup_since
        after = 0 if since is None else since + 1
        seen = _last_seen(ball_pos, self.T, after)
        if seen is not None:
            if self.ball_moved_after is not None and since is not None:
                # seen only before the cup was carried with it: where is it now?
                later = _last_seen(ball_pos, self.T, self.ball_moved_after + 1)
                if later is None:
                    return True
                seen = later
            d = seen - cup
            inner = S.CUP_OUTER / 2 - S.CUP_WALL
            return bool(np.hypot(d[0], d[1]) < inner and S.CUP_WALL < d[2] < S.CUP_HEIGHT)
        return since is not None


# ----------------------------------------------------------------------------------------------
# Recordings
# ----------------------------------------------------------------------------------------------


def label_recording(path, task: str | None = None,
                    config: LabellerConfig = LabellerConfig()) -> L.Labels:
    """Labels (every segment by "auto") of the recording at ``path``. The task: ``task``, or
    the one the recorder stored in the recording's "run" metadata."""
    from recordings.reader import read_recording
    rec = read_recording(path, images=False)
    task = task or rec.task
    if task is None:
        raise ValueError(f"{path}: the recording names no task (recorder run_info); give --task")
    symbols = label_episode(task, rec.stamps_s, rec.joint_positions, rec.gripper_width,
                            rec.object_poses, config)
    return L.Labels(Path(path).name, task, tuple(int(s) for s in rec.frame_stamps_ns),
                    L.segments_from_frames(symbols, ["auto"] * len(symbols)))


def relabel(path: Path, task: str | None = None,
            config: LabellerConfig = LabellerConfig()) -> dict:
    """Label one recording into its labels file, keeping what a person labelled there."""
    path = Path(path)
    auto = label_recording(path, task, config)
    out = L.labels_path(path)
    existing = L.load(out) if out.exists() else None
    merged = L.merge_auto(existing, auto)
    L.save(out, merged)
    person = sum(by == "person" for by in merged.sources())
    return {"recording": path.name, "task": merged.task, "frames": merged.frames,
            "person_frames": person,
            "compact": "".join(s.symbol for s in L.segments_from_frames(
                merged.per_frame(), ["auto"] * merged.frames))}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m recordings.autolabel",
                                 description="Label every recording in a directory.")
    ap.add_argument("recordings", help="directory with <id>.mcap recordings")
    ap.add_argument("--task", default=None, help="task of every recording (default: the one "
                    "each recording's metadata names)")
    args = ap.parse_args(argv)
    if args.task is not None and args.task not in contract.TASKS:
        print(f"error: --task {args.task!r} is not one of {', '.join(contract.ALL_TASKS)}",
              file=sys.stderr)
        return 2
    root = Path(args.recordings)
    if not root.is_dir():
        print(f"error: {root}: not a directory", file=sys.stderr)
        return 2
    from tqdm import tqdm
    done, errors = [], []
    for path in tqdm(sorted(root.glob("*.mcap")), desc="recordings", file=sys.stderr):
        try:
            done.append(relabel(path, args.task))
        except (ValueError, OSError) as e:
            errors.append(f"{path.name}: {e}")
            print(f"error: {e}", file=sys.stderr)
    print(json.dumps({"dir": str(root), "labelled": len(done), "errors": errors,
                      "person_frames": sum(d["person_frames"] for d in done),
                      "recordings": done}))
    return 1 if errors else 0


if __name__ == "__main__":
    sys.exit(main())

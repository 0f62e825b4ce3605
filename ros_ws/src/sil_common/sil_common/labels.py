"""Per-frame action labels of a recording, as segments, and the rule that keeps a person's work.

A labels file sits next to its recording (``<name>.mcap`` -> ``<name>.labels.json``) and covers
the recording's colour frames ``0 .. frames-1`` with contiguous segments ``[start, end)``, each
with one symbol of the task's table and who set it: ``"auto"`` (the automatic labeller) or
``"person"`` (the labelling page). Frames are counted in the recording's colour-image order;
``frame_stamps_ns`` ties the file to the recording, so labels made for another recording, or for
a recording that changed, are refused instead of silently shifted.

The automatic labeller may rewrite only frames that no person labelled (``merge_auto``): a
correction made by hand is never lost to a re-run. Files are written whole (temp file + rename).
"""
from __future__ import annotations

import json
import os
from dataclasses import dataclass, field
from pathlib import Path

from sil_common import contract

FORMAT = "sil-labels"
VERSION = 1
SOURCES = ("auto", "person")
SUFFIX = ".labels.json"


class LabelsError(ValueError):
    """A labels file that cannot be used; the message names the file and the field."""


@dataclass(frozen=True)
class Segment:
    start: int          # first frame
    end: int            # one past the last frame
    symbol: str
    by: str = "auto"    # "auto" | "person"

    def __post_init__(self) -> None:
        if not (isinstance(self.start, int) and isinstance(self.end, int)
                and 0 <= self.start < self.end):
            raise LabelsError(f"segment [{self.start}, {self.end}) is empty or negative")
        if self.by not in SOURCES:
            raise LabelsError(f"segment by {self.by!r}: must be one of {SOURCES}")


@dataclass(frozen=True)
class Labels:
    recording: str                      # the recording's file name (not a path)
    task: str                           # a contract.TASKS name
    frame_stamps_ns: tuple[int, ...]    # each colour frame's header stamp
    segments: tuple[Segment, ...] = field(default_factory=tuple)

    def __post_init__(self) -> None:
        if self.task not in contract.TASKS:
            raise LabelsError(f"task {self.task!r} is not one of {sorted(contract.TASKS)}")
        n = len(self.frame_stamps_ns)
        if n == 0:
            raise LabelsError("no frames")
        if any(b <= a for a, b in zip(self.frame_stamps_ns, self.frame_stamps_ns[1:])):
            raise LabelsError("frame_stamps_ns must increase")
        symbols = set(contract.TASKS[self.task].table.symbols)
        at = 0
        for s in self.segments:
            if s.start != at:
                raise LabelsError(f"segments must tile the frames: expected a segment at frame "
                                  f"{at}, got [{s.start}, {s.end})")
            if s.symbol not in symbols:
                raise LabelsError(f"segment [{s.start}, {s.end}): symbol {s.symbol!r} is not in "
                                  f"the {self.task} table")
            at = s.end
        if self.segments and at != n:
            raise LabelsError(f"segments end at frame {at}, the recording has {n} frames")

    @property
    def frames(self) -> int:
        return len(self.frame_stamps_ns)

    def per_frame(self) -> list[str]:
        """One symbol per frame; raises when the file has no segments yet."""
        if not self.segments:
            raise LabelsError(f"{self.recording}: not labelled")
        return [s.symbol for s in self.segments for _ in range(s.end - s.start)]

    def sources(self) -> list[str]:
        return [s.by for s in self.segments for _ in range(s.end - s.start)]


def segments_from_frames(symbols, sources) -> tuple[Segment, ...]:
    """Runs of equal (symbol, source) as segments."""
    symbols, sources = list(symbols), list(sources)
    if len(symbols) != len(sources):
        raise LabelsError(f"{len(symbols)} symbols for {len(sources)} sources")
    out, start = [], 0
    for i in range(1, len(symbols) + 1):
        if i == len(symbols) or (symbols[i], sources[i]) != (symbols[start], sources[start]):
            out.append(Segment(start, i, symbols[start], sources[start]))
            start = i
    return tuple(out)


def merge_auto(existing: Labels | None, auto: Labels) -> Labels:
    """``auto`` (every segment by "auto") with each frame a person labelled in ``existing`` kept
    as the person left it. ``existing`` must belong to the same recording."""
    if existing is None or all(s.by == "auto" for s in existing.segments):
        return auto     # nothing a person set: the labeller's own earlier output goes
    if existing.frame_stamps_ns != auto.frame_stamps_ns:
        raise LabelsError(f"{existing.recording}: the labels on disk were made for other frames "
                          f"({existing.frames} frames) than the recording has ({auto.frames})")
    syms, srcs = auto.per_frame(), auto.sources()
    for i, (sym, by) in enumerate(zip(existing.per_frame(), existing.sources())):
        if by == "person":
            syms[i], srcs[i] = sym, "person"
    return Labels(auto.recording, auto.task, auto.frame_stamps_ns, segments_from_frames(syms, srcs))


def labels_path(recording: Path) -> Path:
    """``<dir>/<name>.mcap`` -> ``<dir>/<name>.labels.json``."""
    recording = Path(recording)
    return recording.with_name(recording.name.removesuffix(".mcap") + SUFFIX)


def to_dict(labels: Labels) -> dict:
    return {"format": FORMAT, "version": VERSION, "recording": labels.recording,
            "task": labels.task, "frames": labels.frames,
            "frame_stamps_ns": list(labels.frame_stamps_ns),
            "segments": [{"start": s.start, "end": s.end, "symbol": s.symbol, "by": s.by}
                         for s in labels.segments]}


def from_dict(d: object, what: str = "labels") -> Labels:
    """Checks every field; LabelsError names ``what`` and the field."""
    if not isinstance(d, dict):
        raise LabelsError(f"{what}: expected a JSON object")
    if d.get("format") != FORMAT or d.get("version") != VERSION:
        raise LabelsError(f"{what}: format {d.get('format')!r} version {d.get('version')!r}, "
                          f"expected {FORMAT!r} version {VERSION}")
    try:
        stamps = tuple(int(t) for t in d["frame_stamps_ns"])
        if d.get("frames") != len(stamps):
            raise LabelsError(f"frames {d.get('frames')!r} but {len(stamps)} frame_stamps_ns")
        segs = tuple(Segment(int(s["start"]), int(s["end"]), str(s["symbol"]), str(s["by"]))
                     for s in d["segments"])
        return Labels(str(d["recording"]), str(d["task"]), stamps, segs)
    except LabelsError as e:
        raise LabelsError(f"{what}: {e}") from None
    except (KeyError, TypeError, ValueError) as e:
        raise LabelsError(f"{what}: missing or malformed field ({type(e).__name__}: {e})") from None


def load(path: Path) -> Labels:
    path = Path(path)
    try:
        d = json.loads(path.read_text())
    except OSError as e:
        raise LabelsError(f"{path}: cannot read ({e.strerror or e})") from None
    except (UnicodeDecodeError, json.JSONDecodeError) as e:
        raise LabelsError(f"{path}: not a JSON labels file ({e})") from None
    return from_dict(d, str(path))


def save(path: Path, labels: Labels) -> None:
    path = Path(path)
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    tmp.write_text(json.dumps(to_dict(labels), indent=1) + "\n")
    os.replace(tmp, path)

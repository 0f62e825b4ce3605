"""The labelling page: a person checks and corrects the per-frame action labels of recordings.

    sil-label recordings/ [--port 8765] [--host 127.0.0.1] [--task ABC]

A stdlib HTTP server on one folder of recordings (``*.mcap``). The page (``label_page/``, served
from here, nothing fetched from elsewhere) shows a recording's colour frames with its symbol
timeline and writes ``<name>.labels.json`` next to the recording (sil_common.labels). Every frame a
person sets is saved ``by="person"``, and the automatic labeller keeps those frames
(``sil_common.labels.merge_auto``).

The server is the guard of the file on disk: it refuses labels that do not belong to the
recording's frames, it refuses to overwrite a labels file it cannot read or one that changed since
the page loaded it, and it marks as the person's every frame whose symbol differs from the file
on disk, whatever the page claims. No rclpy here: the recording is read by
``sil_common.recording_reader``, the converter's reader, so the page refuses what the data set
would refuse of its frames (a truncated file, a camera gap, stamps going back).
"""
from __future__ import annotations

import argparse
import hashlib
import json
import sys
import threading
from collections import OrderedDict
from dataclasses import dataclass
from http import HTTPStatus
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from pathlib import Path
from urllib.parse import parse_qs, urlsplit

import cv2
import numpy as np

from sil_common import contract
from sil_common import labels as L
from sil_common import recording_reader as R
from sil_common.recording_reader import RecordingError

PAGE_DIR = Path(__file__).with_name("label_page")
PAGE_TYPES = {".html": "text/html; charset=utf-8", ".js": "text/javascript; charset=utf-8",
              ".css": "text/css; charset=utf-8"}
MAX_BODY = 16 << 20   # a labels file of a long recording is well under 1 MB
UNLABELLED_NOTE = ("not labelled yet: every frame starts as '_' (no action); frames you leave "
                   "untouched are saved as automatic '_' and the automatic labeller may replace "
                   "them")


class PageError(ValueError):
    """A request the server refuses; ``status`` is the HTTP status it answers with."""

    def __init__(self, status: int, message: str):
        super().__init__(message)
        self.status = status


@dataclass(frozen=True)
class Frames:
    """A recording's colour frames, in recorded order, as the page serves them: the stamps as
    Python ints, since they go into labels files and JSON."""

    stamps_ns: tuple[int, ...]
    rgb: np.ndarray             # (T, H, W, 3) uint8
    task: str | None            # the task the recorder's metadata names, if any

    @property
    def fps(self) -> float:
        if len(self.stamps_ns) < 2:
            return contract.CAMERA_HZ
        dt = float(np.median(np.diff(np.asarray(self.stamps_ns, np.int64)))) * 1e-9
        return 1.0 / dt if dt > 0 else contract.CAMERA_HZ


def read_frames(path: Path) -> Frames:
    """Every colour frame of an MCAP recording; RecordingError names the file and the problem."""
    fr = R.read_frames(path)
    return Frames(tuple(int(t) for t in fr.frame_stamps_ns), fr.rgb, fr.task)


def check_matches(labels: L.Labels, name: str, frames: Frames, what: str) -> None:
    """LabelsError unless ``labels`` were made for this recording's frames."""
    if labels.recording != name:
        raise L.LabelsError(f"{what}: recording {labels.recording!r}, expected {name!r}")
    if labels.frames != len(frames.stamps_ns):
        raise L.LabelsError(f"{what}: frames {labels.frames}, the recording has "
                            f"{len(frames.stamps_ns)}")
    for i, (a, b) in enumerate(zip(labels.frame_stamps_ns, frames.stamps_ns)):
        if a != b:
            raise L.LabelsError(f"{what}: frame_stamps_ns[{i}] is {a}, the recording's frame "
                                f"{i} has stamp {b}")


def task_tables() -> dict:
    """Each task with its symbols in table order and their meanings, for the page."""
    out = {}
    for name, spec in contract.TASKS.items():
        meaning = contract.BLOCK_MEANING if spec.table is contract.BLOCK_TABLE \
            else contract.MANIP_MEANING
        out[name] = {"description": spec.description, "goal": spec.goal,
                     "table": spec.table.name,
                     "symbols": [{"symbol": s, "meaning": meaning[s]}
                                 for s in spec.table.symbols]}
    return out


def _for_page(labels: L.Labels) -> dict:
    # Stamps travel as strings: wall-clock nanoseconds exceed a JavaScript number's 53-bit
    # integer range and would come back rounded (and be refused as another recording's).
    d = L.to_dict(labels)
    d["frame_stamps_ns"] = [str(t) for t in d["frame_stamps_ns"]]
    return d


def _revision(path: Path) -> str | None:
    try:
        return hashlib.sha256(path.read_bytes()).hexdigest()[:16]
    except FileNotFoundError:
        return None


class LabelApp:
    """What the HTTP handler serves, for one folder of recordings; usable without HTTP."""

    def __init__(self, folder: Path, default_task: str | None = None, cache_size: int = 2):
        self.folder = Path(folder)
        if not self.folder.is_dir():
            raise RecordingError(f"{self.folder}: not a folder of recordings")
        if default_task is not None and default_task not in contract.TASKS:
            raise ValueError(f"task {default_task!r} is not one of {sorted(contract.TASKS)}")
        self.default_task = default_task
        self._cache: OrderedDict = OrderedDict()
        self._cache_size = max(1, cache_size)
        self._lock = threading.Lock()        # decoding and saving, one at a time
        self._png: dict = {}

    def recordings(self) -> list[dict]:
        out = []
        for p in sorted(self.folder.glob("*.mcap")):
            lp = L.labels_path(p)
            state = "unlabelled"
            if lp.exists():
                try:
                    srcs = set(L.load(lp).sources())
                    state = "person" if "person" in srcs else "auto" if srcs else "unlabelled"
                except L.LabelsError:
                    state = "unreadable labels"
            out.append({"name": p.name, "bytes": p.stat().st_size, "labels": state})
        return out

    def path_of(self, name: str | None) -> Path:
        if not name or "/" in name or "\\" in name or name.startswith(".") \
                or not name.endswith(".mcap"):
            raise PageError(HTTPStatus.BAD_REQUEST,
                            f"recording {name!r}: expected the file name of a .mcap in the folder")
        p = self.folder / name
        if not p.is_file():
            raise PageError(HTTPStatus.NOT_FOUND, f"no recording {name!r} in {self.folder}")
        return p

    def frames(self, name: str) -> Frames:
        p = self.path_of(name)
        st = p.stat()
        key = (name, st.st_mtime_ns, st.st_size)
        with self._lock:
            if key in self._cache:
                self._cache.move_to_end(key)
                return self._cache[key]
            try:
                fr = read_frames(p)
            except RecordingError as e:
                raise PageError(HTTPStatus.UNPROCESSABLE_ENTITY, str(e)) from None
            self._cache[key] = fr
            while len(self._cache) > self._cache_size:
                old, _ = self._cache.popitem(last=False)
                self._png = {k: v for k, v in self._png.items() if k[0] != old}
            return fr

    def frame_png(self, name: str, index: str | int | None) -> bytes:
        fr = self.frames(name)
        try:
            i = int(index)
        except (TypeError, ValueError):
            raise PageError(HTTPStatus.BAD_REQUEST, f"frame index {index!r} is not an integer")
        if not 0 <= i < len(fr.stamps_ns):
            raise PageError(HTTPStatus.NOT_FOUND, f"{name}: no frame {i} (it has "
                            f"{len(fr.stamps_ns)}: 0..{len(fr.stamps_ns) - 1})")
        p = self.path_of(name)
        st = p.stat()
        key = ((name, st.st_mtime_ns, st.st_size), i)
        if key not in self._png:
            ok, buf = cv2.imencode(".png", np.ascontiguousarray(fr.rgb[i][..., ::-1]))
            if not ok:
                raise PageError(HTTPStatus.INTERNAL_SERVER_ERROR, f"{name}: frame {i}: PNG "
                                f"encoding failed")
            self._png[key] = buf.tobytes()
        return self._png[key]

    def view(self, name: str) -> dict:
        """Everything the page shows of one recording except the images."""
        p = self.path_of(name)
        fr = self.frames(name)
        lp = L.labels_path(p)
        labels, error, task_from = None, "", "none"
        revision = _revision(lp)
        if revision is not None:
            try:
                labels = L.load(lp)
                check_matches(labels, name, fr, lp.name)
            except L.LabelsError as e:
                labels, error = None, (f"{e}. The page starts unlabelled and will not overwrite "
                                       f"{lp.name}: move it away to label this recording")
        if labels is not None:
            task, task_from = labels.task, "labels file"
        elif fr.task is not None:
            task, task_from = fr.task, "recording"
        elif self.default_task is not None:
            task, task_from = self.default_task, "--task"
        else:
            task = None
        st = p.stat()
        return {"name": name, "frames": len(fr.stamps_ns),
                "stamps_ns": [str(t) for t in fr.stamps_ns],
                "fps": fr.fps, "width": int(fr.rgb.shape[2]), "height": int(fr.rgb.shape[1]),
                "task": task, "task_from": task_from, "tasks": task_tables(),
                "labels": _for_page(labels) if labels is not None and labels.segments else None,
                "labels_file": lp.name, "revision": revision,
                "note": "" if labels is not None and labels.segments else UNLABELLED_NOTE,
                "error": error, "frame_version": f"{st.st_mtime_ns}-{st.st_size}"}

    def save(self, name: str, payload: object) -> dict:
        """Writes the page's labels next to the recording; PageError when refused."""
        p = self.path_of(name)
        fr = self.frames(name)
        if not isinstance(payload, dict) or "labels" not in payload:
            raise PageError(HTTPStatus.BAD_REQUEST, "expected a JSON object with 'labels' and "
                            "'base_revision'")
        what = "labels sent by the page"
        try:
            new = L.from_dict(payload["labels"], what)
            check_matches(new, name, fr, what)
            if not new.segments:
                raise L.LabelsError(f"{what}: segments is empty")
        except L.LabelsError as e:
            raise PageError(HTTPStatus.BAD_REQUEST, str(e)) from None
        lp = L.labels_path(p)
        with self._lock:
            revision = _revision(lp)
            if revision != payload.get("base_revision"):
                raise PageError(HTTPStatus.CONFLICT,
                                f"{lp.name} changed on disk since the page loaded it; reload the "
                                f"page (these edits were not saved)")
            n = len(fr.stamps_ns)
            base_syms, base_srcs = [contract.NO_ACTION] * n, ["auto"] * n
            if revision is not None:
                try:
                    old = L.load(lp)
                    check_matches(old, name, fr, lp.name)
                except L.LabelsError as e:
                    raise PageError(HTTPStatus.CONFLICT, f"{e}; {lp.name} is not overwritten: "
                                    f"move it away to label this recording") from None
                if old.task != new.task:
                    raise PageError(HTTPStatus.BAD_REQUEST, f"{what}: task {new.task!r}, "
                                    f"{lp.name} is for task {old.task!r}")
                if old.segments:
                    base_syms, base_srcs = old.per_frame(), old.sources()
            syms, srcs = new.per_frame(), new.sources()
            # A frame whose symbol differs from the file on disk was set by the person, and a
            # frame a person set stays theirs: the automatic labeller must never win over it.
            for i in range(n):
                if syms[i] != base_syms[i] or base_srcs[i] == "person":
                    srcs[i] = "person"
            out = L.Labels(name, new.task, fr.stamps_ns, L.segments_from_frames(syms, srcs))
            L.save(lp, out)
            revision = _revision(lp)
        return {"ok": True, "file": lp.name, "revision": revision, "labels": _for_page(out),
                "person_frames": srcs.count("person")}


class Handler(BaseHTTPRequestHandler):
    app: LabelApp           # set on the subclass make_server builds
    quiet = True
    server_version = "sil-label"

    def log_message(self, fmt, *args):
        if not self.quiet:
            super().log_message(fmt, *args)

    def _send(self, status: int, body: bytes, ctype: str, cache: str = "no-store") -> None:
        self.send_response(status)
        self.send_header("Content-Type", ctype)
        self.send_header("Content-Length", str(len(body)))
        self.send_header("Cache-Control", cache)
        self.end_headers()
        self.wfile.write(body)

    def _json(self, status: int, obj: object) -> None:
        self._send(status, json.dumps(obj).encode(), "application/json")

    def _route(self, method: str) -> None:
        url = urlsplit(self.path)
        q = {k: v[-1] for k, v in parse_qs(url.query).items()}
        try:
            if method == "GET" and url.path in ("/", "/index.html"):
                self._static("index.html")
            elif method == "GET" and url.path.startswith("/static/"):
                self._static(url.path.removeprefix("/static/"))
            elif method == "GET" and url.path == "/api/recordings":
                self._json(200, {"folder": self.app.folder.name or str(self.app.folder),
                                 "recordings": self.app.recordings()})
            elif method == "GET" and url.path == "/api/recording":
                self._json(200, self.app.view(q.get("name")))
            elif method == "GET" and url.path == "/api/frame":
                # The URL carries the recording's version, so a frame never changes under it.
                self._send(200, self.app.frame_png(q.get("name"), q.get("i")), "image/png",
                           "max-age=86400, immutable")
            elif method == "POST" and url.path == "/api/labels":
                self._json(200, self.app.save(q.get("name"), self._body()))
            else:
                raise PageError(HTTPStatus.NOT_FOUND, f"no {method} {url.path}")
        except PageError as e:
            self._json(e.status, {"error": str(e)})

    def _body(self) -> object:
        try:
            n = int(self.headers.get("Content-Length", ""))
        except ValueError:
            raise PageError(HTTPStatus.LENGTH_REQUIRED, "Content-Length missing") from None
        if n > MAX_BODY:
            raise PageError(HTTPStatus.REQUEST_ENTITY_TOO_LARGE, f"body of {n} bytes is over "
                            f"{MAX_BODY}")
        try:
            return json.loads(self.rfile.read(n))
        except (UnicodeDecodeError, json.JSONDecodeError) as e:
            raise PageError(HTTPStatus.BAD_REQUEST, f"body is not JSON ({e})") from None

    def _static(self, name: str) -> None:
        f = PAGE_DIR / name
        if "/" in name or name.startswith(".") or f.suffix not in PAGE_TYPES or not f.is_file():
            raise PageError(HTTPStatus.NOT_FOUND, f"no page file {name!r}")
        self._send(200, f.read_bytes(), PAGE_TYPES[f.suffix])

    def do_GET(self):
        self._route("GET")

    def do_POST(self):
        self._route("POST")


def make_server(folder: Path, host: str = "127.0.0.1", port: int = 8765,
                default_task: str | None = None, quiet: bool = True) -> ThreadingHTTPServer:
    """The page's server on ``host:port`` (port 0: a free one); call serve_forever()."""
    app = LabelApp(folder, default_task)
    handler = type("LabelHandler", (Handler,), {"app": app, "quiet": quiet})
    server = ThreadingHTTPServer((host, port), handler)
    server.daemon_threads = True
    return server


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="sil-label", description=__doc__.split("\n\n")[0])
    ap.add_argument("recordings", type=Path, help="folder of <id>.mcap recordings")
    ap.add_argument("--port", type=int, default=8765, help="TCP port (0: any free one)")
    ap.add_argument("--host", default="127.0.0.1",
                    help="address to listen on (the page has no login: keep it local)")
    ap.add_argument("--task", choices=sorted(contract.TASKS),
                    help="task of recordings that name none (else the page asks)")
    ap.add_argument("--verbose", action="store_true", help="log every request")
    a = ap.parse_args(argv)
    try:
        server = make_server(a.recordings, a.host, a.port, a.task, quiet=not a.verbose)
    except (RecordingError, OSError) as e:
        print(f"sil-label: {e}", file=sys.stderr)
        return 2
    host, port = server.server_address[:2]
    n = len(list(a.recordings.glob("*.mcap")))
    print(f"sil-label: {n} recordings in {a.recordings}; open http://{host}:{port}/ "
          f"(ctrl+c stops)", flush=True)
    try:
        server.serve_forever()
    except KeyboardInterrupt:
        pass
    finally:
        server.server_close()
    return 0


if __name__ == "__main__":
    sys.exit(main())

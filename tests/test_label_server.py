"""The labelling page's server without a browser: listing, frames, labels, saving, and every
refusal (labels of other frames, a stale or unreadable file on disk, a broken recording), through
its HTTP API from urllib against the server running in a thread."""
import json
import os
import subprocess
import sys
import threading
import urllib.error
import urllib.request
from pathlib import Path

import cv2
import numpy as np
import pytest

from label_fixtures import auto_labels, frame, stamps, write_recording
from sil_common import labels as L
from sil_tools.label_server import PAGE_DIR, make_server, read_frames, RecordingError

BIN = Path(sys.executable).parent


@pytest.fixture
def serve():
    servers = []

    def start(folder, **kw):
        srv = make_server(folder, "127.0.0.1", 0, **kw)
        threading.Thread(target=srv.serve_forever, args=(0.05,), daemon=True).start()
        servers.append(srv)
        return f"http://127.0.0.1:{srv.server_address[1]}"

    yield start
    for s in servers:
        s.shutdown()
        s.server_close()


def call(url, body=None):
    """(status, decoded body): JSON as an object, anything else as bytes."""
    data = None if body is None else json.dumps(body).encode()
    req = urllib.request.Request(url, data=data, method="GET" if body is None else "POST",
                                 headers={"Content-Type": "application/json"})
    try:
        with urllib.request.urlopen(req, timeout=30) as r:
            status, ctype, raw = r.status, r.headers["Content-Type"], r.read()
    except urllib.error.HTTPError as e:
        status, ctype, raw = e.code, e.headers["Content-Type"], e.read()
    return status, (json.loads(raw) if ctype == "application/json" else raw)


@pytest.fixture
def folder(tmp_path):
    p = write_recording(tmp_path / "ep1.mcap", 30, task="C")
    L.save(L.labels_path(p), auto_labels("ep1.mcap", 30, "5_,10H,10C,5#"))
    write_recording(tmp_path / "ep2.mcap", 12, task=None)
    return tmp_path


def payload(view, segments, task=None, changes=None):
    labels = {"format": "sil-labels", "version": 1, "recording": view["name"],
              "task": task or view["task"], "frames": view["frames"],
              "frame_stamps_ns": view["stamps_ns"], "segments": segments}
    labels.update(changes or {})
    return {"labels": labels, "base_revision": view["revision"]}


def test_read_frames_decodes_every_colour_frame_in_order(tmp_path):
    fr = read_frames(write_recording(tmp_path / "a.mcap", 9, task="BLOCKS"))
    assert fr.stamps_ns == stamps(9) and fr.task == "BLOCKS" and fr.fps == pytest.approx(10.0)
    assert fr.rgb.shape == (9, 128, 128, 3)
    assert all(np.array_equal(fr.rgb[k], frame(k)) for k in range(9))
    assert read_frames(write_recording(tmp_path / "b.mcap", 3, task=None)).task is None


def test_lists_recordings_and_serves_page_frames_and_labels(folder, serve):
    url = serve(folder)
    st, d = call(url + "/api/recordings")
    assert st == 200
    assert [(r["name"], r["labels"]) for r in d["recordings"]] == [("ep1.mcap", "auto"),
                                                                  ("ep2.mcap", "unlabelled")]
    st, v = call(url + "/api/recording?name=ep1.mcap")
    assert st == 200 and v["frames"] == 30 and v["task"] == "C" and v["task_from"] == "labels file"
    # Stamps as strings: exact, where JavaScript numbers would round them.
    assert v["stamps_ns"] == [str(t) for t in stamps(30)]
    assert [(s["start"], s["end"], s["symbol"], s["by"]) for s in v["labels"]["segments"]] == [
        (0, 5, "_", "auto"), (5, 15, "H", "auto"), (15, 25, "C", "auto"), (25, 30, "#", "auto")]
    assert v["error"] == "" and v["note"] == "" and v["revision"]
    meanings = {e["symbol"]: e["meaning"] for e in v["tasks"]["C"]["symbols"]}
    assert meanings["H"] == "approach ball" and meanings["#"] == "terminal / done"
    assert [e["symbol"] for e in v["tasks"]["BLOCKS"]["symbols"]] == list("BRYGP_")
    for k in (0, 17, 29):
        st, png = call(url + f"/api/frame?name=ep1.mcap&i={k}")
        img = cv2.imdecode(np.frombuffer(png, np.uint8), cv2.IMREAD_COLOR)[..., ::-1]
        assert st == 200 and np.array_equal(img, frame(k))
    st, e = call(url + "/api/frame?name=ep1.mcap&i=30")
    assert st == 404 and "no frame 30" in e["error"]
    st, html = call(url + "/")
    assert st == 200 and b'src="/static/app.js"' in html and b"/static/style.css" in html
    for name in ("app.js", "style.css"):
        assert call(url + "/static/" + name)[0] == 200
    # Nothing is fetched from elsewhere: no absolute URL in any page file.
    for f in PAGE_DIR.iterdir():
        assert "http:" not in f.read_text() and "https:" not in f.read_text(), f.name


def test_save_marks_changed_frames_by_person_and_auto_relabel_keeps_them(folder, serve):
    url = serve(folder)
    _, v = call(url + "/api/recording?name=ep1.mcap")
    # The page claims "auto" for a segment it changed: the server still records the person.
    segs = [{"start": 0, "end": 5, "symbol": "_", "by": "auto"},
            {"start": 5, "end": 12, "symbol": "H", "by": "auto"},
            {"start": 12, "end": 25, "symbol": "C", "by": "auto"},
            {"start": 25, "end": 30, "symbol": "#", "by": "auto"}]
    st, r = call(url + "/api/labels?name=ep1.mcap", payload(v, segs))
    assert st == 200 and r["person_frames"] == 3 and r["revision"] != v["revision"]
    on_disk = L.load(folder / "ep1.labels.json")
    assert on_disk.frame_stamps_ns == stamps(30)
    assert [(s.start, s.end, s.symbol, s.by) for s in on_disk.segments] == [
        (0, 5, "_", "auto"), (5, 12, "H", "auto"), (12, 15, "C", "person"),
        (15, 25, "C", "auto"), (25, 30, "#", "auto")]
    # A later save that says nothing about frames 12..14 keeps them the person's.
    _, v = call(url + "/api/recording?name=ep1.mcap")
    segs[0]["by"] = "person"
    st, r = call(url + "/api/labels?name=ep1.mcap", payload(v, segs))
    assert st == 200 and r["person_frames"] == 8
    relabelled = L.merge_auto(L.load(folder / "ep1.labels.json"),
                              auto_labels("ep1.mcap", 30, "8_,10H,8C,4#"))
    assert relabelled.per_frame() == list("_" * 8 + "H" * 4 + "C" * 3 + "H" * 3 + "C" * 8 + "#" * 4)
    assert relabelled.sources()[:5] == ["person"] * 5 and relabelled.sources()[12:15] == \
        ["person"] * 3 and set(relabelled.sources()[15:]) == {"auto"}


def test_unlabelled_recording_starts_as_no_action_and_saves_a_new_file(folder, serve):
    url = serve(folder)
    _, v = call(url + "/api/recording?name=ep2.mcap")
    assert v["labels"] is None and v["revision"] is None and "not labelled yet" in v["note"]
    assert v["task"] is None and v["task_from"] == "none"   # neither file nor option names it
    segs = [{"start": 0, "end": 4, "symbol": "_", "by": "auto"},
            {"start": 4, "end": 12, "symbol": "B", "by": "person"}]
    st, r = call(url + "/api/labels?name=ep2.mcap", payload(v, segs, task="BLOCKS"))
    assert st == 200, r
    saved = L.load(folder / "ep2.labels.json")
    assert saved.task == "BLOCKS" and saved.sources() == ["auto"] * 4 + ["person"] * 8
    # A default task from the command line names it for recordings whose file does not.
    (folder / "ep2.labels.json").unlink()
    _, v = call(serve(folder, default_task="ABC") + "/api/recording?name=ep2.mcap")
    assert (v["task"], v["task_from"]) == ("ABC", "--task")


@pytest.mark.parametrize("change, words", [
    ({"frames": 29, "frame_stamps_ns": [str(t) for t in stamps(29)],
      "segments": [{"start": 0, "end": 29, "symbol": "H", "by": "person"}]},
     "frames 29, the recording has 30"),
    ({"frame_stamps_ns": [str(t) for t in stamps(30)[:3]] + [str(stamps(30)[3] + 1)]
      + [str(t) for t in stamps(30)[4:]]}, "frame_stamps_ns[3]"),
    ({"recording": "ep2.mcap"}, "recording 'ep2.mcap', expected 'ep1.mcap'"),
    ({"segments": [{"start": 0, "end": 30, "symbol": "R", "by": "person"}]},
     "symbol 'R' is not in the C table"),
    ({"segments": [{"start": 0, "end": 20, "symbol": "_", "by": "person"}]},
     "segments end at frame 20"),
    ({"segments": [{"start": 0, "end": 30, "symbol": "_", "by": "robot"}]},
     "segment by 'robot'"),
    ({"segments": []}, "segments is empty"),
    ({"task": "BLOCKS", "segments": [{"start": 0, "end": 30, "symbol": "_", "by": "person"}]},
     "task 'BLOCKS', ep1.labels.json is for task 'C'"),
])
def test_labels_that_do_not_fit_are_refused_and_the_file_is_kept(folder, serve, change, words):
    url = serve(folder)
    before = (folder / "ep1.labels.json").read_bytes()
    _, v = call(url + "/api/recording?name=ep1.mcap")
    body = payload(v, [{"start": 0, "end": 30, "symbol": "H", "by": "person"}], changes=change)
    st, r = call(url + "/api/labels?name=ep1.mcap", body)
    assert st == 400 and words in r["error"], r
    assert (folder / "ep1.labels.json").read_bytes() == before


def test_stale_page_and_unusable_file_on_disk_are_not_overwritten(folder, serve):
    url = serve(folder)
    _, v = call(url + "/api/recording?name=ep1.mcap")
    one = [{"start": 0, "end": 30, "symbol": "H", "by": "person"}]
    # Someone else (the automatic labeller) rewrote the file after the page loaded it.
    L.save(folder / "ep1.labels.json", auto_labels("ep1.mcap", 30, "10_,10H,10C"))
    before = (folder / "ep1.labels.json").read_bytes()
    st, r = call(url + "/api/labels?name=ep1.mcap", payload(v, one))
    assert st == 409 and "changed on disk since the page loaded it" in r["error"]
    assert (folder / "ep1.labels.json").read_bytes() == before
    # Labels on disk made for other frames: shown as an error, never overwritten.
    L.save(folder / "ep1.labels.json",
           L.Labels("ep1.mcap", "C", tuple(t + 5 for t in stamps(30))))
    before = (folder / "ep1.labels.json").read_bytes()
    _, v = call(url + "/api/recording?name=ep1.mcap")
    assert "frame_stamps_ns[0]" in v["error"] and "will not overwrite" in v["error"]
    assert v["labels"] is None
    st, r = call(url + "/api/labels?name=ep1.mcap", payload(v, one))
    assert st == 409 and "is not overwritten" in r["error"]
    (folder / "ep1.labels.json").write_text("{not json")
    _, v = call(url + "/api/recording?name=ep1.mcap")
    assert "not a JSON labels file" in v["error"]
    st, r = call(url + "/api/labels?name=ep1.mcap", payload(v, one))
    assert st == 409 and (folder / "ep1.labels.json").read_text() == "{not json"
    assert not [p for p in folder.iterdir() if p.name.endswith(".tmp")]


def test_broken_or_missing_recordings_give_clear_errors(tmp_path, serve):
    good = write_recording(tmp_path / "good.mcap", 20).read_bytes()
    (tmp_path / "cut.mcap").write_bytes(good[: len(good) // 2])   # a killed recorder
    (tmp_path / "text.mcap").write_text("hello")
    write_recording(tmp_path / "nocam.mcap", 5, topic="/camera/other")
    # Refused as the data set converter refuses it: the page reads with the same reader.
    write_recording(tmp_path / "gap.mcap", frame_stamps=stamps(5) + (stamps(9)[-1],))
    url = serve(tmp_path)
    for name, status, words in [
            ("cut.mcap", 422, "cut.mcap: truncated MCAP (no footer"),
            ("text.mcap", 422, "text.mcap: not an MCAP file"),
            ("nocam.mcap", 422, "nocam.mcap: topic /camera/color/image_raw [sensor_msgs/msg/"
                                "Image] is missing (recorded topics: /camera/other, /other)"),
            ("gap.mcap", 422, "gap.mcap: camera gap of 0.400 s after frame 4"),
            ("gone.mcap", 404, "no recording 'gone.mcap'"),
            ("../good.mcap", 400, "expected the file name of a .mcap"),
            (None, 400, "expected the file name")]:
        q = "" if name is None else f"?name={name}"
        st, r = call(url + "/api/recording" + q)
        assert st == status and words in r["error"], (name, r)
    st, r = call(url + "/api/labels?name=cut.mcap", {"labels": {}})
    assert st == 422 and "truncated" in r["error"]
    st, r = call(url + "/api/nothing")
    assert st == 404
    with pytest.raises(RecordingError, match="no such recording"):
        read_frames(tmp_path / "gone.mcap")


def test_cli_entry_point_runs_and_refuses_a_missing_folder(tmp_path):
    exe = BIN / "sil-label"
    env = {"PATH": "/usr/bin:/bin", "HOME": str(tmp_path)}
    r = subprocess.run([str(exe), "--help"], capture_output=True, text=True, timeout=60,
                       cwd=tmp_path, env=env)
    assert r.returncode == 0 and "--port" in r.stdout and "--host" in r.stdout, r.stderr
    r = subprocess.run([str(exe), str(tmp_path / "none")], capture_output=True, text=True,
                       timeout=60, cwd=tmp_path, env=env)
    assert r.returncode == 2 and "none: not a folder of recordings" in r.stderr
    assert os.access(exe, os.X_OK)

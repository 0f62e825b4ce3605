"""The labels-file core: tiling checks, the person-wins merge, and errors that name the file."""
import json

import pytest

from sil_common import labels as L

STAMPS = tuple(range(0, 100_000_000, 10_000_000))     # 10 frames at 10 Hz


def lab(spec, stamps=STAMPS, task="C"):
    """spec: [(n, symbol, by), ...] in frame order."""
    segs, at = [], 0
    for n, sym, by in spec:
        segs.append(L.Segment(at, at + n, sym, by))
        at += n
    return L.Labels("ep.mcap", task, stamps, tuple(segs))


def test_a_person_s_frames_survive_an_automatic_relabel():
    person = lab([(3, "H", "auto"), (4, "C", "person"), (3, "#", "auto")])
    auto = lab([(5, "H", "auto"), (5, "C", "auto")])
    merged = L.merge_auto(person, auto)
    assert merged.per_frame() == list("HHHCCCCCCC")
    assert merged.sources() == ["auto"] * 3 + ["person"] * 4 + ["auto"] * 3
    assert [(s.start, s.end, s.symbol, s.by) for s in merged.segments] == [
        (0, 3, "H", "auto"), (3, 7, "C", "person"), (7, 10, "C", "auto")]
    assert L.merge_auto(None, auto) is auto


def test_merge_refuses_labels_of_other_frames():
    other = lab([(9, "H", "person")], stamps=STAMPS[:9])
    with pytest.raises(L.LabelsError, match="other frames"):
        L.merge_auto(other, lab([(10, "H", "auto")]))
    # Labels nobody touched are the labeller's own: a relabel of other frames replaces them.
    untouched = lab([(9, "H", "auto")], stamps=STAMPS[:9])
    fresh = lab([(10, "C", "auto")])
    assert L.merge_auto(untouched, fresh) is fresh


@pytest.mark.parametrize("spec, match", [
    ([(3, "H", "auto"), (3, "C", "auto")], "end at frame 6"),
    ([(10, "Q", "auto")], "not in the C table"),
    ([(10, "H", "robot")], "must be one of"),
])
def test_bad_segments_are_refused(spec, match):
    with pytest.raises(L.LabelsError, match=match):
        lab(spec)


def test_round_trip_and_file_errors(tmp_path):
    path = L.labels_path(tmp_path / "ep.mcap")
    assert path.name == "ep.labels.json"
    good = lab([(4, "H", "auto"), (6, "C", "person")])
    L.save(path, good)
    assert L.load(path) == good
    d = json.loads(path.read_text())
    d["frames"] = 11
    path.write_text(json.dumps(d))
    with pytest.raises(L.LabelsError, match=r"ep\.labels\.json: frames 11"):
        L.load(path)
    path.write_bytes(b"\xff\xfe garbage")
    with pytest.raises(L.LabelsError, match="not a JSON labels file"):
        L.load(path)
    del d["segments"]
    d["frames"] = 10
    path.write_text(json.dumps(d))
    with pytest.raises(L.LabelsError, match="missing or malformed field"):
        L.load(path)
    with pytest.raises(L.LabelsError, match="cannot read"):
        L.load(tmp_path / "none.labels.json")

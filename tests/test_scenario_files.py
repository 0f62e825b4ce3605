"""Bad scenario files: each is one ValueError line that names the file and the field, which the
sim bridge logs before it exits with code 2 (a bad file; the launcher does not respawn it)."""
import pytest

from sim_bridge.scenario import load
from sim_bridge.sim_bridge_node import SimBridgeConfig, load_scenario

GOOD_OBJECTS = "objects:\n  cup: {region: front}\n  ball: {region: front}\n"


@pytest.mark.parametrize("name, content, match", [
    ("s.yaml", b"task: C\nobjects:\n  cup: {}\n  ball: {region: front}\n",
     r"placement of 'cup' must be a mapping with a 'region'"),
    ("s.yaml", b"task: C\nobjects:\n  cup: {x: 0.4}\n  ball: {region: front}\n",
     r"placement of 'cup' must be a mapping with a 'region'"),
    ("s.yaml", b"task: C\nevents: 5\n" + GOOD_OBJECTS.encode(),
     r"'events' must be a list of events, got 5"),
    ("s.yaml", b"task: C\nevents: {at: 1}\n" + GOOD_OBJECTS.encode(), r"'events' must be a list"),
    ("s.yaml", bytes(range(128, 256)) * 4, r"is not UTF-8 text \(byte 0"),
    ("s.json", bytes(range(255, 127, -1)), r"is not UTF-8 text"),
    ("s.json", b'{"task": "C", "objects": {"cup": {"region": "front"}', r"is not valid json"),
    ("s.yaml", b"task: [C]\n" + GOOD_OBJECTS.encode(), r"malformed \(TypeError"),
])
def test_bad_scenario_files_are_one_line_naming_file_and_field(tmp_path, name, content, match):
    path = tmp_path / name
    path.write_bytes(content)
    with pytest.raises(ValueError, match=match) as err:
        load(path)
    text = str(err.value)
    assert text.startswith(f"scenario file {path}") and "\n" not in text, text


def test_the_bridge_scenario_loader_raises_only_value_error(tmp_path):
    path = tmp_path / "s.yaml"
    path.write_bytes(b"task: C\nevents: 5\n" + GOOD_OBJECTS.encode())
    # The node catches ValueError (logs it, exits 2); nothing else may leak out of loading.
    with pytest.raises(ValueError, match="'events' must be a list"):
        load_scenario(SimBridgeConfig(task="C", scenario=str(path)))
    path.write_bytes(b"task: C\n" + GOOD_OBJECTS.encode())
    assert load_scenario(SimBridgeConfig(task="C", scenario=str(path))).task == "C"

"""Permanent failures end the launch and are named: exit code 2 (a bad config or file) is never
respawned, a node that has used up its restarts ends the graph, and the launcher prints the
failing node's first error line."""
import sys
import textwrap

import pytest

from ros_fixtures.graph import alive
from sil_tools.launcher import ErrorWatch, launch_errors
from test_launcher_graph import launch  # noqa: F401 - the fixture launch_text builds on

pytestmark = pytest.mark.ros

# What a node built on run_node prints for a bad model file, then its exit code 2.
BAD_FILE = ("import sys; print('[INFO] [1.0] [loader]: loading'); "
            "print('[ERROR] [1.5] [loader]: cannot load the model: m.pt is corrupt'); "
            "print('[INFO] [1.6] [loader]: shutting down'); sys.exit(2)")
CRASH = "import sys; print('starting', flush=True); raise RuntimeError('boom ' + sys.argv[1])"
SLEEP = "import time; print('up', flush=True); time.sleep(120)"


@pytest.fixture
def launch_text(launch, tmp_path):
    """The launcher graph tests' fixture, on a description given as text."""
    def start(text, *args):
        desc = tmp_path / "l.yaml"
        desc.write_text(textwrap.dedent(text))
        return launch(desc, *args)
    return start


def test_exit_code_2_is_not_respawned_and_its_error_line_is_printed(launch_text):
    g = launch_text(f"""
        nodes:
          - name: sleeper
            executable: ["{sys.executable}", "-c", "{SLEEP}"]
          - name: loader
            executable: ["{sys.executable}", "-c", "{BAD_FILE}"]
            respawn: true
            respawn_delay: 0.0
        """)
    assert g.stop(None, timeout=60) == 1     # ends by itself, with the sleeper still running
    text = g.text()
    assert text.count("[launcher] started loader") == 1 and "respawning" not in text
    assert "loader (pid" in text and "exited with exit code 2: a bad configuration or file, " \
        "not respawned" in text
    assert launch_errors(text) == ["loader failed (exit code 2): cannot load the model: m.pt is "
                                   "corrupt"]
    assert "loader is required: shutting down" in text and "sending SIGINT to sleeper" in text
    assert not g.leftover_pids(), text


def test_restarts_used_up_end_the_graph_and_an_optional_node_does_not(launch_text):
    g = launch_text(f"""
        nodes:
          - name: sleeper
            executable: ["{sys.executable}", "-c", "{SLEEP}"]
          - name: optional
            executable: ["{sys.executable}", "-c", "import sys; sys.exit(4)"]
            required: false
          - name: crasher
            executable: ["{sys.executable}", "-c", "{CRASH}", "now"]
            respawn: true
            respawn_delay: 0.2
            respawn_max: 2
        """)
    assert g.stop(None, timeout=60) == 1
    text = g.text()
    assert text.count("[crasher] starting") == 3
    assert "(RuntimeError: boom now); respawning in 0.2 s (restart 2)" in text
    assert "exited with exit code 1: no restarts left (2)" in text
    errors = launch_errors(text)
    assert "crasher failed (exit code 1): RuntimeError: boom now" in errors
    # The optional node's failure is reported but does not end the graph; the crasher's does.
    assert any(e.startswith("optional failed (exit code 4)") for e in errors)
    assert "optional is required" not in text and "crasher is required: shutting down" in text
    assert text.index("optional failed") < text.index("crasher is required")
    assert not g.leftover_pids(), text


def test_a_required_node_ending_cleanly_ends_the_graph_with_0(launch_text):
    g = launch_text(f"""
        nodes:
          - name: sleeper
            executable: ["{sys.executable}", "-c", "{SLEEP}"]
          - name: oneshot
            executable: ["{sys.executable}", "-c", "print('done')"]
        """)
    assert g.stop(None, timeout=60) == 0
    text = g.text()
    assert "oneshot is required: shutting down" in text and not launch_errors(text)
    pid = g.started_pids()["sleeper"][0]
    assert not alive(pid)


def test_error_watch_names_the_cause():
    w = ErrorWatch()
    for line in ["[INFO] [1.0] [n]: up", "[WARN] [1.1] [n]: slow",
                 "[FATAL] [2.0] [n]: node crashed:",
                 "Traceback (most recent call last):", '  File "x.py", line 1, in <module>',
                 "    f()", "KeyError: 'region'", "[ERROR] [3.0] [n]: a later error"]:
        w.feed(line)
    assert w.cause() == "node crashed: KeyError: 'region'"
    w = ErrorWatch()
    for line in ["Traceback (most recent call last):", '  File "x.py", line 1', "KeyError: 'x'", "",
                 "During handling of the above exception, another exception occurred:", "",
                 "Traceback (most recent call last):", '  File "y.py", line 2',
                 "ModuleNotFoundError: No module named 'sil_common'"]:
        w.feed(line)
    assert w.cause() == "ModuleNotFoundError: No module named 'sil_common'"
    w = ErrorWatch()
    w.feed("bye")
    assert w.cause() is None

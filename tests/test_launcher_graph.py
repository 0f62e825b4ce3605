"""The launcher running real node processes: parameters, log prefixes, respawn after kill -9,
ordered shutdown with escalation, and no process left behind."""
import os
import signal
import sys
import textwrap
import time

import pytest

from ros_fixtures.graph import FIXTURES, LaunchedGraph, alive, unique_domain_id

pytestmark = pytest.mark.ros


@pytest.fixture
def launch(request):
    graphs = []

    def start(description, *args):
        g = LaunchedGraph(description, *args, domain_id=unique_domain_id(request.node.name))
        graphs.append(g)
        return g

    yield start
    for g in graphs:
        g.kill_everything()


def assert_all_gone(g):
    assert not g.leftover_pids(), g.text()


def test_params_prefixes_respawn_and_ordered_shutdown(launch):
    g = launch(FIXTURES / "demo_launch.yaml", "-p", "talker.rate_hz:=20", "text:=from-cli")
    # YAML file (size) + launch argument (text) + command-line override given as an int (rate).
    g.wait_for(r"^\[talker\] .*talker started rate_hz=20.0 text=from-cli size=32x24$")
    g.wait_for(r"^\[listener\] .*heard 'from-cli \d+'")
    g.wait_for(r"^\[listener\] .*image \d+ shape=\(24, 32, 3\)")

    pid = g.started_pids()["talker"][0]
    os.kill(pid, signal.SIGKILL)
    g.wait_for(rf"^\[launcher\] talker \(pid {pid}\) died with signal SIGKILL; respawning in "
               rf"0.5 s \(restart 1\)")
    new_pid = int(g.wait_for(r"^\[launcher\] started talker pid (\d+) \(restart 1\)")[0].group(1))
    assert new_pid != pid and not alive(pid)
    g.wait_for(r"talker started rate_hz=20.0", count=2)
    before = len(g.wait_for(r"^\[listener\] .*heard"))
    g.wait_for(r"^\[listener\] .*heard", count=before + 1)  # the respawned talker is heard

    assert g.stop(signal.SIGINT) == 0
    text = g.text()
    assert "[launcher] sending SIGINT to listener, talker" in text  # reverse start order
    assert "sending SIGTERM" not in text and "Traceback" not in text
    assert "[launcher] talker stopped (0)" in text and "[launcher] listener stopped (0)" in text
    assert_all_gone(g)


def test_escalates_to_sigkill_and_kills_process_groups(launch, tmp_path):
    desc = tmp_path / "stubborn.yaml"
    desc.write_text(textwrap.dedent(f"""
        nodes:
          - {{name: stubborn, script: {FIXTURES / 'stubborn.py'}}}
        """))
    g = launch(desc, "--sigint-timeout", "0.5", "--sigterm-timeout", "0.5")
    g.wait_for(r"^\[stubborn\] stubborn ready", count=2)  # the node and its child
    assert g.stop(signal.SIGTERM) == 0  # SIGTERM to the launcher: same ordered shutdown
    text = g.text()
    order = [text.index(f"sending {s} to stubborn") for s in ("SIGINT", "SIGTERM", "SIGKILL")]
    assert order == sorted(order)
    assert "[launcher] stubborn stopped (-9)" in text
    assert_all_gone(g)  # the child in the node's process group too


def test_node_exits_respawn_limit_and_exit_code(launch, tmp_path):
    desc = tmp_path / "exit.yaml"
    desc.write_text(textwrap.dedent(f"""
        nodes:
          - name: quitter
            executable: ["{sys.executable}", "-c", "import sys; print('bye'); sys.exit(3)"]
            respawn: true
            respawn_delay: 0.0
            respawn_max: 2
        """))
    g = launch(desc, "--log-dir", tmp_path / "logs")
    assert g.stop(None, timeout=60) == 1  # the launcher ends by itself once nothing is left to run
    text = g.text()
    assert text.count("[quitter] bye") == 3
    assert "respawning in 0 s (restart 2)" in text
    assert "[launcher] quitter (pid" in text and "exited with exit code 3" in text
    assert (tmp_path / "logs" / "quitter.log").read_text() == "bye\n" * 3
    assert "exited with exit code 3" in (tmp_path / "logs" / "launcher.log").read_text()
    assert_all_gone(g)


def test_nodes_die_with_a_sigkilled_launcher(launch, tmp_path):
    desc = tmp_path / "one.yaml"
    desc.write_text(f"nodes:\n  - {{name: listener, script: {FIXTURES / 'listener.py'}}}\n")
    g = launch(desc)
    pid = int(g.wait_for(r"^\[launcher\] started listener pid (\d+)")[0].group(1))
    g.proc.kill()  # no cleanup possible: the kernel's parent-death signal must do it
    g.proc.wait(10)
    end = time.monotonic() + 10
    while alive(pid) and time.monotonic() < end:
        time.sleep(0.1)
    assert not alive(pid)

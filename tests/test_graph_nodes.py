"""The full node graph as real processes (sim bridge, perception, embedding, predictor, queue,
controller) on small RANDOM model files written through the checkpoint API and the linear DS
baseline: these tests check plumbing (topics, types, rates, robustness, supervision), not
behaviour. One graph serves the tests of this module, in file order; the last one stops it."""
import json
import os
import re
import signal
import subprocess
import sys
import time

import pytest

from ros_fixtures.graph import (FIXTURES, REPO, LaunchedGraph, ros_env, topic_tool,
                                unique_domain_id)
from ros_fixtures.graph_models import write_random_models
from sil_common import contract

pytestmark = pytest.mark.ros

GRAPH = REPO / "launch" / "graph.yaml"
PROBE = FIXTURES / "graph_probe.py"
NODES = ("sim_bridge", "perception", "embedding", "symbol_predictor", "action_queue",
         "dsp_controller")


@pytest.fixture(scope="module")
def graph(tmp_path_factory):
    models = write_random_models(tmp_path_factory.mktemp("models"))
    # Predictions never reach the queue (debounce over 10^6 repeats): the tests force the
    # symbols they need, so random predictions cannot interfere.
    g = LaunchedGraph(GRAPH, "--task", "C", "--seed", "3", "--rtf", "1.0",
                      f"embedding:={models['embedding']}", f"predictor:={models['predictor']}",
                      "primitives:=linear_baseline", "queue_rule:=debounce",
                      "queue_min_repeats:=1000000", domain_id=unique_domain_id("graph_nodes"))
    try:
        for node in NODES:     # each node logs "<name>: ..." once it is set up
            g.wait_for(rf"^\[{node}\] .*\[{node}\]: {node}: ", timeout=150)
        g.wait_for(r"\[dsp_controller\] .*inputs fresh", timeout=60)
        yield g
    finally:
        g.kill_everything()


def probe(g, out, duration, *force):
    return subprocess.Popen([sys.executable, str(PROBE), "record", str(out), str(duration),
                             "--force", *force], env=ros_env(g.domain_id), cwd=REPO,
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)


def log_time(line: str) -> float:
    return float(re.search(r"\] \[(\d+\.\d+)\] \[", line).group(1))


def tool_until(domain_id, ok, *args, timeout: float = 30.0):
    """Run the topic tool until ``ok(stdout)`` holds: discovery on loaded cores can take a few
    rounds. Returns the last result."""
    end = time.monotonic() + timeout
    while True:
        r = topic_tool(domain_id, *args)
        if (r.returncode == 0 and ok(r.stdout)) or time.monotonic() > end:
            return r


def test_topic_tool_sees_the_graph(graph):
    want = [rf"^{re.escape(t.name)} \[{re.escape(t.type)}\]$" for k, t in contract.TOPICS.items()
            if k != "queue_force"                 # nobody publishes the force topic
            and not k.startswith("teleop_")]      # the recording graph's, not this one's
    missing = lambda out: [w for w in want if not re.search(w, out, re.M)]  # noqa: E731
    listed = tool_until(graph.domain_id, lambda out: not missing(out), "list", "-t")
    assert not missing(listed.stdout), (missing(listed.stdout), listed.stdout)
    # Node names travel after the participants are found, and the tool answers after 0.8 s of
    # quiet: on loaded cores one answer can hold only some of them, so more tries are allowed.
    nodes = tool_until(graph.domain_id, lambda out: all(n in out for n in NODES), "nodes",
                       timeout=90.0)
    assert all(n in nodes.stdout for n in NODES), nodes.stdout
    info = tool_until(graph.domain_id, lambda out: "/dsp_controller " in out and
                      "/perception " in out, "info", "/perception/object_poses")
    assert "Publisher count: 1" in info.stdout and "/perception " in info.stdout, info.stdout
    assert "/dsp_controller " in info.stdout, info.stdout
    sym = topic_tool(graph.domain_id, "echo", "/symbol_predictor/symbol", "--once",
                     "--timeout", "20")
    assert sym.returncode == 0, sym.stderr
    assert re.search(r"data: '(.)'", sym.stdout).group(1) in contract.MANIP_SYMBOLS
    hz = topic_tool(graph.domain_id, "hz", "/embedding", "--duration", "3", "--json")
    assert hz.returncode == 0, hz.stderr
    assert json.loads(hz.stdout.strip().splitlines()[-1])["rate_hz"] > 2.0
    poses = topic_tool(graph.domain_id, "echo", "/perception/object_poses", "--once")
    assert "frame_id: panda_link0" in poses.stdout, poses.stdout


def test_malformed_messages_are_dropped_not_fatal(graph):
    before = len(graph.lines)
    r = subprocess.run([sys.executable, str(PROBE), "malformed"], env=ros_env(graph.domain_id),
                       cwd=REPO, capture_output=True, text=True, timeout=60)
    assert r.returncode == 0, r.stdout + r.stderr
    for node in NODES:
        graph.wait_for(rf"^\[{node}\] .*\[WARN\].*dropped", timeout=20)
    time.sleep(1.0)
    after = "\n".join(graph.lines[before:])
    assert "died" not in after and "Traceback" not in after, after


def test_decodable_bad_input_is_dropped_and_outlives_a_respawn(graph):
    """A JSON nest on the latched /dsp_controller/state put action_queue into a crash loop;
    far stamps made the controller hold and resume per message; images of another size or
    frame were embedded. Each is dropped now, also by a subscriber started meanwhile."""
    before = len(graph.lines)
    holds = sum("HOLDING the arm" in x for x in graph.lines)
    pid = None
    p = subprocess.Popen([sys.executable, str(PROBE), "decodable", "12"],
                         env=ros_env(graph.domain_id), cwd=REPO, stdout=subprocess.PIPE,
                         stderr=subprocess.STDOUT, text=True)
    try:
        nest = r"\[WARN\].*dropped controller state: nested deeper than 16 levels"
        for node in ("action_queue", "symbol_predictor", "sim_bridge"):
            graph.wait_for(rf"^\[{node}\] .*{nest}", timeout=30)
        graph.wait_for(r"^\[dsp_controller\] .*\[WARN\].*dropped joint state: stamp .* "
                       r"(from the future|stale)", timeout=20)
        graph.wait_for(r"^\[embedding\] .*\[WARN\].*dropped image: image "
                       r"(is \d+ x \d+|frame_id)", timeout=20)
        graph.wait_for(r"^\[perception\] .*\[WARN\].*dropped rgb message: colour image "
                       r"(is \d+ x \d+|frame_id)", timeout=20)
        # a queue started while the nest is latched gets it at once: dropped, not a crash loop
        pid = graph.started_pids()["action_queue"][-1]
        os.kill(pid, signal.SIGKILL)
        graph.wait_for(r"\[launcher\] started action_queue pid \d+ \(restart 1\)", timeout=10)
        graph.wait_for(rf"^\[action_queue\] .*{nest}", count=2, timeout=60)
        assert p.wait(60) == 0, p.stdout.read()
    finally:
        if p.poll() is None:
            p.kill()
            p.wait()
    time.sleep(1.0)
    after = graph.lines[before:]
    died = [x for x in after if "died" in x and f"(pid {pid})" not in x]
    assert not died and not any("Traceback" in x for x in after), "\n".join(after)
    assert len(graph.started_pids()["action_queue"]) == 2, "\n".join(after)
    # stamps of 0 and 2033, 20 a second, taken as the newest input made a hold per message
    assert sum("HOLDING the arm" in x for x in graph.lines) - holds <= 1, "\n".join(after)


def test_killed_node_respawns_and_controller_holds_meanwhile(graph, tmp_path):
    out = tmp_path / "probe.json"
    p = probe(graph, out, 40, "H", "C")
    graph.wait_for(r"\[dsp_controller\] .*executing H", timeout=30)
    heard = tmp_path / "probe.json.heard"     # the probe has received arm commands
    end = time.monotonic() + 30
    while not heard.exists() and time.monotonic() < end:
        time.sleep(0.1)
    assert heard.exists(), "the probe heard no arm command within 30 s of 'executing H'"
    time.sleep(0.5)                                    # motion under way
    pid = graph.started_pids()["perception"][-1]
    holds = len([x for x in graph.lines if "HOLDING the arm" in x])
    t_kill = time.time()
    os.kill(pid, signal.SIGKILL)
    hold = graph.wait_for(r"\[dsp_controller\] .*HOLDING the arm", count=holds + 1,
                          timeout=30)[-1]
    assert "object poses is" in hold.string, hold.string
    graph.wait_for(rf"\[launcher\] perception \(pid {pid}\) died with signal SIGKILL; "
                   r"respawning", timeout=10)
    graph.wait_for(r"\[launcher\] started perception pid \d+ \(restart 1\)", timeout=10)
    n_resume = len(graph.wait_for(r"\[dsp_controller\] .*inputs fresh"))
    resume = graph.wait_for(r"\[dsp_controller\] .*inputs fresh", count=n_resume + 1,
                            timeout=60)[-1]
    time.sleep(1.0)
    p.send_signal(signal.SIGINT)
    p.wait(30)
    times = json.loads(out.read_text())["trajectory"]
    t_hold, t_resume = log_time(hold.string), log_time(resume.string)
    assert t_kill < t_hold < t_resume
    assert any(t < t_kill for t in times), "no motion before the kill"
    # Nothing commanded while held (0.1 s for messages already in flight).
    assert not [t for t in times if t_hold + 0.1 < t < t_resume], (t_hold, t_resume, times)


def test_clean_shutdown_leaves_no_process(graph):
    assert graph.stop(signal.SIGINT, timeout=60) == 0, graph.text()[-3000:]
    text = graph.text()
    assert "Traceback" not in text and "crashed" not in text
    for node in NODES:
        assert f"[launcher] {node} stopped" in text
    assert not graph.leftover_pids()


def test_missing_model_files_fail_clearly(tmp_path):
    missing = tmp_path / "nowhere.pt"
    runs = {
        "symbol_predictor.embedding_node": ["-p", f"model_path:={missing}"],
        "symbol_predictor.symbol_predictor_node": ["-p", f"model_path:={missing}"],
        "dsp_primitives.dsp_controller_node": ["-p", f"primitives_dir:={tmp_path}"],
    }
    env = ros_env(unique_domain_id("missing_models"))
    procs = {m: subprocess.Popen([sys.executable, "-m", m, "--ros-args", *a], env=env, cwd=REPO,
                                 stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
             for m, a in runs.items()}
    for m, proc in procs.items():
        text, _ = proc.communicate(timeout=120)
        assert proc.returncode == 2, (m, text)
        assert "Traceback" not in text, text
        name = str(missing) if "dsp" not in m else str(tmp_path)
        assert name in text and ("not found" in text or "does not exist" in text), (m, text)

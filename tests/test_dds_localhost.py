"""LOCALHOST means loopback only: nodes under the launcher, and the topic tool, bind every UDP / TCP
socket on 127.0.0.1 (the Fast DDS profile; rmw_fastrtps alone binds 0.0.0.0 and the external
address too), and still discover each other and talk."""
import ipaddress
import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from ros_fixtures.graph import FIXTURES, REPO, SIL_TOPIC, LaunchedGraph, ros_env, unique_domain_id
from sil_tools.launcher import LOCALHOST_PROFILE, discovery_env

TABLES = ("udp", "udp6", "tcp", "tcp6")


def _address(hex_addr: str) -> str:
    host, port = hex_addr.split(":")
    raw = bytes.fromhex(host)
    # /proc/net writes each 32-bit word of the address in host (little-endian) order.
    words = b"".join(raw[i:i + 4][::-1] for i in range(0, len(raw), 4))
    return f"{ipaddress.ip_address(words)}:{int(port, 16)}"


def sockets_of(pid: int) -> list[tuple[str, str]]:
    """(table, local address) of every internet socket process ``pid`` holds."""
    inodes = set()
    for fd in Path(f"/proc/{pid}/fd").iterdir():
        try:
            m = re.fullmatch(r"socket:\[(\d+)\]", os.readlink(fd))
        except OSError:
            continue
        if m:
            inodes.add(m.group(1))
    out = []
    for table in TABLES:
        for line in Path(f"/proc/{pid}/net/{table}").read_text().splitlines()[1:]:
            f = line.split()
            if f[9] in inodes:
                out.append((table, _address(f[1])))
    return out


def assert_loopback_only(pid: int, what: str) -> None:
    socks = sockets_of(pid)
    assert socks, f"{what} holds no internet socket: is it a DDS participant at all?"
    bad = [s for s in socks if not ipaddress.ip_address(s[1].rsplit(":", 1)[0]).is_loopback]
    assert not bad, f"{what} binds beyond loopback: {bad} (all: {socks})"


def test_discovery_env_uses_the_profile_only_where_nothing_else_was_chosen():
    assert discovery_env("LOCALHOST", {}) == {
        "ROS_AUTOMATIC_DISCOVERY_RANGE": "SYSTEM_DEFAULT",
        "FASTRTPS_DEFAULT_PROFILES_FILE": str(LOCALHOST_PROFILE)}
    assert LOCALHOST_PROFILE.is_file() and "<interfaceWhiteList>" in LOCALHOST_PROFILE.read_text()
    for env in ({"FASTRTPS_DEFAULT_PROFILES_FILE": "/my.xml"}, {"ROS_STATIC_PEERS": "10.0.0.2"},
                {"ROS_DISCOVERY_SERVER": "10.0.0.2:11811"},
                {"RMW_IMPLEMENTATION": "rmw_cyclonedds_cpp"}):
        assert discovery_env("LOCALHOST", env) == {"ROS_AUTOMATIC_DISCOVERY_RANGE": "LOCALHOST"}
    assert discovery_env("SUBNET", {}) == {"ROS_AUTOMATIC_DISCOVERY_RANGE": "SUBNET"}


@pytest.mark.ros
@pytest.mark.slow
def test_launched_nodes_and_the_topic_tool_bind_loopback_only():
    domain = unique_domain_id("dds_loopback")
    g = LaunchedGraph(FIXTURES / "demo_launch.yaml", domain_id=domain)
    tool = None
    try:
        g.wait_for(r"^\[listener\] .*heard", timeout=40)        # discovery and data both work
        assert "(Fast DDS profile: loopback only)" in g.text()
        for name, pids in g.started_pids().items():
            assert_loopback_only(pids[-1], name)
        tool = subprocess.Popen([str(SIL_TOPIC), "--domain-id", str(domain), "echo",
                                 "/demo/chatter", "-n", "3", "--timeout", "30"],
                                stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                                env=ros_env(domain), cwd=REPO)
        end = time.monotonic() + 20
        while time.monotonic() < end and tool.poll() is None and not sockets_of(tool.pid):
            time.sleep(0.2)
        if tool.poll() is None:
            assert_loopback_only(tool.pid, "sil-topic")
        out, _ = tool.communicate(timeout=40)
        assert tool.returncode == 0 and out.count("data: from-arg") == 3, out
    finally:
        if tool is not None and tool.poll() is None:
            tool.kill()
            tool.wait()
        rc = g.stop(signal.SIGINT)
        g.kill_everything()
    assert rc == 0, g.text()


@pytest.mark.ros
def test_without_the_profile_rmw_localhost_binds_beyond_loopback():
    """The control: the same node on rmw_fastrtps's own LOCALHOST setup binds 0.0.0.0, so the
    check above can fail."""
    domain = unique_domain_id("dds_control")
    env = dict(ros_env(domain), ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST")
    env.pop("FASTRTPS_DEFAULT_PROFILES_FILE", None)
    p = subprocess.Popen([sys.executable, str(FIXTURES / "listener.py")], env=env,
                         stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        end = time.monotonic() + 30
        while time.monotonic() < end and p.poll() is None and not sockets_of(p.pid):
            time.sleep(0.2)
        time.sleep(0.5)   # the participant opens its sockets together; let it finish
        socks = sockets_of(p.pid)
        assert any(a.startswith("0.0.0.0:") for _, a in socks), socks
    finally:
        p.send_signal(signal.SIGINT)
        try:
            p.wait(10)
        except subprocess.TimeoutExpired:
            p.kill()
            p.wait()

"""Start the launcher on a description in a private ROS domain and watch its output."""
from __future__ import annotations

import os
import re
import signal
import subprocess
import sys
import threading
import time
import zlib
from pathlib import Path

REPO = Path(__file__).resolve().parents[2]
FIXTURES = Path(__file__).resolve().parent
PY = sys.executable


def unique_domain_id(name: str) -> int:
    """1..101 from the test's name and this process id, so parallel test runs rarely meet."""
    return 1 + (zlib.crc32(name.encode()) + os.getpid()) % 101


def ros_env(domain_id: int) -> dict:
    env = dict(os.environ)
    env.update(ROS_DOMAIN_ID=str(domain_id), ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST",
               PYTHONUNBUFFERED="1")
    return env


def alive(pid: int) -> bool:
    """True for a running process; a zombie (exited, not yet reaped by PID 1) counts as gone."""
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except (FileNotFoundError, ProcessLookupError, IndexError):
        return False
    return state not in ("Z", "X")


class LaunchedGraph:
    def __init__(self, description, *args, domain_id: int):
        self.domain_id = domain_id
        self.lines: list[str] = []
        self._cv = threading.Condition()
        self.proc = subprocess.Popen(
            [PY, str(REPO / "scripts" / "launch.py"), str(description), "--domain-id",
             str(domain_id), *map(str, args)], stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT, env=ros_env(domain_id), cwd=REPO)
        self._reader = threading.Thread(target=self._read, daemon=True)
        self._reader.start()

    def _read(self):
        for raw in iter(self.proc.stdout.readline, b""):
            with self._cv:
                self.lines.append(raw.decode(errors="replace").rstrip("\n"))
                self._cv.notify_all()

    def text(self) -> str:
        with self._cv:
            return "\n".join(self.lines)

    def wait_for(self, pattern: str, timeout: float = 20.0, count: int = 1) -> list[re.Match]:
        """Wait until ``count`` output lines match ``pattern``; return the matches."""
        rx = re.compile(pattern)
        end = time.monotonic() + timeout
        with self._cv:
            while True:
                found = [m for m in map(rx.search, self.lines) if m]
                if len(found) >= count:
                    return found
                left = end - time.monotonic()
                if left <= 0 or (self.proc.poll() is not None and not self._reader.is_alive()):
                    raise AssertionError(f"no {count}x {pattern!r} in launcher output:\n"
                                         + "\n".join(self.lines[-60:]))
                self._cv.wait(min(left, 0.2))

    def started_pids(self) -> dict[str, list[int]]:
        out: dict[str, list[int]] = {}
        for line in self.text().splitlines():
            m = re.match(r"\[launcher\] started (\w+) pid (\d+)", line)
            if m:
                out.setdefault(m.group(1), []).append(int(m.group(2)))
        return out

    def stop(self, sig=signal.SIGINT, timeout: float = 30.0) -> int:
        """Send ``sig`` to the launcher (None: send nothing) and return its exit code."""
        if sig is not None and self.proc.poll() is None:
            self.proc.send_signal(sig)
        try:
            rc = self.proc.wait(timeout)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            rc = self.proc.wait()
        self._reader.join(timeout=5)
        return rc

    def leftover_pids(self) -> list[int]:
        """Started node processes (and children a node reported as `child pid N`) still alive."""
        pids = [p for ps in self.started_pids().values() for p in ps]
        pids += [int(m.group(1)) for m in map(re.compile(r"child pid (\d+)").search, self.lines)
                 if m]
        assert pids, "no node was started"
        return [p for p in pids if alive(p)]

    def kill_everything(self):
        """Last resort for a failed test: no process of ours may outlive it."""
        if self.proc.poll() is None:
            self.proc.kill()
            self.proc.wait()
        for pids in self.started_pids().values():
            for pid in pids:
                if alive(pid):
                    try:
                        os.killpg(pid, signal.SIGKILL)
                    except ProcessLookupError:
                        pass


#: The topic tool as a user runs it: the console entry point that setup installs in the venv.
SIL_TOPIC = Path(PY).parent / "sil-topic"


def topic_tool(domain_id: int, *args, timeout: float = 30.0) -> subprocess.CompletedProcess:
    return subprocess.run([str(SIL_TOPIC), "--domain-id",
                           str(domain_id), *map(str, args)], capture_output=True, text=True,
                          timeout=timeout, env=ros_env(domain_id), cwd=REPO)

"""A SIGKILLed `make data` leaves no worker behind and no half-written episode (the real
simulator backend, a tiny task-C set in a temp dir)."""
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from sil_common.dataset import TEMP_PREFIX, Dataset


def _children(pid: int) -> set[int]:
    out = set()
    for stat in Path("/proc").glob("[0-9]*/stat"):
        try:
            fields = stat.read_text().rsplit(")", 1)[1].split()
        except OSError:
            continue                     # it exited while we looked
        if int(fields[1]) == pid and fields[0] != "Z":
            out.add(int(stat.parent.name))
    return out


def _alive(pid: int) -> bool:
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except OSError:
        return False
    return state != "Z"


def _wait(cond, timeout: float, step: float = 0.05) -> bool:
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if cond():
            return True
        time.sleep(step)
    return cond()


@pytest.mark.slow
@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="reads /proc")
def test_sigkilled_datagen_takes_its_workers_along_and_leaves_only_whole_episodes(tmp_path):
    out = tmp_path / "d"
    proc = subprocess.Popen(
        [sys.executable, "-m", "sim_bridge.offline.datagen", "--scale", "tiny", "--seed", "31",
         "--tasks", "C", "--jobs", "2", "--no-figures", "--out", str(out)],
        stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    workers: set[int] = set()
    try:
        # Kill once both workers are up and one episode is written, so the other worker is
        # mid-episode (3 episodes of a few seconds each: the run is still going).
        assert _wait(lambda: len(_children(proc.pid)) >= 2 and
                     any(out.glob("*/C-*/episode.json")), 120), "datagen never wrote an episode"
        workers = _children(proc.pid)
        assert proc.poll() is None, "datagen ended before it could be killed"
        os.kill(proc.pid, signal.SIGKILL)
        killed_at = time.time()
        proc.wait(10)
        assert _wait(lambda: not any(_alive(w) for w in workers), 5.0), \
            f"workers {sorted(w for w in workers if _alive(w))} outlived their parent"
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait(10)
        for w in workers | _children(proc.pid):     # orphans no longer list proc as parent
            if _alive(w):
                os.kill(w, signal.SIGKILL)
    # (a temp file beside meta.json would be the parent's own, killed mid-write: not an episode)
    leftovers = [p for p in out.rglob(f"{TEMP_PREFIX}*") if p.parent != out]
    assert not leftovers, f"half-written episodes left: {leftovers}"
    refs = Dataset(out).episodes()
    assert refs and all(r.task == "C" and r.length > 0 for r in refs)
    # nothing was finished after the kill (the worker mid-episode was stopped, not allowed to
    # complete and write it)
    late = [r.path.name for r in refs if (r.path / "episode.json").stat().st_mtime > killed_at + 0.05]
    assert not late, f"episodes written after the kill: {late}"

"""The command-line tools are console entry points in the venv's bin (what README shows), and they
run from any directory with the venv's Python, not whatever `python3` comes first on PATH."""
import os
import subprocess
import sys
from pathlib import Path

import pytest

BIN = Path(sys.executable).parent


@pytest.mark.parametrize("tool, words", [
    ("sil-launch", ["--discovery-range", "--run-dir", "usage: sil-launch"]),
    ("sil-topic", ["{list,nodes,info,echo,hz}", "usage: sil-topic"]),
])
def test_entry_point_is_installed_and_runs_help(tool, words, tmp_path):
    exe = BIN / tool
    assert exe.is_file() and os.access(exe, os.X_OK), f"{exe} missing: run `make setup`"
    shebang = exe.read_text().splitlines()[0]
    assert shebang.startswith("#!") and Path(shebang[2:]).parent == BIN, shebang   # venv Python
    # A bare PATH and a foreign working directory: the tool must not rely on either.
    env = {"PATH": "/usr/bin:/bin", "HOME": str(tmp_path)}
    r = subprocess.run([str(exe), "--help"], capture_output=True, text=True, timeout=60,
                       cwd=tmp_path, env=env)
    assert r.returncode == 0, r.stderr
    for w in words:
        assert w in r.stdout, r.stdout

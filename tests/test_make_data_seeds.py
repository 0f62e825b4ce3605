"""`make data SCALE=tiny` for seeds the project never used: both steps (the sequence data set and
the motion-primitive demonstrations) succeed and their outputs load. The commands are the ones
`make -n data` prints, so this runs what the Makefile runs (without its setup step)."""
import json
import re
import shlex
import subprocess
import zlib
from pathlib import Path

import pytest

from dsp_primitives.offline.demos import load_demos
from dsp_primitives.library import all_ds_names
from sil_common.dataset import Dataset
from sim_bridge.offline.datagen import SCALES

ROOT = Path(__file__).resolve().parents[1]
# Arbitrary seeds, derived from words rather than picked (0 and 7 made the shipped data).
SEEDS = [zlib.crc32(w.encode()) % 1_000_000 for w in ("lantern", "quarry")]


def make_data_commands(seed: int, data: Path) -> list[str]:
    out = subprocess.run(["make", "-n", "data", "SCALE=tiny", f"SEED={seed}", f"DATA={data}"],
                         cwd=ROOT, capture_output=True, text=True, check=True).stdout
    cmds = [ln.strip() for ln in out.splitlines()
            if re.search(r" -m \S*\.(datagen|teach) ", ln)]
    assert len(cmds) == 2 and "datagen" in cmds[0] and ".teach " in cmds[1], out
    return cmds


def _last_json(stdout: str) -> dict:
    return json.loads(stdout.strip().splitlines()[-1])


@pytest.mark.slow
@pytest.mark.timeout(900)       # about 2.5 min a seed on 2 free cores, far more on loaded ones
@pytest.mark.parametrize("seed", SEEDS)
def test_make_data_tiny_for_an_unused_seed(tmp_path, seed):
    assert seed not in (0, 7, 98, 5151, 424242)
    data = tmp_path / f"tiny-seed{seed}"
    datagen_cmd, demos_cmd = make_data_commands(seed, data)
    assert f"--out {data}/primitive_demos" in demos_cmd     # beside the data set
    heads = []
    for cmd in (datagen_cmd, demos_cmd):
        r = subprocess.run(shlex.split(cmd), cwd=ROOT, capture_output=True, text=True,
                           timeout=900)
        assert r.returncode == 0, f"{cmd}\n{r.stderr[-3000:]}"
        heads.append(_last_json(r.stdout))
    seq, prim = heads
    refs = Dataset(data).episodes()
    assert len(refs) == seq["sequences"] == sum(SCALES["tiny"].values()) - seq["left_out"]
    assert {r.task for r in refs} == set(SCALES["tiny"])
    demos = load_demos(data / "primitive_demos")
    assert set(demos) == set(all_ds_names()) and all(len(v) == 5 for v in demos.values())
    index = json.loads((data / "primitive_demos" / "index.json").read_text())
    assert index["config"]["seed"] == seed
    assert prim["episodes"] == index["teaching"]["episodes"] <= index["config"]["max_episodes"]
    assert prim["fewest_candidates"] >= 5

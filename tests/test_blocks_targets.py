"""Next-action targets for a robot-driving BLOCKS predictor: the relabelling, the training option
(own file names, Table 1 files untouched), and the closed-loop blocks suite using that model."""
import importlib.util
import os
import sys
from pathlib import Path

import numpy as np
import pytest

from sil_common.contract import BLOCK_TABLE, MANIP_TABLE
from symbol_predictor.offline import eval_offline, train
from symbol_predictor.checkpoint import load_checkpoint
from symbol_predictor.data import next_action_targets
from symbol_predictor.synthetic import SyntheticDataset

REPO = Path(__file__).resolve().parents[1]


def relabel(s: str, table=BLOCK_TABLE) -> str:
    return table.decode(next_action_targets(np.array(table.encode(s)), table.index("_")))


def test_runs_of_no_action_take_the_next_action_and_the_tail_stays():
    assert relabel("___RR__YY_B____GP___") == "RRRRRYYYYBBGGGGGP___"
    assert relabel("RR__Y") == "RRYYY"
    assert relabel("____") == "____"            # nothing to do: the robot stays put
    assert relabel("BRYGP") == "BRYGP"          # no `_`: unchanged
    assert relabel("_") == "_" and relabel("") == ""
    # Any table: the manipulation `_` pauses take the next symbol, `#` is an action like others.
    assert relabel("HH_CC_#", MANIP_TABLE) == "HHCCC##"
    labels = np.array(BLOCK_TABLE.encode("__R_"))
    next_action_targets(labels, BLOCK_TABLE.index("_"))
    assert BLOCK_TABLE.decode(labels) == "__R_"       # the input is left as it was
    with pytest.raises(ValueError, match="1-D"):
        next_action_targets(np.zeros((2, 3), np.int64), 5)


def test_training_option_writes_its_own_files_and_learns_the_next_action(tmp_path):
    ds = SyntheticDataset(tasks=("BLOCKS",), per_task=4, run=(2, 4))
    base = dict(tasks=("BLOCKS",), windows=(4,), kinds=("seq2seq",), headline_seeds=(0,),
                multitask=False, cnn=train.FitConfig(epochs=2, batch=32, frame_stride=2),
                seq=train.FitConfig(epochs=2, batch=32, window_stride=2),
                embedding=dict(channels=(8, 16), input_size=32), seq_model=dict(hidden=16))
    models = tmp_path / "models"
    train.train_all(ds, models, train.TrainConfig(**base), tmp_path / "cache")
    stamps = {p: p.stat().st_mtime_ns for p in models.rglob("*") if p.is_file()}
    s = train.train_all(ds, models, train.TrainConfig(**base, next_action_targets=True),
                        tmp_path / "cache", resume=True)
    assert "BLOCKS/seq2seq_sl4_next" in s["models"]
    # Resuming reused the CNN and replaced nothing of the plain run (summary included).
    assert {p: p.stat().st_mtime_ns for p in stamps} == stamps
    assert (models / "train_summary_next.json").is_file()
    assert (models / "curves/BLOCKS_seq2seq_sl4_next.png").stat().st_size > 1000
    _, meta = load_checkpoint(models / "BLOCKS/seq2seq_sl4_next.pt", "seq2seq")
    assert meta["targets"] == "next_action"
    assert load_checkpoint(models / "BLOCKS/seq2seq_sl4.pt")[1]["targets"] == "labels"
    # The offline Table 1 sees only the plain file: no cell, no seed from the _next one.
    assert [(g, f, w, seed) for g, f, w, seed, _ in eval_offline._model_files(models)] == [
        ("BLOCKS", "seq2seq", 4, None)]


def _eval_module():
    spec = importlib.util.spec_from_file_location("eval_closed_loop",
                                                  REPO / "scripts/eval_closed_loop.py")
    mod = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = mod            # dataclasses look their module up there
    spec.loader.exec_module(mod)
    return mod


def test_blocks_suite_runs_the_next_action_model_by_default(tmp_path):
    ev = _eval_module()
    (row,) = ev.build_rows(ev.EvalConfig(), ["blocks"], tmp_path, tmp_path)
    assert (row.task, row.name) == ("BLOCKS", "seq2seq_sl20_next")
    assert row.predictor == os.fspath(tmp_path / "BLOCKS/seq2seq_sl20_next.pt")
    assert row.embedding == os.fspath(tmp_path / "embedding_blocks.pt")
    assert row.args == ("-p", "perception.objects:=[block_blue,block_red,block_yellow,"
                                "block_green,block_pink]")
    (row,) = ev.build_rows(ev.EvalConfig(blocks_model="seq2seq_sl20"), ["blocks"], tmp_path,
                           tmp_path)
    assert row.predictor == os.fspath(tmp_path / "BLOCKS/seq2seq_sl20.pt")
    with pytest.raises(ValueError, match="blocks_model"):
        ev.EvalConfig(blocks_model="../x")

"""Small randomly initialised model files for the graph tests, written through the real
checkpoint API. They exercise the plumbing (loading, shapes, rates), not behaviour: their
predictions are meaningless."""
from __future__ import annotations

from pathlib import Path

import torch

from symbol_predictor.checkpoint import save_checkpoint
from symbol_predictor.models import build


def write_random_models(directory: Path, task: str = "C", seed: int = 0) -> dict[str, Path]:
    torch.manual_seed(seed)
    directory = Path(directory)
    emb = save_checkpoint(directory / "embedding_manip.pt",
                          build("embedding", channels=(8, 16, 16, 32)),
                          {"note": "random weights, graph tests only"})
    seq = save_checkpoint(directory / task / "seq2seq_sl20.pt",
                          build("seq2seq", window=10, hidden=32, symbol_dim=8),
                          {"note": "random weights, graph tests only", "task": task})
    return {"embedding": emb, "predictor": seq}

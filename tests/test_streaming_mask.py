"""StreamingPredictor's exclusion mask with several symbols per stream (BLOCKS: every block done)."""
import numpy as np
import torch

from symbol_predictor.models import build
from symbol_predictor.streaming import StreamingPredictor


def test_several_symbols_masked_per_stream_and_all_masked_keeps_the_prediction():
    torch.manual_seed(1)
    model = build("seq2seq", n_symbols=5, hidden=16, window=4)
    emb = np.random.default_rng(1).normal(size=(2, 16)).astype(np.float32)
    free = StreamingPredictor(model, 2)
    first = free.step(emb)
    order = np.argsort(-free.probs, axis=1)          # best first, per stream
    masked = StreamingPredictor(model, 2)
    ex = np.array([[order[0, 0], order[0, 1]], [-1, -1]])
    got = masked.step(emb, ex)
    assert got[0] == order[0, 2] and got[1] == first[1]
    everything = StreamingPredictor(model, 2)
    got = everything.step(emb, np.array([list(range(5)), [-1] * 5]))
    assert got.tolist() == first.tolist()

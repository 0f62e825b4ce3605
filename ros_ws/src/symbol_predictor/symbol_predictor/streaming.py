"""Streaming next-symbol prediction: one embedding in, one prediction for the next frame out.

The same class serves the 2 Hz ROS node and the offline evaluation, so offline numbers are what
the closed loop gets. The window holds the last SL embeddings; before SL frames exist it is
edge-padded with the first frame (the scene is still at rest there). The seq2seq decoder reads
the model's OWN earlier predictions: position j gets the prediction for frame j made at frame
j-1, BOS where none exists (frame 0 and padding) -- exactly the inputs it was trained with
(symbol_predictor.data builds the same windows from labels).
"""
from __future__ import annotations

from collections import deque
from pathlib import Path

import numpy as np
import torch
from torch import nn

from .models import resize_frames
from .postprocess import FlickerConfig, FlickerFilter


class StreamingPredictor:
    """B independent streams (B = 1 online; B = many test episodes in evaluation)."""

    def __init__(self, model: nn.Module, batch: int = 1, task: int | np.ndarray | None = None,
                 flicker: FlickerConfig | None = None):
        self.model = model.eval()
        self.cfg = model.cfg
        self.batch = batch
        if self.cfg.n_tasks:
            if task is None:
                raise ValueError("goal-conditioned model: StreamingPredictor needs task=")
            task = torch.as_tensor(np.broadcast_to(np.asarray(task), (batch,)).copy()).long()
            if task.min() < 0 or task.max() >= self.cfg.n_tasks:
                raise ValueError(f"task index out of range 0..{self.cfg.n_tasks - 1}: {task}")
        self.task = task if self.cfg.n_tasks else None
        # a model may compute its last output alone (AttentionLSTM.forward_last)
        self._last = getattr(model, "forward_last", None) or (lambda *a: model(*a)[:, -1])
        self.flicker = FlickerFilter(flicker, batch) if flicker and flicker.enabled else None
        self.reset()

    def reset(self) -> None:
        L, B = self.cfg.window, self.batch
        self.t = 0
        self.x = torch.zeros(B, L, self.cfg.input_dim)
        self.sym = torch.full((B, L), self.cfg.bos, dtype=torch.long)
        self.next_raw = None      # the model's own prediction for the coming frame
        self.probs = None
        if self.flicker:
            self.flicker.reset()

    def keep(self, n: int) -> None:
        """Go on with the first ``n`` streams only, their windows and histories as they are.
        Why: episodes of one batch end at different frames; the finished ones need no more
        model evaluations."""
        if not 0 < n <= self.batch:
            raise ValueError(f"keep: need 0 < n <= {self.batch} streams, got {n}")
        self.batch = n
        self.x, self.sym = self.x[:n], self.sym[:n]
        if self.task is not None:
            self.task = self.task[:n]
        if self.next_raw is not None:
            self.next_raw = self.next_raw[:n]
            self.probs = self.probs[:n]
        if self.flicker:
            self.flicker.keep(n)

    @torch.no_grad()
    def step(self, emb: np.ndarray | torch.Tensor, exclude: np.ndarray | None = None
             ) -> np.ndarray:
        """emb: (B, E) embeddings of the newest frame -> (B,) symbol indices for the next frame
        (after the flicker filter when configured; ``self.probs`` keeps the raw probabilities).

        ``exclude``: (B,) or (B, K) symbol indices per stream that must not be predicted (-1:
        none), e.g. the action the robot has just completed (see ``symbol_predictor_node``).
        The masked choice is also what the decoder reads next, as any own prediction."""
        e = torch.as_tensor(np.asarray(emb, dtype=np.float32)).reshape(self.batch, -1)
        if e.shape[1] != self.cfg.input_dim:
            what = (f"{self.cfg.embed_dim}-d embedding + {self.cfg.joint_dim} joint features"
                    if self.cfg.joint_dim else "embeddings")
            raise ValueError(f"expected {self.cfg.input_dim}-d inputs ({what}), got "
                             f"{tuple(e.shape)}")
        if self.t == 0:
            self.x[:] = e[:, None]
        else:
            self.x = torch.roll(self.x, -1, dims=1)
            self.x[:, -1] = e
            self.sym = torch.roll(self.sym, -1, dims=1)
            self.sym[:, -1] = self.next_raw
        self.t += 1
        logits = self._last(self.x, self.sym, self.task)
        self.probs = torch.softmax(logits, dim=-1).numpy()
        probs = self.probs
        if exclude is not None:
            ex = np.asarray(exclude).reshape(self.batch, -1)
            rows, cols = np.nonzero(ex >= 0)
            if len(rows):
                masked = probs.copy()
                masked[rows, ex[rows, cols]] = 0.0
                total = masked.sum(1, keepdims=True)
                # a stream with every symbol excluded keeps its unmasked prediction
                probs = np.where(total > 0, masked / np.maximum(total, 1e-30), probs)
        self.next_raw = torch.as_tensor(probs.argmax(1))
        if not self.flicker:
            return self.next_raw.numpy().copy()
        out = self.flicker.step(probs)
        if self.flicker.cfg.feed_decoder:    # the decoder reads what was emitted, not its guess
            self.next_raw = torch.as_tensor(out)
        return out


def predict_episodes(model: nn.Module, embeddings: list[np.ndarray],
                     tasks: list[int] | None = None, flicker: FlickerConfig | None = None,
                     batch: int = 128) -> list[np.ndarray]:
    """Stream every frame of each episode; -> per episode (T-1,) predictions for frames 1..T-1
    (frame 0 has no past frame to predict it from). Episodes run side by side, longest first;
    each one leaves the batch after its last frame (``StreamingPredictor.keep``), so a batch
    costs the sum of its lengths, not its size times the longest."""
    order = sorted(range(len(embeddings)), key=lambda i: -len(embeddings[i]))
    out: list[np.ndarray | None] = [None] * len(embeddings)
    for s in range(0, len(order), batch):
        idx = order[s:s + batch]
        steps = [len(embeddings[i]) - 1 for i in idx]          # non-increasing
        sp = StreamingPredictor(model, len(idx), None if tasks is None else
                                np.asarray([tasks[i] for i in idx]), flicker)
        preds = np.zeros((len(idx), max(steps, default=0)), dtype=np.int64)
        x = np.zeros((len(idx), preds.shape[1]) + embeddings[idx[0]].shape[1:], np.float32)
        for row, (i, k) in enumerate(zip(idx, steps)):      # gathered once, not per frame
            x[row, :k] = embeddings[i][:k]
        n = len(idx)
        for t in range(preds.shape[1]):
            while steps[n - 1] <= t:
                n -= 1
            if n < sp.batch:
                sp.keep(n)
            preds[:n, t] = sp.step(x[:n, t])
        for row, (i, k) in enumerate(zip(idx, steps)):
            out[i] = preds[row, :k]
    return out


class FrameEmbedder:
    """Camera frames one at a time -> their embeddings, as ``EmbeddingNet.embed_frames`` gives
    for the whole stream at once. A motion CNN (``motion_lag`` > 0) pairs each frame with the
    one ``motion_lag`` frames before it, so this keeps those frames; until that many have come
    it uses the first one, as offline. Feed every 10 Hz frame, in order; ``reset`` at a new
    episode."""

    def __init__(self, cnn):
        self.cnn = cnn.eval()
        self.lag = cnn.cfg.motion_lag
        self._past: deque = deque(maxlen=self.lag + 1)

    def reset(self) -> None:
        self._past.clear()

    @torch.no_grad()
    def __call__(self, frame: np.ndarray) -> np.ndarray:
        """(H, W, 3) uint8 -> (16,) float32."""
        x = resize_frames(np.asarray(frame)[None], self.cnn.cfg.input_size)[0]
        if self.lag:
            if not self._past:
                self._past.extend([x] * self.lag)
            self._past.append(x)
            x = np.concatenate([x, self._past[0]], axis=-1)
        return self.cnn.embedding(torch.from_numpy(x[None])).numpy()[0]


class SymbolPipeline:
    """Camera frame -> embedding -> next-symbol prediction, from the shipped model files.

    Feed EVERY camera frame (10 Hz): the models were trained on windows of consecutive 10 Hz
    frames. A 2 Hz symbol loop publishes the latest ``step`` result; it must not subsample the
    frames it feeds."""

    def __init__(self, models: str | Path, task: str, window: int = 20, kind: str = "seq2seq",
                 flicker: FlickerConfig | None = None, multitask: bool = False):
        from sil_common.contract import symbol_table_for

        from .checkpoint import load_checkpoint
        from .data import domain_of

        models = Path(models)
        self.task, self.table = task, symbol_table_for(task)
        self.cnn, _ = load_checkpoint(models / f"embedding_{domain_of(task)}.pt", "embedding")
        self.embedder = FrameEmbedder(self.cnn)
        path = models / ("MULTI" if multitask else task) / f"{kind}_sl{window}.pt"
        model, self.meta = load_checkpoint(path, kind)
        index = self.meta.get("task_index") or {}
        if multitask and task not in index:
            raise ValueError(f"{path} is not conditioned on task {task!r} (knows {list(index)})")
        self.predictor = StreamingPredictor(model, 1, index.get(task), flicker)

    def reset(self) -> None:
        self.predictor.reset()
        self.embedder.reset()

    def step(self, frame: np.ndarray) -> tuple[str, np.ndarray]:
        """(H, W, 3) uint8 camera frame -> (symbol predicted for the next frame, (16,) embedding)."""
        emb = self.embedder(frame)
        return self.table.symbol(int(self.predictor.step(emb[None])[0])), emb

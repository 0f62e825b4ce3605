"""The learned models: frame embedding CNN (or ResNet50) and the sequence models over embeddings.

One nn.Module per concept, each with a frozen config dataclass (checkpoint.py saves the config
beside the weights). All sequence models share one calling convention so that training,
streaming inference and evaluation treat them alike:

    logits = model(x, sym_in, task)      x: (B, L, E) embeddings of frames j = t-L+1 .. t
                                         sym_in: (B, L) long, the symbol predicted for frame j
                                                 (BOS where none exists); only the seq2seq
                                                 decoder reads it
                                         task: (B,) long task index; only multi-task models read it
                                         logits: (B, L, K) -- position j predicts frame j+1 (k=1)

The prediction that counts (streaming, closed loop) is the last position: frame t+1 from frames
<= t. docs/models.md describes the architectures and the reasons behind the choices.
"""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

BACKBONES = ("cnn", "resnet50")


def _positive(obj, *names: str) -> None:
    for n in names:
        v = getattr(obj, n)
        if not (isinstance(v, (int, float)) and v > 0):
            raise ValueError(f"{type(obj).__name__}.{n} must be a positive number, got {v!r}")


def _fraction(obj, *names: str) -> None:
    for n in names:
        v = getattr(obj, n)
        if not (isinstance(v, (int, float)) and 0.0 <= v < 1.0):
            raise ValueError(f"{type(obj).__name__}.{n} must be in [0, 1), got {v!r}")


# ----------------------------------------------------------------------------------------------
# Frame embedding
# ----------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class EmbeddingConfig:
    n_classes: int = 12
    embed_dim: int = 16                 # the paper's 16-unit layer
    backbone: str = "cnn"               # "cnn" (trained from scratch) | "resnet50"
    input_size: int = 64                # frames are resized to input_size^2 first
    channels: tuple[int, ...] = (16, 32, 64, 128)
    dropout: float = 0.1
    resnet_weights: str = ""            # local torchvision-layout state dict (backbone=resnet50)
    # > 0: the CNN also sees the frame this many camera frames (10 Hz) earlier, as three more
    # input channels. Why: one frame cannot show which way the arm moves, and the labels turn
    # on it (label_ceiling: a per-frame classifier on the exact simulator state tops out at
    # 94.6 % on the manipulation test split, 98.1 % with the change since the frame before).
    # 0: one frame, as the paper.
    motion_lag: int = 0

    def __post_init__(self) -> None:
        if not isinstance(self.motion_lag, int) or not 0 <= self.motion_lag <= 50:
            raise ValueError(f"EmbeddingConfig.motion_lag must be an int in 0..50 camera frames, "
                             f"got {self.motion_lag!r}")
        if self.motion_lag and self.backbone != "cnn":
            raise ValueError("EmbeddingConfig.motion_lag needs backbone 'cnn' (a pretrained "
                             "ResNet50 takes one RGB frame)")
        if self.backbone not in BACKBONES:
            raise ValueError(f"EmbeddingConfig.backbone must be one of {BACKBONES}, "
                             f"got {self.backbone!r}")
        _positive(self, "n_classes", "embed_dim", "input_size")
        _fraction(self, "dropout")
        object.__setattr__(self, "channels", tuple(int(c) for c in self.channels))
        if not self.channels or min(self.channels) < 1:
            raise ValueError(f"EmbeddingConfig.channels must be positive ints, got {self.channels}")
        if self.input_size < 2 ** len(self.channels):
            raise ValueError(f"EmbeddingConfig.input_size {self.input_size} is too small for "
                             f"{len(self.channels)} stride-2 stages")


def resize_frames(frames: np.ndarray, size: int) -> np.ndarray:
    """(N, H, W, 3) uint8 -> (N, size, size, 3) uint8 with area averaging (no aliasing of the
    thin arm links). The one resize used in training and at run time."""
    frames = np.asarray(frames)
    if frames.ndim == 3:
        frames = frames[None]
    if frames.ndim != 4 or frames.shape[-1] != 3 or frames.dtype != np.uint8:
        raise ValueError(f"expected (N, H, W, 3) uint8 frames, got {frames.shape} {frames.dtype}")
    if frames.shape[1:3] == (size, size):
        return np.ascontiguousarray(frames)
    return np.stack([cv2.resize(f, (size, size), interpolation=cv2.INTER_AREA) for f in frames])


def stack_lagged(frames: np.ndarray, lag: int) -> np.ndarray:
    """(T, S, S, 3) consecutive frames -> (T, S, S, 6): each frame with the one ``lag`` frames
    before it (the first frame's for the first ``lag``: causal, never a later frame)."""
    idx = np.maximum(np.arange(len(frames)) - lag, 0)
    return np.concatenate([frames, frames[idx]], axis=-1)


class _ConvStage(nn.Sequential):
    def __init__(self, cin: int, cout: int):
        super().__init__(nn.Conv2d(cin, cout, 3, 2, 1, bias=False), nn.BatchNorm2d(cout),
                         nn.ReLU(inplace=True), nn.Conv2d(cout, cout, 3, 1, 1, bias=False),
                         nn.BatchNorm2d(cout), nn.ReLU(inplace=True))


class Bottleneck(nn.Module):
    """torchvision's ResNet v1.5 bottleneck (stride on the 3x3), same parameter names."""

    expansion = 4

    def __init__(self, cin: int, width: int, stride: int):
        super().__init__()
        cout = width * self.expansion
        self.conv1 = nn.Conv2d(cin, width, 1, bias=False)
        self.bn1 = nn.BatchNorm2d(width)
        self.conv2 = nn.Conv2d(width, width, 3, stride, 1, bias=False)
        self.bn2 = nn.BatchNorm2d(width)
        self.conv3 = nn.Conv2d(width, cout, 1, bias=False)
        self.bn3 = nn.BatchNorm2d(cout)
        self.downsample = None
        if stride != 1 or cin != cout:
            self.downsample = nn.Sequential(nn.Conv2d(cin, cout, 1, stride, bias=False),
                                            nn.BatchNorm2d(cout))

    def forward(self, x):
        idt = x if self.downsample is None else self.downsample(x)
        y = F.relu(self.bn1(self.conv1(x)))
        y = F.relu(self.bn2(self.conv2(y)))
        return F.relu(self.bn3(self.conv3(y)) + idt)


class ResNet50(nn.Module):
    """ResNet50 trunk with torchvision's state-dict names, so its weight files load directly
    (torchvision itself is not usable beside our torch build). Output: (N, 2048) pooled."""

    out_dim = 2048

    def __init__(self):
        super().__init__()
        self.conv1 = nn.Conv2d(3, 64, 7, 2, 3, bias=False)
        self.bn1 = nn.BatchNorm2d(64)
        cin = 64
        for i, (width, blocks, stride) in enumerate(((64, 3, 1), (128, 4, 2), (256, 6, 2),
                                                     (512, 3, 2)), start=1):
            layer = []
            for b in range(blocks):
                layer.append(Bottleneck(cin, width, stride if b == 0 else 1))
                cin = width * Bottleneck.expansion
            setattr(self, f"layer{i}", nn.Sequential(*layer))

    def forward(self, x):
        x = F.max_pool2d(F.relu(self.bn1(self.conv1(x))), 3, 2, 1)
        x = self.layer4(self.layer3(self.layer2(self.layer1(x))))
        return x.mean(dim=(2, 3))


def load_resnet50_weights(trunk: ResNet50, path: str | Path) -> None:
    """Load a torchvision-layout ResNet50 state dict (its ``fc.*`` classifier is ignored)."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"ResNet50 weights file {path} not found (expected a torchvision "
                                f"resnet50 state dict saved with torch.save)")
    try:
        state = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as e:  # noqa: BLE001 - any unpickling failure means a bad file
        raise ValueError(f"ResNet50 weights file {path} is not a readable torch state dict: {e}") \
            from None
    if not isinstance(state, dict):
        raise ValueError(f"ResNet50 weights file {path} holds a {type(state).__name__}, expected "
                         f"a state dict")
    state = {k: v for k, v in state.items() if not k.startswith("fc.")}
    try:
        missing, unexpected = trunk.load_state_dict(state, strict=False)
    except RuntimeError as e:       # shape mismatches
        raise ValueError(f"ResNet50 weights file {path} does not match a resnet50: "
                         f"{str(e).splitlines()[-1].strip()[:200]}") from None
    if missing or unexpected:
        raise ValueError(f"ResNet50 weights file {path} does not match a resnet50: missing "
                         f"{missing[:3]}..., unexpected {unexpected[:3]}...")


class EmbeddingNet(nn.Module):
    """Frame -> 16-d embedding -> symbol logits. Trained as a per-frame classifier; the tanh
    activations of the 16-unit layer are the embedding the sequence models read."""

    def __init__(self, cfg: EmbeddingConfig):
        super().__init__()
        self.cfg = cfg
        if cfg.backbone == "cnn":
            chans = (self.in_channels,) + cfg.channels
            self.trunk = nn.Sequential(*[_ConvStage(a, b) for a, b in zip(chans, chans[1:])],
                                       nn.AdaptiveAvgPool2d(1), nn.Flatten())
            feat = cfg.channels[-1]
        else:
            self.trunk = ResNet50()
            if cfg.resnet_weights:
                load_resnet50_weights(self.trunk, cfg.resnet_weights)
            feat = ResNet50.out_dim
        self.embed = nn.Sequential(nn.Dropout(cfg.dropout), nn.Linear(feat, cfg.embed_dim),
                                   nn.Tanh())
        self.head = nn.Linear(cfg.embed_dim, cfg.n_classes)
        # ImageNet statistics: what a pretrained ResNet50 expects, harmless for the CNN.
        rep = self.in_channels // 3
        self.register_buffer("mean", torch.tensor([0.485, 0.456, 0.406] * rep).view(1, -1, 1, 1)
                             * 255)
        self.register_buffer("std", torch.tensor([0.229, 0.224, 0.225] * rep).view(1, -1, 1, 1)
                             * 255)

    @property
    def in_channels(self) -> int:
        return 6 if self.cfg.motion_lag else 3

    def preprocess(self, frames: np.ndarray) -> torch.Tensor:
        """(N, H, W, 3) uint8 CONSECUTIVE camera frames -> (N, S, S, C) uint8 tensor the forward
        takes (C = 6 with motion_lag: each frame beside its lagged one, within ``frames``)."""
        x = resize_frames(frames, self.cfg.input_size)
        return torch.from_numpy(stack_lagged(x, self.cfg.motion_lag) if self.cfg.motion_lag
                                else x)

    def embedding(self, x: torch.Tensor) -> torch.Tensor:
        # x: (N, S, S, C) pixel values 0..255 (uint8, or float after augmentation) -> (N, 16)
        x = (x.permute(0, 3, 1, 2).float() - self.mean) / self.std
        return self.embed(self.trunk(x))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        # x: (N, S, S, C) uint8 -> logits (N, n_classes)
        return self.head(self.embedding(x))

    @torch.no_grad()
    def embed_frames(self, frames: np.ndarray, batch: int = 256) -> np.ndarray:
        """(N, H, W, 3) uint8 consecutive frames (a whole episode) -> (N, 16) float32, in eval
        mode. With motion_lag, frame i is paired with frame max(i - lag, 0) of ``frames``."""
        was = self.training
        self.eval()
        x = self.preprocess(frames)
        out = [self.embedding(x[i:i + batch]).numpy() for i in range(0, len(x), batch)]
        self.train(was)
        return np.concatenate(out) if out else np.zeros((0, self.cfg.embed_dim), np.float32)


# ----------------------------------------------------------------------------------------------
# Sequence models
# ----------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class SeqConfig:
    """Shared by all sequence models: what goes in and out, and the window (SL)."""

    n_symbols: int = 12
    embed_dim: int = 16
    # > 0: each frame's input also carries this many joint-state features after the embedding
    # (joints.JOINT_FEATURES: positions and velocities), normalised inside the model.
    joint_dim: int = 0
    window: int = 20            # SL: frames of history per prediction
    n_tasks: int = 0            # > 0: goal-conditioned on a task index in [0, n_tasks)
    task_dim: int = 8
    hidden: int = 256
    dropout: float = 0.1

    def __post_init__(self) -> None:
        _positive(self, "n_symbols", "embed_dim", "window", "task_dim", "hidden")
        _fraction(self, "dropout")
        for n in ("n_tasks", "joint_dim"):
            if not isinstance(getattr(self, n), int) or getattr(self, n) < 0:
                raise ValueError(f"{type(self).__name__}.{n} must be an int >= 0, "
                                 f"got {getattr(self, n)!r}")

    @property
    def input_dim(self) -> int:
        """Width of one frame's input: the embedding, then the joint features."""
        return self.embed_dim + self.joint_dim

    @property
    def bos(self) -> int:
        """Decoder input index for 'no symbol known' (before the first prediction)."""
        return self.n_symbols


@dataclass(frozen=True)
class Seq2SeqConfig(SeqConfig):
    symbol_dim: int = 32        # decoder input symbol embedding


@dataclass(frozen=True)
class AttentionLSTMConfig(SeqConfig):
    attn_dim: int = 128


@dataclass(frozen=True)
class TCNConfig(SeqConfig):
    hidden: int = 128
    kernel: int = 3
    dilations: tuple[int, ...] = (1, 2, 4, 8)

    def __post_init__(self) -> None:
        super().__post_init__()
        object.__setattr__(self, "dilations", tuple(int(d) for d in self.dilations))
        if self.kernel < 2 or not self.dilations or min(self.dilations) < 1:
            raise ValueError(f"TCNConfig needs kernel >= 2 and dilations >= 1, got kernel="
                             f"{self.kernel}, dilations={self.dilations}")


class _FrameInput(nn.Module):
    """Per-frame input of every sequence model: the embedding, the joint features standardised
    with the training split's statistics (buffers, so the checkpoint carries them; see
    ``set_joint_norm``), and a learned task embedding (multi-task models only)."""

    def __init__(self, cfg: SeqConfig):
        super().__init__()
        self.embed_dim, self.joint_dim = cfg.embed_dim, cfg.joint_dim
        self.table = nn.Embedding(cfg.n_tasks, cfg.task_dim) if cfg.n_tasks else None
        self.out_dim = cfg.input_dim + (cfg.task_dim if cfg.n_tasks else 0)
        if cfg.joint_dim:
            self.register_buffer("joint_mean", torch.zeros(cfg.joint_dim))
            self.register_buffer("joint_std", torch.ones(cfg.joint_dim))

    def set_joint_norm(self, mean, std) -> None:
        """Standardise the joint features with these (J,) statistics (the training split's)."""
        mean = torch.as_tensor(np.asarray(mean, np.float32))
        std = torch.as_tensor(np.asarray(std, np.float32))
        if not self.joint_dim or mean.shape != (self.joint_dim,) or std.shape != mean.shape:
            raise ValueError(f"joint statistics must be ({self.joint_dim},), got "
                             f"{tuple(mean.shape)} and {tuple(std.shape)}")
        if not torch.all(std > 0) or not torch.all(torch.isfinite(mean)):
            raise ValueError("joint statistics need finite means and positive spreads")
        self.joint_mean.copy_(mean)
        self.joint_std.copy_(std)

    def forward(self, x: torch.Tensor, task: torch.Tensor | None) -> torch.Tensor:
        if self.joint_dim:
            e = self.embed_dim
            x = torch.cat([x[..., :e], (x[..., e:] - self.joint_mean) / self.joint_std], dim=-1)
        if self.table is None:
            return x
        if task is None:
            raise ValueError("this model is goal-conditioned: pass the task index")
        return torch.cat([x, self.table(task)[:, None].expand(-1, x.shape[1], -1)], dim=-1)


class Seq2Seq(nn.Module):
    """The paper's model: encoder LSTM over the window -> (h, c); decoder LSTM started from that
    state reads the symbol sequence and predicts it one step ahead."""

    uses_symbols = True

    def __init__(self, cfg: Seq2SeqConfig):
        super().__init__()
        self.cfg = cfg
        self.task_in = _FrameInput(cfg)
        self.encoder = nn.LSTM(self.task_in.out_dim, cfg.hidden, batch_first=True)
        self.symbols = nn.Embedding(cfg.n_symbols + 1, cfg.symbol_dim)   # + BOS
        self.decoder = nn.LSTM(cfg.symbol_dim, cfg.hidden, batch_first=True)
        self.drop = nn.Dropout(cfg.dropout)
        self.out = nn.Linear(cfg.hidden, cfg.n_symbols)

    def forward(self, x, sym_in, task=None):
        # x (B, L, E), sym_in (B, L) -> (B, L, K)
        _, state = self.encoder(self.task_in(x, task))          # state: 2 x (1, B, H)
        y, _ = self.decoder(self.symbols(sym_in), state)        # (B, L, H)
        return self.out(self.drop(y))


class AttentionLSTM(nn.Module):
    """The paper's baseline: a many-to-many single-layer LSTM whose output at j attends (additive,
    Bahdanau) over its hidden states 1..j -- causal inside the window."""

    uses_symbols = False

    def __init__(self, cfg: AttentionLSTMConfig):
        super().__init__()
        self.cfg = cfg
        self.task_in = _FrameInput(cfg)
        self.lstm = nn.LSTM(self.task_in.out_dim, cfg.hidden, batch_first=True)
        self.w_key = nn.Linear(cfg.hidden, cfg.attn_dim, bias=False)
        self.w_query = nn.Linear(cfg.hidden, cfg.attn_dim)
        self.v = nn.Linear(cfg.attn_dim, 1, bias=False)
        self.drop = nn.Dropout(cfg.dropout)
        self.out = nn.Linear(2 * cfg.hidden, cfg.n_symbols)

    def forward(self, x, sym_in=None, task=None):
        h, _ = self.lstm(self.task_in(x, task))                            # (B, L, H)
        return self._attend(h, h)                                          # (B, L, K)

    def forward_last(self, x, sym_in=None, task=None):
        """The output at the window's last position only, (B, K): what streaming needs,
        without the other L - 1 queries (O(L^2) of the attention)."""
        h, _ = self.lstm(self.task_in(x, task))
        return self._attend(h, h[:, -1:])[:, 0]

    def _attend(self, h, q):
        # h (B, L, H) keys; q (B, Q, H) the states of the last Q positions, the queries
        # -> (B, Q, K). Training passes h itself as q, not a slice of it: a slice changes the
        # order in which the backward pass sums h's gradient, and with it the trained weights'
        # last bits.
        # score[b, i, j] = v . tanh(W k_j + U q_i), only j <= i (i counted from the window start)
        L, Q = h.shape[1], q.shape[1]
        s = self.v(torch.tanh(self.w_key(h)[:, None] + self.w_query(q)[:, :, None])).squeeze(-1)
        causal = torch.ones(Q, L, dtype=torch.bool, device=h.device).tril(L - Q)
        ctx = torch.softmax(s.masked_fill(~causal, -1e9), dim=-1) @ h     # (B, Q, H)
        return self.out(self.drop(torch.cat([q, ctx], dim=-1)))


class CausalTCN(nn.Module):
    """Beyond the paper: residual stack of causal dilated 1-D convolutions (left padding only)."""

    uses_symbols = False

    def __init__(self, cfg: TCNConfig):
        super().__init__()
        self.cfg = cfg
        self.task_in = _FrameInput(cfg)
        self.inp = nn.Conv1d(self.task_in.out_dim, cfg.hidden, 1)
        self.convs = nn.ModuleList(nn.Conv1d(cfg.hidden, cfg.hidden, cfg.kernel, dilation=d)
                                   for d in cfg.dilations)
        self.mix = nn.ModuleList(nn.Conv1d(cfg.hidden, cfg.hidden, 1) for _ in cfg.dilations)
        self.drop = nn.Dropout(cfg.dropout)
        self.out = nn.Conv1d(cfg.hidden, cfg.n_symbols, 1)

    @property
    def receptive_field(self) -> int:
        return 1 + (self.cfg.kernel - 1) * sum(self.cfg.dilations)

    def forward(self, x, sym_in=None, task=None):
        h = self.inp(self.task_in(x, task).transpose(1, 2))               # (B, H, L)
        for conv, mix, d in zip(self.convs, self.mix, self.cfg.dilations):
            y = conv(F.pad(h, ((self.cfg.kernel - 1) * d, 0)))            # causal: pad left
            h = h + mix(self.drop(F.relu(y)))
        return self.out(h).transpose(1, 2)                                 # (B, L, K)


#: kind -> (config class, module class): what checkpoints name and rebuild.
MODEL_KINDS: dict[str, tuple[type, type]] = {
    "embedding": (EmbeddingConfig, EmbeddingNet),
    "seq2seq": (Seq2SeqConfig, Seq2Seq),
    "attn_lstm": (AttentionLSTMConfig, AttentionLSTM),
    "tcn": (TCNConfig, CausalTCN),
}
SEQ_KINDS: tuple[str, ...] = ("seq2seq", "attn_lstm", "tcn")


def build(kind: str, **config) -> nn.Module:
    if kind not in MODEL_KINDS:
        raise ValueError(f"unknown model kind {kind!r}; expected one of {', '.join(MODEL_KINDS)}")
    cfg_cls, cls = MODEL_KINDS[kind]
    return cls(cfg_cls(**config))


def kind_of(model: nn.Module) -> str:
    for kind, (_, cls) in MODEL_KINDS.items():
        if type(model) is cls:
            return kind
    raise ValueError(f"{type(model).__name__} is not one of the known model kinds")

"""Model files: weights + the config that rebuilds the module + metadata, in one torch file.

Loaded with ``torch.load(..., weights_only=True)`` (no pickle of code objects), so a checkpoint
holds only tensors and plain containers: kind, config as a dict, state dict, meta (data set seed
and version, code commit, test metrics, symbol table, task). nanoGPT keeps its model_args the
same way.
"""
from __future__ import annotations

import dataclasses
import os
import subprocess
import tempfile
from pathlib import Path

import torch
from torch import nn

from .models import MODEL_KINDS, kind_of

FORMAT = "sil-symbol-predictor-checkpoint"
VERSION = 1


def _plain(v):
    """Config values as JSON-like containers (tuples become lists) for weights_only loading."""
    if isinstance(v, (tuple, list)):
        return [_plain(x) for x in v]
    return v


def code_commit() -> str:
    try:
        return subprocess.run(["git", "rev-parse", "--short", "HEAD"], capture_output=True,
                              text=True, cwd=Path(__file__).parent, timeout=5).stdout.strip()
    except (OSError, subprocess.SubprocessError):
        return ""


def save_checkpoint(path: str | Path, model: nn.Module, meta: dict | None = None) -> Path:
    """Atomic write (temp file + rename): an interrupted save never leaves half a model."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    blob = {
        "format": FORMAT, "version": VERSION, "kind": kind_of(model),
        "config": {k: _plain(v) for k, v in dataclasses.asdict(model.cfg).items()},
        "state_dict": {k: v.detach().cpu() for k, v in model.state_dict().items()},
        "meta": {"commit": code_commit(), **(meta or {})},
    }
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.")
    os.close(fd)
    try:
        torch.save(blob, tmp)
        os.replace(tmp, path)
    finally:
        if os.path.exists(tmp):
            os.unlink(tmp)
    return path


def load_checkpoint(path: str | Path, kind: str | tuple[str, ...] | None = None
                    ) -> tuple[nn.Module, dict]:
    """-> (model in eval mode, meta). ``kind`` restricts which model kinds are acceptable.

    Raises FileNotFoundError / ValueError naming the file and what was expected."""
    path = Path(path)
    want = f"a {FORMAT} v{VERSION} file written by symbol_predictor.checkpoint"
    if not path.is_file():
        raise FileNotFoundError(f"model file {path} not found (expected {want})")
    try:
        blob = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as e:  # noqa: BLE001 - truncated zip, random bytes, pickle of code: all bad
        raise ValueError(f"model file {path} is corrupt or not a torch file "
                         f"({e.__class__.__name__}: {str(e)[:200]}); expected {want}") from None
    if not isinstance(blob, dict) or blob.get("format") != FORMAT:
        raise ValueError(f"model file {path} is not a symbol-predictor checkpoint; expected {want}")
    if blob.get("version") != VERSION:
        raise ValueError(f"model file {path} has checkpoint version {blob.get('version')!r}; "
                         f"this code reads version {VERSION}")
    kinds = (kind,) if isinstance(kind, str) else kind
    got = blob.get("kind")
    if got not in MODEL_KINDS or (kinds and got not in kinds):
        raise ValueError(f"model file {path} holds a {got!r} model; expected "
                         f"{' or '.join(kinds or tuple(MODEL_KINDS))}")
    cfg_cls, cls = MODEL_KINDS[got]
    try:
        cfg = cfg_cls(**blob["config"])
        # The state dict already holds any ResNet50 weights: do not need the original file here.
        model = cls(dataclasses.replace(cfg, resnet_weights="") if hasattr(cfg, "resnet_weights")
                    else cfg)
        model.cfg = cfg
        model.load_state_dict(blob["state_dict"], strict=True)
    except (TypeError, ValueError, RuntimeError, KeyError) as e:
        raise ValueError(f"model file {path}: weights or config do not match a {got} model "
                         f"({str(e).splitlines()[0][:300]})") from None
    model.eval()
    return model, dict(blob.get("meta", {}))


def load_model(node, path: str | Path, kind):
    """``load_checkpoint`` for a node: a missing or bad file is logged and raises
    ``NodeConfigError`` (exit code 2: a wrong parameter, not worth a respawn)."""
    from sil_common.node_utils import NodeConfigError   # ROS: only nodes call this

    try:
        return load_checkpoint(path, kind)
    except (FileNotFoundError, ValueError) as e:
        node.get_logger().error(f"cannot load the model: {e}")
        raise NodeConfigError(str(e)) from None

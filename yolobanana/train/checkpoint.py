"""Checkpoints as plain data: ``{config, state_dict, optimizer, epoch, metrics, versions, ...}``.

``state_dict`` holds the EMA weights (what is validated, exported and shipped); a training checkpoint
also carries ``model`` (the raw weights), ``ema_updates``, ``step`` (optimiser steps done inside
``epoch``), ``train_options`` and ``rng`` so ``--resume`` continues bit-for-bit. Everything is
tensors, numbers, strings, lists and dicts, so it loads with ``torch.load(weights_only=True)``.
Writes are atomic: a temporary file in the same folder, then ``os.replace``.
"""

from __future__ import annotations

import os
import platform
from pathlib import Path

import torch

from ..atomic import atomic_path
from ..errors import InputError
from ..models.config import YoloConfig
from ..models.yolo import YoloDetector

REQUIRED = ("config", "state_dict", "epoch", "metrics", "versions")


def versions() -> dict:
    import torchvision

    from .. import __version__

    return {"yolobanana": __version__, "torch": str(torch.__version__), "torchvision": str(torchvision.__version__),
            "python": platform.python_version()}


def save_checkpoint(payload: dict, path) -> Path:
    """Write ``payload`` to ``path`` atomically; returns the path."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    missing = [k for k in REQUIRED if k not in payload]
    if missing:
        raise ValueError(f"checkpoint payload lacks {missing}")
    with atomic_path(path) as tmp:
        torch.save(payload, tmp)
    return path


def load_checkpoint(path) -> dict:
    """Load a checkpoint with ``weights_only=True``; ``InputError`` when it is not one of ours."""
    path = Path(path)
    if not path.is_file():
        raise InputError("checkpoint not found", path)
    try:
        ckpt = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as exc:  # unpickling errors come in many types
        raise InputError(f"not a loadable checkpoint ({_load_error(path, exc)})", path) from None
    if not isinstance(ckpt, dict) or any(k not in ckpt for k in REQUIRED):
        raise InputError(f"not a yolobanana checkpoint (needs keys {', '.join(REQUIRED)})", path)
    return ckpt


def _load_error(path: Path, exc: Exception) -> str:
    """What made ``torch.load(weights_only=True)`` fail, in a few words: not a file ``torch.save`` writes
    (neither its zip archive nor a legacy pickle), a truncated archive, or the pickled object the safe
    loader refuses (torch's own message goes on to suggest ``weights_only=False``, which this package
    never does: SPEC §7)."""
    with open(path, "rb") as f:
        head = f.read(4)
    if not (head.startswith(b"PK\x03\x04") or head.startswith(b"\x80")):
        return "not a file written by torch.save"
    text = str(exc)
    if "WeightsUnpickler error:" in text:
        detail = next((line.strip() for line in text.split("WeightsUnpickler error:", 1)[1].splitlines()
                       if line.strip()), "")
        return f"the weights-only loader refuses it: {_first_sentence(detail)}".rstrip(": ")
    return f"{type(exc).__name__}: {_first_sentence(text.splitlines()[0] if text else '')}"


def _first_sentence(text: str) -> str:
    return text.split(". ")[0].rstrip(".")


def model_from_checkpoint(ckpt: dict | str | os.PathLike, weights: str = "state_dict",
                          path: str | os.PathLike | None = None) -> YoloDetector:
    """Rebuild the detector of a checkpoint (EMA weights by default), in eval mode, on the CPU; ``path``
    names a checkpoint given as its loaded dict in errors."""
    if not isinstance(ckpt, dict):
        path = ckpt
        ckpt = load_checkpoint(path)
    config = ckpt.get("config")
    if isinstance(config, dict) and "geometry" in config:
        raise InputError("a stalk refiner's checkpoint ('yolobanana train-refiner'; its ONNX export is what "
                         "--refiner takes), not a detector's", path)
    try:
        model = YoloDetector(YoloConfig.from_dict(ckpt["config"]))
        model.load_state_dict(ckpt[weights])
    except (ValueError, RuntimeError, KeyError) as exc:
        raise InputError(f"checkpoint does not fit its model config: {str(exc).splitlines()[0]}", path) from None
    return model.eval()

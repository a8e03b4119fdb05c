"""Export a YOLO-Banana model to ONNX with our metadata, optional in-graph NMS and a parity check.

The exported graph follows the detector contract of ``docs/DEVELOPING.md``: input ``images`` float32
NCHW RGB 0–1 with a dynamic batch (and, with ``dynamic=True``, dynamic height and width); output
``output0`` ``(B, N, 5 + nc)`` decoded predictions, or with ``nms=True`` ``detections`` ``(K, 7)`` rows of
``batch, x1, y1, x2, y2, score, class`` after class-wise NMS inside the graph.
"""

from __future__ import annotations

import copy
import json
import os
import tempfile
import warnings
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
import torchvision
from torch import nn

from ..atomic import atomic_path
from ..boxes import CLASS_NAMES
from ..detector import FORMAT_VERSION, session_options

OPSET = 17


class OnnxMish(nn.Module):
    """Mish, ``x · tanh(softplus(x))``, written as ``x · n / (n + 2)`` with ``n = e (e + 2)``, ``e = exp(x)``.

    The same function (``tanh(log(1 + e)) = ((1 + e)² − 1) / ((1 + e)² + 1)``); ``x`` is clipped at 20
    inside the exponential, where the ratio is 1 in float32. ONNX Runtime's CPU ``Softplus`` and ``Tanh``
    make the plain form several times slower than the convolutions around it; Exp/Mul/Div are cheap.
    """

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        e = torch.exp(torch.clamp(x, max=20.0))
        n = e * (e + 2.0)
        return x * n / (n + 2.0)


def onnx_friendly(model: nn.Module) -> nn.Module:
    """A copy of ``model`` with every ``nn.Mish`` replaced by :class:`OnnxMish` (same weights, same outputs)."""
    model = copy.deepcopy(model)
    for parent in model.modules():
        for name, child in parent.named_children():
            if isinstance(child, nn.Mish):
                setattr(parent, name, OnnxMish())
    return model


class _WithNMS(nn.Module):
    """Wraps a detector so the graph ends in score filtering and class-wise NMS (torchvision ops)."""

    def __init__(self, model: nn.Module, conf: float, iou: float, max_det: int):
        super().__init__()
        self.model, self.conf, self.iou, self.max_det = model, conf, iou, max_det

    def forward(self, images: torch.Tensor) -> torch.Tensor:
        pred = self.model(images)  # (B, N, 5 + nc)
        b, n, _ = pred.shape
        batch = torch.arange(b, device=pred.device).repeat_interleave(n).to(pred.dtype)
        pred = pred.reshape(b * n, -1)
        cls_score, cls = pred[:, 5:].max(dim=1)
        score = pred[:, 4] * cls_score
        keep = score >= self.conf
        pred, score, cls, batch = pred[keep], score[keep], cls[keep], batch[keep]
        half = pred[:, 2:4] / 2
        boxes = torch.cat([pred[:, :2] - half, pred[:, :2] + half], dim=1)
        group = batch.long() * (pred.shape[1] - 5) + cls
        kept = torchvision.ops.batched_nms(boxes, score, group, self.iou)[: self.max_det * b]
        return torch.cat(
            [batch[kept, None], boxes[kept], score[kept, None], cls[kept, None].to(pred.dtype)], dim=1
        )


@dataclass(frozen=True)
class ExportReport:
    """What an export wrote and how closely ONNX Runtime matched torch on the check input."""

    path: Path
    input_shape: tuple[int, ...]
    check_shape: tuple[int, ...]
    max_abs_diff: float
    parity_ok: bool
    nms_rows: int | None = None  # with NMS in the graph: detection rows the check compared (0: none above conf)


def _metadata(names, strides, imgsz, config: dict, metrics: dict, nms: dict | None,
              native_mish: bool) -> dict[str, str]:
    """Our metadata props; ``nms``: the in-graph NMS's ``conf``, ``iou`` and ``max_det``, or ``None``.
    JSON values are strict JSON (a NaN metric, as a class missing from the val split gives, is ``null``)."""
    meta = {
        "yolobanana": FORMAT_VERSION,
        "names": json.dumps({str(i): n for i, n in enumerate(names)}),
        "stride": json.dumps([int(s) for s in strides]),
        "imgsz": json.dumps([int(imgsz[0]), int(imgsz[1])]),
        "config": json.dumps(config, sort_keys=True),
        "metrics": json.dumps(_strict(metrics), sort_keys=True, allow_nan=False),
        "nms": "true" if nms else "false",
        "mish": "native" if native_mish else "exp",
        "task": "detect",
    }
    if nms:
        meta["nms_settings"] = json.dumps(nms, sort_keys=True)
    return meta


def _strict(value):
    """``value`` with every non-finite float as ``None`` (JSON's ``null``)."""
    if isinstance(value, dict):
        return {k: _strict(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_strict(v) for v in value]
    if isinstance(value, float) and not np.isfinite(value):
        return None
    return value


def export_onnx(model: nn.Module, out: str | os.PathLike, *, config: dict, strides, imgsz=416,
                names=CLASS_NAMES, metrics: dict | None = None, dynamic: bool = True, nms: bool = False,
                conf: float = 0.25, iou: float = 0.45, max_det: int = 300, check: bool = True,
                rtol: float = 1e-3, atol: float = 1e-4, native_mish: bool = False) -> ExportReport:
    """Export ``model`` (eval-mode forward -> decoded ``(B, N, 5 + nc)``) to ``out`` atomically.

    Mish is written as :class:`OnnxMish`, the form ONNX Runtime's CPU provider runs fastest, unless
    ``native_mish``: then torch's own ``Softplus``, ``Tanh``, ``Mul``, which ONNX Runtime runs about
    2.7× slower and which OpenCV's DNN module (OpenCV ≥ 5) and OpenVINO fuse into the convolution
    before it (``python bench/runtimes.py``). The metadata's ``mish`` says which (``exp`` or ``native``).

    The parity check feeds ONNX Runtime and torch a batch of two random images of a *different* size
    than the export example (when ``dynamic``; otherwise another batch size only) and compares outputs
    with ``rtol``/``atol``. With ``nms`` it compares the raw predictions of the graph before NMS (exported
    alone to a temporary file), since random images rarely hold a detection above ``conf``, and the
    NMS rows as well (their count is the report's ``nms_rows``).
    """
    import onnx

    imgsz = (imgsz, imgsz) if isinstance(imgsz, int) else tuple(imgsz)
    out = Path(out)
    model = model.eval().float()
    wrapped = _WithNMS(model, conf, iou, max_det).eval() if nms else model  # the reference of the parity check
    graph = model if native_mish else onnx_friendly(model)
    exported = _WithNMS(graph, conf, iou, max_det).eval() if nms else graph
    example = torch.rand(1, 3, *imgsz, generator=torch.Generator().manual_seed(0))
    output_name = "detections" if nms else "output0"
    axes = {"images": {0: "batch"}}
    if dynamic:
        axes["images"].update({2: "height", 3: "width"})
    axes[output_name] = {0: "detections"} if nms else {0: "batch", 1: "anchors"}
    with atomic_path(out, suffix=".onnx") as tmp:
        with warnings.catch_warnings(), torch.no_grad():
            warnings.simplefilter("ignore")
            torch.onnx.export(exported, (example,), tmp, input_names=["images"], output_names=[output_name],
                              opset_version=OPSET, dynamic_axes=axes, do_constant_folding=True, dynamo=False)
        proto = onnx.load(tmp)
        settings = {"conf": float(conf), "iou": float(iou), "max_det": int(max_det)} if nms else None
        for key, value in _metadata(names, strides, imgsz, config, metrics or {}, settings, native_mish).items():
            entry = proto.metadata_props.add()
            entry.key, entry.value = key, value
        onnx.checker.check_model(proto)
        onnx.save(proto, tmp)

    check_hw = (imgsz[0] - 64, imgsz[1] + 32) if dynamic else imgsz
    check_input = torch.rand(2, 3, *check_hw, generator=torch.Generator().manual_seed(1))
    diff, ok, rows = float("nan"), True, None
    if check:
        diff, ok, got = _parity(out, wrapped, check_input, rtol, atol)
        if nms:
            rows = len(got)
            with tempfile.TemporaryDirectory(prefix="yolobanana-export-") as folder, \
                    warnings.catch_warnings(), torch.no_grad():
                warnings.simplefilter("ignore")
                raw = Path(folder) / "raw.onnx"
                torch.onnx.export(graph, (example,), raw, input_names=["images"], output_names=["output0"],
                                  opset_version=OPSET, dynamic_axes={"images": axes["images"]},
                                  do_constant_folding=True, dynamo=False)
                raw_diff, raw_ok, _ = _parity(raw, model, check_input, rtol, atol)
            diff, ok = max(diff, raw_diff), ok and raw_ok
    return ExportReport(out, tuple(example.shape), tuple(check_input.shape), diff, ok, rows)


def _parity(path, reference: nn.Module, check_input: torch.Tensor, rtol: float, atol: float):
    """Largest |ONNX Runtime − torch| on ``check_input``, whether they agree within ``rtol``/``atol``, and
    ONNX Runtime's output."""
    import onnxruntime as ort

    session = ort.InferenceSession(str(path), session_options(), providers=["CPUExecutionProvider"])
    got = session.run(None, {"images": check_input.numpy()})[0]
    with torch.no_grad():
        want = reference(check_input).numpy()
    if got.shape != want.shape:
        return float("nan"), False, got
    diff = float(np.max(np.abs(got - want))) if got.size else 0.0
    return diff, bool(np.allclose(got, want, rtol=rtol, atol=atol)), got


def export_checkpoint(weights: str | os.PathLike, out: str | os.PathLike, **kwargs) -> ExportReport:
    """Load a training checkpoint (``weights_only=True``) and export its model; see :func:`export_onnx`.

    ``imgsz`` defaults to the checkpoint's training size (its ``imgsz`` key, else 416).
    """
    from ..train.checkpoint import load_checkpoint, model_from_checkpoint

    ckpt = load_checkpoint(weights)
    model = model_from_checkpoint(ckpt, path=weights)
    imgsz = ckpt.get("imgsz") or ckpt.get("train_options", {}).get("imgsz") or 416
    kwargs.setdefault("imgsz", int(imgsz))
    metrics = ckpt.get("metrics", {})
    return export_onnx(model, out, config=model.config.to_dict(), strides=model.config.strides,
                       names=tuple(model.config.names), metrics=_jsonable(metrics), **kwargs)


def _jsonable(value):
    """Checkpoint metrics as plain JSON values (tensors and numpy scalars become numbers)."""
    if isinstance(value, dict):
        return {str(k): _jsonable(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_jsonable(v) for v in value]
    if hasattr(value, "item"):
        return value.item()
    return value

"""ONNX export of YOLO-Banana checkpoints (needs the ``train`` extra: torch, onnx)."""

from ..errors import require

# torch missing: a one-line error naming the extra to install, not a bare ImportError
require("torch", "train", "ONNX export")
require("onnx", "train", "ONNX export")

from .onnx import ExportReport, export_checkpoint, export_onnx  # noqa: E402

__all__ = ["ExportReport", "export_checkpoint", "export_onnx"]

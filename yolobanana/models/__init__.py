"""YOLO-Banana and the YOLOv4 baseline in PyTorch (this subpackage imports torch)."""

from ..errors import require

# torch missing: a one-line error naming the extra to install, not a bare ImportError
require("torch", "train", "the YOLO-Banana models")

from .config import YoloConfig  # noqa: E402
from .summary import ModelSummary, summarize  # noqa: E402
from .yolo import MODELS, YoloDetector, build, config_for, from_config  # noqa: E402

__all__ = ["MODELS", "ModelSummary", "YoloConfig", "YoloDetector", "build", "config_for", "from_config", "summarize"]

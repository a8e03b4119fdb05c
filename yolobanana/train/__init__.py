"""Training and evaluation of the YOLO-Banana family (this subpackage imports torch)."""

from ..errors import require

# torch missing: a one-line error naming the extra to install, not a bare ImportError
require("torch", "train", "training")

from ..coco_eval import APResult, coco_ap  # noqa: E402
from .checkpoint import load_checkpoint, model_from_checkpoint, save_checkpoint  # noqa: E402
from .trainer import Trainer, TrainOptions, TrainResult  # noqa: E402

__all__ = ["APResult", "TrainOptions", "TrainResult", "Trainer", "coco_ap", "load_checkpoint",
           "model_from_checkpoint", "save_checkpoint"]

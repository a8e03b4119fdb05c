"""Training and evaluation of the YOLO-Banana family (this subpackage imports torch)."""

from ..coco_eval import APResult, coco_ap
from .checkpoint import load_checkpoint, model_from_checkpoint, save_checkpoint
from .trainer import Trainer, TrainOptions, TrainResult

__all__ = ["APResult", "TrainOptions", "TrainResult", "Trainer", "coco_ap", "load_checkpoint",
           "model_from_checkpoint", "save_checkpoint"]

"""The detector (backbone + neck + head) and the named builders of the family.

Names: ``yolo-banana-{n,s,m,l}`` (pruned: no SPP, slim neck), ``yolov4-{n,s,m,l}`` (the unpruned
baseline: SPP + full neck), ``yolo-banana-n4`` and ``yolo-banana-l4`` (``n`` and ``l`` with a fourth
head at stride 4, for small objects such as distant stalks). ``l`` is the paper-size network
(CSPDarknet53 at full width and depth).

Forward contract (docs/DEVELOPING.md): in ``train()`` mode the raw per-stride head maps
``(B, A, H_i, W_i, 5 + nc)``; in ``eval()`` mode the decoded ``(B, N, 5 + nc)`` tensor
(cx, cy, w, h in input pixels, then sigmoid objectness and class probabilities). Input: float32
``(B, 3, H, W)`` RGB in [0, 1], H and W multiples of 32 (of the largest stride).
"""

from __future__ import annotations

from dataclasses import replace

import torch
from torch import nn

from .backbone import CSPDarknet53
from .config import ANCHORS_416, ANCHORS_STRIDE4, YoloConfig
from .head import AnchorHead
from .neck import PANNeck

# (depth, width) multipliers of the four sizes.
SIZES = {"n": (0.33, 0.25), "s": (0.33, 0.50), "m": (0.67, 0.75), "l": (1.0, 1.0)}


class YoloDetector(nn.Module):
    """YOLOv4-family detector built from a :class:`YoloConfig`."""

    def __init__(self, config: YoloConfig):
        super().__init__()
        self.config = config
        self.backbone = CSPDarknet53(config.depth, config.width, config.activation)
        # Backbone channels at strides 4, 8, 16, 32; keep those of the detection strides.
        chans = dict(zip((4, 8, 16, 32), self.backbone.channels, strict=True))
        self._skip = 4 - len(config.strides)  # backbone outputs to drop (C2 when strides start at 8)
        self.neck = PANNeck(tuple(chans[s] for s in config.strides), config.neck, config.spp, config.neck_activation)
        self.head = AnchorHead(self.neck.out_channels, config.num_classes, config.anchors, config.strides)

    @property
    def stride(self) -> int:
        """Largest stride: input sides must be multiples of it."""
        return max(self.config.strides)

    def forward(self, x: torch.Tensor):
        if x.ndim != 4 or x.shape[1] != 3:
            raise ValueError(f"expected input (B, 3, H, W), got {tuple(x.shape)}")
        if x.shape[2] % self.stride or x.shape[3] % self.stride:
            raise ValueError(f"input height and width must be multiples of {self.stride}, got {tuple(x.shape[2:])}")
        feats = self.backbone(x)[self._skip :]
        raw = self.head(self.neck(feats))
        if self.training:
            return raw
        return self.head.decode(raw)


def config_for(name: str, *, num_classes: int = 2, names: tuple[str, ...] | None = None) -> YoloConfig:
    """The :class:`YoloConfig` of a registry name (see :data:`MODELS`)."""
    if name not in MODELS:
        raise ValueError(f"unknown model {name!r}; choose one of: {', '.join(MODELS)}")
    family, size = name.rsplit("-", 1)
    four = size.endswith("4")
    depth, width = SIZES[size.rstrip("4")]
    if names is None:
        names = ("bunch", "stalk") if num_classes == 2 else tuple(f"class{i}" for i in range(num_classes))
    cfg = YoloConfig(name=name, num_classes=num_classes, names=tuple(names), depth=depth, width=width)
    if family == "yolov4":
        cfg = replace(cfg, spp=True, neck="full")
    else:
        cfg = replace(cfg, spp=False, neck="slim")
    if four:
        cfg = replace(cfg, strides=(4, 8, 16, 32), anchors=(ANCHORS_STRIDE4, *ANCHORS_416))
    return cfg


def from_config(config: YoloConfig | dict) -> YoloDetector:
    """Build a detector (random weights) from a config or its dict form."""
    if isinstance(config, dict):
        config = YoloConfig.from_dict(config)
    return YoloDetector(config)


def _builder(name: str):
    def build_named(*, num_classes: int = 2) -> YoloDetector:
        return YoloDetector(config_for(name, num_classes=num_classes))

    build_named.__name__ = name.replace("-", "_")
    build_named.__doc__ = f"Build ``{name}`` with random weights (keyword-only ``num_classes``)."
    return build_named


MODELS = (
    "yolo-banana-n",
    "yolo-banana-s",
    "yolo-banana-m",
    "yolo-banana-l",
    "yolo-banana-n4",
    "yolo-banana-l4",
    "yolov4-n",
    "yolov4-s",
    "yolov4-m",
    "yolov4-l",
)

yolo_banana_n = _builder("yolo-banana-n")
yolo_banana_s = _builder("yolo-banana-s")
yolo_banana_m = _builder("yolo-banana-m")
yolo_banana_l = _builder("yolo-banana-l")
yolo_banana_n4 = _builder("yolo-banana-n4")
yolo_banana_l4 = _builder("yolo-banana-l4")
yolov4_n = _builder("yolov4-n")
yolov4_s = _builder("yolov4-s")
yolov4_m = _builder("yolov4-m")
yolov4_l = _builder("yolov4-l")


def build(name: str, *, num_classes: int = 2) -> YoloDetector:
    """Build a registered model by name, e.g. ``build("yolo-banana-n")``."""
    return YoloDetector(config_for(name, num_classes=num_classes))

"""Start a model from the weights of a sibling variant that detects at another number of strides.

``yolo-banana-n4`` is ``yolo-banana-n`` with a fourth head at stride 4: the same backbone, the same
neck widths, one more (finer) level in the neck and the head. Its modules that work at strides 8,
16 and 32 have the shapes of ``n``'s, but the neck's and the head's per-level lists count from the
finest level, so ``n``'s level ``i`` is the four-scale model's level ``i + 1``. :func:`transfer`
aligns the levels at the coarsest stride, copies every tensor whose (aligned) name and shape match,
and leaves the rest as initialised. Fine-tuning then trains the new finer level and re-learns the
modules whose input changed (at stride 8 the head now reads the bottom-up path instead of the
top-down one).
"""

from __future__ import annotations

import re
from dataclasses import dataclass

import torch
from torch import nn

# Module lists indexed by detection level (finest first): neck.py's PANNeck and head.py's AnchorHead.
LEVEL_LISTS = ("neck.td_reduce", "neck.td_lateral", "neck.td_stack", "neck.bu_down", "neck.bu_stack",
               "neck.close", "neck.head_conv", "head.convs")
_LEVEL_KEY = re.compile(r"^(" + "|".join(re.escape(p) for p in LEVEL_LISTS) + r")\.(\d+)\.(.+)$")

# Config fields that must agree for the weights to mean the same thing; strides and anchors may differ.
SAME_FIELDS = ("num_classes", "depth", "width", "activation", "neck_activation", "spp", "neck")


@dataclass(frozen=True)
class Transfer:
    """What :func:`transfer` copied: tensor counts and the parameters they hold."""

    copied: int
    total: int
    copied_params: int
    total_params: int

    def summary(self) -> str:
        return (f"{self.copied}/{self.total} tensors ({self.copied_params / max(self.total_params, 1):.0%} "
                f"of the parameters) came from the checkpoint; the rest start fresh")


def conflicting_fields(src: dict, dst: dict) -> list[str]:
    """Config fields (dict forms) on which ``src`` and ``dst`` differ, of those that must agree."""
    return [k for k in SAME_FIELDS if src.get(k) != dst.get(k)]


def aligned_name(name: str, shift: int) -> str | None:
    """The destination name of source tensor ``name`` when the destination has ``shift`` more levels
    (levels aligned at the coarsest stride); ``None`` when that level does not exist there."""
    m = _LEVEL_KEY.match(name)
    if not m:
        return name
    level = int(m.group(2)) + shift
    return f"{m.group(1)}.{level}.{m.group(3)}" if level >= 0 else None


def transfer(model: nn.Module, state_dict: dict[str, torch.Tensor], src_levels: int, dst_levels: int) -> Transfer:
    """Copy the tensors of ``state_dict`` (a ``src_levels``-scale model) into ``model`` (``dst_levels``
    scales) where the aligned name and the shape match; returns the counts."""
    shift = dst_levels - src_levels
    own = model.state_dict()
    take = {}
    for name, tensor in state_dict.items():
        dst = aligned_name(name, shift)
        if dst in own and own[dst].shape == tensor.shape:
            take[dst] = tensor
    model.load_state_dict(take, strict=False)
    params = dict(model.named_parameters())
    return Transfer(copied=len(take), total=len(own),
                    copied_params=sum(t.numel() for n, t in take.items() if n in params),
                    total_params=sum(p.numel() for p in params.values()))

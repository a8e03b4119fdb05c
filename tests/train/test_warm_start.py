"""Warm start of a four-scale model from a three-scale checkpoint (yolobanana.train.warm_start)."""

from __future__ import annotations

import pytest
import torch

pytest.importorskip("torch")

from yolobanana.models import build, config_for  # noqa: E402
from yolobanana.train.warm_start import aligned_name, conflicting_fields, transfer  # noqa: E402


def test_level_names_align_at_the_coarsest_stride():
    assert aligned_name("head.convs.0.weight", 1) == "head.convs.1.weight"
    assert aligned_name("neck.td_stack.1.0.conv.weight", 1) == "neck.td_stack.2.0.conv.weight"
    assert aligned_name("neck.top.body.conv.weight", 1) == "neck.top.body.conv.weight"
    assert aligned_name("backbone.stem.conv.weight", 1) == "backbone.stem.conv.weight"
    assert aligned_name("head.convs.0.bias", -1) is None  # a finer level the destination lacks


def test_n_weights_go_to_the_matching_modules_of_n4():
    torch.manual_seed(0)
    n, n4 = build("yolo-banana-n"), build("yolo-banana-n4")
    fresh = {k: v.clone() for k, v in n4.state_dict().items()}
    src = n.state_dict()
    done = transfer(n4, src, 3, 4)
    got = n4.state_dict()
    # The whole backbone, and every stride-8/16/32 module one level up.
    for name, tensor in src.items():
        if name.startswith("backbone."):
            assert torch.equal(got[name], tensor), name
    assert torch.equal(got["head.convs.1.weight"], src["head.convs.0.weight"])
    assert torch.equal(got["head.convs.3.bias"], src["head.convs.2.bias"])
    assert torch.equal(got["neck.bu_stack.2.1.conv.weight"], src["neck.bu_stack.1.1.conv.weight"])
    # n's stride-8 top-down stack is (1x1, 3x3); n4's is (1x1, 3x3, 1x1): the first two come over.
    assert torch.equal(got["neck.td_stack.1.1.conv.weight"], src["neck.td_stack.0.1.conv.weight"])
    assert torch.equal(got["neck.td_stack.1.2.conv.weight"], fresh["neck.td_stack.1.2.conv.weight"])
    # The new stride-4 level keeps its initialisation.
    for name in ("head.convs.0.weight", "neck.td_lateral.0.conv.weight", "neck.bu_down.0.conv.weight"):
        assert torch.equal(got[name], fresh[name]), name
    assert 0 < done.copied < done.total and 0.8 < done.copied_params / done.total_params < 1.0
    assert "tensors" in done.summary()


def test_only_strides_and_anchors_may_differ():
    n, n4, s, v4 = (config_for(m).to_dict() for m in ("yolo-banana-n", "yolo-banana-n4", "yolo-banana-s", "yolov4-n"))
    assert conflicting_fields(n, n4) == []
    assert conflicting_fields(n, s) == ["width"]
    assert conflicting_fields(n4, v4) == ["spp", "neck"]

"""The AP evaluator (pycocotools COCOeval) against hand-computed cases."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from yolobanana.coco_eval import coco_ap
from yolobanana.train.evaluate import postprocess

NAMES = ("bunch", "stalk")


def gt_two_boxes(crowd=False):
    anns = [
        {"id": 1, "image_id": 1, "category_id": 1, "bbox": [10, 10, 100, 100], "area": 1e4, "iscrowd": 0},
        {"id": 2, "image_id": 1, "category_id": 1, "bbox": [200, 10, 100, 100], "area": 1e4, "iscrowd": 0},
    ]
    if crowd:
        anns.append({"id": 3, "image_id": 1, "category_id": 1, "bbox": [10, 200, 50, 50], "area": 2500,
                     "iscrowd": 1, "ignore": 1})
    return {"images": [{"id": 1, "file_name": "a.jpg", "width": 400, "height": 300}], "annotations": anns,
            "categories": [{"id": 1, "name": "bunch"}, {"id": 2, "name": "stalk"}]}


def shifted(box, iou):
    """The box shifted right so that its IoU with ``box`` (same size) is ``iou``: overlap w·d, union 2wh − w·d·h/h."""
    x, y, w, h = box
    # IoU of equal boxes shifted by s: (w − s) / (w + s)  ->  s = w (1 − IoU) / (1 + IoU)
    return [x + w * (1 - iou) / (1 + iou), y, w, h]


def detections(iou1, iou2):
    """Two bunch detections: d1 (score 0.9) on box 1 at IoU ``iou1``, d2 (score 0.8) on box 2 at ``iou2``."""
    return ({"image_id": 1, "category_id": 1, "bbox": shifted([10, 10, 100, 100], iou1), "score": 0.9},
            {"image_id": 1, "category_id": 1, "bbox": shifted([200, 10, 100, 100], iou2), "score": 0.8})


def test_two_boxes_with_known_ious():
    gt = gt_two_boxes()
    d1, d2 = detections(0.72, 0.57)
    res = coco_ap(gt, [d1, d2], NAMES)
    # IoU thresholds 0.50, 0.55: both true positives -> AP 1.
    # 0.60, 0.65, 0.70: only d1 (ranked first) -> precision 1 up to recall 0.5: 51 of 101 recall points.
    # 0.75 ... 0.95: nothing matches -> 0.
    assert res.per_class["bunch"]["AP50"] == pytest.approx(1.0)
    assert res.per_class["bunch"]["AP50_95"] == pytest.approx((2 * 1.0 + 3 * 51 / 101) / 10)
    assert res.per_class["bunch"]["AP30"] == pytest.approx(1.0)
    assert np.isnan(res.per_class["stalk"]["AP50"])  # no stalk ground truth
    assert res.map50 == pytest.approx(1.0)

    # Swap the scores: at 0.60-0.70 the false positive d2 now ranks first, so precision is 1/2 at
    # recall 0.5 (interpolated back to recall 0): 51 recall points at 0.5.
    res = coco_ap(gt, [dict(d1, score=0.8), dict(d2, score=0.9)], NAMES)
    assert res.per_class["bunch"]["AP50_95"] == pytest.approx((2 * 1.0 + 3 * 0.5 * 51 / 101) / 10)


def test_ap30_counts_a_box_in_the_right_place_that_misses_iou_half():
    res = coco_ap(gt_two_boxes(), list(detections(0.40, 0.72)), NAMES)
    # IoU 0.3: both match -> 1. IoU 0.5: d1 (ranked first) is a false positive, d2 a true positive at
    # precision 1/2, interpolated back to recall 0: 51 recall points at 0.5.
    assert res.per_class["bunch"]["AP30"] == pytest.approx(1.0)
    assert res.per_class["bunch"]["AP50"] == pytest.approx(0.5 * 51 / 101)
    assert "AP30" in res.table().splitlines()[0]


def test_crowd_objects_are_ignored_and_misses_cost_recall():
    gt = gt_two_boxes(crowd=True)
    d1 = {"image_id": 1, "category_id": 1, "bbox": [10, 10, 100, 100], "score": 0.9}
    on_crowd = {"image_id": 1, "category_id": 1, "bbox": [10, 200, 50, 50], "score": 0.95}
    res = coco_ap(gt, [d1, on_crowd], NAMES)
    # The crowd detection is neither TP nor FP; box 2 is missed: recall 0.5 at precision 1.
    assert res.per_class["bunch"]["AP50"] == pytest.approx(51 / 101)
    assert coco_ap(gt, [], NAMES).map50 == 0.0


def test_postprocess_scores_and_nms():
    # Two overlapping boxes of class 0 and one of class 1 at the same place: NMS is class-wise.
    pred = torch.tensor([[[50.0, 50, 20, 20, 0.9, 0.9, 0.1], [51, 50, 20, 20, 0.8, 0.9, 0.1],
                          [50, 50, 20, 20, 0.9, 0.05, 0.8]]])
    det = postprocess(pred, conf=0.25, iou=0.5)[0]
    assert det.shape == (2, 6)
    torch.testing.assert_close(det[0], torch.tensor([40.0, 40, 60, 60, 0.81, 0]))
    assert det[1, 5] == 1 and det[1, 4] == pytest.approx(0.72)


def test_tta_fuses_each_image_with_its_mirror_in_input_pixels():
    from yolobanana.train.evaluate import _fused

    width = 320
    det = torch.tensor([[40.0, 40, 60, 90, 0.9, 1], [200, 10, 260, 60, 0.7, 0]])
    # the mirrored batch saw the stalk at the mirrored place (a twin) and the bunch not at all
    mirrored = torch.tensor([[width - 62.0, 40, width - 42, 90, 0.6, 1]])
    out = _fused(det, mirrored, width)
    assert out.shape == (2, 6)
    torch.testing.assert_close(out[0], torch.tensor([(0.9 * 40 + 0.6 * 42) / 1.5, 40, (0.9 * 60 + 0.6 * 62) / 1.5,
                                                     90, 0.9, 1]))
    torch.testing.assert_close(out[1], det[1])

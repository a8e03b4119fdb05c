"""Mirror test-time augmentation's geometry and fusion (torch-free)."""

import numpy as np
import pytest

from yolobanana.detector import FUSE_IOU, fuse_views, mirror_boxes


def test_mirror_boxes_reflects_x_and_is_its_own_inverse():
    boxes = np.array([[10.0, 5.0, 30.0, 50.0], [0.0, 0.0, 416.0, 256.0]])
    m = mirror_boxes(boxes, 416)
    np.testing.assert_allclose(m, [[386.0, 5.0, 406.0, 50.0], [0.0, 0.0, 416.0, 256.0]])
    np.testing.assert_allclose(mirror_boxes(m, 416), boxes)
    assert mirror_boxes(np.zeros((0, 4)), 416).shape == (0, 4)


def test_twins_fuse_to_their_score_weighted_mean_and_keep_the_best_score():
    a = [100.0, 100.0, 120.0, 200.0]
    b = [104.0, 100.0, 124.0, 200.0]  # the other view's twin: IoU 16/24 = 0.67
    lone = [300.0, 50.0, 310.0, 90.0]  # seen in one view only
    other_class = [100.0, 100.0, 120.0, 200.0]  # a bunch box where the stalk is: never fused with it
    boxes, scores, classes = fuse_views(np.array([a, lone, b, other_class]), np.array([0.6, 0.5, 0.3, 0.4]),
                                        np.array([1, 1, 1, 0]), iou=0.45)
    assert classes.tolist() == [1, 1, 0] and scores.tolist() == pytest.approx([0.6, 0.5, 0.4])
    np.testing.assert_allclose(boxes[0], [(0.6 * 100 + 0.3 * 104) / 0.9, 100, (0.6 * 120 + 0.3 * 124) / 0.9, 200],
                               rtol=1e-6)
    np.testing.assert_allclose(boxes[1], lone)
    np.testing.assert_allclose(boxes[2], other_class)


def test_boxes_that_overlap_less_than_fuse_iou_stay_apart_from_the_kept_box():
    a = np.array([0.0, 0.0, 100.0, 100.0])
    s = 100 * (1 - 0.5) / (1 + 0.5)  # shifted to IoU 0.5: NMS at 0.45 drops it, FUSE_IOU keeps it out
    assert 0.45 < 0.5 < FUSE_IOU
    boxes, scores, _ = fuse_views(np.array([a, a + [s, 0, s, 0]]), np.array([0.9, 0.8]), np.array([0, 0]), iou=0.45)
    assert len(boxes) == 1 and scores[0] == pytest.approx(0.9)
    np.testing.assert_allclose(boxes[0], a)


def test_no_detections_in_either_view():
    boxes, scores, classes = fuse_views(np.zeros((0, 4)), np.zeros(0), np.zeros(0), iou=0.45)
    assert boxes.shape == (0, 4) and scores.shape == (0,) and classes.shape == (0,)

"""Stalk boxes tightened to the stalk's depth (``yolobanana.stalk_box``), on analytic cylinders."""

from __future__ import annotations

import numpy as np
import pytest

from tests.helpers.depth_scenes import CAM, cylinder_scene, mask_box, rect_scene
from yolobanana.boxes import Detection, box_iou
from yolobanana.bunch import measure_bunches
from yolobanana.stalk_box import (
    EDGE_PAD_PX,
    EDGE_QUANTILE,
    MIN_RUN_ROWS,
    kept_tightened,
    tighten_stalk_box,
    tighten_stalk_boxes,
)


def stalk(x0=-40.0, z0=1200.0, radius=30.0):
    """A vertical stalk over a wall 3 m behind: its depth, its mask and its label box."""
    depth, hit = cylinder_scene(CAM, x0, z0, radius, (-450.0, -150.0))
    return depth, hit, mask_box(hit)


def widened(box, factor, shift=0.0):
    cu, half = 0.5 * (box[0] + box[2]) + shift, 0.5 * factor * (box[2] - box[0])
    return cu - half, box[1], cu + half, box[3]


def test_a_loose_box_gets_the_stalks_columns_plus_the_pad_and_keeps_its_rows():
    assert (EDGE_QUANTILE, EDGE_PAD_PX, MIN_RUN_ROWS) == (0.10, 2.0, 3)
    depth, _, true = stalk()
    loose = widened(true, 1.8, shift=3.0)  # a detector's box: too wide and off centre
    x1, y1, x2, y2 = tighten_stalk_box(depth, loose)
    # a vertical cylinder covers the same columns in every row
    assert (x1, x2) == (true[0] - EDGE_PAD_PX, true[2] + EDGE_PAD_PX)
    assert (y1, y2) == loose[1:4:2]


def test_a_few_rows_spilling_onto_the_bunch_crown_do_not_widen_it():
    depth, hit, true = stalk()
    rows = np.flatnonzero(hit.any(axis=1))
    crown = rows[-4:]  # 4 of ~90 rows, under the 10 % quantile
    assert len(crown) < EDGE_QUANTILE * len(rows)
    cols = np.flatnonzero(hit.any(axis=0))
    z = float(np.median(depth[hit]))
    depth[np.ix_(crown, np.arange(cols[0] - 25, cols[-1] + 25))] = z
    loose = widened(true, 3.0)
    x1, _, x2, _ = tighten_stalk_box(depth, loose)
    assert (x1, x2) == (true[0] - EDGE_PAD_PX, true[2] + EDGE_PAD_PX)


def test_a_box_narrower_than_the_stalk_grows_by_the_pad_at_most():
    """The runs are read in the pixels whose centres lie in the box; the last one's far edge can lie up
    to a pixel outside it."""
    depth, _, true = stalk()
    narrow = widened(true, 0.5)
    x1, _, x2, _ = tighten_stalk_box(depth, narrow)
    assert narrow[0] - EDGE_PAD_PX - 1 <= x1 < narrow[0] and narrow[2] < x2 <= narrow[2] + EDGE_PAD_PX + 1


def test_without_depth_or_with_too_few_rows_the_box_stays():
    depth, hit, true = stalk()
    loose = widened(true, 2.0)
    assert tighten_stalk_box(np.zeros_like(depth), loose) == loose  # no depth: stalk_no_depth
    assert tighten_stalk_box(depth, loose, "stalk_no_depth") == loose
    flat = (loose[0], true[1] + 10.0, loose[2], true[1] + 10.0 + MIN_RUN_ROWS - 1)
    assert tighten_stalk_box(depth, flat) == flat


def test_measure_bunches_measures_and_records_the_tightened_box_only_when_asked():
    depth, box = rect_scene(CAM, 0.0, 80.0, 1500.0, 400.0, 600.0, background=5000.0)
    cyl, hit = cylinder_scene(CAM, 0.0, 1540.0, 35.0, (-450.0, -225.0))  # down to the bunch's top
    depth = np.where(hit, cyl, depth).astype(np.float32)
    true = mask_box(hit)
    loose = widened(true, 2.0, shift=4.0)
    bunch, det = Detection(0, box, 0.9), Detection(1, loose, 0.7)
    kept = measure_bunches(depth, CAM, [bunch], [det])[0]
    tight = measure_bunches(depth, CAM, [bunch], [det], tighten_stalks=True)[0]
    assert kept.stalk_box == loose
    assert tight.stalk_box == tighten_stalk_box(depth, loose) != loose
    assert tight.stalk_score == 0.7 and tight.status == "ok"
    # the paper's point is the box centre: on the tightened box it is the stalk's centre column
    cu = 0.5 * (tight.stalk_box[0] + tight.stalk_box[2])
    assert cu == pytest.approx(0.5 * (true[0] + true[2]))


def test_two_boxes_of_one_stalk_become_one_after_tightening():
    """NMS kept a wide and a narrow box of the same stalk apart (IoU 0.4 < 0.45); tightened they are the
    same box, and the lower-scoring one goes. A stalk elsewhere stays, and the order is kept."""
    depth, hit, true = stalk(x0=-40.0)
    other, hit2 = cylinder_scene(CAM, 160.0, 1200.0, 30.0, (-450.0, -150.0))
    depth = np.where(hit2, other, depth).astype(np.float32)
    far = Detection(1, widened(mask_box(hit2), 1.5), 0.3)
    narrow, wide = Detection(1, widened(true, 1.2), 0.6), Detection(1, widened(true, 3.0), 0.8)
    assert box_iou(narrow.xyxy, wide.xyxy)[0, 0] == pytest.approx(0.4)
    out = tighten_stalk_boxes(depth, [narrow, far, wide], iou=0.45)
    assert [d.score for d in out] == [0.3, 0.8]
    assert out[1].xyxy == tighten_stalk_box(depth, wide.xyxy) == tighten_stalk_box(depth, narrow.xyxy)
    assert len(tighten_stalk_boxes(depth, [narrow, wide], iou=1.0)) == 2  # nothing overlaps by more than 1
    assert kept_tightened(depth, [narrow, far, wide], iou=0.45) == (out, [1, 2])


def test_a_stalk_tightened_beside_its_bunch_box_still_pairs_with_it():
    """A peduncle entering the bunch's top beside the bunch box's edge: its drawn box overlaps the bunch
    box in x, the box tightened to its runs does not; pairing reads the drawn box's x-range."""
    depth, box = rect_scene(CAM, 0.0, 80.0, 1500.0, 400.0, 600.0, background=5000.0)
    cyl, hit = cylinder_scene(CAM, -250.0, 1540.0, 35.0, (-450.0, -225.0))
    depth = np.where(hit, cyl, depth).astype(np.float32)
    true = mask_box(hit)
    assert true[2] < box[0]  # the stalk lies left of the bunch box
    drawn = (true[0] - 2.0, true[1], box[0] + 6.0, true[3])
    out = measure_bunches(depth, CAM, [Detection(0, box, 0.9)], [Detection(1, drawn, 0.7)], tighten_stalks=True)[0]
    assert out.status == "ok" and out.stalk_box == tighten_stalk_box(depth, drawn)
    assert out.stalk_box[2] < box[0]

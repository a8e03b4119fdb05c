"""A detected stalk box tightened to the stalk's own depth (an addition to seed 002's pipeline).

A stalk is thin: at the detector's 416 px input its box is 5–15 px wide, so a pixel or two of error in
its left or right edge fails the IoU 0.5 that AP50 asks for, and the shipped model's thin boxes come
out about a quarter too wide (``bench/RESULTS.md``, section stalk_ap). The aligned depth sees the
stalk itself: in each row of the box, a run of pixels at the stalk's depth (:func:`~yolobanana.stalk.
stalk_runs`). :func:`tighten_stalk_box` moves the box's left and right edges to those runs' edges;
its top and bottom stay (where the labelled stalk ends along the peduncle is not something depth shows).
:func:`tighten_stalk_boxes` does it to every stalk detection of a frame and runs the detector's NMS
again: two boxes of one stalk that NMS had kept apart (a wide one and a narrow one) come out nearly
equal once tightened, and the lower-scoring one goes.

Where more than a tenth of the box's rows see something else at the stalk's depth beside the stalk (a
stalk box reaching far down in front of its bunch's crown, a leaf touching it), those rows' runs
spill over and the box stays about as wide as the detector drew it.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from .boxes import STALK, Detection, pixel_slices
from .detector import NMS_IOU, nms
from .stalk import StalkDepth, stalk_depth, stalk_runs

#: The new left edge is this quantile of the rows' left run edges (the right edge the same from the
#: right): a row where the run spills onto a leaf or the bunch's crown at the stalk's depth, or stops
#: short at a hole, does not move the box. Chosen on the training set's validation frames (train_v2,
#: 200 frames, shipped n at 416 and 512 px, 2026-12-18): 0.10–0.12 gave the highest stalk AP50, 0.05
#: and 0.15 about 1 point less, 0.20 and more than 2 points less.
EDGE_QUANTILE = 0.10
#: The edges move out by this many colour pixels: the aligned depth loses about a depth pixel at a
#: depth edge (flying pixels, the depth camera's coarser grid). Chosen with EDGE_QUANTILE: 2 px was
#: best there, 1.5 and 2.5 px about 1.5 points lower, 6 px below the detector's own boxes.
EDGE_PAD_PX = 2.0
#: Fewer rows with a run than this leave the box as the detector drew it.
MIN_RUN_ROWS = 3


def tighten_stalk_box(depth_mm: np.ndarray, xyxy, depth: StalkDepth | str | None = None
                      ) -> tuple[float, float, float, float]:
    """``xyxy`` with its left and right edges moved to the edges of the stalk's runs (colour pixels).

    Every row of the box is read at the stalk's depth ``z_s`` (``depth``, or :func:`~yolobanana.stalk.
    stalk_depth` of the box); the new edges are the :data:`EDGE_QUANTILE` quantiles of the runs' outer
    pixel edges (pixel ``u`` covers ``[u, u + 1)``, as in the training labels), moved out by
    :data:`EDGE_PAD_PX`. The runs are read in the pixels whose centres lie in the detector's box, so an
    edge moves at most that pad and a pixel out of it. The box comes back unchanged when the stalk has
    no depth or shows in fewer than :data:`MIN_RUN_ROWS` rows.
    """
    box = tuple(float(v) for v in xyxy)
    depth = stalk_depth(depth_mm, box) if depth is None else depth
    if isinstance(depth, str):
        return box
    _, y1, _, y2 = box
    rows, _ = pixel_slices(box, depth_mm.shape[1], depth_mm.shape[0])
    runs = stalk_runs(depth_mm, box, depth.z_mm, (rows.start, rows.stop))
    if runs is None or len(runs.v) < MIN_RUN_ROWS:
        return box
    first = runs.u - 0.5 * (runs.width_px - 1.0)  # leftmost run pixel; its left edge is at its index
    last = runs.u + 0.5 * (runs.width_px - 1.0)
    left = float(np.quantile(first, EDGE_QUANTILE)) - EDGE_PAD_PX
    right = float(np.quantile(last + 1.0, 1.0 - EDGE_QUANTILE)) + EDGE_PAD_PX
    if right <= left:
        return box
    return left, y1, right, y2


def tighten_stalk_boxes(depth_mm: np.ndarray, stalks: Sequence, iou: float = NMS_IOU,
                        depths: Sequence | None = None) -> list[Detection]:
    """Each stalk detection (``xyxy`` and ``score``) with its box tightened (:func:`tighten_stalk_box`;
    ``depths``: their :func:`~yolobanana.stalk.stalk_depth` results, when the caller has them), then
    NMS at ``iou`` (the detector's) among the tightened boxes. Returns :class:`~yolobanana.boxes.
    Detection` s in the input order, without those NMS dropped."""
    return kept_tightened(depth_mm, stalks, iou, depths)[0]


def kept_tightened(depth_mm: np.ndarray, stalks: Sequence, iou: float = NMS_IOU,
                   depths: Sequence | None = None) -> tuple[list[Detection], list[int]]:
    """:func:`tighten_stalk_boxes`, and the index in ``stalks`` of each box it keeps."""
    depths = [None] * len(stalks) if depths is None else depths
    tight = [Detection(STALK, tighten_stalk_box(depth_mm, d.xyxy, z), float(d.score))
             for d, z in zip(stalks, depths, strict=True)]
    return nms_kept(tight, iou)


def nms_kept(stalks: Sequence[Detection], iou: float = NMS_IOU) -> tuple[list[Detection], list[int]]:
    """NMS at ``iou`` among ``stalks`` (one class): the kept detections and their indices, in input order."""
    if len(stalks) < 2:
        return list(stalks), list(range(len(stalks)))
    boxes = np.array([d.xyxy for d in stalks], dtype=np.float32)
    scores = np.array([d.score for d in stalks], dtype=np.float32)
    keep = set(nms(boxes, scores, np.zeros(len(stalks), dtype=np.int64), 0.0, iou, len(stalks)).tolist())
    index = [k for k in range(len(stalks)) if k in keep]
    return [stalks[k] for k in index], index

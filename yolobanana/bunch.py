"""Bunch measurement from aligned depth and two boxes (seed 002 §2.4–2.5, SPEC §4.4).

Inputs are a depth map aligned to the colour image (values in millimetres, 0 = no depth), the
colour camera's :class:`~yolobanana.camera.Intrinsics` and boxes ``xyxy`` in colour pixels. All
coordinates come out in millimetres in the colour camera's frame (x right, y down, z forward); the
caller moves points to the depth camera's frame (:meth:`yolobanana.frames.Frame.to_depth_camera`).

Per bunch:

- the **paired stalk** (:func:`pair_stalks`; boxes, and a stalk depth no more than
  :data:`MAX_STALK_DEPTH_GAP_MM` behind the bunch's nor more than :func:`stalk_front_margin_mm` in front);
- **stalk centre** and **stalk axis point** (:mod:`yolobanana.stalk`): the stalk box's centre pixel
  at its central-third depth (the paper's point, on the stalk's surface), and the point on the
  stalk's axis behind the stalk's surface on that row (a cutter's target);
- **bunch size**: corners A (top-left), B (bottom-left), C (bottom-right) deprojected on the object
  plane at the bunch depth ``z_b``; ``h = |AB|``, ``w = |BC|``;
- **effective pixel ratio** (Eq. 5) with ``r = 0.5 w``; ``S, V, Sc, Vc, Sp, Vp`` (Eq. 6–8).

A bunch whose box reaches the image border (within :data:`CUT_MARGIN` of a side) runs out of the
frame: its box frames only the part in view, so ``h``, ``w``, ``P`` and the weight would be lower
bounds of unknown size. Those are left ``None`` with the status ``cut_by_frame``; its depth and its
stalk are still measured.

A value that cannot be had is ``None`` and the bunch's ``status`` says why (see :data:`STATUSES`).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

from .box_depth import box_depth, deproject_at
from .boxes import pixel_slices, to_pixel
from .detector import NMS_IOU
from .errors import InputError
from .stalk import StalkPoint, stalk_depth, stalk_point
from .stalk_refine import pipeline_stalk_boxes

#: Per-bunch status values, most severe first. Bunch problems leave every size value ``None``;
#: stalk problems leave only the stalk points ``None``.
STATUSES = {
    "ok": "every value measured",
    "degenerate_box": "the bunch box covers no whole pixel of the image (or its central third is empty)",
    "no_depth": "no valid depth in the central third of the bunch box",
    "cut_by_frame": "the bunch box reaches the image border, so the bunch runs out of the frame: size and "
                    "weight are null (they would be lower bounds); depth and stalk are measured",
    "weight_out_of_range": "measured, but the weight model gives zero kilograms or less for this size (it lies "
                           "below the sizes the model was fitted on): weight is null",
    "no_stalk": "no stalk box pairs with this bunch; stalk points are null",
    "stalk_degenerate_box": "the paired stalk box covers no pixel; stalk points are null",
    "stalk_no_depth": "no valid depth in the central third of the stalk box; stalk points are null",
    "stalk_low_score": "the paired stalk box scores below the pipeline's stalk_conf (the refiner judges it off "
                       "the stalk); its box and score are kept, the stalk points are null",
    "too_small": "measured, but its larger side on the object plane is below the pipeline's min_bunch_mm: "
                 "not a bunch; listed under the record's rejected",
}


#: A box edge within this fraction of the image's width (left, right) or height (top, bottom) of the
#: border counts as reaching it: the detector's box for a bunch that runs out of the frame often stops a
#: little short of the border. Chosen on the training set's validation frames (train_v2 val, target
#: bunches, shipped n at 416, 2026-12-18, ad hoc): of the 96 that run out of the frame, 1 % caught 86
#: and 1.5 % 94 (2 % 94, 3 % all); of the 98 wholly in view, 7, 9, 13 and 17 were caught. The ten
#: that 1 % let through had sized h as low as a third of the truth: the h R² of the sized bunches
#: went from 0.64 to 0.84. (1 % had been chosen on the benchmark set, where it catches 130 of 144
#: and 1.5 % 135, flagging 4 and 5 of 153.)
CUT_MARGIN = 0.015


def cut_by_frame(xyxy, width: int, height: int, margin: float = CUT_MARGIN) -> bool:
    """Whether a box reaches the border of a ``width`` × ``height`` image (within ``margin`` of its side)."""
    x1, y1, x2, y2 = (float(v) for v in xyxy)
    mx, my = margin * width, margin * height
    return x1 <= mx or y1 <= my or x2 >= width - mx or y2 >= height - my


@dataclass(frozen=True)
class BunchSize:
    """Object-plane size and envelope quantities of one bunch (mm, mm², mm³; ``P`` a fraction)."""

    depth_mm: float
    h_mm: float
    w_mm: float
    P: float
    S_mm2: float
    V_mm3: float
    Sc_mm2: float
    Vc_mm3: float
    Sp_mm2: float
    Vp_mm3: float


def effective_pixel_ratio(depth_mm: np.ndarray, xyxy, z_b_mm: float, r_mm: float) -> float:
    """Eq. 5: the fraction of the box's pixels whose depth lies in ``[z_b − r, z_b + r]``.

    The box's pixels are those whose centres it contains (``c_h · c_w`` of them, within the image);
    pixels without depth count as not-bunch.
    """
    height, width = depth_mm.shape
    rows, cols = pixel_slices(xyxy, width, height)
    patch = depth_mm[rows, cols]
    if patch.size == 0:
        return float("nan")
    inside = (patch > 0) & (patch >= z_b_mm - r_mm) & (patch <= z_b_mm + r_mm)
    return float(np.count_nonzero(inside)) / float(patch.size)


#: Where the object plane lies behind the paper's, as a fraction of the bunch's width on the paper's
#: plane (:func:`bunch_size`'s ``plane_offset``; ``yolobanana run --plane-offset``). 0 is the paper's
#: plane at ``z_b``, on which its ``h+Vp`` coefficients were fitted, and the default. The box's
#: silhouette lies near the bunch's axis, behind the fingers that ``z_b`` sees, so sizes on the paper's
#: plane come out small. Chosen on ``val_q`` (the selection set, ``--split train``; shipped pipeline,
#: 2026-12-22; ``python bench/plane_offset.py``): among 0–0.5 in steps of 0.1 and 0.25, 0.25 gave the best
#: h R² on all sized target bunches (0.843 → 0.894; 0.852 → 0.901 after boxes were read in image
#: coordinates, ``boxes.to_pixel``) and the best w R² in clear view (0.705 → 0.830, both times).
SUGGESTED_PLANE_OFFSET = 0.25


def check_plane_offset(plane_offset: float) -> float:
    """``plane_offset`` as a float, or ``InputError`` unless it lies in [0, 1] (a fraction of the width)."""
    value = float(plane_offset)
    if not 0 <= value <= 1:
        raise InputError(f"the plane offset must lie in [0, 1] (a fraction of the bunch's width), "
                         f"got {plane_offset}")
    return value


def plane_scale(z_b_mm: float, w_mm: float, plane_offset: float) -> float:
    """How much larger sizes come out on the plane ``plane_offset · w`` behind ``z_b`` than at ``z_b``
    (``w`` measured at ``z_b``): deprojection is linear in the depth it is taken at."""
    return (z_b_mm + plane_offset * w_mm) / z_b_mm


def bunch_size(depth_mm: np.ndarray, intrinsics, xyxy, plane_offset: float = 0.0) -> BunchSize | str:
    """Measure a bunch from its box; returns a :class:`BunchSize` or a status string.

    ``z_b`` is the central-third median depth. A (x1, y1), B (x1, y2), C (x2, y2) are deprojected
    at ``z_b`` (the object plane of §2.4), ``h = |AB|``, ``w = |BC|``; then ``P`` with ``r = 0.5 w``
    and ``S = w h``, ``V = w² h``, ``Sc = 0.5 π w h``, ``Vc = 0.25 π w² h`` (Eq. 7),
    ``Sp = w h P`` (Eq. 6), ``Vp = 0.5 w Sp`` (Eq. 8).

    ``plane_offset`` (not the paper's; :data:`SUGGESTED_PLANE_OFFSET`): the corners are deprojected on
    a plane that far behind ``z_b``, in units of the width on the paper's plane, and ``h``, ``w`` and
    the quantities built on them are measured there. ``P`` stays the paper's (the band about ``z_b``
    with half the paper's width): it counts pixels, which the plane does not move. ``depth_mm`` stays
    ``z_b``.
    """
    z_b = box_depth(depth_mm, xyxy)
    if isinstance(z_b, str):
        return z_b
    x1, y1, x2, y2 = (float(v) for v in xyxy)
    a, b, c = deproject_at(intrinsics, to_pixel([[x1, y1], [x1, y2], [x2, y2]]), z_b)
    h = float(np.linalg.norm(a - b))
    w = float(np.linalg.norm(b - c))
    p = effective_pixel_ratio(depth_mm, xyxy, z_b, 0.5 * w)
    if plane_offset:
        scale = plane_scale(z_b, w, plane_offset)
        h, w = h * scale, w * scale
    s = w * h
    sp = s * p
    return BunchSize(
        depth_mm=z_b, h_mm=h, w_mm=w, P=p, S_mm2=s, V_mm3=w * s, Sc_mm2=0.5 * math.pi * s,
        Vc_mm3=0.25 * math.pi * w * s, Sp_mm2=sp, Vp_mm3=0.5 * w * sp,
    )


#: A stalk whose depth differs from the bunch's by more than this (mm) belongs to another plant: on the
#: synthetic benchmark the labelled stalk lies 0–600 mm behind the bunch's front (median 280 mm).
MAX_STALK_DEPTH_GAP_MM = 1000.0


def stalk_front_margin_mm(z_b_mm):
    """How far (mm) a stalk's depth may lie in front of its bunch's depth ``z_b``: ``max(150 mm, 5 % z_b)``.

    A stalk joins its bunch at the rachis, behind the bunch's front fingers, so a stalk box whose depth
    lies well in front of the bunch shows something else there (a leaf, a neighbour), not the stalk.
    The margin allows for ``z_b`` falling between the fingers and for depth noise (which grows with
    ``z²``): in the training set's truth (train_v2 train, 1,924 labelled stalks, true boxes, 2026-12-18, ad hoc)
    the stalk's surface point lies up to 105 mm in front of ``z_b`` for bunches within 2.5 m and up to
    254 mm at 4–9 m; one stalk of 1,924 lies farther in front than this margin (a neighbour at 4.4 m
    whose box's central third sees the background). On the benchmark set, the shipped detector's
    stalk boxes that the rule refuses (2 of 177 located) had put the stalk point 562 and 639 mm off the
    stalk's axis, on a leaf.
    """
    return np.maximum(150.0, 0.05 * np.asarray(z_b_mm, dtype=np.float64))


def pair_stalks(bunch_boxes, stalk_boxes, bunch_depth_mm=None, stalk_depth_mm=None,
                max_depth_gap_mm: float = MAX_STALK_DEPTH_GAP_MM) -> np.ndarray:
    """Pair each bunch with a stalk box; returns (N,) int indices into ``stalk_boxes``, -1 for none.

    A stalk is a candidate for a bunch when their x-ranges overlap and the stalk's centre is above
    the bunch's centre (image y grows downwards). Among candidates the one whose bottom edge is
    nearest the bunch's top edge wins (SPEC §4.4). Each stalk goes to at most one bunch: pairs are
    taken greedily in order of that distance, so a stalk between two bunches goes to the nearer.
    With depths (``(N,)`` and ``(M,)`` mm, ``nan`` = unknown) a stalk more than ``max_depth_gap_mm``
    behind the bunch is no candidate: a far plant's stalk seen through the gap above a near bunch
    overlaps it in the image but not in space. Nor is one more than :func:`stalk_front_margin_mm` in
    front of it: that box shows a leaf or a neighbour in front, not this bunch's stalk.
    """
    b = np.asarray(bunch_boxes, dtype=np.float64).reshape(-1, 4)
    s = np.asarray(stalk_boxes, dtype=np.float64).reshape(-1, 4)
    out = np.full(len(b), -1, dtype=np.int64)
    if len(b) == 0 or len(s) == 0:
        return out
    overlap = np.minimum(b[:, None, 2], s[None, :, 2]) > np.maximum(b[:, None, 0], s[None, :, 0])
    above = (s[None, :, 1] + s[None, :, 3]) < (b[:, None, 1] + b[:, None, 3])
    ok = overlap & above
    if bunch_depth_mm is not None and stalk_depth_mm is not None:
        z_b = np.asarray(bunch_depth_mm, dtype=np.float64)[:, None]
        gap = np.asarray(stalk_depth_mm, dtype=np.float64)[None, :] - z_b
        ok &= ~((gap > max_depth_gap_mm) | (gap < -stalk_front_margin_mm(z_b)))  # nan does not veto
    dist = np.abs(s[None, :, 3] - b[:, None, 1])
    dist = np.where(ok, dist, np.inf)
    used = np.zeros(len(s), dtype=bool)
    for flat in np.argsort(dist, axis=None, kind="stable"):
        i, j = divmod(int(flat), len(s))
        if not math.isfinite(dist[i, j]):
            break
        if out[i] < 0 and not used[j]:
            out[i], used[j] = j, True
    return out


@dataclass
class BunchMeasurement:
    """Everything measured for one bunch; coordinates in the colour camera's frame until moved."""

    bunch_box: tuple[float, float, float, float]
    score: float
    stalk_box: tuple[float, float, float, float] | None = None
    stalk_score: float | None = None
    size: BunchSize | None = None
    stalk: StalkPoint | None = None
    status: str = "ok"
    depth_mm: float | None = None  # z_b, also when the size is withheld (cut_by_frame)
    extra: dict = field(default_factory=dict)


def measure_bunches(depth_mm: np.ndarray, intrinsics, bunches: Sequence, stalks: Sequence = (), *,
                    tighten_stalks: bool = False, stalk_iou: float = NMS_IOU, color: np.ndarray | None = None,
                    refiner=None, stalk_conf: float = 0.0, plane_offset: float = 0.0):
    """Measure every bunch detection, pairing stalks; returns a list of :class:`BunchMeasurement`.

    ``bunches`` and ``stalks`` are :class:`yolobanana.boxes.Detection` s (or anything with ``xyxy``
    and ``score``). ``depth_mm``: (H, W) float, aligned to the colour image whose ``intrinsics``
    are given. A bunch box that reaches the image border (:func:`cut_by_frame`) keeps its depth and
    stalk but no size (status ``cut_by_frame``). ``tighten_stalks``: first move each stalk box's left
    and right edges to the stalk's depth and drop the tightened boxes that overlap a better one by more
    than ``stalk_iou`` (:func:`~yolobanana.stalk_box.tighten_stalk_boxes`; the pipeline does this to
    its detector's boxes, at its NMS IoU); the measurement and the record then use those boxes, while
    pairing still reads the x-range of the box as drawn (a stalk tightened to its runs beside the bunch
    box's edge keeps its bunch). ``refiner``: a :class:`~yolobanana.stalk_refine.StalkRefiner` that then
    redraws and rescores the tightened boxes from the ``color`` image
    (:func:`~yolobanana.stalk_refine.pipeline_stalk_boxes`). ``stalk_conf``: a paired stalk scoring
    below it keeps its box and score but gets no stalk points (status ``stalk_low_score``).
    ``plane_offset``: the object plane's place behind ``z_b`` (:func:`bunch_size`; 0, the paper's).
    """
    height, width = depth_mm.shape
    results = [_measure_bunch(depth_mm, intrinsics, d, width, height, plane_offset) for d in bunches]
    z_b = [math.nan if m.depth_mm is None else m.depth_mm for m in results]
    depths = [stalk_depth(depth_mm, d.xyxy) for d in stalks]
    reach = [d.xyxy for d in stalks]  # what pairing reads: a tightened box keeps its detector box's x-range
    if tighten_stalks:
        drawn = stalks
        stalks, index = pipeline_stalk_boxes(color, depth_mm, stalks, stalk_iou, refiner, depths)
        depths = [depths[k] if tuple(drawn[k].xyxy) == tuple(d.xyxy) else stalk_depth(depth_mm, d.xyxy)
                  for k, d in zip(index, stalks, strict=True)]  # a box the tightening left as drawn keeps its depth
        reach = [(min(drawn[k].xyxy[0], d.xyxy[0]), d.xyxy[1], max(drawn[k].xyxy[2], d.xyxy[2]), d.xyxy[3])
                 for k, d in zip(index, stalks, strict=True)]
    z_s = [math.nan if isinstance(z, str) else z.z_mm for z in depths]
    pairs = pair_stalks([d.xyxy for d in bunches], reach, z_b, z_s)
    for m, j in zip(results, pairs, strict=True):
        if j < 0:
            if m.status == "ok":
                m.status = "no_stalk"
        else:
            sdet = stalks[j]
            m.stalk_box = tuple(float(v) for v in sdet.xyxy)
            m.stalk_score = float(sdet.score)
            if m.stalk_score < stalk_conf:
                if m.status == "ok":
                    m.status = "stalk_low_score"
                continue
            stalk = stalk_point(depth_mm, intrinsics, sdet.xyxy, depths[j])
            if isinstance(stalk, str):
                if m.status == "ok":
                    m.status = stalk
            else:
                m.stalk = stalk
    return results


def _measure_bunch(depth_mm: np.ndarray, intrinsics, det, width: int, height: int,
                   plane_offset: float = 0.0) -> BunchMeasurement:
    """One bunch detection's depth and size, or the status that says why not (stalk not yet paired).
    A box cut by the frame only gets its depth: its size would be a lower bound."""
    m = BunchMeasurement(tuple(float(v) for v in det.xyxy), float(det.score))
    if cut_by_frame(det.xyxy, width, height):
        z_b = box_depth(depth_mm, det.xyxy)
        if isinstance(z_b, str):
            m.status = z_b
        else:
            m.depth_mm, m.status = z_b, "cut_by_frame"
        return m
    size = bunch_size(depth_mm, intrinsics, det.xyxy, plane_offset)
    if isinstance(size, str):
        m.status = size
    else:
        m.size, m.depth_mm = size, size.depth_mm
    return m

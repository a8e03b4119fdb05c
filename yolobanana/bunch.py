"""Bunch measurement from aligned depth and two boxes (seed 002 §2.4–2.5, SPEC §4.4).

Inputs are a depth map aligned to the colour image (values in millimetres, 0 = no depth), the
colour camera's :class:`~yolobanana.camera.Intrinsics` and boxes ``xyxy`` in colour pixels. All
coordinates come out in millimetres in the colour camera's frame (x right, y down, z forward); the
caller moves points to the depth camera's frame (:meth:`yolobanana.frames.Frame.to_depth_camera`).

Per bunch:

- the **paired stalk** (:func:`pair_stalks`; boxes, and depths no more than
  :data:`MAX_STALK_DEPTH_GAP_MM` apart);
- **stalk centre**: the stalk box's centre pixel at the median valid depth of the box's central
  third, deprojected (the paper's point, on the stalk's surface), and the **stalk axis point**: the
  same point pushed back along its viewing ray to the stalk's axis, ``r / cos(tilt)`` for a stalk of
  radius ``r`` (half its visible width) leaning by ``tilt`` from the ray's cross-section plane (see
  :func:`stalk_point`);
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

from .boxes import box_center, central_third, pixel_slices

#: Per-bunch status values, most severe first. Bunch problems leave every size value ``None``;
#: stalk problems leave only the stalk points ``None``.
STATUSES = {
    "ok": "every value measured",
    "degenerate_box": "the bunch box covers no whole pixel of the image (or its central third is empty)",
    "no_depth": "no valid depth in the central third of the bunch box",
    "cut_by_frame": "the bunch box reaches the image border, so the bunch runs out of the frame: size and "
                    "weight are null (they would be lower bounds); depth and stalk are measured",
    "no_stalk": "no stalk box pairs with this bunch; stalk points are null",
    "stalk_degenerate_box": "the paired stalk box covers no pixel; stalk points are null",
    "stalk_no_depth": "no valid depth in the central third of the stalk box; stalk points are null",
    "too_small": "measured, but its larger side on the object plane is below the pipeline's min_bunch_mm: "
                 "not a bunch; listed under the record's rejected",
}


#: A box edge within this fraction of the image's width (left, right) or height (top, bottom) of the
#: border counts as reaching it. On the benchmark set's target bunches that run out of the frame, 72 %
#: of the detector's boxes touch the border exactly, and 86 % come within 1 %; of the bunches wholly
#: in view, 2.6 % of the detector's boxes come that close (2026-12-17, shipped n at 416).
CUT_MARGIN = 0.01


def cut_by_frame(xyxy, width: int, height: int, margin: float = CUT_MARGIN) -> bool:
    """Whether a box reaches the border of a ``width`` × ``height`` image (within ``margin`` of its side)."""
    x1, y1, x2, y2 = (float(v) for v in xyxy)
    mx, my = margin * width, margin * height
    return x1 <= mx or y1 <= my or x2 >= width - mx or y2 >= height - my


def depth_to_mm(depth: np.ndarray, depth_scale: float) -> np.ndarray:
    """uint16 depth units -> float32 millimetres (0 stays 0 = no depth)."""
    return depth.astype(np.float32) * np.float32(depth_scale * 1000.0)


def median_depth_mm(depth_mm: np.ndarray, xyxy) -> float:
    """Median of the valid (> 0) depth in the central third of a box, in mm; ``nan`` if none.

    When the central third holds no pixel centre (a box under three pixels across), the pixel
    nearest the box centre is used. ``nan`` also when the box covers no pixel at all.
    """
    height, width = depth_mm.shape
    rows, cols = pixel_slices(central_third(xyxy), width, height)
    if rows.stop <= rows.start or cols.stop <= cols.start:
        u, v = (int(round(c)) for c in box_center(xyxy))
        if not (0 <= u < width and 0 <= v < height):
            return float("nan")
        rows, cols = slice(v, v + 1), slice(u, u + 1)
    patch = depth_mm[rows, cols]
    valid = patch[patch > 0]
    return float(np.median(valid)) if valid.size else float("nan")


def _box_depth(depth_mm: np.ndarray, xyxy, prefix: str = "") -> float | str:
    """Central-third median depth of a box, or the status ``degenerate_box`` / ``no_depth`` (prefixed)."""
    height, width = depth_mm.shape
    rows, cols = pixel_slices(xyxy, width, height)
    if rows.stop <= rows.start or cols.stop <= cols.start:
        return prefix + "degenerate_box"
    z = median_depth_mm(depth_mm, xyxy)
    return z if math.isfinite(z) else prefix + "no_depth"


def _deproject(intrinsics, uv, z_mm: float) -> np.ndarray:
    uv = np.asarray(uv, dtype=np.float64).reshape(-1, 2)
    return np.asarray(intrinsics.deproject(uv, np.full(len(uv), z_mm)), dtype=np.float64)


@dataclass(frozen=True)
class StalkPoint:
    """Stalk centre on the surface and on the axis, colour-camera frame, mm."""

    surface_xyz_mm: np.ndarray  # (3,)
    axis_xyz_mm: np.ndarray  # (3,)
    radius_mm: float
    depth_mm: float


#: The stalk's visible width is this quantile of its per-row widths: a leaf edge, a hole or a ragged
#: aligned edge shortens a row's run far more often than anything lengthens it. On the benchmark set
#: (true boxes) the median radius came out at 0.93 of the truth with a long low tail (10th percentile
#: 0.41); the upper quartile took the median axis error from 17.6 to 15.7 mm, and from 14.4 to 13.0 mm
#: on the training set's validation frames (2026-12-17).
STALK_WIDTH_QUANTILE = 0.75
#: The push from the surface to the axis is ``r / cos(tilt)``; a stalk seen nearly end-on would need an
#: unbounded push, so ``1 / cos(tilt)`` is capped here (the synthetic truth's 95th percentile is 1.77).
MAX_TILT_FACTOR = 2.0


@dataclass(frozen=True)
class StalkRuns:
    """Per image row of a stalk box's central third that sees the stalk: the row ``v``, the centre
    column ``u`` and width (pixels) of the stalk's run, and the run's median depth ``z`` (mm)."""

    v: np.ndarray
    u: np.ndarray
    width_px: np.ndarray
    z_mm: np.ndarray


def stalk_runs(depth_mm: np.ndarray, xyxy, z_s: float) -> StalkRuns | None:
    """The runs of stalk-depth pixels through the rows of a stalk box's central third.

    In each row the run grows from the in-band pixel (within ``±max(30 mm, 4 % z_s)`` of ``z_s``)
    nearest the box's centre column and stops at valid pixels off the stalk's depth; holes (no depth)
    inside it do not cut it, and holes at its ends are not counted. ``None`` when no row has an
    in-band pixel.

    A peduncle curves from the crown to the bunch, so its box is often much wider than the stalk;
    the runs at the box centre measure the stalk itself. Vectorised over rows and columns.
    """
    height, width = depth_mm.shape
    x1, y1, x2, y2 = (float(v) for v in xyxy)
    third = central_third(xyxy)
    rows, _ = pixel_slices((x1, third[1], x2, third[3]), width, height)
    _, cols = pixel_slices(xyxy, width, height)
    band = depth_mm[rows, cols]
    if band.size == 0:
        return None
    tol = max(30.0, 0.04 * z_s)
    valid = band > 0
    inside = valid & (np.abs(band - z_s) <= tol)
    stop = valid & ~inside  # a surface in front of or behind the stalk
    n = inside.shape[1]
    idx = np.arange(n)
    centre = box_center(xyxy)[0] - cols.start
    seed_cost = np.where(inside, np.abs(idx - centre), np.inf)
    r = np.arange(inside.shape[0])
    seed = np.argmin(seed_cost, axis=1)
    has = np.isfinite(seed_cost[r, seed])
    if not has.any():
        return None
    # nearest stopping column left / right of each column (−1 and n beyond the box)
    left = np.maximum.accumulate(np.where(stop, idx, -1), axis=1)[r, seed]
    right = np.minimum.accumulate(np.where(stop, idx, n)[:, ::-1], axis=1)[:, ::-1][r, seed]
    within = (inside & (idx > left[:, None]) & (idx < right[:, None]))[has]
    first = np.where(within, idx, n).min(axis=1)
    last = np.where(within, idx, -1).max(axis=1)
    z = np.nanmedian(np.where(within, band[has], np.nan), axis=1)  # every kept row has its seed pixel
    v = np.arange(rows.start, rows.stop, dtype=np.float64)[has]
    return StalkRuns(v, 0.5 * (first + last) + cols.start, (last - first + 1).astype(np.float64), z)


def stalk_direction(intrinsics, runs: StalkRuns, uv, z_mm: float) -> tuple[np.ndarray, float] | None:
    """The stalk's unit direction (camera frame, pointing down the image) from its runs, and the slope
    ``du/dv`` of its image axis; ``None`` with fewer than five rows or four rows of span.

    Straight lines ``u(v)`` and ``z(v)`` are fitted (least squares) to the runs' centres and depths;
    two points 10 rows above and below ``uv`` on them, deprojected, give the direction. A stalk that
    leans towards or away from the camera shows as depth changing down the rows.
    """
    v = runs.v
    if len(v) < 5 or v.max() - v.min() < 4:
        return None
    a = np.column_stack([v - uv[1], np.ones_like(v)])
    (du, _), *_ = np.linalg.lstsq(a, runs.u, rcond=None)
    (dz, _), *_ = np.linalg.lstsq(a, runs.z_mm, rcond=None)
    ends = [intrinsics.deproject(np.array([[uv[0] + s * du, uv[1] + s]]), np.array([z_mm + s * dz]))[0]
            for s in (-10.0, 10.0)]
    t = np.asarray(ends[1], dtype=np.float64) - np.asarray(ends[0], dtype=np.float64)
    norm = float(np.linalg.norm(t))
    return (t / norm, float(du)) if norm > 0 and math.isfinite(norm) else None


def stalk_point(depth_mm: np.ndarray, intrinsics, xyxy) -> StalkPoint | str:
    """Locate a stalk from its box; returns a :class:`StalkPoint` or a status string.

    The surface point ``p_s`` is the box centre deprojected at the central-third median depth
    ``z_s`` (the paper's point). The axis point is ``p_s`` pushed back along its viewing ray (unit
    vector ``d``) to the stalk's axis: for a cylinder of radius ``r`` and direction ``t`` that is
    ``r / cos(tilt)`` with ``sin(tilt) = |d · t|``, so ``p_a = p_s + r d / cos(tilt)``
    (``1 / cos(tilt)`` capped at :data:`MAX_TILT_FACTOR`). ``t`` comes from the stalk's runs
    (:func:`stalk_direction`: the image slope and the depth change down the rows); with too few rows
    the stalk is taken as hanging vertically, ``t = (0, 1, 0)``. The stalk's diameter is its visible
    width (:data:`STALK_WIDTH_QUANTILE` of the runs' widths, :func:`stalk_runs`; not the box width,
    which a curved peduncle inflates; the box width when no run is found), times ``cos(lean)`` for a
    stalk leaning in the image, whose rows cut it obliquely. ``r`` is measured on the fronto-parallel
    plane through ``p_a`` (where the silhouette's tangent rays are about ``2r`` apart): ``r = 0.5 k z_a``
    with ``k`` the width in mm per mm of depth and ``z_a = z_s + r d_z / cos(tilt)``, hence
    ``r = 0.5 k z_s / (1 − 0.5 k d_z / cos(tilt))``.
    """
    z_s = _box_depth(depth_mm, xyxy, "stalk_")
    if isinstance(z_s, str):
        return z_s
    x1, y1, x2, y2 = (float(v) for v in xyxy)
    cu, cv = box_center(xyxy)
    surface = _deproject(intrinsics, [cu, cv], z_s)[0]
    d = surface / np.linalg.norm(surface)
    t, lean = np.array([0.0, 1.0, 0.0]), 1.0
    runs = stalk_runs(depth_mm, xyxy, z_s)
    if runs is not None:
        run = float(np.quantile(runs.width_px, STALK_WIDTH_QUANTILE))
        if run < x2 - x1:
            x1, x2 = cu - 0.5 * run, cu + 0.5 * run
        direction = stalk_direction(intrinsics, runs, (cu, cv), z_s)
        if direction is not None:
            t, du = direction
            lean = 1.0 / math.hypot(1.0, du)
    left, right = _deproject(intrinsics, [[x1, cv], [x2, cv]], 1.0)
    k = float(np.linalg.norm(right - left)) * lean  # stalk width in mm per mm of depth
    cos_tilt = max(math.sqrt(max(1.0 - float(d @ t) ** 2, 0.0)), 1.0 / MAX_TILT_FACTOR)
    half = 0.5 * k
    lift = half * d[2] / cos_tilt
    radius = half * z_s / (1.0 - lift) if lift < 0.5 else half * z_s
    return StalkPoint(surface, surface + radius / cos_tilt * d, float(radius), z_s)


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


def bunch_size(depth_mm: np.ndarray, intrinsics, xyxy) -> BunchSize | str:
    """Measure a bunch from its box; returns a :class:`BunchSize` or a status string.

    ``z_b`` is the central-third median depth. A (x1, y1), B (x1, y2), C (x2, y2) are deprojected
    at ``z_b`` (the object plane of §2.4), ``h = |AB|``, ``w = |BC|``; then ``P`` with ``r = 0.5 w``
    and ``S = w h``, ``V = w² h``, ``Sc = 0.5 π w h``, ``Vc = 0.25 π w² h`` (Eq. 7),
    ``Sp = w h P`` (Eq. 6), ``Vp = 0.5 w Sp`` (Eq. 8).
    """
    z_b = _box_depth(depth_mm, xyxy)
    if isinstance(z_b, str):
        return z_b
    x1, y1, x2, y2 = (float(v) for v in xyxy)
    a, b, c = _deproject(intrinsics, [[x1, y1], [x1, y2], [x2, y2]], z_b)
    h = float(np.linalg.norm(a - b))
    w = float(np.linalg.norm(b - c))
    p = effective_pixel_ratio(depth_mm, xyxy, z_b, 0.5 * w)
    s = w * h
    sp = s * p
    return BunchSize(
        depth_mm=z_b, h_mm=h, w_mm=w, P=p, S_mm2=s, V_mm3=w * s, Sc_mm2=0.5 * math.pi * s,
        Vc_mm3=0.25 * math.pi * w * s, Sp_mm2=sp, Vp_mm3=0.5 * w * sp,
    )


#: A stalk whose depth differs from the bunch's by more than this (mm) belongs to another plant: on the
#: synthetic benchmark the labelled stalk lies 0–600 mm behind the bunch's front (median 280 mm).
MAX_STALK_DEPTH_GAP_MM = 1000.0


def pair_stalks(bunch_boxes, stalk_boxes, bunch_depth_mm=None, stalk_depth_mm=None,
                max_depth_gap_mm: float = MAX_STALK_DEPTH_GAP_MM) -> np.ndarray:
    """Pair each bunch with a stalk box; returns (N,) int indices into ``stalk_boxes``, -1 for none.

    A stalk is a candidate for a bunch when their x-ranges overlap and the stalk's centre is above
    the bunch's centre (image y grows downwards). Among candidates the one whose bottom edge is
    nearest the bunch's top edge wins (SPEC §4.4). Each stalk goes to at most one bunch: pairs are
    taken greedily in order of that distance, so a stalk between two bunches goes to the nearer.
    With depths (``(N,)`` and ``(M,)`` mm, ``nan`` = unknown) a stalk more than ``max_depth_gap_mm``
    in front of or behind the bunch is no candidate: a far plant's stalk seen through the gap above
    a near bunch overlaps it in the image but not in space.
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
        gap = np.abs(np.asarray(stalk_depth_mm, dtype=np.float64)[None, :]
                     - np.asarray(bunch_depth_mm, dtype=np.float64)[:, None])
        ok &= ~(gap > max_depth_gap_mm)  # unknown depth (nan) does not veto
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


def measure_bunches(depth_mm: np.ndarray, intrinsics, bunches: Sequence, stalks: Sequence = ()):
    """Measure every bunch detection, pairing stalks; returns a list of :class:`BunchMeasurement`.

    ``bunches`` and ``stalks`` are :class:`yolobanana.boxes.Detection` s (or anything with ``xyxy``
    and ``score``). ``depth_mm``: (H, W) float, aligned to the colour image whose ``intrinsics``
    are given. A bunch box that reaches the image border (:func:`cut_by_frame`) keeps its depth and
    stalk but no size (status ``cut_by_frame``).
    """
    height, width = depth_mm.shape
    results = [_measure_bunch(depth_mm, intrinsics, d, width, height) for d in bunches]
    z_b = [math.nan if m.depth_mm is None else m.depth_mm for m in results]
    z_s = [median_depth_mm(depth_mm, d.xyxy) for d in stalks]
    pairs = pair_stalks([d.xyxy for d in bunches], [d.xyxy for d in stalks], z_b, z_s)
    for m, j in zip(results, pairs, strict=True):
        if j < 0:
            if m.status == "ok":
                m.status = "no_stalk"
        else:
            sdet = stalks[j]
            m.stalk_box = tuple(float(v) for v in sdet.xyxy)
            m.stalk_score = float(sdet.score)
            stalk = stalk_point(depth_mm, intrinsics, sdet.xyxy)
            if isinstance(stalk, str):
                if m.status == "ok":
                    m.status = stalk
            else:
                m.stalk = stalk
    return results


def _measure_bunch(depth_mm: np.ndarray, intrinsics, det, width: int, height: int) -> BunchMeasurement:
    """One bunch detection's depth and size, or the status that says why not (stalk not yet paired).
    A box cut by the frame only gets its depth: its size would be a lower bound."""
    m = BunchMeasurement(tuple(float(v) for v in det.xyxy), float(det.score))
    if cut_by_frame(det.xyxy, width, height):
        z_b = _box_depth(depth_mm, det.xyxy)
        if isinstance(z_b, str):
            m.status = z_b
        else:
            m.depth_mm, m.status = z_b, "cut_by_frame"
        return m
    size = bunch_size(depth_mm, intrinsics, det.xyxy)
    if isinstance(size, str):
        m.status = size
    else:
        m.size, m.depth_mm = size, size.depth_mm
    return m

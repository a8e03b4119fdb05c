"""Stalk localisation from its box and the aligned depth (seed 002 §2.5, SPEC §4.4).

The paper's point is the stalk box's centre pixel at the box's central-third median depth, on the
stalk's surface (:func:`stalk_point`). What a cutter needs is the point on the stalk's axis behind it:
the surface point pushed back along its viewing ray by ``r / cos(tilt)``, with the stalk's radius ``r``
from its visible width (:func:`stalk_runs`) and its tilt from the runs' image slope and depth
(:func:`stalk_direction`). A stalk hidden at its box's centre by something in front of it gets its
depth from the rows where it shows (:func:`stalk_depth`). Points are in the colour camera's frame, mm.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np

from .box_depth import box_depth, deproject_at
from .boxes import box_center, central_third, pixel_slices


@dataclass(frozen=True)
class StalkPoint:
    """Stalk centre on the surface (the paper's point) and on the axis, colour-camera frame, mm."""

    surface_xyz_mm: np.ndarray  # (3,)
    axis_xyz_mm: np.ndarray  # (3,)
    radius_mm: float
    depth_mm: float  # the stalk's own depth at the centre row (:func:`stalk_depth`)
    occluded: bool = False  # hidden at the centre: the surface point lies on what hides it


#: The stalk's visible width is this quantile of its per-row widths: a leaf edge, a hole or a ragged
#: aligned edge shortens a row's run far more often than anything lengthens it. On the benchmark set
#: (true boxes) the median radius came out at 0.93 of the truth with a long low tail (10th percentile
#: 0.41); the upper quartile took the median axis error from 17.6 to 15.7 mm, and from 14.4 to 13.0 mm
#: on the training set's validation frames (2026-12-17).
STALK_WIDTH_QUANTILE = 0.75
#: The push from the surface to the axis is ``r / cos(tilt)``; a stalk seen nearly end-on would need an
#: unbounded push, so ``1 / cos(tilt)`` is capped here (the synthetic truth's 95th percentile is 1.77).
MAX_TILT_FACTOR = 2.0


def depth_band_mm(z_mm: float) -> float:
    """Half-width (mm) of the depth band around ``z_mm`` that counts as the same surface: wider than the
    D4xx depth error (Intel quotes under 2 % at 2 m) and a stalk's curvature across its run."""
    return max(30.0, 0.04 * z_mm)


#: A stalk partly hidden by something in front of it (on the synthetic sets mostly the top hand of its
#: own bunch, else a leaf) can leave its box's central third showing only the occluder. When some rows
#: of the box show a surface farther than the central third's depth by more than the band and by at most
#: ``OCCLUDER_MAX_GAP_MM``, over at least ``OCCLUDED_MIN_ROWS`` of the box's rows, that surface is taken
#: as the stalk. Both were chosen on the training set's frames (train_v2/train, true boxes, 964 stalks;
#: a grid over 300–1000 mm and 10–40 %); see ``docs/measurement.md`` for the figures.
OCCLUDER_MAX_GAP_MM = 600.0
OCCLUDED_MIN_ROWS = 0.15


def _row_medians(values: np.ndarray, keep: np.ndarray) -> np.ndarray:
    """Per row of ``values`` (R, C), the median of the entries where ``keep``; every row must keep one.
    (``np.nanmedian`` does the same through masked arrays, about ten times slower on rows this short.)"""
    ordered = np.sort(np.where(keep, values, np.inf), axis=1)
    n = keep.sum(axis=1)
    rows = np.arange(len(values))
    return 0.5 * (ordered[rows, (n - 1) // 2] + ordered[rows, n // 2])


def _row_depths(depth_mm: np.ndarray, xyxy) -> tuple[np.ndarray, np.ndarray]:
    """Rows ``v`` of the whole box and, per row, the median valid depth over the box's central-third
    columns (``nan`` where under 30 % of those pixels have depth)."""
    height, width = depth_mm.shape
    third = central_third(xyxy)
    rows, cols = pixel_slices((third[0], float(xyxy[1]), third[2], float(xyxy[3])), width, height)
    v = np.arange(rows.start, rows.stop, dtype=np.float64)
    band = depth_mm[rows, cols]
    m = np.full(len(v), np.nan)
    if band.size:
        valid = band > 0
        enough = valid.sum(axis=1) >= max(1.0, 0.3 * band.shape[1])
        if enough.any():
            m[enough] = _row_medians(band[enough], valid[enough])
    return v, m


@dataclass(frozen=True)
class StalkDepth:
    """A stalk's depth at its box's centre row (mm), ``central_mm`` the box's central-third median (the
    paper's depth; the same unless hidden), and ``rows``: the image rows ``(first, stop)`` the stalk was
    seen in when something in front hid it at the centre (``None`` when it was not hidden)."""

    z_mm: float
    central_mm: float
    rows: tuple[int, int] | None = None

    @property
    def occluded(self) -> bool:
        return self.rows is not None


def stalk_depth(depth_mm: np.ndarray, xyxy) -> StalkDepth | str:
    """The stalk's depth ``z_s`` (mm) at its box's centre row, or the status ``stalk_degenerate_box`` /
    ``stalk_no_depth``.

    ``z_s`` is the median valid depth of the box's central third (the paper's), unless an occluder in
    front of the stalk fills it. To find out, the box's rows are read through its central-third columns
    (:func:`_row_depths`) and cut into runs of rows whose depth changes by at most the band
    (:func:`depth_band_mm`) from one row to the next (gaps of up to three rows without depth allowed).
    The longest run that lies behind the central third's depth by more than the band and at most
    :data:`OCCLUDER_MAX_GAP_MM`, and spans at least :data:`OCCLUDED_MIN_ROWS` of the box's rows, is the
    stalk where it shows: a straight line ``z(v)`` fitted to it, evaluated at the centre row, gives
    ``z_s`` (a stalk leaning towards the camera changes depth down its rows). Nothing hides a surface
    from behind it, so a farther surface in the box is the stalk or the background; the bound on the gap
    keeps the background out.
    """
    z_c = box_depth(depth_mm, xyxy, "stalk_")
    if isinstance(z_c, str):
        return z_c
    v, m = _row_depths(depth_mm, xyxy)
    seen = np.flatnonzero(np.isfinite(m))
    if len(seen) < 2:
        return StalkDepth(z_c, z_c)
    tol = depth_band_mm(z_c)
    cuts = np.flatnonzero((np.abs(np.diff(m[seen])) > tol) | (np.diff(seen) > 4)) + 1
    behind = [run for run in np.split(seen, cuts)
              if len(run) >= OCCLUDED_MIN_ROWS * len(v) and tol < np.median(m[run]) - z_c <= OCCLUDER_MAX_GAP_MM]
    if not behind:
        return StalkDepth(z_c, z_c)
    run = max(behind, key=len)
    rows, z = v[run], m[run]
    seen_in = (int(rows[0]), int(rows[-1]) + 1)
    if len(run) < 5 or rows[-1] - rows[0] < 4:
        return StalkDepth(float(np.median(z)), z_c, seen_in)
    _, cv = box_center(xyxy)
    _, z_at_centre = np.polyfit(rows - cv, z, 1)
    return StalkDepth(float(z_at_centre), z_c, seen_in)


@dataclass(frozen=True)
class StalkRuns:
    """Per image row of a stalk box's central third that sees the stalk: the row ``v``, the centre
    column ``u`` and width (pixels) of the stalk's run, and the run's median depth ``z`` (mm)."""

    v: np.ndarray
    u: np.ndarray
    width_px: np.ndarray
    z_mm: np.ndarray


def stalk_runs(depth_mm: np.ndarray, xyxy, z_s: float, rows: tuple[int, int] | None = None) -> StalkRuns | None:
    """The runs of stalk-depth pixels through the rows of a stalk box's central third (or through the
    image rows ``rows = (first, stop)``: where a stalk hidden at its centre shows, :class:`StalkDepth`).

    In each row the run grows from the in-band pixel (within ``±max(30 mm, 4 % z_s)`` of ``z_s``)
    nearest the box's centre column and stops at valid pixels off the stalk's depth; holes (no depth)
    inside it do not cut it, and holes at its ends are not counted. ``None`` when no row has an
    in-band pixel.

    A peduncle curves from the crown to the bunch, so its box is often much wider than the stalk;
    the runs at the box centre measure the stalk itself. Vectorised over rows and columns.
    """
    height, width = depth_mm.shape
    x1, y1, x2, y2 = (float(v) for v in xyxy)
    if rows is None:
        third = central_third(xyxy)
        rows, _ = pixel_slices((x1, third[1], x2, third[3]), width, height)
    else:
        rows = slice(max(0, rows[0]), min(height, max(rows[0], rows[1])))
    _, cols = pixel_slices(xyxy, width, height)
    band = depth_mm[rows, cols]
    if band.size == 0:
        return None
    tol = depth_band_mm(z_s)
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
    z = _row_medians(band[has], within)  # every kept row has its seed pixel
    v = np.arange(rows.start, rows.stop, dtype=np.float64)[has]
    return StalkRuns(v, 0.5 * (first + last) + cols.start, (last - first + 1).astype(np.float64), z)


class StalkLine(NamedTuple):
    """The stalk's axis from its runs: unit ``direction`` (camera frame, pointing down the image), image
    ``slope`` ``du/dv``, and the column ``u`` where it crosses the row it was anchored at."""

    direction: np.ndarray
    slope: float
    u: float


def stalk_direction(intrinsics, runs: StalkRuns, uv, z_mm: float) -> StalkLine | None:
    """The stalk's axis line through row ``uv[1]`` from its runs (:class:`StalkLine`); ``None`` with fewer
    than five rows or four rows of span.

    Straight lines ``u(v)`` and ``z(v)`` are fitted (least squares) to the runs' centres and depths;
    two points 10 rows above and below row ``uv[1]`` on them, deprojected, give the direction. A stalk
    that leans towards or away from the camera shows as depth changing down the rows.
    """
    v = runs.v
    if len(v) < 5 or v.max() - v.min() < 4:
        return None
    a = np.column_stack([v - uv[1], np.ones_like(v)])
    (du, u0), *_ = np.linalg.lstsq(a, runs.u, rcond=None)
    (dz, _), *_ = np.linalg.lstsq(a, runs.z_mm, rcond=None)
    ends = [intrinsics.deproject(np.array([[u0 + s * du, uv[1] + s]]), np.array([z_mm + s * dz]))[0]
            for s in (-10.0, 10.0)]
    t = np.asarray(ends[1], dtype=np.float64) - np.asarray(ends[0], dtype=np.float64)
    norm = float(np.linalg.norm(t))
    return StalkLine(t / norm, float(du), float(u0)) if norm > 0 and math.isfinite(norm) else None


def stalk_point(depth_mm: np.ndarray, intrinsics, xyxy, depth: StalkDepth | None = None) -> StalkPoint | str:
    """Locate a stalk from its box; returns a :class:`StalkPoint` or a status string.

    The surface point is the box centre deprojected at the box's central-third median depth: the
    paper's point (SPEC §4.4), which is the occluder's surface when something in front hides the stalk
    there. The axis point starts from ``p_s``: on the box's centre row, the column where the stalk's
    image axis crosses it (:class:`StalkLine` ``u``, kept inside the box; the box centre when the runs
    give no line), deprojected at the stalk's own depth ``z_s`` (:func:`stalk_depth`, or ``depth`` when
    the caller has it; the central third's unless the stalk is hidden there). A curved peduncle's box
    centre can lie beside the stalk; the truth's axis point is where the centreline crosses that row.
    ``p_s`` is pushed back along its viewing ray (unit vector ``d``) to the stalk's axis: for a
    cylinder of radius ``r`` and direction ``t`` that is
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
    depth = stalk_depth(depth_mm, xyxy) if depth is None else depth
    if isinstance(depth, str):
        return depth
    z_s = depth.z_mm
    x1, y1, x2, y2 = (float(v) for v in xyxy)
    cu, cv = box_center(xyxy)
    ua, width, t, lean = cu, x2 - x1, np.array([0.0, 1.0, 0.0]), 1.0
    runs = stalk_runs(depth_mm, xyxy, z_s, depth.rows)
    if runs is not None:
        width = min(width, float(np.quantile(runs.width_px, STALK_WIDTH_QUANTILE)))
        line = stalk_direction(intrinsics, runs, (cu, cv), z_s)
        if line is not None:
            # kept inside the box (in pixel coordinates, like line.u)
            ua, t, lean = min(max(line.u, x1 - 0.5), x2 - 0.5), line.direction, 1.0 / math.hypot(1.0, line.slope)
    paper = deproject_at(intrinsics, [cu, cv], depth.central_mm)[0]
    surface = deproject_at(intrinsics, [ua, cv], z_s)[0]
    d = surface / np.linalg.norm(surface)
    left, right = deproject_at(intrinsics, [[ua - 0.5 * width, cv], [ua + 0.5 * width, cv]], 1.0)
    k = float(np.linalg.norm(right - left)) * lean  # stalk width in mm per mm of depth
    cos_tilt = max(math.sqrt(max(1.0 - float(d @ t) ** 2, 0.0)), 1.0 / MAX_TILT_FACTOR)
    half = 0.5 * k
    lift = half * d[2] / cos_tilt
    radius = half * z_s / (1.0 - lift) if lift < 0.5 else half * z_s
    return StalkPoint(paper, surface + radius / cos_tilt * d, float(radius), z_s, depth.occluded)

"""Depth read off a box of an aligned depth map (mm, 0 = no depth): the central-third median (SPEC §4.4).

The bunch and the stalk measurements (:mod:`yolobanana.bunch`, :mod:`yolobanana.stalk`) both start here.
"""

from __future__ import annotations

import math

import numpy as np

from .boxes import box_center, central_third, pixel_slices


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


def box_depth(depth_mm: np.ndarray, xyxy, prefix: str = "") -> float | str:
    """Central-third median depth of a box, or the status ``degenerate_box`` / ``no_depth`` (prefixed)."""
    height, width = depth_mm.shape
    rows, cols = pixel_slices(xyxy, width, height)
    if rows.stop <= rows.start or cols.stop <= cols.start:
        return prefix + "degenerate_box"
    z = median_depth_mm(depth_mm, xyxy)
    return z if math.isfinite(z) else prefix + "no_depth"


def deproject_at(intrinsics, uv, z_mm: float) -> np.ndarray:
    """Pixels ``uv`` (N, 2) deprojected at one depth ``z_mm``: (N, 3) points, mm, float64."""
    uv = np.asarray(uv, dtype=np.float64).reshape(-1, 2)
    return np.asarray(intrinsics.deproject(uv, np.full(len(uv), z_mm)), dtype=np.float64)

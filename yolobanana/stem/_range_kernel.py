"""Compiled (numba) kernel of :func:`yolobanana.stem.beam.predict_range`, the beam fits' inner loop.

A fit of one plant calls ``predict_range`` tens of thousands of times (each Jacobian column of
``scipy.optimize.least_squares`` is one call) on about a hundred sensor positions, where numpy's
per-operation overhead outweighs the arithmetic. This kernel walks the sensors one by one with the
same float64 formulas as ``beam._predict_range_numpy`` (nearest point on the ellipse by a 64-sample
search and six Newton steps, then the cone test, else the first hit of an edge ray); the test suite
checks that both agree to rounding. Imported lazily; compiled once and cached on disk (``cache=True``).
"""

from __future__ import annotations

import math

import numba
import numpy as np

from . import ellipse
from .ellipse import NEWTON_STEPS

# ellipse.nearest_points' coarse-search tables, as contiguous arrays for the kernel's arguments
_GRID, _COS2, _SIN2 = ellipse._GRID, ellipse._GRID_COS2, ellipse._GRID_SIN2
_COS, _SIN = np.ascontiguousarray(ellipse._GRID_CS[0]), np.ascontiguousarray(ellipse._GRID_CS[1])


@numba.njit(cache=True, nogil=True, error_model="numpy")
def _edge_hit(pu, pv, du, dv, a2, b2):
    """Distance along the direction ``(du, dv)`` (ellipse frame) from ``(pu, pv)`` to the ellipse; NaN if missed."""
    qa = du * du / a2 + dv * dv / b2
    qb = 2.0 * (pu * du / a2 + pv * dv / b2)
    qc = pu**2 / a2 + pv**2 / b2 - 1.0
    disc = qb * qb - 4.0 * qa * qc
    if disc < 0:
        return np.nan
    root = (-qb - math.sqrt(disc)) / (2.0 * qa)
    return root if root > 0 else np.nan


@numba.njit(cache=True, nogil=True, error_model="numpy")
def predict_range(cx, cy, a, b, angle, sx, half_fov, reach, grid, cos_g, sin_g, cos2, sin2, out):
    """Fill ``out`` (N,) with the cone sensor's reading at each ``(sx[i], 0)``; NaN where the ellipse is unseen."""
    ca, sa = math.cos(angle), math.sin(angle)
    k = b * b - a * a
    a2, b2 = a * a, b * b
    # the two edge rays, at ±half_fov from +y, in the ellipse's frame
    dx_l, dy_l = math.sin(half_fov), math.cos(half_fov)
    dx_r, dy_r = math.sin(-half_fov), math.cos(-half_fov)
    du_l, dv_l = ca * dx_l + sa * dy_l, -sa * dx_l + ca * dy_l
    du_r, dv_r = ca * dx_r + sa * dy_r, -sa * dx_r + ca * dy_r
    for i in range(sx.shape[0]):
        s = sx[i]
        dx, dy = s - cx, 0.0 - cy
        pu, pv = ca * dx + sa * dy, -sa * dx + ca * dy
        if abs(s - cx) <= reach:
            apu, bpv = a * pu, b * pv
            best, t = np.inf, 0.0
            for j in range(grid.shape[0]):
                d2 = (a2 * cos2[j] + b2 * sin2[j]) - 2.0 * (apu * cos_g[j] + bpv * sin_g[j])
                if d2 < best:
                    best, t = d2, grid[j]
            for _ in range(NEWTON_STEPS):
                st, ct = math.sin(t), math.cos(t)
                g = k * st * ct + apu * st - bpv * ct
                h = k * (ct * ct - st * st) + apu * ct + bpv * st
                if abs(h) < 1e-12:
                    h = 1e-12
                t = t - min(max(g / h, -0.5), 0.5)
            u, v = a * math.cos(t), b * math.sin(t)
            ox = (cx + ca * u - sa * v) - s
            oy = (cy + sa * u + ca * v) - 0.0
            if oy > 0 and abs(math.atan2(ox, oy)) <= half_fov + 1e-12:
                out[i] = math.hypot(ox, oy)
                continue
        left = _edge_hit(pu, pv, du_l, dv_l, a2, b2)
        right = _edge_hit(pu, pv, du_r, dv_r, a2, b2)
        out[i] = right if math.isnan(left) else (left if math.isnan(right) else min(left, right))
    return out

"""Cylinder fitting: RANSAC on point pairs with normals for the axis, then geometric least squares.

Model: points ``p`` at distance ``r`` from the line through ``point`` with unit ``axis``:
``‖(p − c) − ((p − c)·a) a‖ = r``. The seed (§1.3.2) fits a cylindrical surface to the stem so that
the thickness does not hinge on one chosen cross-section; the diameter is ``2 r``.

Hypotheses (vectorised, ``iterations`` at once): two points with normals ``n1, n2`` give the axis
``a = n1 × n2``; projected on the plane ⟂ ``a`` the two normal lines meet at the centre, and the
radius is the mean distance of the pair to it. The best-supported hypothesis is refined by
Levenberg–Marquardt (``scipy.optimize.least_squares``) on its inliers, with the data centred and
the axis parametrised locally (two angles), in the style of scikit-image's ``EllipseModel``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.optimize import least_squares
from scipy.spatial import cKDTree


class CylinderFitError(ValueError):
    """No cylinder could be fitted (too few points, degenerate data, no consensus)."""


@dataclass(frozen=True)
class Cylinder:
    """Fitted cylinder: ``point`` (3,) on the axis (mm), unit ``axis`` (3,), ``radius`` (mm);
    ``inliers`` (N,) bool of the input points used; ``rmse`` of the radial residuals (mm)."""

    point: np.ndarray
    axis: np.ndarray
    radius: float
    inliers: np.ndarray
    rmse: float

    @property
    def diameter(self) -> float:
        return 2.0 * self.radius

    def distance(self, xyz: np.ndarray) -> np.ndarray:
        """(N,) distance of each point from the axis line, mm."""
        return axis_distance(xyz, self.point, self.axis)

    def along(self, xyz: np.ndarray) -> np.ndarray:
        """(N,) coordinate of each point along the axis from ``point``, mm."""
        return (np.asarray(xyz) - self.point) @ self.axis


def axis_distance(xyz, point, axis) -> np.ndarray:
    """(N,) distances of ``xyz`` (N, 3) from the line through ``point`` along unit ``axis``."""
    d = np.asarray(xyz, dtype=np.float64) - point
    return np.linalg.norm(d - np.outer(d @ axis, axis), axis=1)


def estimate_normals(xyz: np.ndarray, k: int = 16) -> np.ndarray:
    """(N, 3) unit normals from the smallest principal axis of each point's ``k`` neighbours."""
    pts = np.asarray(xyz, dtype=np.float64)
    k = min(k, len(pts))
    _, idx = cKDTree(pts).query(pts, k=k)
    q = pts[idx] - pts[idx].mean(axis=1, keepdims=True)
    cov = np.einsum("bki,bkj->bij", q, q)
    return np.linalg.eigh(cov)[1][:, :, 0]


def _hypotheses(p1, n1, p2, n2):
    """Vectorised two-point cylinder hypotheses: (M, 3) axes, (M, 3) centres, (M,) radii, ok mask."""
    a = np.cross(n1, n2)
    na = np.linalg.norm(a, axis=1)
    ok = na > 0.2  # normals must differ by > ~11°
    a = a / np.where(na > 0, na, 1.0)[:, None]

    def flat(v):  # remove the axial component
        return v - np.sum(v * a, axis=1, keepdims=True) * a

    q1, q2, m1, m2 = flat(p1), flat(p2), flat(n1), flat(n2)
    # closest points of lines q1 + s m1 and q2 + t m2 (coplanar after flattening)
    w = q1 - q2
    aa, bb, cc = np.sum(m1 * m1, 1), np.sum(m1 * m2, 1), np.sum(m2 * m2, 1)
    dd, ee = np.sum(m1 * w, 1), np.sum(m2 * w, 1)
    den = aa * cc - bb * bb
    ok &= den > 1e-6
    den = np.where(ok, den, 1.0)
    s = (bb * ee - cc * dd) / den
    t = (aa * ee - bb * dd) / den
    centre = 0.5 * ((q1 + s[:, None] * m1) + (q2 + t[:, None] * m2))
    r = 0.5 * (np.linalg.norm(q1 - centre, axis=1) + np.linalg.norm(q2 - centre, axis=1))
    return a, centre, r, ok


def fit_cylinder(
    xyz,
    normals=None,
    *,
    threshold: float = 3.0,
    iterations: int = 1000,
    radius_range: tuple[float, float] = (5.0, 100.0),
    axis_hint=None,
    max_angle_deg: float = 30.0,
    seed: int = 0,
) -> Cylinder:
    """Fit a cylinder to (N, 3) mm points (a full or partial surface, e.g. the visible half).

    ``normals``: (N, 3) unit normals (estimated by local PCA when None); ``threshold``: RANSAC
    inlier band on the radial residual, mm; ``radius_range``: admissible radii, mm; ``axis_hint``:
    optional (3,) direction the axis must lie within ``max_angle_deg`` of (the ground normal for
    a stem). Raises :class:`CylinderFitError` when the data cannot support a cylinder.
    """
    pts = np.asarray(xyz, dtype=np.float64)
    if pts.ndim != 2 or pts.shape[1] != 3:
        raise CylinderFitError(f"points must be (N, 3), got {pts.shape}")
    if len(pts) < 10:
        raise CylinderFitError(f"need at least 10 points for a cylinder, got {len(pts)}")
    shift = pts.mean(axis=0)
    p0 = pts - shift
    nrm = estimate_normals(p0) if normals is None else np.asarray(normals, dtype=np.float64)
    rng = np.random.default_rng(seed)
    i = rng.integers(0, len(p0), iterations)
    j = rng.integers(0, len(p0), iterations)
    a, c, r, ok = _hypotheses(p0[i], nrm[i], p0[j], nrm[j])
    ok &= (r >= radius_range[0]) & (r <= radius_range[1])
    if axis_hint is not None:
        h = np.asarray(axis_hint, float) / np.linalg.norm(axis_hint)
        ok &= np.abs(a @ h) >= np.cos(np.radians(max_angle_deg))
    if not ok.any():
        within = "" if axis_hint is None else f", axis within {max_angle_deg:g}° of the expected axis"
        raise CylinderFitError(f"no admissible cylinder hypothesis (radius {radius_range[0]:g}–{radius_range[1]:g} mm"
                               f"{within})")
    a, c, r = a[ok], c[ok], r[ok]
    # score all hypotheses on (a sample of) the points: (M, S) radial residuals
    sample = p0 if len(p0) <= 3000 else p0[rng.choice(len(p0), 3000, replace=False)]
    d = sample[None, :, :] - c[:, None, :]
    along = np.einsum("msk,mk->ms", d, a)
    dist = np.linalg.norm(d - along[:, :, None] * a[:, None, :], axis=2)
    score = np.sum(np.abs(dist - r[:, None]) < threshold, axis=1)
    best = int(np.argmax(score))
    inl = np.abs(axis_distance(p0, c[best], a[best]) - r[best]) < threshold
    if inl.sum() < 10:
        raise CylinderFitError(f"RANSAC found only {int(inl.sum())} inliers")
    cyl = _refine(p0, inl, c[best], a[best], r[best])
    # one re-selection of inliers with the refined model, then a final refinement
    inl = np.abs(axis_distance(p0, cyl[0], cyl[1]) - cyl[2]) < threshold
    if inl.sum() < 10:
        raise CylinderFitError("too few inliers after refinement")
    point, axis, radius = _refine(p0, inl, *cyl)
    res = axis_distance(p0[inl], point, axis) - radius
    if not (radius_range[0] * 0.5 <= radius <= radius_range[1] * 2):
        raise CylinderFitError(f"fitted radius {radius:.1f} mm is outside the admissible range "
                               f"{radius_range[0] * 0.5:g}–{radius_range[1] * 2:g} mm")
    if axis[np.argmax(np.abs(axis))] < 0:
        axis = -axis
    return Cylinder(point + shift, axis, float(radius), inl, float(np.sqrt(np.mean(res**2))))


def _refine(p0, inl, centre, axis, radius):
    """Geometric least squares on the inliers; returns (point, axis, radius)."""
    q = p0[inl]
    a0 = axis / np.linalg.norm(axis)
    # orthonormal basis (a0, e1, e2); the axis is a0 + α e1 + β e2 (normalised), the axis point
    # lies in the plane through the centroid of q ⟂ a0: m + x e1 + y e2
    e1 = np.cross(a0, [1.0, 0.0, 0.0] if abs(a0[0]) < 0.9 else [0.0, 1.0, 0.0])
    e1 /= np.linalg.norm(e1)
    e2 = np.cross(a0, e1)
    m = q.mean(axis=0)
    c0 = centre + ((m - centre) @ a0) * a0  # move the start point into the plane through m
    scale = max(radius, 1.0)

    def unpack(x):
        ax = a0 + x[0] * e1 + x[1] * e2
        ax /= np.linalg.norm(ax)
        pt = c0 + scale * (x[2] * e1 + x[3] * e2)
        return pt, ax, scale * x[4]

    def resid(x):
        pt, ax, rr = unpack(x)
        return (axis_distance(q, pt, ax) - rr) / scale

    sol = least_squares(resid, np.array([0.0, 0.0, 0.0, 0.0, radius / scale]), method="lm")
    return unpack(sol.x)

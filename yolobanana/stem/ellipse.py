"""Direct least-squares ellipse fit and ellipse geometry (seed 000 §2.3.4–2.3.5, Eq. 6–15).

The conic ``a x² + b xy + c y² + d x + e y + f = 0`` (Eq. 6/8) is fitted by minimising the
algebraic distance ``||D a||²`` (Eq. 7/9) under Fitzgibbon's constraint ``4ac − b² = 1``
(Eq. 10–11, ``aᵀ C a = 1``), which makes the answer an ellipse whatever the data. The Lagrange
system ``S a = λ C a`` (Eq. 12–14) is solved in Halíř & Flusser's numerically stable form: the
scatter matrix is split into quadratic and linear blocks so that the singular ``C`` is never
inverted, and the points are centred and scaled to unit RMS radius first (without it the
quadratic terms of points 1e5 mm from the origin swamp double precision).

Conventions: points are ``(N, 2)`` float, mm, in the cart frame of §2.3.1 (x along the travel,
y along the beam). ``angle`` is the direction of the **long** axis, radians in ``[0, π)``,
measured from +x towards +y.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np


class EllipseFitError(ValueError):
    """The points do not determine an ellipse; the message says why."""


@dataclass(frozen=True)
class Ellipse:
    """An ellipse by centre (mm), semi-axes ``a >= b`` (mm) and long-axis angle (rad, ``[0, π)``)."""

    cx: float
    cy: float
    a: float
    b: float
    angle: float

    @property
    def long_axis(self) -> float:
        """Full long-axis length ``2a`` (mm): what a caliper across the widest part reads."""
        return 2.0 * self.a

    @property
    def short_axis(self) -> float:
        """Full short-axis length ``2b`` (mm)."""
        return 2.0 * self.b

    @property
    def perimeter(self) -> float:
        """Circumference (mm) by Ramanujan's second approximation, see :func:`ramanujan_perimeter`."""
        return ramanujan_perimeter(self.a, self.b)

    def points(self, n: int = 360, t: np.ndarray | None = None) -> np.ndarray:
        """``(n, 2)`` points on the ellipse at parameters ``t`` (default: ``n`` evenly spaced)."""
        if t is None:
            t = np.linspace(0.0, 2.0 * np.pi, n, endpoint=False)
        t = np.asarray(t, dtype=np.float64)
        ca, sa = math.cos(self.angle), math.sin(self.angle)
        u, v = self.a * np.cos(t), self.b * np.sin(t)
        return np.stack([self.cx + ca * u - sa * v, self.cy + sa * u + ca * v], axis=-1)

    def to_local(self, xy: np.ndarray) -> np.ndarray:
        """Cart-frame points ``(..., 2)`` → the ellipse's own frame (long axis along +u)."""
        xy = np.asarray(xy, dtype=np.float64)
        ca, sa = math.cos(self.angle), math.sin(self.angle)
        dx, dy = xy[..., 0] - self.cx, xy[..., 1] - self.cy
        return np.stack([ca * dx + sa * dy, -sa * dx + ca * dy], axis=-1)

    def as_dict(self) -> dict:
        return {
            "cx_mm": self.cx,
            "cy_mm": self.cy,
            "a_mm": self.a,
            "b_mm": self.b,
            "angle_deg": math.degrees(self.angle),
            "long_axis_mm": self.long_axis,
            "short_axis_mm": self.short_axis,
            "circumference_mm": self.perimeter,
        }


def ramanujan_perimeter(a, b):
    """Ramanujan's second approximation of the perimeter of an ellipse with semi-axes ``a, b``.

    ``P ≈ π (a + b) (1 + 3h / (10 + sqrt(4 − 3h)))`` with ``h = (a − b)² / (a + b)²``; its
    relative error is below 4e-5 even for ``b/a = 0.1`` and below 1e-9 for stem-like ``b/a > 0.5``.
    Works on scalars or arrays (mm in, mm out).
    """
    a = np.asarray(a, dtype=np.float64)
    b = np.asarray(b, dtype=np.float64)
    h = ((a - b) / (a + b)) ** 2
    p = np.pi * (a + b) * (1.0 + 3.0 * h / (10.0 + np.sqrt(4.0 - 3.0 * h)))
    return float(p) if p.ndim == 0 else p


def conic_to_ellipse(coeffs) -> Ellipse:
    """Geometric parameters of the conic ``[a, b, c, d, e, f]`` (Eq. 6); raises if it is no real ellipse."""
    A, B, C, D, E, F = (float(v) for v in coeffs)
    disc = 4.0 * A * C - B * B
    scale = max(abs(A), abs(B), abs(C))
    if not np.isfinite(disc) or scale == 0.0 or disc <= 1e-12 * scale * scale:
        kind = "parabola" if abs(disc) <= 1e-12 * scale * scale else "hyperbola"
        raise EllipseFitError(f"the fitted conic is a {kind}, not an ellipse (4ac - b^2 = {disc:.3g})")
    # Centre: gradient of the conic vanishes.
    cx = (B * E - 2.0 * C * D) / disc
    cy = (B * D - 2.0 * A * E) / disc
    f0 = A * cx * cx + B * cx * cy + C * cy * cy + D * cx + E * cy + F
    lam, vec = np.linalg.eigh(np.array([[A, B / 2.0], [B / 2.0, C]]))
    sq = -f0 / lam
    if not np.all(sq > 0):
        raise EllipseFitError("the fitted conic is an imaginary or point ellipse (no real curve)")
    # eigh sorts ascending; the smaller |λ| is the long axis.
    order = np.argsort(np.abs(lam))
    a, b = np.sqrt(sq[order])
    direction = vec[:, order[0]]
    angle = math.atan2(direction[1], direction[0]) % math.pi
    return Ellipse(float(cx), float(cy), float(a), float(b), float(angle))


def fit_ellipse_direct(points) -> Ellipse:
    """Fit an ellipse to ``(N, 2)`` points (mm) by the direct least-squares method (Eq. 6–15).

    Raises :class:`EllipseFitError` for fewer than five points, non-finite values, collinear (or
    coincident) points, and when no real ellipse results.
    """
    p = np.asarray(points, dtype=np.float64)
    if p.ndim != 2 or p.shape[1] != 2:
        raise EllipseFitError(f"points must have shape (N, 2), got {p.shape}")
    if len(p) < 5:
        raise EllipseFitError(f"an ellipse needs at least 5 points, got {len(p)}")
    if not np.all(np.isfinite(p)):
        raise EllipseFitError("points contain NaN or infinite values")
    # Normalise: centre on the mean, scale to unit RMS distance (conditioning far from the origin).
    mean = p.mean(axis=0)
    q = p - mean
    scale = math.sqrt(float(np.mean(np.sum(q * q, axis=1))))
    if scale == 0.0:
        raise EllipseFitError("all points coincide")
    q /= scale
    sv = np.linalg.svd(q, compute_uv=False)
    if sv[1] <= 1e-9 * sv[0]:
        raise EllipseFitError("points are collinear: no ellipse passes through a line")
    u, v = q[:, 0], q[:, 1]
    # Design matrix D = [D1 | D2] (Eq. 9): quadratic and linear parts of x = [x², xy, y², x, y, 1].
    d1 = np.stack([u * u, u * v, v * v], axis=1)
    d2 = np.stack([u, v, np.ones_like(u)], axis=1)
    s1, s2, s3 = d1.T @ d1, d1.T @ d2, d2.T @ d2  # blocks of the scatter matrix S = DᵀD (Eq. 13)
    try:
        t = -np.linalg.solve(s3, s2.T)  # linear part in terms of the quadratic part
    except np.linalg.LinAlgError as exc:
        raise EllipseFitError("degenerate point set: the linear scatter block is singular") from exc
    m = s1 + s2 @ t  # reduced scatter matrix
    _reject_exact_non_ellipse(d1, d2)
    # Premultiply by C1⁻¹ where C1 = [[0, 0, 2], [0, -1, 0], [2, 0, 0]] (Eq. 11's non-zero block).
    m = np.stack([m[2] / 2.0, -m[1], m[0] / 2.0])
    eigval, eigvec = np.linalg.eig(m)
    eigvec = np.real(eigvec)
    cond = 4.0 * eigvec[0] * eigvec[2] - eigvec[1] ** 2  # aᵀ C a for each eigenvector (Eq. 14)
    ok = np.flatnonzero((cond > 0) & (np.abs(np.imag(eigval)) < 1e-9 * (1 + np.abs(eigval))))
    if ok.size == 0:
        raise EllipseFitError("no eigenvector satisfies 4ac - b^2 > 0: the points fit no ellipse")
    # Fitzgibbon: exactly one admissible eigenvector (the one with λ > 0) in exact arithmetic.
    k = ok[np.argmin(np.abs(np.real(eigval[ok])))] if ok.size > 1 else ok[0]
    a1 = eigvec[:, k]
    coeffs = np.concatenate([a1, t @ a1])
    e = conic_to_ellipse(coeffs)
    return Ellipse(
        float(e.cx * scale + mean[0]), float(e.cy * scale + mean[1]), e.a * scale, e.b * scale, e.angle
    )


def _reject_exact_non_ellipse(d1: np.ndarray, d2: np.ndarray) -> None:
    """Raise when the (normalised) points lie exactly on a hyperbola or parabola.

    The constrained fit always returns an ellipse; for noisy data that is the point of the method,
    but points that satisfy a non-elliptic conic exactly (the scatter matrix is singular) are not
    an ellipse seen with noise, and the "fit" would be meaningless.
    """
    d = np.concatenate([d1, d2], axis=1)
    _, sv, vt = np.linalg.svd(d, full_matrices=False)
    if sv[-1] > 1e-9 * sv[0]:
        return
    a, b, c = vt[-1, :3]
    disc = 4.0 * a * c - b * b
    if disc <= 1e-9 * max(a * a, b * b, c * c):
        kind = "hyperbola" if disc < -1e-9 * max(a * a, b * b, c * c) else "parabola"
        raise EllipseFitError(f"the points lie exactly on a {kind}, not an ellipse")


_GRID = np.linspace(0.0, 2.0 * np.pi, 64, endpoint=False)  # nearest_points' coarse search
_GRID_CS = np.stack([np.cos(_GRID), np.sin(_GRID)])
_GRID_COS2, _GRID_SIN2 = _GRID_CS[0] ** 2, _GRID_CS[1] ** 2
NEWTON_STEPS = 6  # nearest_points' refinement after the coarse search (also the compiled cone kernel's)


def nearest_points(ellipse: Ellipse, xy: np.ndarray, iterations: int = NEWTON_STEPS) -> np.ndarray:
    """Parameters ``t`` (rad) of the points of ``ellipse`` nearest to each of ``xy`` ``(N, 2)``.

    Coarse search over 64 samples, then Newton steps on ``d/dt |E(t) − p|² = 0`` in the
    ellipse's own frame. Vectorised over the points.
    """
    local = ellipse.to_local(xy)
    pu, pv = local[:, 0], local[:, 1]
    a, b = ellipse.a, ellipse.b
    # |E(t) − p|² = a²cos² t + b²sin² t − 2 (a pu cos t + b pv sin t) + |p|²: one product with the grid
    d2 = (a * a) * _GRID_COS2 + (b * b) * _GRID_SIN2 - 2.0 * (np.stack([a * pu, b * pv], axis=1) @ _GRID_CS)
    t = _GRID[np.argmin(d2, axis=1)]
    k = b * b - a * a
    for _ in range(iterations):
        st, ct = np.sin(t), np.cos(t)
        g = k * st * ct + a * pu * st - b * pv * ct  # ½ d/dt of the squared distance
        h = k * (ct * ct - st * st) + a * pu * ct + b * pv * st
        h = np.where(np.abs(h) < 1e-12, 1e-12, h)
        t = t - np.clip(g / h, -0.5, 0.5)
    return t

"""What a wide-beam range sensor on a moving cart sees of an elliptical stem, and fits that use it.

Sensor model (the one :mod:`yolobanana.stem.simulate` implements by brute force): the sensor at
``(x_s, 0)`` looks along +y with a cone of half-angle ``α`` (half the field of view); it reports
the distance to the **nearest surface point inside the cone**. A time-of-flight sensor that
ranges on the leading edge of its return behaves so on convex targets (the VL53L1X itself
averages the photon arrival times over its field of view, see the limits in ``docs/stem/README.md``); with
``α = 0`` it is the ideal pencil beam, the reading is the y of the stem's near side at ``x_s``.

What the geometry gives: a pencil beam only sees the near half of the stem, between the two
points where the stem's tangent is parallel to the beam (two antipodal points, so exactly half
the contour). A cone sees more: from off to the side, its edge ray reaches round the flanks, so
the visible arc covers the normals within ``90° + α`` of the beam on both sides (207° of the
contour's normal directions for the VL53L1X's 27°). In exchange the raw points ``(x_s, r)`` are
no longer surface points: near the centre the nearest point is straight ahead, but towards the
flanks it lies off-axis at angle ``φ`` with ``sin φ = −dr/dx_s`` (the envelope of the range
circles), and past ``|φ| = α`` it sits on the cone's edge ray. Fitting the raw points (the seed's
procedure) therefore widens and flattens the stem; this module

- maps raw readings to the surface points they came from (:func:`envelope_points`), and
- fits an ellipse to the **ranges themselves** under the cone model (:func:`fit_ellipse_beam`),
  starting from the direct fit of the envelope points.

The far half of the stem is never observed: every fit here extrapolates it by the ellipse's
central symmetry.
"""

from __future__ import annotations

import math

import numpy as np

from .ellipse import Ellipse, EllipseFitError, fit_ellipse_direct, nearest_points

MIN_SEMI_AXIS_MM, MAX_SEMI_AXIS_MM = 2.0, 150.0  # bounds of the beam fit's semi-axes (see fit_ellipse_beam)
MIN_AXIS_RATIO = 0.5  # b/a bound of the beam fit (see fit_ellipse_beam)
#: Largest radius of a support pole in the joint stem + pole fit (see fit_objects_beam): banana props
#: and stakes are rods a few cm across, the seed's pseudo-stems 69–168 mm long.
MAX_POLE_RADIUS_MM = 40.0
FREE_SPACE_WEIGHT = 30.0  # weight of a background reading's cone penetration (see free_space_residual)


def predict_range(ellipse: Ellipse, sensor_x, half_fov: float) -> np.ndarray:
    """Reading (mm) of the cone sensor at ``(sensor_x, 0)`` looking along +y; NaN if the stem is unseen.

    ``sensor_x``: ``(N,)`` mm; ``half_fov``: radians. The reading is the distance to the ellipse's
    point nearest the sensor when that point lies in the cone, else the first hit of an edge ray.
    Runs the compiled kernel of ``_range_kernel`` (the fits call this tens of thousands of times per
    plant); :func:`_predict_range_numpy` is the same computation in numpy, its reference in the tests.
    """
    from . import _range_kernel as kern

    sx = np.ascontiguousarray(sensor_x, dtype=np.float64).reshape(-1)
    out = np.empty(len(sx))
    return kern.predict_range(float(ellipse.cx), float(ellipse.cy), float(ellipse.a), float(ellipse.b),
                              float(ellipse.angle), sx, float(half_fov), _reach(ellipse, half_fov),
                              kern._GRID, kern._COS, kern._SIN, kern._COS2, kern._SIN2, out)


def _reach(ellipse: Ellipse, half_fov: float) -> float:
    """Largest ``|sensor x − cx|`` at which the cone can see any point of the ellipse.

    A point of the ellipse in the cone has ``|x − sx| <= tan α · y``, and the ellipse lies within its
    bounding box: sensors beyond that reach see no point of it (their nearest point is not searched).
    """
    ca, sa = math.cos(ellipse.angle), math.sin(ellipse.angle)
    half_w, half_h = math.hypot(ellipse.a * ca, ellipse.b * sa), math.hypot(ellipse.a * sa, ellipse.b * ca)
    return half_w + math.tan(min(abs(half_fov), 0.5 * math.pi - 1e-9)) * max(ellipse.cy + half_h, 0.0) + 1e-9


def _predict_range_numpy(ellipse: Ellipse, sensor_x, half_fov: float) -> np.ndarray:
    """:func:`predict_range` in vectorised numpy (the compiled kernel's reference)."""
    sx = np.asarray(sensor_x, dtype=np.float64)
    s = np.stack([sx, np.zeros_like(sx)], axis=1)
    out = np.full(len(sx), np.nan)
    inside = np.zeros(len(sx), dtype=bool)
    near = np.flatnonzero(np.abs(sx - ellipse.cx) <= _reach(ellipse, half_fov))
    if near.size:
        off = ellipse.points(t=nearest_points(ellipse, s[near])) - s[near]
        seen = (off[:, 1] > 0) & (np.abs(np.arctan2(off[:, 0], off[:, 1])) <= half_fov + 1e-12)
        inside[near] = seen
        out[near] = np.where(seen, np.hypot(off[:, 0], off[:, 1]), np.nan)
    if not inside.all():  # nearest point outside the cone (or a pencil beam): first hit of an edge ray
        edge = np.fmin(_ray_hit(ellipse, s, half_fov), _ray_hit(ellipse, s, -half_fov))
        out = np.where(inside, out, edge)
    return out


def _ray_hit(ellipse: Ellipse, s: np.ndarray, angle: float) -> np.ndarray:
    """Distance along the ray from ``s`` at ``angle`` from +y (towards +x) to the ellipse; NaN if missed."""
    o = ellipse.to_local(s)
    ca, sa = math.cos(ellipse.angle), math.sin(ellipse.angle)
    dx, dy = math.sin(angle), math.cos(angle)
    du, dv = ca * dx + sa * dy, -sa * dx + ca * dy
    a2, b2 = ellipse.a**2, ellipse.b**2
    qa = du * du / a2 + dv * dv / b2
    qb = 2.0 * (o[:, 0] * du / a2 + o[:, 1] * dv / b2)
    qc = o[:, 0] ** 2 / a2 + o[:, 1] ** 2 / b2 - 1.0
    disc = qb * qb - 4.0 * qa * qc
    root = (-qb - np.sqrt(np.where(disc >= 0, disc, np.nan))) / (2.0 * qa)
    return np.where((disc >= 0) & (root > 0), root, np.nan)


def cone_penetration(ellipse: Ellipse, sensor_x, half_fov: float) -> np.ndarray:
    """How deep (mm) the ellipse reaches into the cone of a sensor at ``(sensor_x, 0)``; ≤ 0 when outside it.

    ``sensor_x``: ``(N,)`` mm; ``half_fov``: radians; returns ``(N,)``. The cone (apex at the
    sensor, axis +y) is the intersection of two half-planes ``n·(q − s) ≥ 0`` with inward normals
    ``n_L = (cos α, sin α)``, ``n_R = (−cos α, sin α)``; with the support function of the ellipse
    ``h(n) = n·c + √(a²(n·u)² + b²(n·v)²)`` (``u``, ``v`` its axis directions) the value is
    ``min(h(n_L) − n_L·s, h(n_R) − n_R·s)``. For an ellipse in front of the sensor (``y > 0``)
    it is positive exactly when the ellipse meets the cone, and it varies smoothly with the
    ellipse's parameters (what the free-space term of :func:`fit_ellipse_beam` needs).
    """
    sx = np.asarray(sensor_x, dtype=np.float64)
    ca, sa = math.cos(half_fov), math.sin(half_fov)
    cu, su = math.cos(ellipse.angle), math.sin(ellipse.angle)
    out = []
    for nx, ny in ((ca, sa), (-ca, sa)):
        nu, nv = nx * cu + ny * su, -nx * su + ny * cu
        h = nx * ellipse.cx + ny * ellipse.cy + math.sqrt((ellipse.a * nu) ** 2 + (ellipse.b * nv) ** 2)
        out.append(h - nx * sx)
    return np.minimum(out[0], out[1])


def free_space_residual(
    ellipse: Ellipse, free_x, half_fov: float, scale_mm: float, weight: float = FREE_SPACE_WEIGHT
) -> np.ndarray:
    """Residuals (mm) of the free-space evidence: where the sensor read background, no object is in its cone.

    ``free_x``: ``(M,)`` sensor positions (mm) whose reading was at or beyond the background
    threshold. Clutter can only shorten a reading, so such a reading says that nothing, the stem
    included, lies in the cone nearer than the threshold. Each one costs the soft-L1 of the
    ellipse's :func:`cone_penetration` (scale ``scale_mm``; zero outside the cone) times
    ``weight``, **not capped**: the caller must leave out readings that may be invalid (an
    isolated "no target" inside the stem's run). Returns ``(M,)``, ``≤ 0``; ``½ Σ`` of the
    squares is the cost.

    The weight (default ``FREE_SPACE_WEIGHT`` = 30): unlike a range reading, whose noise is a few
    mm, a background reading is a near-certain statement, so entering its cone by 1 mm should cost
    about what one unexplained reading costs (the one-sided loss's cap, ≈ 38 mm² at 3 mm scale),
    not 1 mm². The value was chosen on one simulator seed among 1, 10, 30, 100, 1000 and checked
    on two others (``docs/stem/README.md``).
    """
    free = np.asarray(free_x, dtype=np.float64).ravel()
    if free.size == 0:
        return free
    pen = np.maximum(cone_penetration(ellipse, free, half_fov), 0.0)
    s = float(scale_mm)
    return -np.sqrt(weight * 2.0 * s * s * (np.sqrt(1.0 + (pen / s) ** 2) - 1.0))


def smooth_slope(x: np.ndarray, r: np.ndarray, half_window: int = 3) -> np.ndarray:
    """``dr/dx`` at each reading by a local least-squares line over ``2·half_window + 1`` readings."""
    x = np.asarray(x, dtype=np.float64)
    r = np.asarray(r, dtype=np.float64)
    n = len(x)
    if n < 3:
        return np.zeros(n)
    idx = np.arange(n)[:, None] + np.arange(-half_window, half_window + 1)[None]
    valid = (idx >= 0) & (idx < n)
    idx = np.clip(idx, 0, n - 1)
    xw, rw, w = x[idx], r[idx], valid.astype(np.float64)
    cnt = w.sum(axis=1)
    xm = (w * xw).sum(axis=1) / cnt
    rm = (w * rw).sum(axis=1) / cnt
    sxx = (w * (xw - xm[:, None]) ** 2).sum(axis=1)
    sxr = (w * (xw - xm[:, None]) * (rw - rm[:, None])).sum(axis=1)
    return np.where(sxx > 0, sxr / np.where(sxx > 0, sxx, 1.0), 0.0)


def envelope_points(points, half_fov: float, half_window: int = 3) -> np.ndarray:
    """Surface points ``(N, 2)`` (mm) that the raw readings ``(N, 2) = (x_s, r)`` came from, approximately.


    ``p = (x_s + r sin φ, r cos φ)`` with ``sin φ = −dr/dx_s`` clipped to ``±sin α`` (on the
    cone edge beyond). The slope is smoothed over a few readings; with ``α = 0`` this returns
    the raw points.
    """
    p = np.asarray(points, dtype=np.float64)
    order = np.argsort(p[:, 0], kind="stable")
    x, r = p[order, 0], p[order, 1]
    lim = math.sin(half_fov)
    s = np.clip(-smooth_slope(x, r, half_window), -lim, lim)
    out = np.empty_like(p)
    out[order] = np.stack([x + r * s, r * np.sqrt(1.0 - s * s)], axis=1)
    return out


def _circle_guess(x: np.ndarray, r: np.ndarray, half_fov: float) -> Ellipse:
    """A circle consistent with the run's extent: seen over ``2((y_c) tan α + R / cos α)`` of travel."""
    span = float(np.ptp(x))
    rmin = float(np.min(r))
    t, c = math.tan(half_fov), math.cos(half_fov)
    radius = max(5.0, (span / 2.0 - rmin * t) / (t + 1.0 / c))
    return Ellipse(float(x[np.argmin(r)]), rmin + radius, radius, radius * 0.999, 0.0)


def fit_ellipse_beam(
    points,
    half_fov: float,
    min_ratio: float = MIN_AXIS_RATIO,
    f_scale_mm: float = 3.0,
    trim: float = 3.0,
    one_sided: bool = True,
    runs=None,
    only_behind=None,
    free_x=None,
) -> Ellipse:
    """Ellipse whose predicted cone readings best match the raw readings ``(N, 2) = (x_s, r)`` (mm).

    Least squares over centre, long semi-axis, axis ratio ``b/a`` in ``[min_ratio, 1]`` and
    angle, with SciPy's trust-region solver. The long semi-axis is bounded by
    ``MAX_SEMI_AXIS_MM`` (a 300 mm pseudo-stem at 1 m height is already beyond any in the seed's
    Table 1, whose largest is 167.5 mm). The ratio bound is the one piece of prior knowledge: a
    one-sided scan sees the near half only, and with noise a very flat ellipse lying along the
    beam can explain it as well as the true one; banana pseudo-stems are not flatter than about
    2:1 (the seed's Table 1 spans 0.58–0.93).

    The loss (scale ``f_scale_mm``): with ``one_sided`` (default) the residuals go through
    :func:`one_sided_residual` — a reading nearer than the ellipse predicts may be clutter in
    the cone and costs at most a constant, a reading farther than it is evidence against the
    ellipse; a reading the ellipse would not see at all costs like a reading far in front of it
    (it is unexplained), graded by its distance to the ellipse so the solver can still reach it.
    Without ``one_sided``: symmetric soft-L1 of ``reading − prediction``.
    ``free_x``: ``(M,)`` sensor positions (mm) whose reading was background; each adds
    :func:`free_space_residual` (the ellipse must stay out of that cone).

    1. Starts: for each run of ``runs`` (index arrays into ``points``; default one run, all of
       them) the direct fit of its :func:`envelope_points` and a circle from its extent; for the
       first run also ellipses of ratio 0.6 and 0.85 at four orientations; and a circle from the
       extent of all runs together. Each gets a few solver steps; the two best are polished.
    2. Trimming: readings whose residual exceeds ``trim`` robust standard deviations (1.4826 ×
       the median absolute residual of the kept ones, at least ``f_scale_mm``) are dropped and
       the fit is polished again from the current answer; twice at most.

    Raises :class:`EllipseFitError` for fewer than five readings.
    """
    from scipy.optimize import least_squares

    p = np.asarray(points, dtype=np.float64)
    if len(p) < 5:
        raise EllipseFitError(f"an ellipse needs at least 5 readings, got {len(p)}")
    if not 0.0 < min_ratio < 1.0:
        raise ValueError("min_ratio must be in (0, 1)")
    x_all, r_all = p[:, 0], p[:, 1]
    runs = [np.arange(len(p))] if runs is None else [np.asarray(r, dtype=np.int64) for r in runs]
    runs = [r for r in runs if r.size >= 5] or [np.arange(len(p))]
    starts = []
    for k, run in enumerate(runs):
        starts += _starts(p[run], half_fov, min_ratio, oriented=k == 0)
    for k, group in enumerate((runs, runs[1:]) if len(runs) > 2 else (runs,) if len(runs) > 1 else ()):
        union = np.concatenate(group)  # all runs; all but the first (a pole in front of the stem)
        if k == 0:  # all runs: the direct fit of their envelope points too (a stem cut in pieces by clutter)
            starts += _starts(p[union], half_fov, min_ratio, oriented=True)
        else:
            c = _circle_guess(x_all[union], r_all[union], half_fov)
            starts.append((c.cx, c.cy, c.a, 0.98, 0.0))

    behind = None if only_behind is None else np.asarray(only_behind, dtype=bool)
    free = np.zeros(0) if free_x is None else np.asarray(free_x, dtype=np.float64).ravel()

    def unpack(v):
        a = math.exp(v[2])
        return Ellipse(v[0], v[1], a, a * v[3], v[4])

    def residual(v, x, r, drop, weight):
        e = unpack(v)
        data = _data_residual(e, x, r, half_fov, f_scale_mm, one_sided, behind)
        return np.concatenate([np.where(drop, 0.0, data), free_space_residual(e, free, half_fov, f_scale_mm, weight)])

    inf = np.inf
    lo = np.array([-inf, -inf, math.log(MIN_SEMI_AXIS_MM), min_ratio, -inf])
    hi = np.array([inf, inf, math.log(MAX_SEMI_AXIS_MM), 1.0, inf])

    def solve(v0, drop, nfev, weight=FREE_SPACE_WEIGHT):
        v0 = np.clip(np.asarray(v0, dtype=np.float64), lo + 1e-6, hi - 1e-6)
        return least_squares(
            residual, v0, args=(x_all, r_all, drop, weight), bounds=(lo, hi),
            loss="linear" if one_sided else "soft_l1", f_scale=f_scale_mm, x_scale="jac", max_nfev=nfev,
        )

    v_starts = [np.array([cx, cy, math.log(a), ratio, ang]) for cx, cy, a, ratio, ang in starts]
    keep = np.ones(len(p), dtype=bool)
    # Starts are screened with the free-space term at weight 1 (a smoother landscape), then polished at full weight.
    first = sorted((solve(v, ~keep, 8, 1.0) for v in v_starts), key=lambda s: s.cost)[:2]
    best = min((solve(s.x, ~keep, 60) for s in first), key=lambda s: s.cost)
    judged = np.ones(len(p), dtype=bool) if behind is None else ~behind
    for _ in range(2):
        res, seen = _raw_residual(unpack(best.x), x_all, r_all, half_fov)
        res = np.where(seen, np.abs(res), np.inf)
        ok = keep & seen & judged
        sigma = mad_sigma(res[ok], f_scale_mm)
        new_keep = (res <= trim * sigma) | ~judged
        if (new_keep & judged).sum() < 5 or np.array_equal(new_keep, keep):
            break
        keep = new_keep
        best = solve(best.x, ~keep, 40)
    e = unpack(best.x)
    return Ellipse(float(e.cx), float(e.cy), e.a, e.b, float(e.angle % math.pi))


def mad_sigma(abs_res: np.ndarray, floor_mm: float) -> float:
    """σ (mm) from absolute residuals: ``1.4826 · median`` (σ for normal residuals), at least ``floor_mm``
    (also for none)."""
    return max(1.4826 * float(np.median(abs_res)) if abs_res.size else 0.0, floor_mm)


def _raw_residual(e: Ellipse, x, r, half_fov: float):
    """``reading − prediction`` (mm) and whether the ellipse is seen at each reading (see :func:`fit_ellipse_beam`)."""
    pred = predict_range(e, x, half_fov)
    seen = np.isfinite(pred)
    if not seen.all():  # unseen under these parameters: fall back to the plain nearest distance
        pred[~seen] = predict_range(e, x[~seen], math.pi / 2 - 1e-9)
    res = r - pred
    return np.where(np.isfinite(res), res, -1e4), seen  # not even the fallback: far unexplained


def _data_residual(e: Ellipse, x, r, half_fov: float, f_scale_mm: float, one_sided: bool = True, behind=None):
    """The readings' residuals :func:`fit_ellipse_beam` minimises (its loss paragraph), before trimming."""
    res, seen = _raw_residual(e, x, r, half_fov)
    if not one_sided:
        return res
    # Unseen: unexplained, graded by the distance to the ellipse (a negative residual's cost).
    out = one_sided_residual(np.where(seen, res, -np.abs(res)), f_scale_mm)
    if behind is not None:  # readings known to be clutter: they only forbid a bulge in front of them
        out = np.where(behind & ~(seen & (res > 0)), 0.0, out)
    return out


def window_cost(ellipse: Ellipse, points, half_fov: float, f_scale_mm: float = 3.0, free_x=None) -> float:
    """How badly one ellipse explains a window: the cost (mm²) :func:`fit_ellipse_beam` minimises, untrimmed.

    ``points``: ``(N, 2)`` readings ``(x_s, r)`` mm; ``free_x``: background sensor positions (mm), as
    in the fit. ``½ Σ`` of the squared one-sided residuals (:func:`one_sided_residual`) plus the
    free-space term. A reading the ellipse leaves unexplained (far in front of it, or where it is
    not seen) costs at most :func:`unexplained_cost`, so differences of this cost between two
    ellipses count, in those units, how many more readings one of them leaves unexplained.
    """
    p = np.asarray(points, dtype=np.float64)
    data = _data_residual(ellipse, p[:, 0], p[:, 1], half_fov, f_scale_mm)
    free = np.zeros(0) if free_x is None else np.asarray(free_x, dtype=np.float64).ravel()
    return 0.5 * float(np.sum(data**2) + np.sum(free_space_residual(ellipse, free, half_fov, f_scale_mm) ** 2))


def unexplained_cost(f_scale_mm: float = 3.0, knee: float = 2.0) -> float:
    """The cost (mm², ``½ ρ``) of one reading far in front of an ellipse: the cap of :func:`one_sided_residual`."""
    rho_k, slope_k = _knee(f_scale_mm, knee)
    return 0.5 * (rho_k + float(f_scale_mm) * slope_k)


def beam_inliers(ellipse: Ellipse, points, half_fov: float, tol_mm: float) -> np.ndarray:
    """``(N,)`` bool: readings ``(N, 2) = (x_s, r)`` the ellipse sees and explains within ``tol_mm``."""
    p = np.asarray(points, dtype=np.float64)
    pred = predict_range(ellipse, p[:, 0], half_fov)
    return np.isfinite(pred) & (np.abs(p[:, 1] - np.where(np.isfinite(pred), pred, 0.0)) <= tol_mm)


def _starts(p: np.ndarray, half_fov: float, min_ratio: float, oriented: bool) -> list[tuple]:
    """Start ellipses ``(cx, cy, a, b/a, angle)`` for one run of readings (see :func:`fit_ellipse_beam`)."""
    x, r = p[:, 0], p[:, 1]
    circle = _circle_guess(x, r, half_fov)
    starts = [(circle.cx, circle.cy, circle.a, 0.98, 0.0)]
    for ratio in (0.6, 0.85) if oriented else ():
        ratio = max(ratio, min_ratio)
        a0 = circle.a / math.sqrt(ratio)
        for deg in (0.0, 45.0, 90.0, 135.0):
            ang = math.radians(deg)
            # Put the near side where the readings are: the half-width along y of the rotated ellipse.
            half_y = math.hypot(a0 * math.sin(ang), a0 * ratio * math.cos(ang))
            starts.append((circle.cx, r.min() + half_y, a0, ratio, ang))
    try:
        e0 = fit_ellipse_direct(envelope_points(p, half_fov))
        if e0.b > 2.0 and e0.a < 2.0 * max(float(np.ptp(x)), 10.0):
            starts.insert(0, (e0.cx, e0.cy, e0.a, max(e0.b / e0.a, min_ratio), e0.angle))
    except EllipseFitError:
        pass
    return starts


def one_sided_residual(res, scale_mm: float, knee: float = 2.0) -> np.ndarray:
    """Residuals ``reading − prediction`` (mm) reshaped so that plain least squares on them is robust one way.

    Clutter (a pole, weed blade or leaf in the cone) can only make a reading *shorter* than the
    stem's prediction: the sensor reports the nearest surface. A reading *farther* than the
    fitted stem's surface is never clutter, it says the ellipse bulges where nothing is. So:

    - ``res ≥ 0`` and ``−knee·scale ≤ res < 0``: soft-L1, ``ρ = 2s²(√(1 + (res/s)²) − 1)``
      (≈ ``res²`` within the noise, linear beyond) — symmetric inside the noise band, so the fit
      of a clean stem is not biased;
    - ``res < −knee·scale``: ``ρ`` continues from the knee with the same slope and levels off
      (``ρ(knee) + A(1 − e^{−(|res| − knee·s)/s})``, ``A = s ρ'(knee)``): a reading far in front
      of the stem costs at most a constant and pulls the fit no further.

    Returns ``sign(res) √ρ`` (same shape), so ``½ Σ`` of its squares is the robust cost.
    """
    res = np.asarray(res, dtype=np.float64)
    s = float(scale_mm)
    def soft(u):
        return 2.0 * s * s * (np.sqrt(1.0 + (u / s) ** 2) - 1.0)
    k = knee * s
    rho_k, slope_k = _knee(s, knee)
    rho = np.where(
        res >= -k, soft(res), rho_k + s * slope_k * (1.0 - np.exp(-(np.abs(res) - k) / s))
    )
    return np.sign(res) * np.sqrt(rho)


def _knee(scale_mm: float, knee: float) -> tuple[float, float]:
    """``ρ`` and ``ρ'`` of :func:`one_sided_residual`'s soft-L1 at its knee ``−knee · scale``: where its cap starts."""
    s, k = float(scale_mm), knee * float(scale_mm)
    return 2.0 * s * s * (math.sqrt(1.0 + (k / s) ** 2) - 1.0), 2.0 * k / math.sqrt(1.0 + knee * knee)


def _as_params(e: Ellipse) -> np.ndarray:
    """Solver parameters ``(cx, cy, ln a, b/a, angle)`` of an ellipse (see :func:`fit_ellipse_beam`)."""
    return np.array([e.cx, e.cy, math.log(max(e.a, MIN_SEMI_AXIS_MM * 1.01)), max(e.b / e.a, MIN_AXIS_RATIO), e.angle])


def _as_circle_params(e: Ellipse) -> list[float]:
    """Solver parameters ``(cx, cy, ln r)`` of a round object started from ``e`` (``r = √(ab)``)."""
    return [e.cx, e.cy, math.log(max(math.sqrt(e.a * e.b), MIN_SEMI_AXIS_MM * 1.01))]


def _from_params(v) -> Ellipse:
    a = math.exp(v[2])
    return Ellipse(float(v[0]), float(v[1]), a, a * float(v[3]), float(v[4]))


def envelope_residual(ellipses, points, half_fov: float, scale_mm: float) -> np.ndarray:
    """One-sided residuals (:func:`one_sided_residual`) of readings against the **lower envelope** of several objects.

    ``points``: ``(N, 2)`` readings ``(x_s, r)`` mm. Each reading is predicted as the nearest of
    the objects' cone readings (the sensor reports the nearest surface). A reading no object would
    see costs like one far in front of the nearest object's surface (unexplained). Returns ``(N,)``.
    """
    p = np.asarray(points, dtype=np.float64)
    x, r = p[:, 0], p[:, 1]
    pred = np.fmin.reduce([predict_range(e, x, half_fov) for e in ellipses])
    seen = np.isfinite(pred)
    res = r - np.where(seen, pred, 0.0)
    if not seen.all():
        near = np.fmin.reduce([predict_range(e, x[~seen], math.pi / 2 - 1e-9) for e in ellipses])
        res[~seen] = -np.abs(np.where(np.isfinite(near), r[~seen] - near, 1e4))
    return one_sided_residual(res, scale_mm)


def fit_objects_beam(points, half_fov: float, starts, f_scale_mm: float = 3.0, max_nfev: int = 60, free_x=None,
                     circles=None, max_circle_mm: float = MAX_POLE_RADIUS_MM):
    """Jointly fit ``K = len(starts)`` objects whose lower envelope of cone readings explains the readings.

    ``starts``: list of start :class:`Ellipse` (one per object). Each object is an ellipse with the
    parameters and bounds of :func:`fit_ellipse_beam`, or, where ``circles[j]`` is true, a **circle**
    ``(cx, cy, ln r)`` of radius at most ``max_circle_mm`` (a support pole: round, and thinner than a
    pseudo-stem), started at the start's ``√(ab)``. Loss :func:`envelope_residual` plus, for ``free_x``
    (background sensor positions, mm), :func:`free_space_residual` of every object. Returns
    ``(objects, cost)`` with ``cost = ½ Σ residual²`` (mm²); a circle comes back as an ellipse with
    ``a = b`` and angle 0.
    """
    from scipy.optimize import least_squares

    p = np.asarray(points, dtype=np.float64)
    k = len(starts)
    circles = [False] * k if circles is None else [bool(c) for c in circles]
    if len(circles) != k:
        raise ValueError(f"circles has {len(circles)} flags for {k} starts")
    lo_e = [-np.inf, -np.inf, math.log(MIN_SEMI_AXIS_MM), MIN_AXIS_RATIO, -np.inf]
    hi_e = [np.inf, np.inf, math.log(MAX_SEMI_AXIS_MM), 1.0, np.inf]
    lo_c, hi_c = [-np.inf, -np.inf, math.log(MIN_SEMI_AXIS_MM)], [np.inf, np.inf, math.log(max_circle_mm)]
    lo = np.array([v for c in circles for v in (lo_c if c else lo_e)])
    hi = np.array([v for c in circles for v in (hi_c if c else hi_e)])
    v0 = np.concatenate([_as_circle_params(e) if c else _as_params(e) for e, c in zip(starts, circles, strict=True)])
    v0 = np.clip(v0, lo + 1e-6, hi - 1e-6)
    cuts = np.cumsum([0] + [3 if c else 5 for c in circles])

    def unpack(v):
        out = []
        for j, c in enumerate(circles):
            w = v[cuts[j]: cuts[j + 1]]
            out.append(Ellipse(float(w[0]), float(w[1]), math.exp(w[2]), math.exp(w[2]), 0.0) if c
                       else _from_params(w))
        return out

    free = np.zeros(0) if free_x is None else free_x

    def fun(v):
        ells = unpack(v)
        res = envelope_residual(ells, p, half_fov, f_scale_mm)
        return np.concatenate([res] + [free_space_residual(e, free, half_fov, f_scale_mm) for e in ells])

    sol = least_squares(fun, v0, bounds=(lo, hi), x_scale="jac", max_nfev=max_nfev)
    return [Ellipse(e.cx, e.cy, e.a, e.b, e.angle % math.pi) for e in unpack(sol.x)], float(sol.cost)

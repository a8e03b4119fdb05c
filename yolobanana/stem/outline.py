"""Outline consistency: the stem is the one ellipse whose cone readings explain the window (after K-means).

K-means (:mod:`yolobanana.stem.cluster`) separates readings by range and neighbour jumps. Under
a 27° cone that is not enough: a pole or leaf sheath beside the stem, or a weed blade in front
of it, gives a profile that joins the stem's smoothly (the sensor reports the nearest surface in
its cone, so every object is smeared over ``2 d tan α`` of travel) and ends up in the stem chain;
a pole right in front can hide the stem's middle and cut the stem into two chains, the larger of
which may be the pole. This step post-processes the stem cluster with what the sensor model says:

- **clutter can only shorten a reading.** Any object in the cone that is nearer than the stem
  *replaces* the stem's reading by a nearer one; nothing can make a reading farther than the
  stem's nearest surface in the cone. So a candidate ellipse is judged one-sidedly
  (:func:`yolobanana.stem.beam.one_sided_residual`): readings in front of it cost at most a
  constant (they may be clutter), readings behind it count against it, and readings where it
  would not be seen cost like clutter (they are unexplained);
- **the stem is the ellipse that explains most of the window**: the fit runs over *every*
  reading below the threshold in the window (K-means' stem and noise alike), from starts made
  from every smooth run (readings linked by steps under ``jump_mm``), the K-means stem chain
  first. A pole or blade in front is then a set of readings nearer than the fitted stem, and the
  pieces of a stem cut in two by a pole are explained by one ellipse;
- **background readings are free space**: nothing, the stem included, was in their cones
  nearer than the threshold, so every fit keeps its ellipses out of them
  (:func:`free_space_positions`, :func:`yolobanana.stem.beam.free_space_residual`);
- **a stem is not smaller than a pseudo-stem**: a fit shorter than :data:`SMALLEST_STEM_MM` (a pole
  or weed blade that explained as many readings as the stem) gives way to a stem-sized ellipse that
  explains the window about as well (:func:`_stem_sized`);
- **the stem's readings are the ones the fitted ellipse sees and explains** within ``3 σ``
  (``σ`` the robust spread of its residuals grown from ``f_scale_mm`` by sigma clipping,
  :func:`residual_sigma`, so other objects' readings stay out of it); every other reading
  below the threshold is noise. Labels of background readings are K-means'.

A stem hidden by a blade right in front of it (under the nearest-point model a 3 mm blade 30 mm
in front of the stem hides it over ~190 mm of travel) cannot be recovered by this or any rule:
its readings are the blade's.
"""

from __future__ import annotations

import numpy as np

from .beam import (
    _starts,
    beam_inliers,
    envelope_residual,
    fit_ellipse_beam,
    fit_objects_beam,
    free_space_residual,
    mad_sigma,
    predict_range,
    unexplained_cost,
    window_cost,
)
from .cluster import BACKGROUND, NOISE, STEM, Clustering
from .ellipse import Ellipse, EllipseFitError

#: A fit with a shorter long axis than this is smaller than any pseudo-stem the cart measures (the seed's
#: Table 1: 69–168 mm; support poles are 30–60 mm rods): :func:`refine_stem` then looks for a stem-sized one.
SMALLEST_STEM_MM = 65.0
#: ... and takes it when it explains the window within this many unexplained readings' cost of the small fit.
STEM_SIZE_TIE_READINGS = 3.0


def smooth_runs(points, candidates, jump_mm: float) -> list[np.ndarray]:
    """Runs of scan-consecutive ``candidates`` (indices into ``(N, 2)`` points) without a step over ``jump_mm``."""
    p = np.asarray(points, dtype=np.float64)
    idx = np.flatnonzero(candidates)
    if idx.size == 0:
        return []
    step = np.linalg.norm(np.diff(p[idx], axis=0), axis=1)
    cut = (np.diff(idx) > 3) | (step > jump_mm)
    return np.split(idx, np.flatnonzero(cut) + 1)


def refine_stem(
    points,
    clustering: Clustering,
    half_fov: float,
    jump_mm: float = 40.0,
    f_scale_mm: float = 3.0,
    free_space: bool = True,
) -> tuple[Ellipse, Clustering]:
    """Fit the stem to the whole window one-sidedly and relabel by the fit (see module doc).

    ``points``: the window's ``(N, 2)`` readings ``(x, range)`` in mm, scan order. Returns the
    ellipse and a :class:`Clustering` with the new labels (K-means' raw labels, features and
    centroids unchanged). With ``free_space`` (default) every fit also keeps the ellipses out of the
    cone wherever the sensor read background (:func:`free_space_positions`). Raises
    :class:`~yolobanana.stem.ellipse.EllipseFitError` as the fit does.
    """
    p = np.asarray(points, dtype=np.float64)
    labels = clustering.labels
    usable = np.flatnonzero(labels != BACKGROUND)
    pos = np.full(len(p), -1)
    pos[usable] = np.arange(usable.size)
    stem = np.flatnonzero(labels == STEM)
    others = [r for r in smooth_runs(p, (labels != BACKGROUND) & (labels != STEM), jump_mm) if r.size >= 5]
    runs = ([pos[stem]] if stem.size else []) + [pos[r] for r in sorted(others, key=len, reverse=True)]
    q = p[usable]
    free = free_space_positions(p, labels) if free_space else None
    ell = fit_ellipse_beam(q, half_fov, f_scale_mm=f_scale_mm, runs=runs or None, free_x=free)
    inl = _inliers(ell, q, half_fov, f_scale_mm)
    behind = _object_behind(ell, inl, q, half_fov, jump_mm, f_scale_mm, free)
    if behind is not None:
        ell, inl = behind
    two = _two_objects(ell, q, half_fov, jump_mm, f_scale_mm, free)
    if two is not None:
        ell, inl = two
    sized = _stem_sized(ell, inl, q, half_fov, jump_mm, f_scale_mm, free)
    if sized is not None:
        ell, inl = sized
    new = labels.copy()
    new[usable] = np.where(inl, STEM, NOISE)
    return ell, Clustering(new, clustering.features, clustering.kmeans_labels, clustering.centroids)


def free_space_positions(points, labels) -> np.ndarray:
    """Sensor x ``(M,)`` (mm) of background readings that have a background neighbour in scan order.

    ``points``: ``(N, 2)`` window readings, scan order; ``labels``: ``(N,)`` cluster labels
    (background = at or beyond the threshold). Such a reading says the cone held nothing nearer
    (clutter only shortens readings), so the stem is not in it. An **isolated** background reading
    is left out: it may be an invalid reading ("no target", range status not 0) inside the stem's
    run, and the free-space term is not robust to that.
    """
    p = np.asarray(points, dtype=np.float64)
    bg = np.asarray(labels) == BACKGROUND
    paired = bg & (np.r_[False, bg[:-1]] | np.r_[bg[1:], False])
    return p[paired, 0]


def _inliers(ell: Ellipse, q: np.ndarray, half_fov: float, f_scale_mm: float, among=None) -> np.ndarray:
    """Readings the ellipse sees and explains within 3 robust σ of its residuals (:func:`residual_sigma`)."""
    res = q[:, 1] - predict_range(ell, q[:, 0], half_fov)
    ok = np.isfinite(res) if among is None else np.isfinite(res) & among
    sigma = residual_sigma(res[ok], f_scale_mm)
    out = beam_inliers(ell, q, half_fov, 3.0 * sigma)
    return out if among is None else out & among


def residual_sigma(res, floor_mm: float, clip: float = 3.0) -> float:
    """Robust σ (mm) of the residuals ``(N,)`` of the readings one ellipse explains, at least ``floor_mm``.

    Sigma clipping grown from the floor: ``σ ← max(1.4826 · median |r|, floor)`` over the residuals
    within ``clip · σ``, until it settles. Readings of other objects (weeds in front of the stem, the
    stem behind a leaf that was fitted) lie far outside and never enter, even where they are most of
    the window; a median of all residuals would then be near their distance and take them in. A
    spread wider than the floor (an irregular outline) still grows σ to its own size: for normal
    residuals the fixed point is within a few per cent of their σ.
    """
    r = np.abs(np.asarray(res, dtype=np.float64))
    sigma = floor_mm
    for _ in range(50):
        new = mad_sigma(r[r <= clip * sigma], floor_mm)
        if abs(new - sigma) < 1e-3 * floor_mm:
            return new
        sigma = new
    return sigma


def _object_behind(ell, inl, q, half_fov, jump_mm, f_scale_mm, free=None):
    """A larger ellipse behind the fitted one that explains the rest: the stem behind a pole or blade.

    The first fit explains the readings of *one* object; when that object stands in front of the
    stem (a pole, a weed blade) the stem shows on both sides of it. Refit to the readings the
    first ellipse does not explain, with its own readings as one-sided constraints only, and
    prefer the new ellipse when it is larger, explains at least half as many readings, and the
    first object's readings lie in front of it where it is seen (at least half of them).
    Returns ``(ellipse, inliers)`` or None.
    """
    rest = ~inl
    e2 = _refit_unexplained(q, inl, half_fov, jump_mm, f_scale_mm, free, min_readings=max(10, inl.sum() // 2))
    if e2 is None:
        return None
    inl2 = _inliers(e2, q, half_fov, f_scale_mm, among=rest)
    if e2.long_axis <= ell.long_axis or inl2.sum() < inl.sum() // 2:
        return None
    pred = predict_range(e2, q[inl, 0], half_fov)
    in_front = np.isfinite(pred) & (q[inl, 1] < pred - 3.0 * f_scale_mm)
    if in_front.sum() < inl.sum() / 2:
        return None
    return e2, inl2


def _refit_unexplained(q, inl, half_fov, jump_mm, f_scale_mm, free=None, min_readings: int = 1):
    """The ellipse fitted to the readings that ``inl`` does not mark, the marked ones as one-sided constraints only.

    Started from the unmarked readings' smooth runs of at least 5; None when they hold fewer than
    ``min_readings`` readings or the fit fails.
    """
    runs = [r for r in smooth_runs(q, ~inl, jump_mm) if r.size >= 5]
    if not runs or sum(r.size for r in runs) < min_readings:
        return None
    try:
        return fit_ellipse_beam(
            q, half_fov, f_scale_mm=f_scale_mm, runs=sorted(runs, key=len, reverse=True), only_behind=inl,
            free_x=free,
        )
    except EllipseFitError:
        return None


def _stem_sized(ell, inl, q, half_fov, jump_mm, f_scale_mm, free=None):
    """A stem-sized ellipse instead of a fit smaller than any pseudo-stem, when the readings cannot tell them apart.

    A pole in front of or beside the stem, seen as a run of its own, often explains as many readings as
    the stem's run does (``bench/stem.py``'s ambiguity check: for most of the benchmark's large errors the
    true stem's cost is no lower than the wrong fit's). When the fit's long axis is under
    :data:`SMALLEST_STEM_MM`, refit to the readings it does not explain, its own as one-sided constraints
    (as :func:`_object_behind`), and prefer the new ellipse when it is at least that long and its
    :func:`~yolobanana.stem.beam.window_cost` exceeds the small fit's by at most
    :data:`STEM_SIZE_TIE_READINGS` unexplained readings: a prior on the stem's size breaks the tie.
    Returns ``(ellipse, inliers)`` or None.
    """
    if ell.long_axis >= SMALLEST_STEM_MM:
        return None
    e2 = _refit_unexplained(q, inl, half_fov, jump_mm, f_scale_mm, free)
    if e2 is None:
        return None
    margin = STEM_SIZE_TIE_READINGS * unexplained_cost(f_scale_mm)
    if e2.long_axis < SMALLEST_STEM_MM or (
        window_cost(e2, q, half_fov, f_scale_mm, free) > window_cost(ell, q, half_fov, f_scale_mm, free) + margin
    ):
        return None
    return e2, _inliers(e2, q, half_fov, f_scale_mm)


def noise_sigma(r) -> float:
    """Robust range-noise σ (mm) of scan-consecutive readings ``(N,)``: second differences, MAD.

    ``r_{i−1} − 2 r_i + r_{i+1}`` of independent noise has variance ``6 σ²``; the smooth profile
    adds little at 2.5 mm spacing. Floored at 0.5 mm (the 1 mm quantisation).
    """
    r = np.asarray(r, dtype=np.float64)
    if r.size < 3:
        return 0.5
    d2 = r[2:] - 2.0 * r[1:-1] + r[:-2]
    return max(1.4826 * float(np.median(np.abs(d2))) / np.sqrt(6.0), 0.5)


def crease_scores(points, sigma: float, half_window: int = 8) -> np.ndarray:
    """``(N,)`` z-scores of the slope change at each reading of one smooth run ``(N, 2) = (x, r)``.

    ``z = (s_right − s_left) / se``: ``s_left``/``s_right`` are least-squares slopes ``dr/dx`` over
    the ``half_window + 1`` readings ending/starting at the reading, ``se`` their standard error
    for noise ``sigma``. Under the nearest-in-cone sensor model the reading of **one convex
    object** is a convex function of the sensor position (the distance ``|q − s|`` is jointly
    convex in ``(s, q)``, the cone constraint ``q − s ∈ cone`` is convex, and a partial minimum of
    a jointly convex function over a convex set is convex), so its slope never drops: a strongly
    negative ``z`` is a **concave crease**, where the readings pass from one object to another
    (the lower envelope of two convex profiles). NaN where a side has fewer than 4 readings.
    """
    p = np.asarray(points, dtype=np.float64)
    n, k = len(p), half_window
    out = np.full(n, np.nan)
    if n < 2 * 3 + 1:
        return out
    x, r = p[:, 0], p[:, 1]
    offs = np.arange(k + 1)

    def slope(idx):
        valid = (idx >= 0) & (idx < n)
        idx = np.clip(idx, 0, n - 1)
        w = valid.astype(np.float64)
        cnt = w.sum(axis=1)
        xm = (w * x[idx]).sum(axis=1) / cnt
        rm = (w * r[idx]).sum(axis=1) / cnt
        sxx = (w * (x[idx] - xm[:, None]) ** 2).sum(axis=1)
        sxr = (w * (x[idx] - xm[:, None]) * (r[idx] - rm[:, None])).sum(axis=1)
        ok = (cnt >= 4) & (sxx > 0)
        return np.where(ok, sxr / np.where(ok, sxx, 1.0), np.nan), np.where(ok, sxx, np.nan)

    i = np.arange(n)[:, None]
    sl, vl = slope(i - offs[::-1][None])
    sr, vr = slope(i + offs[None])
    return (sr - sl) / (sigma * np.sqrt(1.0 / vl + 1.0 / vr))


def concave_creases(points, sigma: float, z_min: float = 3.0, half_window: int = 8, most: int = 3) -> np.ndarray:
    """Indices of concave creases in one smooth run: local minima of :func:`crease_scores` below ``−z_min``.

    At most ``most`` of them, the strongest first; minima closer than ``half_window`` readings to a
    stronger one are dropped.
    """
    z = crease_scores(points, sigma, half_window)
    zz = np.where(np.isfinite(z), z, np.inf)
    order = np.argsort(zz)
    picked: list[int] = []
    for j in order:
        if zz[j] >= -z_min or len(picked) == most:
            break
        if all(abs(int(j) - q) > half_window for q in picked):
            picked.append(int(j))
    return np.array(sorted(picked), dtype=np.int64)


def _disjoint(e1: Ellipse, e2: Ellipse, max_inside: float = 0.2) -> bool:
    """Two fitted objects are distinct when little of either outline lies inside the other."""
    for a, b in ((e1, e2), (e2, e1)):
        uv = b.to_local(a.points(90))
        if np.mean((uv[:, 0] / b.a) ** 2 + (uv[:, 1] / b.b) ** 2 < 1.0) > max_inside:
            return False
    return True


def _two_objects(ell, q, half_fov, jump_mm, f_scale_mm, free=None):
    """Split the window at concave creases into two convex objects when that explains it better.

    Pieces: the smooth runs of the window cut at their concave creases (:func:`concave_creases`,
    noise from :func:`noise_sigma`). For each piece ``P``, two ellipses are fitted jointly to all
    readings (:func:`yolobanana.stem.beam.fit_objects_beam`, lower envelope), one started on
    ``P``, the other on the rest (and from the current fit); besides two ellipses, either object
    may be a round pole (a circle of radius ≤ :data:`~yolobanana.stem.beam.MAX_POLE_RADIUS_MM`,
    three parameters: a pole seen from one side is ill-posed as a free ellipse). The pair replaces
    the one-ellipse fit when its cost plus a BIC penalty for the extra parameters,
    ``½ · k ln N · σ²`` (k = 5, or 3 for a pole), is lower and the two objects are disjoint (two
    objects, not two pieces of one); the stem is the
    larger of the two (by area; a support pole is a thinner rod: 30–60 mm against the seed's
    69–168 mm stems), polished alone with the other object's readings as one-sided constraints.
    Returns ``(ellipse, inliers)`` or None.
    """
    sigma = noise_sigma(q[:, 1])
    runs = [r for r in smooth_runs(q, np.ones(len(q), bool), jump_mm) if r.size >= 5]
    pieces = []
    for run in runs:
        cuts = concave_creases(q[run], sigma)
        pieces += [s for s in np.split(run, cuts) if s.size >= 5]
    if len(pieces) < 2 or not any(concave_creases(q[r], sigma).size for r in runs):
        return None
    scale = f_scale_mm
    free = np.zeros(0) if free is None else free
    cost1 = 0.5 * float(np.sum(envelope_residual([ell], q, half_fov, scale) ** 2))
    cost1 += 0.5 * float(np.sum(free_space_residual(ell, free, half_fov, scale) ** 2))
    n = len(q)
    pairs = []  # (cost + BIC penalty of the second object's parameters, objects)
    for piece in pieces:
        rest = np.setdiff1d(np.arange(n), piece)
        if rest.size < 5:
            continue
        # Each object first on its own readings (so that neither escapes from the data), then jointly;
        # two ellipses, or an ellipse and a round pole on either side.
        sa, sr = _start_ellipse(q[piece], half_fov), _start_ellipse(q[rest], half_fov)
        for sb, circles in ((sr, None), (ell, None), (ell, [True, False]), (sr, [False, True])):
            objs, cost = fit_objects_beam(q, half_fov, [sa, sb], f_scale_mm=scale, free_x=free, circles=circles)
            extra = 5.0 if circles is None else 3.0
            pairs.append((cost + 0.5 * extra * np.log(n) * sigma**2, objs))
    if not pairs:
        return None
    cost2, (e1, e2) = min(pairs, key=lambda t: t[0])
    if cost2 >= cost1 or not _disjoint(e1, e2):
        return None
    p1, p2 = predict_range(e1, q[:, 0], half_fov), predict_range(e2, q[:, 0], half_fov)
    near1 = np.nan_to_num(p1, nan=np.inf) <= np.nan_to_num(p2, nan=np.inf)
    cands = []
    for e, own in ((e1, near1), (e2, ~near1)):
        inl = _inliers(e, q, half_fov, f_scale_mm, among=own)
        if inl.sum() < 5:  # an object that explains nothing is not one of two objects
            return None
        if e.long_axis >= 40.0:
            cands.append((e.a * e.b, e, inl))
    if not cands:
        return None
    _, e, inl = max(cands, key=lambda c: c[0])
    # Polish the stem alone (multi-start, trimmed), the other object's readings as one-sided constraints.
    other = _inliers(e2 if e is e1 else e1, q, half_fov, f_scale_mm) & ~inl
    try:
        polished = fit_ellipse_beam(
            q, half_fov, f_scale_mm=f_scale_mm, runs=[np.flatnonzero(inl)], only_behind=other, free_x=free
        )
    except EllipseFitError:
        return e, inl
    return polished, _inliers(polished, q, half_fov, f_scale_mm, among=~other)


def _start_ellipse(p: np.ndarray, half_fov: float) -> Ellipse:
    """The first start of :func:`yolobanana.stem.beam.fit_ellipse_beam` for readings ``p`` as an ellipse."""
    cx, cy, a, ratio, ang = _starts(p, half_fov, 0.5, oriented=False)[0]
    return Ellipse(cx, cy, a, a * ratio, ang)

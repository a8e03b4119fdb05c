import math

import numpy as np
import pytest

from yolobanana.stem import outline
from yolobanana.stem.beam import (
    envelope_residual,
    fit_ellipse_beam,
    fit_objects_beam,
    one_sided_residual,
    predict_range,
)
from yolobanana.stem.cluster import BACKGROUND, NOISE, STEM, cluster_points
from yolobanana.stem.ellipse import Ellipse
from yolobanana.stem.outline import concave_creases, crease_scores, noise_sigma, refine_stem, smooth_runs
from yolobanana.stem.simulate import SimSettings, simulate
from yolobanana.stem.trigger import segment

HALF = math.radians(27.0) / 2


def _scene(objects, x, seed=0, noise=1.0):
    """Readings of the nearest-in-cone sensor over several objects (lower envelope), 1000 = background."""
    r = np.fmin.reduce([predict_range(o, x, HALF) for o in objects])
    r = r + np.random.default_rng(seed).normal(0.0, noise, len(x))
    return np.stack([x, np.where(np.isfinite(r), np.round(r), 1000.0)], 1)


def test_one_sided_residual_symmetric_in_the_noise_bounded_in_front():
    res = np.array([-100.0, -20.0, -6.0, -3.0, 0.0, 3.0, 6.0, 20.0, 100.0])
    f = one_sided_residual(res, 3.0)
    assert np.allclose(f[2:7], -f[2:7][::-1])  # symmetric inside the knee (2 × scale)
    assert np.all(np.diff(f) > 0)  # monotone
    # In front of the stem (clutter): bounded; behind it: keeps growing.
    cap = 2 * 9 * (math.sqrt(5) - 1) + 3 * 12 / math.sqrt(5)
    assert f[0] ** 2 < cap and f[0] ** 2 > 0.99 * f[1] ** 2
    assert f[-1] ** 2 > 5 * cap
    assert one_sided_residual(np.array([0.01]), 3.0)[0] == pytest.approx(0.01, rel=1e-3)


@pytest.mark.parametrize(
    "clutter",
    [
        Ellipse(1000.0 + 30.0, 270.0, 2.5, 2.5, 0.0),  # weed blade 30 mm in front of the near side
        # Formerly a known failure: every start was built on one piece of the cut stem and the fit
        # stopped in a smaller ellipse of higher cost; the starts now include all runs together.
        Ellipse(1000.0 - 60.0, 250.0, 3.0, 3.0, 0.0),
        # Known limit (docs/stem/README.md) at this 3 mm tolerance: a pole in front-left, which hides
        # one flank (the concave-crease split finds the stem within the looser tolerance below).
        pytest.param(Ellipse(1000.0 - 140.0, 330.0, 22.0, 22.0, 0.0), marks=pytest.mark.xfail(strict=True)),
        # Formerly a known failure; the free-space term (the background readings beyond the stem's
        # far flank keep the ellipse out of their cones) fixed it.
        Ellipse(1000.0 + 150.0, 360.0, 25.0, 25.0, 0.0),
    ],
    ids=["blade-front", "blade-flank", "pole-front-left", "pole-beside"],
)
def test_clutter_next_to_the_stem_is_dropped_and_the_stem_kept(clutter):
    stem = Ellipse(1000.0, 360.0, 60.0, 45.0, 0.4)
    x = np.arange(600.0, 1400.0, 2.5)
    pts = _scene([stem, clutter], x)
    clus = cluster_points(pts, threshold_mm=600.0)
    ell, refined = refine_stem(pts, clus, HALF)
    assert ell.a == pytest.approx(stem.a, abs=3.0) and ell.b == pytest.approx(stem.b, abs=3.0)
    assert ell.cx == pytest.approx(stem.cx, abs=3.0) and ell.cy == pytest.approx(stem.cy, abs=3.0)
    # Readings where the clutter is nearer than the stem by more than the noise are noise now,
    # readings where only the stem is seen are stem.
    r_stem = predict_range(stem, x, HALF)
    r_clut = predict_range(clutter, x, HALF)
    clutter_wins = np.isfinite(r_clut) & ~(r_clut > r_stem - 8.0)
    only_stem = np.isfinite(r_stem) & ~np.isfinite(r_clut)
    assert np.mean(refined.labels[clutter_wins] == NOISE) > 0.9
    assert np.mean(refined.labels[only_stem] == STEM) > 0.9
    assert np.all(refined.labels[pts[:, 1] >= 600.0] == BACKGROUND)
    # The plain symmetric fit of the readings does worse: clutter pulls it.
    sym = fit_ellipse_beam(pts[clus.labels == STEM], HALF, one_sided=False)
    assert abs(sym.perimeter - stem.perimeter) > abs(ell.perimeter - stem.perimeter)


def test_stem_behind_a_pole_is_found_from_both_sides():
    # A pole right in front hides the stem's middle: K-means' largest chain is the pole.
    stem = Ellipse(1000.0, 470.0, 80.0, 72.0, 0.3)
    pole = Ellipse(1010.0, 250.0, 20.0, 20.0, 0.0)
    x = np.arange(500.0, 1500.0, 2.5)
    pts = _scene([stem, pole], x, seed=3)
    clus = cluster_points(pts, threshold_mm=600.0)
    ell, refined = refine_stem(pts, clus, HALF)
    assert ell.long_axis == pytest.approx(stem.long_axis, abs=8.0)
    assert ell.cy == pytest.approx(stem.cy, abs=8.0)
    pole_seen = np.isfinite(predict_range(pole, x, HALF))
    assert np.all(refined.labels[pole_seen] == NOISE)


@pytest.mark.parametrize("side", [-1.0, 1.0], ids=["weeds-in-front", "stem-behind-the-fit"])
def test_readings_of_another_object_stay_out_of_the_fit_when_they_are_most_of_the_window(side):
    # Another object at 60 % of the fitted ellipse's readings (a benchmark plant had 73 of 117):
    # weeds in front of the stem, or the stem behind the leaf that was fitted. A σ from the median
    # of all residuals came out near their distance and took them all in as the stem's readings,
    # so the fit was judged free of clutter.
    stem = Ellipse(1000.0, 330.0, 45.0, 38.0, 0.3)
    x = np.arange(700.0, 1300.0, 2.5)
    r = predict_range(stem, x, HALF)
    seen = np.flatnonzero(np.isfinite(r))
    rng = np.random.default_rng(0)
    q = np.stack([x[seen], np.round(r[seen] + rng.normal(0.0, 1.0, seen.size))], 1)
    other = np.arange(seen.size) < int(0.6 * seen.size)
    q[other, 1] += side * rng.uniform(50.0, 150.0, other.sum())
    inl = outline._inliers(stem, q, HALF, 3.0)
    assert not inl[other].any()
    assert inl[~other].all()


def test_residual_sigma_recovers_the_spread_above_its_floor_and_ignores_far_readings():
    rng = np.random.default_rng(1)
    for sigma in (6.0, 10.0, 20.0):
        res = rng.normal(0.0, sigma, 4000)
        far = np.r_[res, rng.choice([-1.0, 1.0], 6000) * rng.uniform(80.0, 200.0, 6000)]
        assert outline.residual_sigma(res, 3.0) == pytest.approx(sigma, rel=0.06)
        assert outline.residual_sigma(far, 3.0) == pytest.approx(outline.residual_sigma(res, 3.0), rel=0.02)
    assert outline.residual_sigma(rng.normal(0.0, 1.0, 100), 3.0) == 3.0  # the floor
    assert outline.residual_sigma(np.zeros(0), 3.0) == 3.0


def test_smooth_runs_cut_at_jumps_and_gaps():
    p = np.array([[0, 100], [2, 101], [4, 102], [6, 180], [8, 181], [10, 181], [12, 182]], dtype=float)
    runs = smooth_runs(p, np.array([1, 1, 1, 1, 1, 0, 1], bool), jump_mm=40.0)
    assert [r.tolist() for r in runs] == [[0, 1, 2], [3, 4, 6]]  # cut at the 78 mm step only
    runs = smooth_runs(np.vstack([p, [[14, 182]] * 4]), np.array([1] * 5 + [0] * 5 + [1]), 40.0)
    assert [r.tolist() for r in runs] == [[0, 1, 2], [3, 4], [10]]  # and where 4+ readings are missing
    assert smooth_runs(p, np.zeros(6, bool), 40.0) == []


def test_noise_sigma_recovers_gaussian_noise():
    x = np.arange(0.0, 500.0, 2.5)
    r = 300.0 + 0.001 * (x - 250.0) ** 2  # a smooth convex profile
    for sigma in (1.0, 2.5, 5.0):
        noisy = r + np.random.default_rng(1).normal(0.0, sigma, x.size)
        assert noise_sigma(noisy) == pytest.approx(sigma, rel=0.15)
    assert noise_sigma(np.round(r)) == 0.5  # quantised, noiseless: the floor


def test_one_convex_object_has_no_concave_crease_and_two_do():
    stem = Ellipse(1000.0, 360.0, 60.0, 45.0, 0.4)
    pole = Ellipse(1150.0, 360.0, 25.0, 25.0, 0.0)
    x = np.arange(850.0, 1300.0, 2.5)
    one = np.stack([x, predict_range(stem, x, HALF)], 1)
    one = one[np.isfinite(one[:, 1])]
    z = crease_scores(one, sigma=1.0)
    assert np.nanmin(z) > -1.0  # convex profile (noise-free): slopes never drop
    both = np.stack([x, np.fmin(predict_range(stem, x, HALF), predict_range(pole, x, HALF))], 1)
    both = both[np.isfinite(both[:, 1])]
    cut = concave_creases(both, sigma=1.0)
    switch = x[np.flatnonzero(np.diff(predict_range(pole, x, HALF) < predict_range(stem, x, HALF)))]
    assert cut.size == 1 and abs(both[cut[0], 0] - switch[0]) <= 5.0


def test_two_object_fit_round_trip_and_envelope_cost():
    stem = Ellipse(1000.0, 360.0, 60.0, 45.0, 0.4)
    pole = Ellipse(860.0, 330.0, 22.0, 22.0, 0.0)
    pts = _scene([stem, pole], np.arange(700.0, 1300.0, 2.5), seed=2, noise=0.5)
    pts = pts[pts[:, 1] < 600.0]
    truth_cost = 0.5 * np.sum(envelope_residual([stem, pole], pts, HALF, 3.0) ** 2)
    assert truth_cost < 0.5 * len(pts)  # the lower envelope of the two explains the readings
    assert 0.5 * np.sum(envelope_residual([stem], pts, HALF, 3.0) ** 2) > 10 * truth_cost  # one does not
    start = [Ellipse(1010.0, 350.0, 50.0, 45.0, 0.0), Ellipse(850.0, 320.0, 30.0, 28.0, 0.0)]
    (e1, e2), cost = fit_objects_beam(pts, HALF, start)
    assert cost <= 1.01 * truth_cost  # the solver reaches the truth's cost (the data allow no better)
    assert e1.a == pytest.approx(stem.a, abs=3.0) and e1.b == pytest.approx(stem.b, abs=3.0)
    assert math.hypot(e1.cx - stem.cx, e1.cy - stem.cy) < 3.0
    # The pole is seen from one side only (the stem hides its right flank): as a free ellipse it is
    # ill-posed (on numpy 2.4 / scipy 1.17 it came out 58 x 34 mm, 21 mm off along x), as a circle
    # (round, at most MAX_POLE_RADIUS_MM) its three parameters are pinned.
    (c1, c2), ccost = fit_objects_beam(pts, HALF, start, circles=[False, True])
    assert ccost <= 1.01 * truth_cost and c2.a == c2.b
    assert math.hypot(c1.cx - stem.cx, c1.cy - stem.cy) < 3.0
    assert math.hypot(c2.cx - pole.cx, c2.cy - pole.cy) < 3.0 and c2.a == pytest.approx(pole.a, abs=2.0)
    with pytest.raises(ValueError, match="circles has 1 flags for 2 starts"):
        fit_objects_beam(pts, HALF, start, circles=[True])


_POLE_LEFT = Ellipse(1000.0 - 140.0, 330.0, 22.0, 22.0, 0.0)
_POLE_BESIDE = Ellipse(1000.0 + 150.0, 360.0, 25.0, 25.0, 0.0)


@pytest.mark.parametrize(
    ("clutter", "seed"),
    [
        # Known limit: with this noise draw the joint fit pairs the pole's readings with a large
        # ellipse along the beam; the larger-object rule picks it and its polish lands on the pole.
        pytest.param(_POLE_LEFT, 0, marks=pytest.mark.xfail(strict=True)),
        (_POLE_LEFT, 1),
        (_POLE_BESIDE, 0),
        (_POLE_BESIDE, 1),
    ],
    ids=["pole-front-left-0", "pole-front-left-1", "pole-beside-0", "pole-beside-1"],
)
def test_pole_beside_the_stem_is_split_off_at_the_concave_crease(clutter, seed):
    # Formerly a known failure: one large ellipse lying along the beam (a at its 150 mm bound)
    # explained the joined profile. The pole hides one flank of the stem, so the axes are
    # looser than for a stem seen whole.
    stem = Ellipse(1000.0, 360.0, 60.0, 45.0, 0.4)
    x = np.arange(600.0, 1400.0, 2.5)
    pts = _scene([stem, clutter], x, seed=seed)
    clus = cluster_points(pts, threshold_mm=600.0)
    ell, refined = refine_stem(pts, clus, HALF)
    assert ell.long_axis == pytest.approx(stem.long_axis, abs=14.0)
    assert ell.short_axis == pytest.approx(stem.short_axis, abs=18.0)
    assert ell.perimeter == pytest.approx(stem.perimeter, rel=0.12)
    assert math.hypot(ell.cx - stem.cx, ell.cy - stem.cy) < 12.0
    r_stem, r_clut = predict_range(stem, x, HALF), predict_range(clutter, x, HALF)
    clutter_wins = np.isfinite(r_clut) & ~(r_clut > r_stem - 8.0)
    assert np.mean(refined.labels[clutter_wins] == NOISE) > 0.9


def _benchmark_plant_window(index: int):
    """The window of the segment that plant ``index`` of the benchmark row (bench/stem.py, seed 2024) fired."""
    s = SimSettings(n_plants=200, seed=2024)
    sim = simulate(s)
    calib = s.calibration()
    pts = sim.log.points(calib)
    plant = sim.plants[index]
    for seg in segment(pts[:, 1], calib.threshold_mm):
        if abs(pts[seg.start: seg.stop, 0].mean() - plant.x_encoder_mm) < 300.0:
            lo = np.searchsorted(pts[:, 0], pts[seg.start, 0] - calib.margin_mm, side="left")
            hi = np.searchsorted(pts[:, 0], pts[seg.stop - 1, 0] + calib.margin_mm, side="right")
            return pts[min(lo, seg.start): max(hi, seg.stop)], plant, calib
    raise AssertionError(f"no segment near plant {index}")


def test_a_fit_smaller_than_any_stem_gives_way_to_a_stem_sized_one_that_explains_as_much(monkeypatch):
    # Plant 70 of the benchmark row (110 mm stem, weed blades in front). On a CPU without AVX-512 the
    # chain of refine_stem ends on a blade (13 mm, 180 mm off) that explains the window within a few
    # readings' cost of the stem; the size prior then takes a stem-sized ellipse. Whether the chain
    # reaches the blade depends on the CPU (the split's joint fits end in other minima with numpy's
    # AVX-512 kernels; docs/stem/README.md, "the same row on another CPU"), so the prior is tested
    # here from that blade: the step itself gives the same ellipse on both.
    window, plant, calib = _benchmark_plant_window(70)
    clus = cluster_points(window, calib.threshold_mm)
    q = window[clus.labels != BACKGROUND]
    free = outline.free_space_positions(window, clus.labels)
    blade = Ellipse(105030.3, 380.6, 6.4, 3.2, 0.21)
    inl = outline._inliers(blade, q, calib.half_fov, 3.0)
    assert abs(blade.cx - plant.x_encoder_mm) > 150.0 and inl.sum() >= 20
    out = outline._stem_sized(blade, inl, q, calib.half_fov, 40.0, 3.0, free)
    assert out is not None
    ell, stem = out
    assert ell.long_axis == pytest.approx(plant.long_axis_mm, abs=8.0)
    assert ell.perimeter == pytest.approx(plant.circumference_mm, rel=0.05)
    assert abs(ell.cx - plant.x_encoder_mm) < 30.0
    assert stem.sum() >= 20
    # Without the prior the blade stays.
    monkeypatch.setattr(outline, "SMALLEST_STEM_MM", 0.0)
    assert outline._stem_sized(blade, inl, q, calib.half_fov, 40.0, 3.0, free) is None

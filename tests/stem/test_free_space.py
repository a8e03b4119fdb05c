"""Free-space evidence: background readings keep the fitted stem out of their cones."""

import math

import numpy as np
import pytest

from yolobanana.stem.beam import (
    FREE_SPACE_WEIGHT,
    cone_penetration,
    fit_ellipse_beam,
    free_space_residual,
    predict_range,
)
from yolobanana.stem.cluster import BACKGROUND, NOISE, STEM
from yolobanana.stem.ellipse import Ellipse
from yolobanana.stem.outline import free_space_positions

HALF = math.radians(27.0) / 2


def _window(e: Ellipse, seed=None):
    """Cone readings ``(x, r)`` of ``e`` every 2.5 mm over ±300 mm, and the x where it is unseen.

    With ``seed``: the simulator's noise model (σ = 1 mm + 0.5 % of range), rounded to 1 mm.
    """
    x = np.arange(e.cx - 300.0, e.cx + 300.0, 2.5)
    r = predict_range(e, x, HALF)
    if seed is not None:
        r = np.round(r + np.random.default_rng(seed).normal(0.0, 1.0, x.size) * (1.0 + 0.005 * np.nan_to_num(r)))
    seen = np.isfinite(r)
    return np.stack([x[seen], r[seen]], 1), x[~seen]


def test_cone_penetration_is_the_support_function_and_its_sign_is_visibility():
    rng = np.random.default_rng(5)
    for _ in range(6):
        a = rng.uniform(30.0, 90.0)
        e = Ellipse(rng.uniform(-50, 50), rng.uniform(200, 500), a, a * rng.uniform(0.55, 1.0), rng.uniform(0, np.pi))
        x = np.linspace(-400.0, 400.0, 321)
        pen = cone_penetration(e, x, HALF)
        # Oracle: the support function from dense outline points, min over the two edge half-planes.
        pts = e.points(4000)
        normals = np.array([[math.cos(HALF), math.sin(HALF)], [-math.cos(HALF), math.sin(HALF)]])
        rel = pts[None, :, :] - np.stack([x, np.zeros_like(x)], 1)[:, None, :]
        brute = np.min(np.max(rel @ normals.T, axis=1), axis=1)
        assert np.allclose(pen, brute, atol=1e-3)
        # Positive exactly where the cone sensor sees the ellipse (away from the tangent case).
        seen = np.isfinite(predict_range(e, x, HALF))
        clear = np.abs(pen) > 0.05
        assert np.array_equal(pen[clear] > 0, seen[clear])
        assert seen.any() and (~seen).any()


def test_free_space_residual_zero_outside_and_growing_inside():
    e = Ellipse(0.0, 300.0, 50.0, 40.0, 0.3)
    _, free = _window(e)
    assert np.all(free_space_residual(e, free, HALF, 3.0) == 0.0)  # the truth is outside every free cone
    grown = Ellipse(0.0, 300.0, 60.0, 48.0, 0.3)
    res = free_space_residual(grown, free, HALF, 3.0)
    assert np.all(res <= 0.0) and np.sum(res < 0) >= 4
    # Not capped (soft-L1): deeper penetration always costs more.
    deeper = free_space_residual(Ellipse(0.0, 300.0, 90.0, 72.0, 0.3), free, HALF, 3.0)
    assert np.sum(deeper**2) > 2 * np.sum(res**2)
    assert free_space_residual(e, [], HALF, 3.0).shape == (0,)
    # The weight scales the cost: 1 mm into a free cone costs ~30 mm² by default (about one
    # unexplained reading), not the ~1 mm² of a range residual of 1 mm.
    unit = free_space_residual(grown, free, HALF, 3.0, weight=1.0)
    assert np.allclose(res, unit * math.sqrt(FREE_SPACE_WEIGHT))


def test_free_space_positions_drop_isolated_background():
    x = np.arange(10.0)
    labels = np.array([BACKGROUND, BACKGROUND, STEM, STEM, BACKGROUND, STEM, NOISE, BACKGROUND, BACKGROUND, BACKGROUND])
    pts = np.stack([x, np.where(labels == BACKGROUND, 1000.0, 300.0)], 1)
    # Reading 4 is a lone "no target" inside the stem's run (maybe an invalid reading): left out.
    assert free_space_positions(pts, labels).tolist() == [0.0, 1.0, 7.0, 8.0, 9.0]


@pytest.mark.parametrize("ratio", [0.58, 0.93])
def test_extreme_table1_shapes_round_trip_with_free_space(ratio):
    # The seed's Table 1 spans b/a 0.58-0.93: the free-space term must not bend the extremes.
    for deg in (0.0, 45.0, 90.0, 135.0):
        e = Ellipse(1000.0, 350.0, 55.0, 55.0 * ratio, math.radians(deg))
        pts, free = _window(e)
        fit = fit_ellipse_beam(pts, HALF, free_x=free)
        assert fit.a == pytest.approx(e.a, abs=0.05) and fit.b == pytest.approx(e.b, abs=0.05)
        assert fit.cx == pytest.approx(e.cx, abs=0.05) and fit.cy == pytest.approx(e.cy, abs=0.05)


@pytest.mark.parametrize("ratio", [0.58, 0.93])
def test_free_space_lowers_the_noisy_error_without_biasing_the_ratio(ratio):
    errs = {False: [], True: []}
    for deg in (0.0, 45.0, 90.0, 135.0):
        e = Ellipse(1000.0, 350.0, 55.0, 55.0 * ratio, math.radians(deg))
        for seed in range(3):
            pts, free = _window(e, seed)
            for use in (False, True):
                fit = fit_ellipse_beam(pts, HALF, free_x=free if use else None)
                errs[use].append((fit.perimeter - e.perimeter, fit.b / fit.a - ratio))
    without, with_free = np.array(errs[False]), np.array(errs[True])
    # Measured (12 fits per ratio): MAE of the circumference 8.7 -> 5.2 mm (0.58), 6.1 -> 3.7 mm (0.93).
    assert np.mean(np.abs(with_free[:, 0])) < np.mean(np.abs(without[:, 0]))
    assert np.mean(np.abs(with_free[:, 0])) < 6.0
    assert abs(np.mean(with_free[:, 1])) < 0.02  # no systematic pull of b/a towards the middle

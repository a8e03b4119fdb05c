"""The compiled cone-reading kernel against its numpy reference (``beam._predict_range_numpy``)."""

import math

import numpy as np
import pytest

from yolobanana.stem.beam import _predict_range_numpy, predict_range
from yolobanana.stem.ellipse import Ellipse

# the sensor's cone, a narrow ROI, a pencil beam, the fits' "nearest point anywhere" fallback, no cone
HALF_FOVS = (math.radians(13.5), math.radians(7.5), 0.0, math.pi / 2 - 1e-9, -0.1)


@pytest.mark.parametrize("half_fov", HALF_FOVS)
def test_kernel_agrees_with_numpy_on_random_ellipses(half_fov):
    """Stems at 0.1–0.6 m and in every orientation, sensors before, beside, beyond and (cy < a) inside
    them: the same readings to rounding, and NaN at the same sensors."""
    rng = np.random.default_rng(3)
    unseen = seen = 0
    for _ in range(300):
        a = rng.uniform(10.0, 150.0)
        e = Ellipse(rng.uniform(-500, 500), rng.uniform(-50, 600), a, a * rng.uniform(0.5, 1.0), rng.uniform(-4, 4))
        x = np.sort(rng.uniform(-800, 800, 120))
        got, want = predict_range(e, x, half_fov), _predict_range_numpy(e, x, half_fov)
        np.testing.assert_array_equal(np.isnan(got), np.isnan(want))
        np.testing.assert_allclose(got, want, rtol=1e-12, atol=1e-9)
        seen, unseen = seen + np.isfinite(got).sum(), unseen + np.isnan(got).sum()
    assert seen > 1000 and (unseen > 1000 or half_fov > 1.5)  # both cases exercised


def test_kernel_takes_any_array_like_and_keeps_the_input():
    e = Ellipse(0.0, 300.0, 60.0, 40.0, 0.4)
    x = np.linspace(-200.0, 200.0, 9)[::2]  # a strided view
    before = x.copy()
    got = predict_range(e, list(x), math.radians(13.5))
    np.testing.assert_allclose(got, _predict_range_numpy(e, x, math.radians(13.5)), rtol=1e-12)
    np.testing.assert_array_equal(x, before)
    assert predict_range(e, np.zeros(0), 0.2).shape == (0,)
    # a pencil beam through the centre of a round stem reads its near side
    c = Ellipse(5.0, 250.0, 50.0, 50.0, 0.0)
    assert predict_range(c, np.array([5.0]), 0.0)[0] == pytest.approx(200.0, abs=1e-9)

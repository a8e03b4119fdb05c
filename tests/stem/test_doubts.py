"""`doubts`: the reasons a stem fit is marked uncertain, from the window's readings alone."""

import math

import numpy as np

from yolobanana.stem.beam import predict_range
from yolobanana.stem.cluster import BACKGROUND, NOISE, STEM
from yolobanana.stem.ellipse import Ellipse
from yolobanana.stem.pipeline import CLUTTER_READINGS, CLUTTER_RUN, doubts, judge

HALF_FOV = math.radians(13.5)
STEM_ELLIPSE = Ellipse(500.0, 300.0, 50.0, 40.0, 0.3)


def _window():
    """Readings of one stem 300 mm away under the 27° cone, background elsewhere."""
    x = np.arange(0.0, 1000.0, 2.5)
    r = predict_range(STEM_ELLIPSE, x, HALF_FOV)
    labels = np.where(np.isfinite(r), STEM, BACKGROUND)
    return np.stack([x, np.where(np.isfinite(r), r, 1200.0)], 1), labels


def test_a_stem_alone_raises_no_doubt():
    points, labels = _window()
    assert doubts(points, labels, STEM_ELLIPSE, HALF_FOV) == []


def test_readings_of_another_object_next_to_the_stem_make_it_uncertain_far_ones_do_not():
    points, labels = _window()
    stem_x = points[labels == STEM, 0]
    footprint = 2 * np.median(points[labels == STEM, 1]) * math.tan(HALF_FOV)
    near = np.flatnonzero((points[:, 0] > stem_x.max()) & (points[:, 0] < stem_x.max() + footprint - 5))
    far = np.flatnonzero(points[:, 0] > stem_x.max() + footprint + 5)
    lone = near[::2]  # every other reading: no two in a row
    cases = (
        (lone[:CLUTTER_READINGS], f"{CLUTTER_READINGS} readings of another object within "),
        (lone[: CLUTTER_READINGS - 1], None),
        (near[:CLUTTER_RUN], f"{CLUTTER_RUN} successive readings of another object within "),
        (near[: CLUTTER_RUN - 1], None),  # a lone reading off the fit: the stem's own noise
        (near[: CLUTTER_READINGS + 3], f"{CLUTTER_READINGS + 3} readings of another object within "),
        (far[:20], None),
    )
    for idx, expect in cases:
        p, lab = points.copy(), labels.copy()
        p[idx, 1], lab[idx] = 250.0, NOISE  # a pole beside the stem
        why = doubts(p, lab, STEM_ELLIPSE, HALF_FOV)
        assert bool(why) == (expect is not None), (len(idx), why)
        if expect:
            assert len(why) == 1 and why[0].startswith(expect), why
            assert why[0].endswith("(pole, leaf or weeds): check the photo")


def test_an_axis_ratio_at_the_fit_bound_is_a_doubt():
    points, labels = _window()
    flat = Ellipse(500.0, 300.0, 60.0, 30.0, 0.3)
    why = doubts(points, labels, flat, HALF_FOV)
    assert len(why) == 1 and why[0].startswith("axis ratio 0.50, at or below the beam fit's bound 0.5")
    assert doubts(points, labels, Ellipse(500.0, 300.0, 60.0, 32.0, 0.3), HALF_FOV) == []


def test_judge_rejects_fits_too_small_or_at_the_size_bound_and_passes_the_doubts_on():
    points, labels = _window()
    assert judge(points, labels, STEM_ELLIPSE, HALF_FOV) == ("ok", "")
    status, why = judge(points, labels, Ellipse(500.0, 300.0, 15.0, 12.0, 0.3), HALF_FOV)
    assert status == "rejected" and why.startswith("not a stem: long axis 30 mm < 40 mm")
    at_bound = Ellipse(500.0, 300.0, 150.0, 80.0, 0.3)
    for a in (149.9, 150.0):
        status, why = judge(points, labels, Ellipse(500.0, 300.0, a, 80.0, 0.3), HALF_FOV)
        assert status == "rejected" and "at the beam fit's bound 300 mm" in why, (a, why)
    assert judge(points, labels, Ellipse(500.0, 300.0, 149.0, 80.0, 0.3), HALF_FOV)[0] != "rejected"
    assert judge(points, labels, at_bound, HALF_FOV, method="direct")[0] != "rejected"  # the seed's fit: no bound
    p, lab = points.copy(), labels.copy()
    near = np.flatnonzero(labels == STEM)[-1] + np.arange(1, CLUTTER_READINGS + 1)
    p[near, 1], lab[near] = 250.0, NOISE
    status, why = judge(p, lab, STEM_ELLIPSE, HALF_FOV)
    assert status == "uncertain" and why == "; ".join(doubts(p, lab, STEM_ELLIPSE, HALF_FOV))

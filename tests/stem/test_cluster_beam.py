import math

import numpy as np
import pytest

from yolobanana.stem.beam import (
    envelope_points,
    fit_ellipse_beam,
    predict_range,
    unexplained_cost,
    window_cost,
)
from yolobanana.stem.cluster import BACKGROUND, NOISE, STEM, cluster_points, neighbour_features
from yolobanana.stem.ellipse import Ellipse, nearest_points
from yolobanana.stem.pipeline import measure_scan
from yolobanana.stem.simulate import SimSettings, _circle, _nearest_in_cone, simulate


def test_neighbour_features_by_hand():
    f = neighbour_features([[0, 100], [3, 104], [6, 104]])
    assert f.tolist() == [[100, 5, 5], [104, 5, 3], [104, 3, 3]]


def test_crafted_window_stem_noise_background():
    stem = Ellipse(100.0, 300.0, 50.0, 40.0, 0.3)
    x = np.arange(0.0, 200.0, 2.5)
    r = predict_range(stem, x, math.radians(2.5))
    r = np.where(np.isfinite(r), r, 1000.0)
    truth = np.where(r < 1000, STEM, BACKGROUND)
    for i in (30, 31, 48):  # weed blades in front of the stem: jumps both ways
        r[i], truth[i] = 150.0, NOISE
    r[5], truth[5] = 420.0, NOISE  # a lone pole reading in the background
    res = cluster_points(np.stack([x, r], 1), threshold_mm=600.0)
    assert res.labels.tolist() == truth.tolist()
    assert res.counts() == {
        "stem": int(np.sum(truth == STEM)),
        "noise": 4,
        "background": int(np.sum(truth == 2)),
    }


def test_simulated_scans_with_weeds_and_poles_are_separated():
    # Every plant has a pole and weeds; with a narrow beam the clutter shows as separate readings.
    # No sideways drift: its offset (15 mm rms over the row) would move the readings off the truth.
    s = SimSettings(
        n_plants=6, seed=11, fov_deg=2.0, p_pole=1.0, p_weeds=1.0, p_leaf=0.0, irregularity=0.0, wander_mm=0.0
    )
    sim = simulate(s)
    results = measure_scan(sim.log, s.calibration(), method="direct")
    seen_noise, good = 0, 0
    for p in sim.plants:
        # The plant's segment: the one with most stem points centred near the plant.
        near = [
            r
            for r in results
            if len(r.stem_points) and abs(r.stem_points[:, 0].mean() - p.x_encoder_mm) < 100
        ]
        assert near, f"plant {p.index} has no segment"
        r = max(near, key=lambda r: r.n_points)
        stem_pts = r.stem_points
        true = Ellipse(p.x_encoder_mm, p.y_mm, p.a_mm, p.b_mm, math.radians(p.angle_deg))
        # Stem-labelled points lie on the true stem (noise ~3 mm, cart drift a few mm) unless a
        # pole stands right in front of it and hides it (then the pole is all the sensor sees).
        d = np.linalg.norm(stem_pts - true.points(t=nearest_points(true, stem_pts)), axis=1)
        if np.mean(d < 15.0) < 0.95:
            continue
        good += 1
        labels = r.clustering.labels
        seen_noise += int(np.sum(labels == NOISE))
        assert np.all(r.points[labels == BACKGROUND, 1] == 1000.0)
        # Nothing rejected as noise lies on the stem itself.
        noise = r.points[labels == NOISE]
        if len(noise):
            dn = np.linalg.norm(noise - true.points(t=nearest_points(true, noise)), axis=1)
            assert np.mean(dn < 5.0) < 0.2
    assert good >= 4  # of 6; the others had a pole or weed hiding the stem (seed 11)
    assert seen_noise > 20


@pytest.mark.parametrize("fov", [0.0, 5.0, 27.0])
def test_cone_model_matches_brute_force_simulator(fov):
    e = Ellipse(0.0, 300.0, 60.0, 40.0, 0.7)
    outline = e.points(4000)
    outline = outline[np.argsort(outline[:, 0])]
    x = np.linspace(-300, 300, 241)  # out to sensors that see none of it (NaN in both)
    s = np.stack([x, np.zeros_like(x)], 1)
    brute = _nearest_in_cone(s, outline, math.radians(fov) / 2)
    model = predict_range(e, x, math.radians(fov) / 2)
    seen = np.isfinite(brute) & np.isfinite(model)
    # The brute force accepts outline points 0.25 mm outside the cone: edges may differ by a reading.
    assert np.sum(np.isfinite(brute) != np.isfinite(model)) <= 2
    # Equal to the sampling of the outline, except at grazing incidence, where the brute force's
    # 0.25 mm lateral tolerance shows as up to a few mm of range.
    err = np.abs(brute[seen] - model[seen])
    assert np.median(err) < 0.3 and np.max(err) < 3.0
    assert seen.sum() > 20


def test_beam_fit_recovers_truth_and_envelope_points_lie_on_it():
    half = math.radians(27) / 2
    for angle in (0.0, 0.8, 1.6, 2.5):
        e = Ellipse(1000.0, 320.0, 55.0, 40.0, angle)
        x = np.arange(800.0, 1200.0, 2.5)
        r = predict_range(e, x, half)
        pts = np.stack([x, r], 1)[np.isfinite(r)]
        fit = fit_ellipse_beam(pts, half)
        assert fit.a == pytest.approx(55.0, abs=0.05) and fit.b == pytest.approx(40.0, abs=0.05)
        assert fit.cx == pytest.approx(1000.0, abs=0.05) and fit.cy == pytest.approx(320.0, abs=0.05)
        env = envelope_points(pts, half)
        d = np.linalg.norm(env - e.points(t=nearest_points(e, env)), axis=1)
        assert np.median(d) < 0.5
        # The raw points are not on the stem: the beam widens it.
        assert np.ptp(pts[:, 0]) > 2 * 55.0


def test_window_cost_is_what_the_beam_fit_minimises_and_counts_unexplained_readings():
    half = math.radians(27) / 2
    e = Ellipse(1000.0, 320.0, 55.0, 40.0, 0.7)
    x = np.arange(800.0, 1200.0, 2.5)
    r = predict_range(e, x, half)
    rng = np.random.default_rng(1)
    pts = np.stack([x, np.round(r + rng.normal(0.0, 1.0, len(r)))], 1)[np.isfinite(r)]
    fit = fit_ellipse_beam(pts, half)
    best = window_cost(fit, pts, half)
    # The fit is a minimum of this cost: every small move of any parameter costs more.
    for d in np.eye(5) * [1.0, 1.0, 1.0, 1.0, 0.02]:
        for sign in (1.0, -1.0):
            v = np.array([fit.cx, fit.cy, fit.a, fit.b, fit.angle]) + sign * d
            assert window_cost(Ellipse(*v), pts, half) > best
    # Readings far in front of the stem (a pole) each add the one-sided loss's cap, no more.
    pole = np.stack([np.full(7, 1000.0), np.full(7, 150.0)], 1)
    extra = window_cost(fit, np.vstack([pts, pole]), half) - best
    assert extra == pytest.approx(7 * unexplained_cost(), rel=1e-3)
    # Background where the ellipse lies in the cone is evidence against it.
    assert window_cost(fit, pts, half, free_x=[1000.0]) > best + 100.0
    assert window_cost(fit, pts, half, free_x=[2000.0]) == pytest.approx(best)


def test_simulator_truth_and_determinism():
    a = simulate(SimSettings(n_plants=2, seed=3))
    b = simulate(SimSettings(n_plants=2, seed=3))
    assert np.array_equal(a.log.range_mm, b.log.range_mm) and a.plants == b.plants
    assert not np.array_equal(a.log.range_mm, simulate(SimSettings(n_plants=2, seed=4)).log.range_mm)
    r = a.log.range_mm
    assert np.all(r == np.round(r)) and np.all(a.log.pulses == np.round(a.log.pulses))
    assert np.all(np.diff(a.log.pulses) >= 0)
    # With no irregularity the manual measurements are the ellipse's axes and perimeter.
    c = simulate(SimSettings(n_plants=1, seed=1, irregularity=0.0)).plants[0]
    assert c.long_axis_mm == pytest.approx(2 * c.a_mm, rel=1e-4)
    assert c.short_axis_mm == pytest.approx(2 * c.b_mm, rel=1e-4)
    assert c.circumference_mm == pytest.approx(Ellipse(0, 0, c.a_mm, c.b_mm, 0).perimeter, rel=1e-4)
    assert _circle(0, 0, 10, 0.25).shape[0] == 251


def test_simulator_truth_says_where_each_clutter_object_is(tmp_path):
    """The truth names each pole, weed blade and leaf with its position, so a fit can be checked against
    what stood next to the stem (a 56 mm support pole can look like a small stem)."""
    import json

    sim = simulate(SimSettings(n_plants=8, seed=2))
    for p in sim.plants:  # the same kinds as the plant's clutter column
        kinds = {"weeds" if o["kind"] == "weed" else o["kind"] for o in sim.clutter if o["plant"] == p.index}
        assert kinds == set(p.clutter.split("+")) - {"none"}
    for o in sim.clutter:
        p = sim.plants[o["plant"]]
        if o["kind"] == "pole":  # beside the stem, at most 250 mm off its outline
            gap = np.hypot(o["x_mm"] - p.x_mm, o["y_mm"] - p.y_mm) - (p.a_mm + p.b_mm) / 2 - o["radius_mm"]
            assert 15 <= o["radius_mm"] <= 30 and 0 <= gap <= 250
        assert o["x_encoder_mm"] == pytest.approx(o["x_mm"] * p.x_encoder_mm / p.x_mm)
    sim.save(tmp_path / "row.csv")
    saved = json.loads((tmp_path / "row.truth.json").read_text())["clutter"]
    assert [o["kind"] for o in saved] == [o["kind"] for o in sim.clutter] and len(saved) >= 4

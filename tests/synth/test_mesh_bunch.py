"""Mesh helpers and the physical bunch truth."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from yolobanana.data_synth.bunch import BunchParams, build_bunch
from yolobanana.data_synth.mesh import Mesh, mesh_volume, signed_volumes, tubes


def test_capped_tube_volume_is_the_prism_volume():
    # a straight tube of constant radius with flat fan caps is a prism over a regular polygon
    r, length, n = 20.0, 150.0, 10
    c = np.zeros((1, 6, 3))
    c[0, :, 2] = np.linspace(0, length, 6)
    v, t = tubes(c, np.full((1, 6), r), n_around=n, caps=True)
    polygon = 0.5 * n * r * r * np.sin(2 * np.pi / n)
    assert signed_volumes(v, t)[0] == pytest.approx(polygon * length, rel=1e-9)
    # watertight: every edge is shared by exactly two triangles with opposite directions
    edges = np.concatenate([t[:, [0, 1]], t[:, [1, 2]], t[:, [2, 0]]])
    fwd = {tuple(e) for e in edges}
    assert len(fwd) == len(edges) and all((b, a) in fwd for a, b in fwd)


def test_elliptic_tube_volume_scales_with_both_semi_axes():
    c = np.zeros((1, 8, 3))
    c[0, :, 0] = np.linspace(0, 100, 8)
    base = signed_volumes(*tubes(c, np.full((1, 8), 10.0), ref=[[0, 0, 1.0]], n_around=16))[0]
    ell = signed_volumes(*tubes(c, np.full((1, 8), 10.0), np.full((1, 8), 25.0), ref=[[0, 0, 1.0]], n_around=16))[0]
    assert ell / base == pytest.approx(2.5, rel=1e-9)


def _params(**kw) -> BunchParams:
    p = BunchParams(
        n_hands=8,
        fingers_per_hand=16,
        finger_length=200.0,
        finger_diameter=38.0,
        spacing=90.0,
        rachis_diameter=70.0,
        finger_density=0.97,
        rachis_density=0.95,
        male_bud=True,
        curvature=1.0,
    )
    return dataclasses.replace(p, **kw)


def _bunch(**kw):
    return build_bunch(np.random.default_rng(1), [0.0, 0.0, 2000.0], [0.0, 0.0, -1.0], _params(**kw))


def test_weight_is_finger_volumes_times_density_plus_rachis():
    b = _bunch()
    assert len(b.finger_volumes_mm3) == b.n_fingers
    # each finger volume is the volume of its own closed mesh
    fv = b.fingers.vertices.reshape(b.n_fingers, -1, 3)
    assert np.all(b.finger_volumes_mm3 > 0)
    per = len(b.fingers.triangles) // b.n_fingers
    one = Mesh(fv[0], b.fingers.triangles[:per], b.fingers.colors[: fv.shape[1]], b.fingers.pattern[: fv.shape[1]])
    assert mesh_volume(one) == pytest.approx(b.finger_volumes_mm3[0], rel=1e-9)
    expected = 1e-6 * (0.97 * b.finger_volumes_mm3.sum() + 0.95 * b.rachis_volume_mm3)
    assert b.weight_kg == pytest.approx(expected, rel=1e-12)
    # a Cavendish finger of ~200 x 38 mm holds roughly 100-250 cm3
    assert 100e3 < np.median(b.finger_volumes_mm3) < 250e3
    # rachis volume ~ pi r^2 L of the weighed span
    assert 0.5e6 < b.rachis_volume_mm3 < 4e6


def test_weight_grows_with_finger_count_and_size():
    base = _bunch().weight_kg
    assert _bunch(fingers_per_hand=20).weight_kg > base * 1.1
    assert _bunch(n_hands=11).weight_kg > base * 1.2
    assert _bunch(finger_length=240.0).weight_kg > base * 1.1
    # fatter fingers at the same hand count and spacing: height barely changes, the finger mass goes ~ d^2,
    # which a regression on h (the paper's W = -2.301 + 0.0233 h + ...) could not produce
    thin, fat = _bunch(finger_diameter=32.0), _bunch(finger_diameter=44.0)
    h_thin = np.ptp(thin.mesh.vertices[:, 2])
    h_fat = np.ptp(fat.mesh.vertices[:, 2])
    assert h_fat / h_thin == pytest.approx(1.0, abs=0.05)
    ratio = fat.finger_volumes_mm3.sum() / thin.finger_volumes_mm3.sum()
    assert ratio == pytest.approx((44.0 / 32.0) ** 2, rel=0.05)


def test_sampled_parameters_stay_in_the_documented_ranges():
    rng = np.random.default_rng(0)
    for _ in range(200):
        p = BunchParams.sample(rng)
        assert 6 <= p.n_hands <= 12 and 12 <= p.fingers_per_hand <= 22
        assert 150 <= p.finger_length <= 250 and 30 <= p.finger_diameter <= 45
        assert 50 <= p.rachis_diameter <= 90 and 0.95 <= p.finger_density <= 1.0


def test_size_traits_grow_together_so_the_envelope_predicts_the_weight():
    # Real bunches follow an allometry (big bunches, big fingers): the sampler's shared vigour must make
    # the true height and width explain most of the physical weight, and a bunch's fingers must thicken
    # with its height. With independent draws R² was 0.40 (the failure this guards against).
    rng = np.random.default_rng(3)
    params = [BunchParams.sample(rng) for _ in range(400)]
    height = np.array([p.n_hands * p.spacing for p in params])
    girth = np.array([p.finger_diameter for p in params])
    assert np.corrcoef(height, girth)[0, 1] > 0.5
    rows = []
    for p in params[:40]:
        b = build_bunch(rng, [0.0, 0.0, 2000.0], [0.0, 0.0, -1.0], p)
        v = b.mesh.vertices
        rows.append((np.ptp(v[:, 2]), np.ptp(v[:, 0]), b.weight_kg))
    h, w, kg = np.array(rows).T
    x = np.column_stack([np.ones_like(h), h, w * w * h])
    residual = kg - x @ np.linalg.lstsq(x, kg, rcond=None)[0]
    r2 = 1.0 - residual.var() / kg.var()
    assert r2 > 0.7

"""Cylinder fit, MLS and leaf-area estimators against known synthetic truth."""

from __future__ import annotations

import numpy as np
import pytest

from yolobanana.sucker.cylinder import CylinderFitError, fit_cylinder
from yolobanana.sucker.leaf import cell_areas, heron_areas, leaf_area, mesh_heron_area, sample_spacing
from yolobanana.sucker.mls import mls_smooth
from yolobanana.sucker.synthetic import sword_leaf, triangle_areas


def cylinder_points(rng, n, radius, axis, centre, noise, arc=2 * np.pi):
    a = np.asarray(axis, float) / np.linalg.norm(axis)
    e1 = np.cross(a, [1.0, 0, 0])
    e1 /= np.linalg.norm(e1)
    e2 = np.cross(a, e1)
    phi, t = rng.uniform(0, arc, n), rng.uniform(-100, 100, n)
    p = centre + np.outer(t, a) + radius * (np.outer(np.cos(phi), e1) + np.outer(np.sin(phi), e2))
    return p + rng.normal(0, noise, p.shape), a


@pytest.mark.parametrize("noise,arc", [(0.0, 2 * np.pi), (0.0, np.pi), (1.5, 2 * np.pi), (2.0, np.pi)])
def test_cylinder_recovers_radius_and_axis(noise, arc):
    rng = np.random.default_rng(3)
    pts, a = cylinder_points(rng, 3000, 27.0, [0.2, -0.1, 1.0], np.array([120.0, -40.0, 1500.0]), noise, arc)
    c = fit_cylinder(pts, threshold=max(3 * noise, 1.0), seed=1)
    ang = np.degrees(np.arccos(min(1.0, abs(c.axis @ a))))
    assert abs(c.radius - 27.0) < (1e-6 if noise == 0 else 0.5)
    assert ang < (1e-4 if noise == 0 else 1.0)
    assert np.linalg.norm(np.cross(c.point - [120.0, -40.0, 1500.0], a)) < (1e-6 if noise == 0 else 1.0)


def test_cylinder_rejects_bad_input():
    with pytest.raises(CylinderFitError, match="at least 10 points"):
        fit_cylinder(np.zeros((5, 3)))
    rng = np.random.default_rng(0)
    plane = np.c_[rng.uniform(0, 100, (500, 2)), np.zeros(500)]
    with pytest.raises(CylinderFitError):
        fit_cylinder(plane, radius_range=(5.0, 50.0))


def test_mls_reduces_noise_on_plane_and_cylinder():
    rng = np.random.default_rng(1)
    xy = rng.uniform(-100, 100, (4000, 2))
    plane = np.c_[xy, rng.normal(0, 2.0, 4000)]
    res = mls_smooth(plane, 15.0)
    assert np.std(res.points[:, 2]) < 0.5 * np.std(plane[:, 2])
    assert np.mean(np.abs(res.normals[:, 2])) > 0.98
    pts, a = cylinder_points(rng, 4000, 30.0, [0, 0, 1], np.zeros(3), 2.0)
    r_raw = np.hypot(pts[:, 0], pts[:, 1])
    sm = mls_smooth(pts, 12.0).points
    r_sm = np.hypot(sm[:, 0], sm[:, 1])
    assert np.std(r_sm - 30.0) < 0.5 * np.std(r_raw - 30.0)
    assert abs(np.mean(r_sm) - 30.0) < 0.3


def test_mls_lowers_half_cylinder_radius_error():
    """The seed's effect (stem MAPE 13.39 % → 9.20 %) on the visible half of a noisy stem: MLS
    before the cylinder fit lowers the radius error (RANSAC inlier band 4 mm, noise 3 mm)."""
    raw, smooth = [], []
    for seed in range(4):
        rng = np.random.default_rng(seed)
        pts, _ = cylinder_points(rng, 1500, 20.0, [0, 0, 1], np.zeros(3), 3.0, arc=np.pi)
        raw.append(abs(fit_cylinder(pts, threshold=4.0).radius - 20.0))
        sm = mls_smooth(pts, 15.0)
        smooth.append(abs(fit_cylinder(sm.points, sm.normals, threshold=4.0).radius - 20.0))
    assert np.mean(smooth) < 0.5 * np.mean(raw)


def test_mls_rejects_bad_shapes():
    with pytest.raises(ValueError, match=r"\(N, 3\)"):
        mls_smooth(np.zeros((4, 2)), 1.0)
    with pytest.raises(ValueError, match="radius"):
        mls_smooth(np.zeros((4, 3)), 0.0)


def test_heron_matches_cross_product():
    rng = np.random.default_rng(2)
    v = rng.normal(size=(50, 3))
    t = rng.integers(0, 50, (200, 3))
    assert np.allclose(mesh_heron_area(v, t), triangle_areas(v, t), atol=1e-9)
    assert heron_areas(np.array(3.0), np.array(4.0), np.array(5.0)) == pytest.approx(6.0)


def _sample_leaf(mesh, rng, spacing):
    """Uniform surface samples of a mesh, about one per spacing² (like a depth camera's pixels)."""
    areas = triangle_areas(mesh.vertices, mesh.triangles)
    n = int(areas.sum() / spacing**2)
    tri = mesh.triangles[rng.choice(len(areas), n, p=areas / areas.sum())]
    u, v = rng.random((2, n))
    flip = u + v > 1
    u, v = np.where(flip, 1 - u, u), np.where(flip, 1 - v, v)
    a, b, c = (mesh.vertices[tri[:, i]] for i in range(3))
    return a + u[:, None] * (b - a) + v[:, None] * (c - a)


def _noisy_leaf(bend, cup, voxel):
    """A sword leaf sampled like a depth camera (3 mm, 1 mm noise), MLS-smoothed, voxel-thinned:
    (truth area, points, normals)."""
    from scipy.spatial import cKDTree

    from yolobanana.sucker.cloud import voxel_down

    rng = np.random.default_rng(4)
    leaf = sword_leaf([0, 0, 0], 0.3, 400.0, 80.0, np.radians(40), bend, cup=cup, n_len=100, n_wid=17)
    pts = _sample_leaf(leaf, rng, 3.0)
    pts += rng.normal(0, 1.0, pts.shape)  # depth-camera-like noise
    sm = mls_smooth(pts, 15.0, k=60)
    thin = voxel_down(sm.points, voxel)
    return leaf.area(), thin, sm.normals[cKDTree(sm.points).query(thin)[1]]


LEAVES = [(0.0, 0.0), (np.radians(60), 0.004)]  # flat; bent by 60° and cupped


@pytest.mark.parametrize("bend,cup", LEAVES)
def test_leaf_area_within_5_percent(bend, cup):
    truth, thin, nrm = _noisy_leaf(bend, cup, 6.0)
    est = leaf_area(thin, None, nrm, max_edge=30.0)
    assert abs(est.area - truth) / truth < 0.05
    assert est.area == est.mesh_area  # plain Eq. 3 by default
    assert leaf_area(thin, None, nrm, max_edge=30.0, boundary_correction=True).area > est.area


@pytest.mark.parametrize("bend,cup", LEAVES)
def test_cell_areas_within_5_percent(bend, cup):
    truth, pts, nrm = _noisy_leaf(bend, cup, 4.0)
    est = cell_areas(pts, nrm, sample_spacing(pts), margin=1.0).sum()  # margin: a quarter voxel
    assert abs(est - truth) / truth < 0.05


def test_cell_areas_square_double_layer_and_crossing():
    """A 200 mm square (uniform samples, voxel-thinned like the pipeline) has area 200²; a second,
    noisy copy of the sheet 2 mm away (the back view of the same leaf) adds nothing; a sheet
    crossing it at right angles is counted on its own; a regular grid is measured too."""
    from yolobanana.sucker.cloud import voxel_down

    rng = np.random.default_rng(0)
    sheet = voxel_down(np.c_[rng.uniform(0, 200, (4000, 2)), np.zeros(4000)], 4.0)
    up = np.tile([0.0, 0.0, 1.0], (len(sheet), 1))
    h = sample_spacing(sheet)
    one = cell_areas(sheet, up, h, margin=1.0).sum()
    assert abs(one - 4e4) / 4e4 < 0.03
    two = np.concatenate([sheet, sheet + [1.3, 2.1, 2.0] + rng.normal(0, 0.5, sheet.shape)])
    both = cell_areas(two, np.concatenate([up, up]), sample_spacing(two), margin=1.0).sum()
    assert abs(both - one) / one < 0.05
    wall = sheet[:, [0, 2, 1]] + [0.0, 100.0, -100.0]  # the x-z plane through y = 100
    side = np.tile([0.0, 1.0, 0.0], (len(wall), 1))
    cross = cell_areas(np.concatenate([sheet, wall]), np.concatenate([up, side]), h, margin=1.0).sum()
    assert abs(cross - 2 * one) / (2 * one) < 0.03
    # a cell-centred 5 mm grid on a 100 mm square (margin h/2 beyond the outer samples)
    g = np.stack(np.meshgrid(np.arange(2.5, 100, 5.0), np.arange(2.5, 100, 5.0)), -1).reshape(-1, 2)
    grid = cell_areas(np.c_[g, np.zeros(len(g))], np.tile([0.0, 0.0, 1.0], (len(g), 1)), 5.0).sum()
    assert abs(grid / 1e4 - 1) < 0.05
    assert cell_areas(np.zeros((0, 3)), np.zeros((0, 3)), 5.0).shape == (0,)


def test_shadow_mask_drops_flying_pixel_curtains():
    """A wall facing the camera stays; a curtain of points along the viewing rays (the mixed
    pixels of a depth edge) goes; a surface at 60° incidence stays."""
    from yolobanana.sucker.cloud import shadow_mask

    rng = np.random.default_rng(0)
    wall = np.c_[rng.uniform(-200, 200, (3000, 2)), np.full(3000, 1500.0)]
    # curtain: points on rays through the line x = 100 mm at depth 1000, at depths 1000-1400 mm
    t = rng.uniform(1000, 1400, 1500)
    y = rng.uniform(-150, 150, 1500)
    curtain = np.c_[100.0 * t / 1000, y * t / 1000, t]
    a = np.radians(60)  # a plane tilted 60° away from facing the camera
    u, v = rng.uniform(-100, 100, (2, 3000))
    tilted = np.c_[u * np.cos(a), v, 1200 + u * np.sin(a)]
    keep = shadow_mask(np.concatenate([wall, curtain, tilted]))
    assert keep[:3000].mean() > 0.99
    assert keep[3000:4500].mean() < 0.05
    assert keep[4500:].mean() > 0.99


def _plane_points(rng, n, normal, d, noise, extent=1500.0):
    """``n`` points within ``noise`` mm of the plane ``normal · p + d = 0``, spread over ±``extent`` mm."""
    normal = np.asarray(normal, float) / np.linalg.norm(normal)
    e1 = np.cross(normal, [0.0, 0.0, 1.0] if abs(normal[2]) < 0.9 else [1.0, 0.0, 0.0])
    e1 /= np.linalg.norm(e1)
    e2 = np.cross(normal, e1)
    uv = rng.uniform(-extent, extent, (n, 2))
    return -d * normal + uv[:, :1] * e1 + uv[:, 1:] * e2 + rng.normal(0.0, noise, (n, 1)) * normal


def test_ground_plane_is_found_past_a_larger_wall_and_repeats_exactly():
    from yolobanana.sucker.cloud import fit_ground

    rng = np.random.default_rng(5)
    up = np.array([0.0, -1.0, 0.0])  # camera frame, y down
    tilt = np.radians(8.0)
    n_true = np.array([0.0, -np.cos(tilt), np.sin(tilt)])
    ground = _plane_points(rng, 20000, n_true, 800.0, 3.0)
    wall = _plane_points(rng, 30000, [0.0, 0.0, 1.0], -3000.0, 3.0)  # more points, but upright
    plant = rng.normal([0.0, 300.0, 1500.0], [80.0, 200.0, 80.0], (8000, 3))
    pts = rng.permutation(np.concatenate([ground, wall, plant]))
    g = fit_ground(pts, 15.0, up=up, seed=0)
    assert np.degrees(np.arccos(g.normal @ n_true)) < 0.3 and abs(g.d - 800.0) < 2.0
    assert 19000 <= g.inliers <= 20500  # the ground's points, not the wall's
    again = fit_ground(pts, 15.0, up=up, seed=0)
    assert np.array_equal(again.normal, g.normal) and again.d == g.d and again.inliers == g.inliers
    other = fit_ground(pts, 15.0, up=up, seed=1)
    assert np.degrees(np.arccos(other.normal @ n_true)) < 0.3


def test_ground_plane_of_collinear_points_is_an_error():
    from yolobanana.sucker.cloud import fit_ground

    line = np.outer(np.linspace(0.0, 1000.0, 500), [1.0, 2.0, 3.0])
    with pytest.raises(ValueError, match="no ground plane found"):
        fit_ground(line, 15.0)

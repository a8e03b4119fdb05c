"""Camera model: librealsense projection semantics, (de)serialisation, validation, seed 002 Eq. 11–12."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st

from yolobanana.camera import MODELS, Extrinsics, Intrinsics, rangefinder_to_camera

# ------------------------------------------------------------------------------------------ strategies


@st.composite
def intrinsics(draw, model=None):
    """Random cameras with RealSense-like fields of view and moderate distortion."""
    width = draw(st.integers(64, 1920))
    height = max(8, round(width * draw(st.floats(0.5, 0.85))))  # 4:3 to 16:9 and a bit beyond
    fx = draw(st.floats(0.7, 1.4)) * width  # horizontal field of view 39-71 degrees
    fy = fx * draw(st.floats(0.95, 1.05))
    ppx = width / 2 + draw(st.floats(-0.05, 0.05)) * width
    ppy = height / 2 + draw(st.floats(-0.05, 0.05)) * height
    model = model or draw(st.sampled_from(MODELS))
    coeffs = (0.0,) * 5
    if model != "none":
        coeffs = (
            draw(st.floats(-0.1, 0.1)), draw(st.floats(-0.05, 0.05)),
            draw(st.floats(-0.005, 0.005)), draw(st.floats(-0.005, 0.005)), draw(st.floats(-0.01, 0.01)),
        )
    intr = Intrinsics(width, height, fx, fy, ppx, ppy, model, coeffs)
    # A radial model whose distorted radius stops growing inside the image (strong barrel distortion
    # over a wide field) describes no real lens: its pixels past the fold have no undistorted point
    # (test_pixels_past_the_fold_of_a_barrel_model_are_nan). The 2 % margin covers the tangential terms.
    assume(_fold_radius(coeffs) > 1.02 * _corner_radius(intr))
    return intr


def _fold_radius(coeffs) -> float:
    """The largest distorted radius ``r (1 + k1 r² + k2 r⁴ + k3 r⁶)`` reaches while it still grows."""
    k1, k2, _, _, k3 = coeffs
    r = np.linspace(0.0, 4.0, 40001)
    d = r * (1.0 + ((k3 * r**2 + k2) * r**2 + k1) * r**2)
    falls = np.flatnonzero(np.diff(d) <= 0)
    return float(d[: falls[0] + 1].max()) if falls.size else float(d[-1])


def _corner_radius(intr: Intrinsics) -> float:
    """The normalised radius of the image's farthest pixel edge from the principal point."""
    u = np.array([-0.5, intr.width - 0.5]) - intr.ppx
    v = np.array([-0.5, intr.height - 0.5]) - intr.ppy
    return float(np.hypot(np.abs(u).max() / intr.fx, np.abs(v).max() / intr.fy))


def _pixels(intr: Intrinsics, n: int, seed: int) -> np.ndarray:
    rng = np.random.default_rng(seed)
    return np.column_stack([rng.uniform(-0.5, intr.width - 0.5, n), rng.uniform(-0.5, intr.height - 0.5, n)])


# ---------------------------------------------------------------------------------------- round trips


@settings(max_examples=150, deadline=None)
@given(intr=intrinsics(), seed=st.integers(0, 2**32 - 1))
def test_project_deproject_round_trip(intr, seed):
    uv = _pixels(intr, 64, seed)
    z = np.random.default_rng(seed).uniform(200.0, 10000.0, len(uv))
    xyz = intr.deproject(uv, z)
    assert xyz.shape == (64, 3) and xyz.dtype == np.float64
    np.testing.assert_array_equal(xyz[:, 2], z)
    np.testing.assert_allclose(intr.project(xyz), uv, rtol=0, atol=1e-6)


@settings(max_examples=100, deadline=None)
@given(intr=intrinsics(), seed=st.integers(0, 2**32 - 1))
def test_deproject_project_round_trip(intr, seed):
    """Points in front of the camera that land in the image come back to themselves."""
    rng = np.random.default_rng(seed)
    uv = _pixels(intr, 32, seed)
    xyz = intr.deproject(uv, rng.uniform(300.0, 5000.0, len(uv)))
    np.testing.assert_allclose(intr.deproject(intr.project(xyz), xyz[:, 2]), xyz, rtol=1e-9, atol=1e-6)


def test_pixels_past_the_fold_of_a_barrel_model_are_nan():
    # Found by the round trip above: k1, k2 < 0 over a 71° field. The distorted radius peaks at 0.9239
    # (r = 1.245); the fixed point slows to a halt before it (at 0.9 it had not converged in 50 steps
    # and gave NaN), Newton's steps finish those pixels, and the pixels past the peak stay NaN.
    intr = Intrinsics(64, 54, 44.8, 44.8, 32.0, 27.0, "brown_conrady", (-0.09375, -0.046875, 0.0, 0.0, 0.0))
    assert _fold_radius(intr.coeffs) == pytest.approx(0.92387, abs=1e-5)
    inside = np.array([0.5, 0.85, 0.9, 0.92, 0.9235])
    past = np.array([0.9241, 0.93, 1.0])
    for t, expect_nan in ((inside, False), (past, True)):
        uv = np.column_stack([32.0 + t * 44.8, np.full(t.size, 27.0)])
        xyz = intr.deproject(uv, 1000.0)
        if expect_nan:
            assert np.isnan(xyz[:, :2]).all()
        else:
            np.testing.assert_allclose(intr.project(xyz), uv, rtol=0, atol=1e-6)
    # Round the centre, with tangential terms, the same holds just inside the fold.
    coeffs = (-0.09375, -0.046875, 0.004, -0.003, 0.0)
    tilted = Intrinsics(64, 54, 44.8, 44.8, 32.0, 27.0, "inverse_brown_conrady", coeffs)
    a = np.linspace(0.0, 6.2, 12)
    uv = np.column_stack([32.0 + 0.9 * 44.8 * np.cos(a), 27.0 + 0.9 * 44.8 * np.sin(a)])
    np.testing.assert_allclose(tilted.project(tilted.deproject(uv, 1000.0)), uv, rtol=0, atol=1e-6)


def test_pinhole_closed_form():
    intr = Intrinsics(640, 480, 500.0, 400.0, 320.0, 240.0)
    # u = fx x / z + ppx, v = fy y / z + ppy
    uv = np.array([[320.0, 240.0], [370.0, 200.0], [0.0, 0.0]])
    xyz = intr.deproject(uv, np.array([1000.0, 2000.0, 500.0]))
    np.testing.assert_allclose(xyz, [[0, 0, 1000], [200, -200, 2000], [-320, -300, 500]])
    np.testing.assert_allclose(intr.project([[100.0, 50.0, 1000.0]]), [[370.0, 260.0]])
    np.testing.assert_allclose(intr.matrix, [[500, 0, 320], [0, 400, 240], [0, 0, 1]])


def test_zero_coefficients_equal_pinhole():
    uv = _pixels(Intrinsics(640, 480, 600, 600, 320, 240), 100, 1)
    pinhole = Intrinsics(640, 480, 600, 600, 320, 240)
    for model in MODELS:
        intr = Intrinsics(640, 480, 600, 600, 320, 240, model)
        np.testing.assert_array_equal(intr.deproject(uv, 1000.0), pinhole.deproject(uv, 1000.0))


def test_project_behind_camera_is_nan_and_shapes_broadcast():
    intr = Intrinsics(640, 480, 600, 600, 320, 240, "brown_conrady", (0.1, 0, 0, 0, 0))
    uv = intr.project([[0.0, 0.0, -1.0], [0.0, 0.0, 0.0], [0.0, 0.0, 1.0]])
    assert np.isnan(uv[:2]).all() and np.allclose(uv[2], [320, 240])
    assert intr.deproject(np.zeros((4, 5, 2)), 1000.0).shape == (4, 5, 3)
    with pytest.raises(ValueError, match=r"uv must have shape \(N, 2\)"):
        intr.deproject(np.zeros((4, 3)), 1.0)


def test_rays_table_is_deprojection_at_unit_depth():
    coeffs = (0.1, -0.05, 0.002, 0.001, 0.0)
    intr = Intrinsics(40, 30, 35.0, 36.0, 19.2, 14.9, "inverse_brown_conrady", coeffs)
    rays = intr.rays()
    assert rays.shape == (30, 40, 2) and not rays.flags.writeable
    v, u = np.mgrid[0:30, 0:40]
    xyz = intr.deproject(np.stack([u, v], -1).reshape(-1, 2), 1.0)
    np.testing.assert_array_equal(rays.reshape(-1, 2), xyz[:, :2])


def test_scaled_keeps_pixel_centre_convention():
    intr = Intrinsics(640, 480, 600, 600, 319.5, 239.5)
    half = intr.scaled(320, 240)
    assert (half.fx, half.ppx, half.ppy) == (300.0, 159.5, 119.5)
    # The same 3D point lands on corresponding pixels: (u + 0.5) / 2 - 0.5.
    p = [[123.0, -45.0, 1000.0]]
    np.testing.assert_allclose(half.project(p), (intr.project(p) + 0.5) / 2 - 0.5)


# ------------------------------------------------------------------------------- librealsense oracle


def _rs_oracle():
    pytest.importorskip("pyrealsense2")
    from yolobanana.benchmarks import realsense

    return realsense


@pytest.mark.parametrize("model", MODELS)
@settings(max_examples=60, deadline=None)
@given(data=st.data())
def test_agrees_with_pyrealsense2(model, data):
    """rs2_deproject_pixel_to_point / rs2_project_point_to_pixel to float32 precision (SPEC §4.2)."""
    oracle = _rs_oracle()
    import pyrealsense2 as rs

    intr = data.draw(intrinsics(model))
    seed = data.draw(st.integers(0, 2**32 - 1))
    rs_intr = oracle.intrinsics_to_rs(intr)
    uv = _pixels(intr, 10, seed)
    z = np.random.default_rng(seed).uniform(200.0, 8000.0, len(uv))
    ours = intr.deproject(uv, z)
    theirs = np.array([rs.rs2_deproject_pixel_to_point(rs_intr, list(p), float(d) / 1000.0)
                       for p, d in zip(uv, z, strict=True)]) * 1000.0
    assert np.max(np.abs(ours - theirs) / (z[:, None] / 1000.0)) <= 0.02  # mm per metre of depth
    theirs_uv = np.array([rs.rs2_project_point_to_pixel(rs_intr, list(p / 1000.0)) for p in ours])
    assert np.max(np.abs(intr.project(ours) - theirs_uv)) <= 0.002  # px


# ------------------------------------------------------------------------------------ serialisation


def test_from_dict_librealsense_and_open3d_styles():
    rs_style = {"width": 848, "height": 480, "fx": 425.1, "fy": 425.2, "ppx": 423.0, "ppy": 239.5,
                "model": "Inverse Brown Conrady", "coeffs": [0.1, 0.0, 0.0, 0.0, 0.0]}
    intr = Intrinsics.from_dict(rs_style)
    assert intr.model == "inverse_brown_conrady" and intr.coeffs == (0.1, 0.0, 0.0, 0.0, 0.0)
    assert Intrinsics.from_dict(intr.to_dict()) == intr
    # Open3D's PinholeCameraIntrinsic JSON (camera_primesense.json): column-major 3x3.
    o3d_style = {"width": 640, "height": 480,
                 "intrinsic_matrix": [525.0, 0.0, 0.0, 0.0, 525.0, 0.0, 319.5, 239.5, 1.0]}
    assert Intrinsics.from_dict(o3d_style) == Intrinsics(640, 480, 525.0, 525.0, 319.5, 239.5)
    minimal = {"width": 4, "height": 3, "fx": 2, "fy": 2, "ppx": 1, "ppy": 1}
    assert Intrinsics.from_dict(minimal).model == "none"


def test_real_open3d_intrinsics_file(real_data):
    import json

    path = real_data / "open3d-rgbd" / "camera_primesense.json"
    intr = Intrinsics.from_dict(json.loads(path.read_text()))
    assert (intr.width, intr.height, intr.fx, intr.ppx, intr.ppy) == (640, 480, 525.0, 319.5, 239.5)


@pytest.mark.parametrize(
    ("change", "message"),
    [
        ({"fx": -1.0}, "focal length fx must be positive"),
        ({"fy": 0.0}, "focal length fy must be positive"),
        ({"fx": math.nan}, "fx must be finite"),
        ({"ppy": math.inf}, "ppy must be finite"),
        ({"width": 0}, "width must be a positive integer"),
        ({"height": 10.5}, "height must be a positive integer"),
        ({"width": True}, "width must be a number"),
        ({"fx": "600"}, "fx must be a number"),
        ({"model": "kannala_brandt4"}, "unknown distortion model 'kannala_brandt4'"),
        ({"coeffs": [0, 0, 0]}, r"coeffs must have 5 numbers \(k1, k2, p1, p2, k3\), got 3"),
        ({"coeffs": [0, 0, math.nan, 0, 0]}, r"coeffs\[2\] must be finite"),
        ({"coeffs": "00000"}, "coeffs must be a list of 5 numbers"),
    ],
)
def test_invalid_intrinsics_say_why(change, message):
    d = {"width": 640, "height": 480, "fx": 600, "fy": 600, "ppx": 320, "ppy": 240, "model": "none",
         "coeffs": [0, 0, 0, 0, 0]} | change
    with pytest.raises(ValueError, match=message):
        Intrinsics.from_dict(d)


def test_missing_keys_are_named():
    with pytest.raises(ValueError, match="intrinsics is missing key 'ppy'"):
        Intrinsics.from_dict({"width": 640, "height": 480, "fx": 600, "fy": 600, "ppx": 320})
    with pytest.raises(ValueError, match="intrinsic_matrix' must be a list of 9 numbers"):
        Intrinsics.from_dict({"width": 640, "height": 480, "intrinsic_matrix": [1, 2, 3]})
    with pytest.raises(ValueError, match="intrinsics must be a JSON object"):
        Intrinsics.from_dict([640, 480])
    with pytest.raises(ValueError, match="extrinsics is missing key 'translation_m'"):
        Extrinsics.from_dict({"rotation": [1, 0, 0, 0, 1, 0, 0, 0, 1]})


# ---------------------------------------------------------------------------------------- extrinsics


def _rotation(rx, ry, rz):
    cx, sx, cy, sy, cz, sz = np.cos(rx), np.sin(rx), np.cos(ry), np.sin(ry), np.cos(rz), np.sin(rz)
    rot_z = np.array([[cz, -sz, 0], [sz, cz, 0], [0, 0, 1]])
    rot_y = np.array([[cy, 0, sy], [0, 1, 0], [-sy, 0, cy]])
    return rot_z @ rot_y @ np.array([[1, 0, 0], [0, cx, -sx], [0, sx, cx]])


def test_extrinsics_apply_inverse_and_dict():
    e = Extrinsics(_rotation(0.01, -0.02, 0.005), [14.3, 0.6, 0.61])
    xyz = np.random.default_rng(0).uniform(-1000, 1000, (50, 3))
    np.testing.assert_allclose(e.inverse().apply(e.apply(xyz)), xyz, atol=1e-9)
    np.testing.assert_allclose(e.apply(xyz), xyz @ e.rotation.T + e.translation_mm)
    d = e.to_dict()
    assert d["translation_m"] == pytest.approx([0.0143, 0.0006, 0.00061])
    assert Extrinsics.from_dict(d) == e
    assert hash(Extrinsics.from_dict(d)) == hash(e)
    np.testing.assert_allclose(e.matrix @ np.append(xyz[0], 1.0), np.append(e.apply(xyz[:1])[0], 1.0))


def test_extrinsics_from_dict_is_row_major_metres():
    e = Extrinsics.from_dict({"rotation": [0, -1, 0, 1, 0, 0, 0, 0, 1], "translation_m": [0.015, 0, 0]})
    np.testing.assert_allclose(e.apply([[1.0, 0.0, 0.0]]), [[15.0, 1.0, 0.0]])


@pytest.mark.parametrize(
    ("rotation", "translation", "message"),
    [
        (np.diag([1.0, 1.0, 2.0]), [0, 0, 0], "not a proper rotation"),
        (np.diag([1.0, 1.0, -1.0]), [0, 0, 0], "not a proper rotation"),
        (np.eye(2), [0, 0, 0], "rotation must be 3x3"),
        (np.eye(3), [0, 0], "translation must have 3 numbers"),
        (np.eye(3), [0, math.nan, 0], "extrinsics must be finite"),
    ],
)
def test_invalid_extrinsics_say_why(rotation, translation, message):
    with pytest.raises(ValueError, match=message):
        Extrinsics(rotation, translation)


# ------------------------------------------------------------------------------- seed 002 Eq. 11-12


def test_rangefinder_to_camera_eq_11_12():
    # Straight ahead (alpha = 0, beta = 90 deg as Eq. 12 measures it): on the optical axis, 4.2 mm behind
    # the glass.
    np.testing.assert_allclose(rangefinder_to_camera(1000.0, 0.0, math.pi / 2), [0, 0, 1004.2], atol=1e-9)
    # Eq. 12 term by term.
    l, a, b = 1500.0, math.radians(10.0), math.radians(80.0)
    expected = [l * math.cos(a) * math.cos(b), -l * math.sin(a), l * math.cos(a) * math.sin(b) + 4.2]
    np.testing.assert_allclose(rangefinder_to_camera(l, a, b), expected)
    # Vectorised; the distance to o' is l for any angles; a custom T is added.
    rng = np.random.default_rng(3)
    ls, alphas, betas = rng.uniform(500, 3000, 20), rng.uniform(-1, 1, 20), rng.uniform(0, math.pi, 20)
    p = rangefinder_to_camera(ls, alphas, betas, T=(1.0, 2.0, 3.0))
    assert p.shape == (20, 3)
    np.testing.assert_allclose(np.linalg.norm(p - [1.0, 2.0, 3.0], axis=1), ls)

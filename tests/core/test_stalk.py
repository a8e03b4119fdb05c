"""Stalk localisation on analytic cylinders (``tests/helpers/depth_scenes.py``): surface and axis points,
radius, lean and tilt, holes, occluders in front."""

from __future__ import annotations

import math

import numpy as np
import pytest

from tests.helpers.depth_scenes import CAM, cylinder_scene, cylinder_truth, mask_box, tilted_cylinder_scene
from yolobanana.box_depth import median_depth_mm
from yolobanana.boxes import box_center, central_third, pixel_slices
from yolobanana.bunch import BunchMeasurement
from yolobanana.record import bunch_record, format_table
from yolobanana.stalk import MAX_TILT_FACTOR, StalkDepth, stalk_depth, stalk_direction, stalk_point, stalk_runs


@pytest.mark.parametrize("x0, z0", [(0.0, 800.0), (-180.0, 1300.0), (150.0, 1700.0), (60.0, 2400.0)])
def test_stalk_cylinder_surface_and_axis_points_within_2_mm(x0, z0):
    radius = 35.0
    depth, hit = cylinder_scene(CAM, x0, z0, radius, (-450.0, -150.0))
    box = mask_box(hit)
    surface_true, axis_true = cylinder_truth(CAM, box, x0, z0, radius)
    p = stalk_point(depth, CAM, box)
    assert not isinstance(p, str)
    assert np.linalg.norm(p.surface_xyz_mm - surface_true) < 2.0
    assert np.linalg.norm(p.axis_xyz_mm - axis_true) < 2.0
    assert p.radius_mm == pytest.approx(radius, abs=1.5)


def test_stalk_radius_comes_from_the_stalk_not_from_a_wide_box():
    """A curved peduncle makes its box wider than the stalk: here the box spans 1.8x the stalk's
    diameter, centred on it, over a background 3 m behind. The radius (and so the axis point) must
    still come from the stalk's visible width, not from half the box width."""
    x0, z0, radius = -40.0, 1500.0, 30.0
    depth, hit = cylinder_scene(CAM, x0, z0, radius, (-450.0, -150.0))
    tight = mask_box(hit)
    half = 0.9 * (tight[2] - tight[0])
    cu = 0.5 * (tight[0] + tight[2])
    box = (cu - half, tight[1], cu + half, tight[3])
    surface_true, axis_true = cylinder_truth(CAM, box, x0, z0, radius)
    p = stalk_point(depth, CAM, box)
    assert not isinstance(p, str)
    assert p.radius_mm == pytest.approx(radius, abs=1.5)
    assert np.linalg.norm(p.axis_xyz_mm - axis_true) < 2.0



def test_the_axis_point_follows_the_stalk_when_the_box_centre_lies_beside_it():
    """A peduncle curving out of its box's middle leaves the box centre beside the stalk: here the box
    reaches half a stalk width further right. The axis point sits on the stalk's own axis column (within
    0.25 px; the box centre is 4.5 px off) and within 6 mm of its axis (16 mm from the box centre)."""
    x0, z0, radius = -40.0, 1500.0, 30.0
    depth, hit = cylinder_scene(CAM, x0, z0, radius, (-450.0, -150.0))
    tight = mask_box(hit)
    box = (tight[0], tight[1], tight[2] + 0.5 * (tight[2] - tight[0]), tight[3])
    p = stalk_point(depth, CAM, box)
    axis_u = CAM.project(np.array([[x0, -300.0, z0]]))[0][0]
    assert CAM.project(p.axis_xyz_mm[None])[0][0] == pytest.approx(axis_u, abs=0.25)
    assert math.hypot(p.axis_xyz_mm[0] - x0, p.axis_xyz_mm[2] - z0) < 6.0


@pytest.mark.parametrize("y0", [-60.0, -300.0])  # near eye level, and looked up at
@pytest.mark.parametrize("lean_deg, toward_deg", [(0.0, 35.0), (0.0, -30.0), (20.0, 25.0), (-25.0, 0.0), (10.0, 50.0)])
def test_a_leaning_stalk_is_pushed_to_its_axis_by_r_over_cos_tilt(y0, lean_deg, toward_deg):
    """A stalk leaning towards (or away from) the camera by ``toward_deg`` and sideways by ``lean_deg``:
    its direction comes from the runs (image slope and depth down the rows); the axis point lies on the
    ray through the pixel where the axis crosses the box's centre row, ``r / cos(tilt)`` behind the
    surface, ``sin(tilt) = |d · axis|``, where a hanging stalk needs only ``r`` horizontally."""
    radius, p0 = 35.0, np.array([40.0, y0, 1400.0])
    lean, toward = math.radians(lean_deg), math.radians(toward_deg)
    axis = np.array([math.sin(lean) * math.cos(toward), math.cos(lean) * math.cos(toward), math.sin(toward)])
    depth, hit = tilted_cylinder_scene(CAM, p0, axis, radius, 160.0)
    box = mask_box(hit)
    centre = box_center(box)
    z = median_depth_mm(depth, box)
    t, du, u = stalk_direction(CAM, stalk_runs(depth, box, z), centre, z)
    assert math.degrees(math.acos(min(1.0, abs(t @ axis)))) < 2.0
    (ua, va), (ub, vb) = CAM.project(np.stack([p0 - 50.0 * axis, p0 + 50.0 * axis]))
    assert du == pytest.approx((ub - ua) / (vb - va), abs=0.03)  # the image slope of the axis
    p = stalk_point(depth, CAM, box)
    assert not isinstance(p, str)
    mm_per_px = p0[2] / CAM.fx  # 3.3 mm: run widths are whole pixels
    assert p.radius_mm == pytest.approx(radius, abs=0.6 * mm_per_px)
    start = p.axis_xyz_mm * (p.depth_mm / p.axis_xyz_mm[2])  # on the axis point's ray, at the stalk's depth
    d = start / np.linalg.norm(start)
    push = np.linalg.norm(p.axis_xyz_mm - start)
    assert push == pytest.approx(radius / math.sqrt(1.0 - (d @ axis) ** 2), abs=0.6 * mm_per_px)
    s = np.linspace(-160.0, 160.0, 3201)
    image_axis = CAM.project(p0 + s[:, None] * axis)
    crossing = image_axis[np.argmin(np.abs(image_axis[:, 1] - centre[1]))]  # where the axis meets the centre row
    assert CAM.project(p.axis_xyz_mm[None])[0] == pytest.approx(crossing, abs=0.25)


def test_a_stalk_seen_nearly_end_on_is_pushed_at_most_max_tilt_factor_radii():
    radius, p0 = 35.0, np.array([0.0, -60.0, 1400.0])
    axis = np.array([0.0, math.cos(math.radians(70.0)), math.sin(math.radians(70.0))])
    depth, hit = tilted_cylinder_scene(CAM, p0, axis, radius, 200.0)
    p = stalk_point(depth, CAM, mask_box(hit))
    start = p.axis_xyz_mm * (p.depth_mm / p.axis_xyz_mm[2])  # on the axis point's ray, at the stalk's depth
    assert np.linalg.norm(p.axis_xyz_mm - start) <= MAX_TILT_FACTOR * p.radius_mm + 1e-9


def test_holes_at_the_stalk_box_centre_do_not_break_its_depth():
    x0, z0, radius = 30.0, 1200.0, 35.0
    depth, hit = cylinder_scene(CAM, x0, z0, radius, (-450.0, -150.0))
    box = mask_box(hit)
    surface_true, axis_true = cylinder_truth(CAM, box, x0, z0, radius)
    holed = depth.copy()
    cu, cv = (int(round(c)) for c in box_center(box))
    holed[cv - 6 : cv + 7, cu - 3 : cu + 4] = 0.0  # the centre pixel and its neighbourhood have no depth
    rng = np.random.default_rng(1)
    rows, cols = pixel_slices(central_third(box), CAM.width, CAM.height)
    patch = holed[rows, cols]
    patch[rng.random(patch.shape) < 0.4] = 0.0  # and 40 % of the central third besides
    assert holed[cv, cu] == 0
    p = stalk_point(holed, CAM, box)
    assert not isinstance(p, str)
    assert np.linalg.norm(p.surface_xyz_mm - surface_true) < 2.0
    assert np.linalg.norm(p.axis_xyz_mm - axis_true) < 2.0




def test_stalk_without_depth_and_degenerate_boxes_say_why():
    empty = np.zeros(CAM.shape, dtype=np.float32)
    assert stalk_point(empty, CAM, (100.5, 50.5, 130.5, 150.5)) == "stalk_no_depth"
    assert stalk_point(empty, CAM, (100.6, 50.2, 101.4, 150.5)) == "stalk_degenerate_box"  # no pixel centre
    assert stalk_depth(empty, (100.5, 50.5, 130.5, 150.5)) == "stalk_no_depth"


def occluded(depth, box, z_front, rows_from):
    """``depth`` with a surface at ``z_front`` over the box's rows from fraction ``rows_from`` of its height
    down to its bottom, across the box's middle half (the top hand of a bunch in front of its stalk)."""
    x1, y1, x2, y2 = box
    w, h = x2 - x1, y2 - y1
    rows, cols = pixel_slices((x1 + 0.25 * w, y1 + rows_from * h, x2 - 0.25 * w, y2), CAM.width, CAM.height)
    out = depth.copy()
    out[rows, cols] = z_front
    return out


@pytest.mark.parametrize("toward_deg", [0.0, 30.0, -25.0])
def test_a_stalk_hidden_at_its_centre_by_something_in_front_gets_its_own_depth(toward_deg):
    """A surface 250 mm in front covers the lower 60 % of the box's middle columns, so the central third
    sees only it. The rows above show the stalk, and the line through their depths, carried to the centre
    row, gives the stalk's depth there: within 5 mm of what the central third reads without the occluder,
    also for a stalk leaning towards or away from the camera. The axis point follows the stalk; the
    surface point stays the paper's, on the occluder."""
    radius, p0 = 30.0, np.array([20.0, -150.0, 1600.0])
    toward = math.radians(toward_deg)
    axis = np.array([0.0, math.cos(toward), math.sin(toward)])
    clear, hit = tilted_cylinder_scene(CAM, p0, axis, radius, 150.0)
    box = mask_box(hit)
    z_clear = median_depth_mm(clear, box)
    hidden = occluded(clear, box, z_clear - 250.0, 0.4)
    assert median_depth_mm(hidden, box) == pytest.approx(z_clear - 250.0)  # the paper's rule reads the occluder
    z = stalk_depth(hidden, box)
    assert z.occluded
    assert z.z_mm == pytest.approx(z_clear, abs=5.0)
    p, q = stalk_point(hidden, CAM, box), stalk_point(clear, CAM, box)
    assert p.occluded and not q.occluded
    assert p.surface_xyz_mm[2] == pytest.approx(z_clear - 250.0)  # the paper's point, on the occluder
    assert np.linalg.norm(p.axis_xyz_mm - q.axis_xyz_mm) < 6.0
    # the record says so, for a reader of stalk_xyz_mm
    records = [bunch_record(BunchMeasurement((0.0, 0.0, 9.0, 9.0), 0.9, stalk=s)) for s in (p, q, None)]
    assert [r["stalk_hidden"] for r in records] == [True, False, None]
    table = format_table({"frame": "f", "status": "ok", "bunches": records}).splitlines()
    assert table[-1].startswith("  stalk of #0 hidden at its box centre") and len(table) == 6


def test_a_clear_stalk_keeps_the_central_third_depth_whatever_lies_far_behind_or_in_front():
    """Rows above the stalk's top that see a wall 2.4 m behind it are background, not a hidden stalk; and
    a surface 300 mm behind over too few rows (under ``OCCLUDED_MIN_ROWS``) leaves the central third's
    reading."""
    x0, z0, radius = 30.0, 1600.0, 30.0
    depth, hit = cylinder_scene(CAM, x0, z0, radius, (-300.0, -100.0))
    box = mask_box(hit)
    tall = (box[0], box[1] - 0.5 * (box[3] - box[1]), box[2], box[3])  # a box reaching above the stalk
    for b in (box, tall):
        assert stalk_depth(depth, b) == StalkDepth(median_depth_mm(depth, b), median_depth_mm(depth, b))
    z_c = median_depth_mm(depth, box)
    behind = occluded(depth, box, z_c + 300.0, 0.9)  # a farther surface on the bottom 10 % of the rows
    assert stalk_depth(behind, box) == StalkDepth(median_depth_mm(behind, box), median_depth_mm(behind, box))


def test_row_medians_agree_with_numpy_nanmedian():
    from yolobanana.stalk import _row_medians

    rng = np.random.default_rng(0)
    for _ in range(50):
        rows, cols = (int(n) for n in rng.integers(1, 40, 2))
        values = rng.normal(1500.0, 80.0, (rows, cols)).astype(np.float32)
        keep = rng.random((rows, cols)) < 0.5
        keep[np.arange(rows), rng.integers(0, cols, rows)] = True
        expected = np.nanmedian(np.where(keep, values, np.nan), axis=1)
        assert _row_medians(values, keep) == pytest.approx(expected, abs=1e-3)

"""Bunch measurement on analytic depth maps (``tests/helpers/depth_scenes.py``): known sizes and distances,
pairing with stalks, the statuses."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from tests.helpers.depth_scenes import CAM, cylinder_scene, mask_box, rect_scene
from yolobanana.boxes import Detection, central_third, pixel_slices
from yolobanana.bunch import (
    CUT_MARGIN,
    STATUSES,
    bunch_size,
    check_plane_offset,
    cut_by_frame,
    effective_pixel_ratio,
    measure_bunches,
    pair_stalks,
    stalk_front_margin_mm,
)
from yolobanana.errors import InputError

# ------------------------------------------------------------------------------------------ size


@settings(max_examples=40, deadline=None)
@given(
    z=st.floats(500.0, 3000.0),
    x0=st.floats(-300.0, 300.0),
    y0=st.floats(-200.0, 200.0),
    w_mm=st.floats(150.0, 500.0),
    h_mm=st.floats(300.0, 900.0),
)
def test_fronto_parallel_rectangle_gives_h_and_w_within_half_a_percent(z, x0, y0, w_mm, h_mm):
    depth, box = rect_scene(CAM, x0, y0, z, w_mm, h_mm)
    rows, _ = pixel_slices(central_third(box), CAM.width, CAM.height)
    if rows.stop <= rows.start or not (
        0 <= box[0] and box[2] <= CAM.width - 1 and 0 <= box[1] and box[3] <= CAM.height - 1
    ):
        return  # the rectangle leaves the image: no full box to measure
    size = bunch_size(depth, CAM, box)
    assert not isinstance(size, str)
    assert size.depth_mm == pytest.approx(z, rel=1e-6)
    assert size.h_mm == pytest.approx(h_mm, rel=0.005)
    assert size.w_mm == pytest.approx(w_mm, rel=0.005)
    assert size.P == pytest.approx(1.0)  # the target fills its own box
    assert size.S_mm2 == pytest.approx(size.w_mm * size.h_mm)
    assert size.V_mm3 == pytest.approx(size.w_mm**2 * size.h_mm)
    assert size.Sc_mm2 == pytest.approx(0.5 * math.pi * size.w_mm * size.h_mm)
    assert size.Vc_mm3 == pytest.approx(0.5 * size.w_mm * size.Sc_mm2)  # Eq. 7
    assert size.Vp_mm3 == pytest.approx(0.5 * size.w_mm * size.Sp_mm2)  # Eq. 8


@pytest.mark.parametrize("distance", [600.0, 1500.0, 2800.0])
def test_known_rectangle_at_known_distance(distance):
    depth, box = rect_scene(CAM, 20.0, -30.0, distance, 400.0, 800.0 * distance / 2800.0, background=6000.0)
    size = bunch_size(depth, CAM, box)
    assert size.w_mm == pytest.approx(400.0, rel=0.005)
    assert size.h_mm == pytest.approx(800.0 * distance / 2800.0, rel=0.005)


@pytest.mark.parametrize("offset", [0.1, 0.25, 1.0])
def test_a_plane_behind_the_papers_scales_the_sizes_by_its_depth_and_keeps_p(offset):
    depth, box = rect_scene(CAM, 20.0, -30.0, 1500.0, 400.0, 700.0, background=6000.0)
    paper, behind = bunch_size(depth, CAM, box), bunch_size(depth, CAM, box, offset)
    scale = (1500.0 + offset * paper.w_mm) / 1500.0
    assert behind.h_mm == pytest.approx(paper.h_mm * scale) and behind.w_mm == pytest.approx(paper.w_mm * scale)
    assert behind.S_mm2 == pytest.approx(behind.w_mm * behind.h_mm)
    assert behind.Vp_mm3 == pytest.approx(0.5 * behind.w_mm * behind.Sp_mm2)
    assert behind.P == paper.P and behind.depth_mm == paper.depth_mm  # pixels and z_b: not the plane's
    assert bunch_size(depth, CAM, box, 0.0) == paper


@pytest.mark.parametrize("z0, radius", [(800.0, 120.0), (1200.0, 150.0), (2000.0, 200.0)])
def test_a_cylinders_sides_lie_on_the_plane_of_its_axis_half_a_width_behind_its_front(z0, radius):
    """A bunch's silhouette lies near its axis, behind the front that ``z_b`` sees; for a vertical
    cylinder the axis is a radius (half the width) behind: there the width comes out whole."""
    depth, hit = cylinder_scene(CAM, 30.0, z0, radius, (-300.0, 300.0))
    box = mask_box(hit)
    paper, axis = bunch_size(depth, CAM, box), bunch_size(depth, CAM, box, 0.5)
    assert paper.w_mm < 0.92 * 2 * radius  # the paper's plane, at the front: too narrow by z_b / z0
    assert axis.w_mm == pytest.approx(2 * radius, rel=0.015)


def test_the_plane_offset_is_a_fraction_of_the_width_between_0_and_1():
    assert check_plane_offset(0) == 0.0 and check_plane_offset("0.25") == 0.25
    for bad in (-0.1, 1.5, float("nan")):
        with pytest.raises(InputError, match="the plane offset must lie in"):
            check_plane_offset(bad)


def test_half_covered_box_gives_p_of_one_half():
    """An ellipse covering half the box at z_b, the rest far background: P ≈ 0.5 (Eq. 5)."""
    z = 1400.0
    box = (250.5, 90.5, 550.5, 390.5)  # 300 x 300 px
    depth = np.full(CAM.shape, 4500.0, dtype=np.float32)
    vv, uu = np.mgrid[0 : CAM.height, 0 : CAM.width]
    cu, cv, half = 400.5, 240.5, 150.0
    s = math.sqrt(2.0 / math.pi)  # pi (s a)(s b) = 0.5 (2a)(2b)
    inside = ((uu - cu) / (s * half)) ** 2 + ((vv - cv) / (s * half)) ** 2 <= 1.0
    depth[inside] = z
    size = bunch_size(depth, CAM, box)
    assert size.depth_mm == z
    assert size.P == pytest.approx(0.5, abs=0.01)
    assert size.Sp_mm2 == pytest.approx(size.S_mm2 * size.P)
    # Background inside the +-r window counts as bunch; holes never do.
    depth2 = np.where(inside, z, z + 0.4 * size.w_mm).astype(np.float32)
    assert effective_pixel_ratio(depth2, box, z, 0.5 * size.w_mm) == pytest.approx(1.0)
    depth3 = np.where(inside, z, 0.0).astype(np.float32)
    assert effective_pixel_ratio(depth3, box, z, 0.5 * size.w_mm) == pytest.approx(size.P)



def test_bunch_without_depth_and_degenerate_boxes_say_why():
    empty = np.zeros(CAM.shape, dtype=np.float32)
    assert bunch_size(empty, CAM, (100.5, 50.5, 300.5, 250.5)) == "no_depth"
    assert bunch_size(empty, CAM, (900.0, 50.0, 950.0, 60.0)) == "degenerate_box"  # off the image
    for status in ("no_depth", "degenerate_box", "cut_by_frame", "no_stalk", "stalk_no_depth",
                   "stalk_degenerate_box"):
        assert status in STATUSES


# --------------------------------------------------------------------------------------- pairing


def test_pairing_takes_the_overlapping_stalk_nearest_the_bunch_top():
    bunches = [(100, 200, 300, 450), (500, 220, 700, 470)]
    stalks = [
        (520, 60, 560, 215),  # above bunch 1, bottom 5 px from its top
        (180, 40, 220, 120),  # above bunch 0, bottom 80 px from its top
        (190, 120, 215, 195),  # above bunch 0, bottom 5 px from its top: wins
        (400, 60, 440, 190),  # overlaps neither horizontally
        (150, 460, 180, 520),  # below bunch 0: never its stalk
    ]
    assert pair_stalks(bunches, stalks).tolist() == [2, 0]
    assert pair_stalks(bunches, []).tolist() == [-1, -1]
    assert pair_stalks([], stalks).tolist() == []
    # One stalk between two overlapping bunches goes to one of them only (the nearer top).
    two = [(100, 200, 300, 450), (150, 230, 350, 480)]
    assert pair_stalks(two, [(190, 120, 215, 198)]).tolist() == [0, -1]


def test_pairing_skips_a_stalk_at_another_depth():
    bunch = [(100, 200, 300, 450)]
    stalks = [(150, 150, 160, 205), (190, 100, 220, 240)]  # a far plant's stalk ends nearest the top
    assert pair_stalks(bunch, stalks).tolist() == [0]
    assert pair_stalks(bunch, stalks, [1500.0], [4200.0, 1800.0]).tolist() == [1]
    assert pair_stalks(bunch, stalks, [1500.0], [2400.0, 1800.0]).tolist() == [0]  # 900 mm: same plant
    assert pair_stalks(bunch, stalks, [1500.0], [np.nan, 1800.0]).tolist() == [0]  # unknown depth: no veto
    assert pair_stalks(bunch, stalks[:1], [1500.0], [4200.0]).tolist() == [-1]


def test_pairing_skips_a_stalk_box_that_lies_in_front_of_the_bunch():
    """A stalk joins its bunch behind the bunch's front: a box well in front shows a leaf, not the stalk."""
    assert stalk_front_margin_mm(1000.0) == 150.0 and stalk_front_margin_mm(6000.0) == pytest.approx(300.0)
    bunch = [(100, 200, 300, 450)]
    stalks = [(150, 150, 160, 205), (190, 100, 220, 240)]  # the first ends nearest the bunch top
    assert pair_stalks(bunch, stalks, [1500.0], [1360.0, 1800.0]).tolist() == [0]  # 140 mm in front: ok
    assert pair_stalks(bunch, stalks, [1500.0], [1340.0, 1800.0]).tolist() == [1]  # 160 mm: a leaf
    assert pair_stalks(bunch, stalks, [6000.0], [5750.0, 6500.0]).tolist() == [0]  # far: noise allowed
    assert pair_stalks(bunch, stalks, [6000.0], [5650.0, 6500.0]).tolist() == [1]
    assert pair_stalks(bunch, stalks[:1], [1500.0], [1000.0]).tolist() == [-1]


def test_measure_bunches_statuses_and_pairing_end_to_end():
    depth, box = rect_scene(CAM, 0.0, 80.0, 1500.0, 400.0, 600.0, background=5000.0)
    cyl, hit = cylinder_scene(CAM, 0.0, 1540.0, 35.0, (-400.0, -130.0))
    depth = np.where(hit, cyl, depth).astype(np.float32)
    stalk_box = mask_box(hit)
    bunch = Detection(0, box, 0.9)
    lone = Detection(0, (20.5, 300.5, 120.5, 420.5), 0.8)  # far wall only: ok size, no stalk
    out = measure_bunches(depth, CAM, [bunch, lone], [Detection(1, stalk_box, 0.7)])
    assert out[0].status == "ok" and out[0].stalk_box == stalk_box and out[0].stalk_score == 0.7
    assert out[0].size.w_mm == pytest.approx(400.0, rel=0.005)
    assert out[0].stalk.surface_xyz_mm[2] == pytest.approx(1505.0, abs=2.0)
    assert out[1].status == "no_stalk" and out[1].stalk is None and out[1].size is not None
    # A paired stalk scoring below stalk_conf keeps its box and score but gets no points; at the threshold
    # it is measured.
    for conf, status in ((0.71, "stalk_low_score"), (0.7, "ok")):
        got = measure_bunches(depth, CAM, [bunch], [Detection(1, stalk_box, 0.7)], stalk_conf=conf)[0]
        assert got.status == status and got.stalk_box == stalk_box and got.stalk_score == 0.7
        assert (got.stalk is None) == (status == "stalk_low_score") and got.size is not None
    from yolobanana.record import bunch_record
    from yolobanana.weight import WeightModel

    low = measure_bunches(depth, CAM, [bunch], [Detection(1, stalk_box, 0.3)], stalk_conf=0.4)[0]
    rec = bunch_record(low, WeightModel.paper())
    assert rec["status"] == "stalk_low_score" and rec["stalk_box"] == list(stalk_box) and rec["stalk_score"] == 0.3
    assert rec["stalk_xyz_mm"] is None and rec["stalk_axis_xyz_mm"] is None and rec["weight_kg"] is not None


def test_cut_by_frame_is_a_box_within_the_margin_of_any_border():
    assert CUT_MARGIN == 0.015
    inside = (20.0, 10.0, 820.0, 470.0)  # 12.72 px (1.5 % of 848) and 7.2 px (1.5 % of 480) need to stay clear
    assert not cut_by_frame(inside, 848, 480)
    for i, edge in enumerate((12.7, 7.19, 848 - 12.7, 480 - 7.19)):  # left, top, right, bottom: at the margin
        box = list(inside)
        box[i] = edge
        assert cut_by_frame(box, 848, 480), i
    assert cut_by_frame((-3.0, 100.0, 200.0, 300.0), 848, 480)  # an unclipped box past the border
    assert not cut_by_frame((12.8, 7.3, 835.2, 472.7), 848, 480)
    assert cut_by_frame(inside, 848, 480, margin=0.05)


def test_a_bunch_running_out_of_the_frame_keeps_depth_and_stalk_but_no_size():
    # The same scene as above, the bunch box's bottom cut by the image border at row 480.
    depth, box = rect_scene(CAM, 0.0, 600.0, 1500.0, 400.0, 600.0, background=5000.0)
    assert box[3] > CAM.height
    cyl, hit = cylinder_scene(CAM, 0.0, 1540.0, 35.0, (0.0, 290.0))
    depth = np.where(hit, cyl, depth).astype(np.float32)
    seen = (box[0], box[1], box[2], float(CAM.height))  # what a detector frames: the part in view
    out = measure_bunches(depth, CAM, [Detection(0, seen, 0.9)], [Detection(1, mask_box(hit), 0.7)])[0]
    assert out.status == "cut_by_frame" and out.size is None
    assert out.depth_mm == pytest.approx(1500.0)
    assert out.stalk is not None and out.stalk.surface_xyz_mm[2] == pytest.approx(1505.0, abs=2.0)
    from yolobanana.record import bunch_record
    from yolobanana.weight import WeightModel

    rec = bunch_record(out, WeightModel.paper())
    assert rec["status"] == "cut_by_frame" and rec["bunch_depth_mm"] == 1500.0
    assert all(rec[k] is None for k in ("h_mm", "w_mm", "P", "S_mm2", "Vp_mm3", "weight_kg"))
    assert rec["stalk_xyz_mm"] is not None
    # Without a stalk, or with one scoring too low, the status stays the bunch's: its size is the more
    # severe loss.
    alone = measure_bunches(depth, CAM, [Detection(0, seen, 0.9)], [])[0]
    assert alone.status == "cut_by_frame"
    low = measure_bunches(depth, CAM, [Detection(0, seen, 0.9)], [Detection(1, mask_box(hit), 0.3)], stalk_conf=0.4)[0]
    assert low.status == "cut_by_frame" and low.stalk is None and low.stalk_score == 0.3


def _sized(h_mm: float, w_mm: float, status: str = "ok"):
    from yolobanana.bunch import BunchMeasurement, BunchSize

    size = BunchSize(1000.0, h_mm, w_mm, 0.6, h_mm * w_mm, w_mm * w_mm * h_mm, 0.0, 0.0, 0.6 * h_mm * w_mm,
                     0.3 * w_mm * w_mm * h_mm)
    return BunchMeasurement((0.0, 0.0, 10.0, 10.0), 0.9, size=size, status=status, depth_mm=1000.0)


def test_a_weight_of_zero_or_less_is_null_with_its_own_status():
    from yolobanana.record import bunch_record
    from yolobanana.weight import WeightModel

    paper = WeightModel.paper()  # W = -2.301 + 0.0233 h + 5.331e-8 Vp
    # A wide, flat box (passes min_bunch_mm on its width): h 60 mm, w 150 mm -> about -0.9 kg.
    assert paper.predict({"h_mm": 60.0, "Vp_mm3": 0.3 * 150.0 ** 2 * 60.0}) < 0
    rec = bunch_record(_sized(60.0, 150.0), paper)
    assert rec["weight_kg"] is None and rec["status"] == "weight_out_of_range"
    assert rec["h_mm"] == 60.0 and rec["w_mm"] == 150.0  # the size stays: only the weight is withheld
    # It outranks the stalk's statuses (a null weight is the larger loss) ...
    assert bunch_record(_sized(60.0, 150.0, "no_stalk"), paper)["status"] == "weight_out_of_range"
    # ... and a bunch-sized box keeps its weight and status.
    big = bunch_record(_sized(800.0, 400.0, "no_stalk"), paper)
    assert big["weight_kg"] == pytest.approx(paper.predict({"h_mm": 800.0, "Vp_mm3": 0.3 * 400.0 ** 2 * 800.0}),
                                             abs=1e-4)
    assert big["status"] == "no_stalk"


def test_too_small_judges_the_larger_side_and_never_a_bunch_without_a_size():
    from yolobanana.record import too_small

    assert too_small({"h_mm": 60.0, "w_mm": 44.0}, 120.0)
    assert not too_small({"h_mm": 60.0, "w_mm": 130.0}, 120.0)  # a wide, flat bunch is still a bunch
    assert not too_small({"h_mm": 60.0, "w_mm": 44.0}, 0.0)
    assert not too_small({"h_mm": None, "w_mm": None}, 120.0)  # no depth: nothing to judge by


def test_sample_frame_stalk_matches_its_analytic_truth():
    """The shipped sample frame: raw 848x480 depth aligned to 1280x720 colour through a rotated,
    translated extrinsic, measured and moved back to the depth camera's frame."""
    from yolobanana.boxes import load_boxes
    from yolobanana.commands.measure import sample_dir
    from yolobanana.frames import load_frame
    from yolobanana.record import measure_frame
    from yolobanana.weight import WeightModel

    folder = sample_dir()
    frame = load_frame(folder)
    truth = json.loads((folder / "truth.json").read_text())["bunches"][0]
    record = measure_frame(
        frame,
        load_boxes(folder / "boxes.json", (frame.intrinsics.width, frame.intrinsics.height)),
        WeightModel.paper(),
    )
    b = record["bunches"][0]
    assert record["camera_frame"] == "depth_camera" and b["status"] == "ok"
    # The sample's raw depth carries ±5 mm stereo noise; aligning it keeps the nearest of the depth
    # pixels whose footprints overlap a colour pixel (as librealsense's rs.align does, SPEC §4.2), which
    # biases a noisy surface ~2-3 mm towards the camera. Hence 3 mm on the points themselves, and the
    # surface-to-axis step (the radius push, free of that bias) to within 1 mm.
    assert np.linalg.norm(np.subtract(b["stalk_xyz_mm"], truth["stalk_surface_xyz_mm"])) < 3.0
    assert np.linalg.norm(np.subtract(b["stalk_axis_xyz_mm"], truth["stalk_axis_xyz_mm"])) < 3.0
    step = np.subtract(b["stalk_axis_xyz_mm"], b["stalk_xyz_mm"])
    true_step = np.subtract(truth["stalk_axis_xyz_mm"], truth["stalk_surface_xyz_mm"])
    assert np.linalg.norm(step - true_step) < 1.0
    # The object plane lies at the front fingers, so h and w come out a little under the true extents.
    assert 0.9 * truth["h_mm"] < b["h_mm"] <= truth["h_mm"]
    assert 0.8 * truth["w_mm"] < b["w_mm"] <= truth["w_mm"]
    assert 0.5 < b["P"] < 0.95
    expected = -2.301 + 0.0233 * b["h_mm"] + 5.331e-8 * b["Vp_mm3"]
    assert b["weight_kg"] == pytest.approx(expected, abs=2e-3)


# ----------------------------------------------------------------------------------------- boxes


def test_box_utilities():
    from yolobanana.boxes import box_center, box_iou, clip_boxes, covered_pixels, parse_boxes, to_pixel

    a = [[0, 0, 10, 10], [5, 5, 15, 15]]
    b = [[0, 0, 10, 10], [20, 20, 30, 30], [0, 0, 5, 20]]
    iou = box_iou(a, b)
    assert iou.shape == (2, 3)
    assert np.allclose(iou, [[1.0, 0.0, 50 / 150], [25 / 175, 0.0, 0.0]])
    assert clip_boxes([-3, -2, 700, 500], 640, 480).tolist() == [0.0, 0.0, 640.0, 480.0]
    # image coordinates: pixel u covers [u, u + 1), its centre is u + 0.5
    assert pixel_slices((10, 5, 20, 8), 640, 480) == (slice(5, 8), slice(10, 20))
    assert pixel_slices((9.6, 4.4, 19.4, 7.6), 640, 480) == (slice(4, 8), slice(10, 19))
    assert covered_pixels((-3.2, 4.4, 700.0, 7.6)) == (-3, 4, 700, 8)  # not clipped: pixel_slices clips
    assert box_center((10, 4, 20, 8)) == (14.5, 5.5)  # the middle of pixels 10..19 and rows 4..7
    assert to_pixel([[0.0, 0.0], [640.0, 480.0]]).tolist() == [[-0.5, -0.5], [639.5, 479.5]]
    assert central_third((0, 0, 30, 60)).tolist() == [10, 20, 20, 40]
    dets = parse_boxes(
        {"boxes": [{"cls": 1, "xyxy": [-20, 5, 30, 40]}, {"cls": "Bunch", "xyxy": [1, 2, 3, 4]}]},
        image_size=(64, 48),
    )
    assert (
        [d.cls for d in dets] == [1, 0] and dets[0].xyxy == (0.0, 5.0, 30.0, 40.0) and dets[0].score == 1.0
    )
    assert dets[1].as_dict() == {"cls": "bunch", "xyxy": [1.0, 2.0, 3.0, 4.0], "score": 1.0}


@pytest.mark.parametrize("box", [(float("nan"), 10, 100, 200), (10, 10, float("inf"), 200), (1, 2, 3)])
def test_a_detection_with_a_non_finite_or_short_box_is_refused_with_its_coordinates(box):
    from yolobanana.boxes import Detection

    with pytest.raises(InputError, match=r"bunch box must be four finite pixel coordinates, got \("):
        Detection(0, box)
    with pytest.raises(InputError, match="class must be 0 .bunch. or 1 .stalk., got 2"):
        Detection(2, (1, 2, 3, 4))

"""Labels and truth agree with the rendered images and with the runtime's camera geometry."""

from __future__ import annotations

import json

import cv2
import numpy as np
import pytest

from yolobanana.accuracy import distance_to_polyline
from yolobanana.camera import Extrinsics, Intrinsics, align_depth_to_color
from yolobanana.frames import read_frame_folder


def _frames(dataset):
    return sorted((dataset / "frames").iterdir())


def _calib(folder):
    c = json.loads((folder / "calibration.json").read_text())
    return (
        Intrinsics.from_dict(c["depth_intrinsics"]),
        Intrinsics.from_dict(c["color_intrinsics"]),
        Extrinsics.from_dict(c["depth_to_color"]),
    )


def _mask_box(mask):
    ys, xs = np.nonzero(mask)
    return [int(xs.min()), int(ys.min()), int(xs.max()) + 1, int(ys.max()) + 1]


def test_every_box_is_its_mask_extent(dataset):
    n_boxes = 0
    for folder in _frames(dataset):
        inst = cv2.imread(str(folder / "instances.png"), cv2.IMREAD_UNCHANGED)
        assert inst.dtype == np.uint16 and inst.shape == (180, 320)
        truth = json.loads((folder / "truth.json").read_text())
        ids = set(np.unique(inst).tolist()) - {0}
        listed = set()
        for b in truth["bunches"]:
            for key, iid in (("box", b["instance_id"]), ("stalk_box", b["stalk_instance_id"])):
                listed.add(iid)
                if b[key] is None:
                    assert not (inst == iid).any()
                else:
                    assert b[key] == _mask_box(inst == iid)
                    n_boxes += 1
            assert b["ignore"] == (b["visible_fraction"] < 0.2)
            assert 0.0 <= b["visible_fraction"] <= 1.0
        assert ids <= listed  # every id in the mask is described in truth.json
    assert n_boxes >= 4


@pytest.mark.parametrize("u_left", [32.0, 48.0, -16.0])
def test_solo_pixel_counts_split_the_amodal_area_at_the_image_border(u_left):
    """A flat 64 × 32 px rectangle facing a 64×48 camera, its columns from ``u_left``, its rows inside the
    image: the part inside is the share of its columns in [0, 64)."""
    from yolobanana.camera import Extrinsics, Intrinsics
    from yolobanana.data_synth.render import solo_pixel_counts

    cam = Intrinsics(64, 48, 50.0, 50.0, 32.0, 24.0)
    z, mm_per_px = 1000.0, 1000.0 / 50.0
    x0, x1, half_h = (u_left - 32.0) * mm_per_px, (u_left + 32.0) * mm_per_px, 16 * mm_per_px
    verts = np.array([[x0, -half_h, z], [x1, -half_h, z], [x1, half_h, z], [x0, half_h, z]])
    amodal, in_frame = solo_pixel_counts(verts, np.array([[0, 1, 2], [0, 2, 3]]), cam, Extrinsics.identity())
    inside_cols = min(64.0, u_left + 64) - max(0.0, u_left)
    assert amodal == pytest.approx(64 * 32, rel=0.07)
    assert in_frame / amodal == pytest.approx(inside_cols / 64, abs=0.04)


def test_visible_fraction_is_the_in_frame_part_less_the_occlusion(dataset):
    """``visible ≈ in_frame · (1 − occlusion)`` for every object seen, a bunch cut by the border has
    ``in_frame_fraction`` below 1, and the truth keeps the two causes apart."""
    cut = seen = 0
    for folder in _frames(dataset):
        truth = json.loads((folder / "truth.json").read_text())
        for b in truth["bunches"]:
            for pre in ("", "stalk_"):
                vf, inf, occ = (b[f"{pre}{k}"] for k in ("visible_fraction", "in_frame_fraction", "occlusion_fraction"))
                if inf is None:
                    assert occ is None and vf == 0.0
                    continue
                seen += 1
                assert 0.0 < inf <= 1.0 and 0.0 <= occ < 1.0
                if occ > 0:  # (0 is clamped: the sampled area can fall a little short of the visible pixels)
                    assert vf == pytest.approx(inf * (1.0 - occ), abs=2e-4)
                box = b["box" if not pre else "stalk_box"]
                if not pre and (box[0] == 0 or box[1] == 0 or box[2] == 320 or box[3] == 180):
                    cut += inf < 0.99
    assert seen >= 8 and cut >= 1


def test_stalk_points_project_into_the_stalk_box(dataset):
    # A labelled stalk's points project into its box (±1 px). A stalk flagged ignore may be a sliver
    # (a leaf hides the rest): its centreline can then lie behind the leaf, up to the stalk's projected
    # radius outside the visible box, and only that bound holds.
    checked = strict = 0
    for folder in _frames(dataset):
        _, color, d2c = _calib(folder)
        truth = json.loads((folder / "truth.json").read_text())
        for b in truth["bunches"]:
            if b["stalk_box"] is None:
                assert b["stalk_surface_xyz_mm"] is None and b["stalk_axis_xyz_mm"] is None
                assert b["stalk_centreline_xyz_mm"] is None
                continue
            x1, y1, x2, y2 = b["stalk_box"]
            surf = np.array(b["stalk_surface_xyz_mm"])
            axis = np.array(b["stalk_axis_xyz_mm"])
            in_color = d2c.apply(axis[None])[0]
            slack = 1.0 if not b["stalk_ignore"] else 1.0 + b["stalk_radius_mm"] * max(color.fx, color.fy) / (
                in_color[2] - b["stalk_radius_mm"])
            strict += not b["stalk_ignore"]
            for p in (surf, axis):
                u, v = color.project(d2c.apply(p[None]))[0]
                assert x1 - slack <= u <= x2 + slack and y1 - slack <= v <= y2 + slack
            # the axis lies behind the surface on the same ray from the depth camera, at least a radius
            # (r / cos of the stalk's tilt toward the camera)
            gap = np.linalg.norm(axis - surf)
            assert gap >= 0.999 * b["stalk_radius_mm"] and np.linalg.norm(surf) < np.linalg.norm(axis)
            ray = axis / np.linalg.norm(axis)
            assert np.linalg.norm(np.cross(ray, surf / np.linalg.norm(surf))) < 1e-3
            # the axis point lies on the stalk's centreline, the surface point about a radius off it (on the
            # cylinder about the centreline's tangent at the axis point; the curve bends off that tangent
            # by a few mm over the surface point's offset along it)
            line = np.array(b["stalk_centreline_xyz_mm"])
            assert line.shape == (14, 3)
            assert distance_to_polyline(axis, line) < 0.2  # both rounded
            assert distance_to_polyline(surf, line) == pytest.approx(b["stalk_radius_mm"], rel=0.1)
            checked += 1
    assert checked >= 2 and strict >= 2


def test_weight_truth_is_physical(dataset):
    for folder in _frames(dataset):
        for b in json.loads((folder / "truth.json").read_text())["bunches"]:
            w = 1e-6 * (
                b["finger_volume_mm3"] * b["finger_density_g_cm3"] + b["rachis_volume_mm3"] * b["rachis_density_g_cm3"]
            )
            assert b["weight_kg"] == pytest.approx(w, rel=1e-4)
            assert 72 * 0.6 <= b["fingers"] <= 12 * 22 and 0.55e3 <= b["h_mm"] <= 1.6e3


def _alignment_errors(f, extr):
    """(fraction of shared pixels on a wrong surface, median |diff| mm on locally smooth surfaces)."""
    aligned = align_depth_to_color(f.depth, f.camera.depth, f.camera.color, extr).astype(float)
    direct = f.color_z_mm
    fin = np.isfinite(direct) & (direct < 6000)
    dz = np.where(fin, direct, 0).astype(np.float32)
    k = np.ones((5, 5), np.uint8)
    smooth = fin & ((cv2.dilate(dz, k) - cv2.erode(dz, k)) < 0.01 * dz)
    both = (aligned > 0) & fin
    diff = np.abs(aligned - direct)
    return (
        float(np.mean(diff[both] > 0.05 * direct[both])),
        float(np.median(diff[both & smooth])),
        both.mean(),
    )


def test_raw_depth_aligned_by_the_runtime_matches_depth_rendered_in_colour(clean_frames):
    """Raw depth (noise off) mapped by yolobanana.camera.align_depth_to_color agrees with the z the colour
    camera's own rays hit: differences come only from each depth pixel's footprint being painted at one
    depth (sloped surfaces) and from 1 mm quantisation; a wrong extrinsic would put many pixels on the
    wrong surface."""
    for f in clean_frames:
        gross, smooth_median, coverage = _alignment_errors(f, f.camera.depth_to_color)
        assert coverage > 0.3
        assert gross < 0.04
        assert smooth_median < 3.0
        e = f.camera.depth_to_color
        wrong = Extrinsics(e.rotation, -e.translation_mm)  # the sign error this test must catch
        gross_bad, smooth_bad, _ = _alignment_errors(f, wrong)
        assert gross_bad > 1.8 * gross and smooth_bad > 1.5 * smooth_median


def test_h_w_agree_with_the_aligned_depth_of_a_visible_bunch(clean_frames):
    checked = 0
    for f in clean_frames:
        aligned = align_depth_to_color(f.depth, f.camera.depth, f.camera.color, f.camera.depth_to_color)
        for b in f.truth["bunches"]:
            if b["visible_fraction"] < 0.9 or b["box"] is None:
                continue
            x1, y1, x2, y2 = b["box"]
            if x1 == 0 or y1 == 0 or x2 == f.camera.color.width or y2 == f.camera.color.height:
                continue  # cut by the image border
            mask = (f.instances == b["instance_id"]) & (aligned > 0)
            if mask.sum() < 200:
                continue  # far and small (or beyond the depth range): too few depth pixels to measure
            v, u = np.nonzero(mask)
            z = aligned[v, u].astype(float)
            # mask pixels at the silhouette can carry the background's depth (a depth pixel's footprint
            # straddles the edge): keep the bunch's depth range, as the paper's effective-pixel search does
            keep = np.abs(z - np.median(z)) < 0.6 * b["w_mm"]
            u, v = u[keep], v[keep]
            pts = f.camera.color.deproject(np.stack([u, v], 1).astype(float), aligned[v, u].astype(float))
            pts = f.camera.depth_to_color.inverse().apply(pts)  # into the depth camera frame
            w = np.ptp(pts[:, 0])
            h = np.ptp(pts[:, 1])
            assert w == pytest.approx(b["w_mm"], rel=0.12)
            assert h == pytest.approx(b["h_mm"], rel=0.08)
            checked += 1
    assert checked >= 1


def test_frame_folder_is_a_valid_runtime_input(dataset):
    folder = _frames(dataset)[0]
    frame = read_frame_folder(folder)
    assert frame.color.shape == (180, 320, 3) and frame.depth.shape == (180, 320)
    raw = cv2.imread(str(folder / "depth.png"), cv2.IMREAD_UNCHANGED)
    assert raw.dtype == np.uint16 and raw.shape == (120, 212)
    assert (frame.depth > 0).mean() > 0.2


def test_ray_cylinder_entry_is_one_radius_in_front_of_a_crossing_stalk():
    from yolobanana.data_synth.frame import ray_cylinder_entry

    axis = np.array([100.0, -300.0, 1500.0])
    u = axis / np.linalg.norm(axis)
    perp = np.cross(u, [1.0, 0.0, 0.0])
    perp /= np.linalg.norm(perp)
    surf = ray_cylinder_entry(axis, perp, 40.0)
    assert np.allclose(surf, axis - 40.0 * u, atol=1e-9)
    # tilted by 50 degrees toward the ray: the entry is r / cos(50 deg) in front of the axis
    tilt = np.radians(50)
    t = np.cos(tilt) * perp + np.sin(tilt) * u
    surf = ray_cylinder_entry(axis, t, 40.0)
    assert np.linalg.norm(axis - surf) == pytest.approx(40.0 / np.cos(tilt), rel=1e-9)
    assert np.linalg.norm(np.cross(surf, u)) < 1e-9

"""Frame input: frame folders (aligned on load), sequences, Open3D RGB-D folders, RealSense bags, errors."""

from __future__ import annotations

import json
import shutil

import cv2
import numpy as np
import pytest

from yolobanana.camera import Extrinsics, Intrinsics, align_depth_to_color
from yolobanana.commands.measure import sample_dir
from yolobanana.errors import InputError
from yolobanana.frames import (
    Calibration,
    Frame,
    FrameError,
    frame_key,
    load_frame,
    load_frames,
    read_color,
    read_color_depth,
    read_depth,
)

DEPTH_INTR = Intrinsics(80, 60, 70.0, 70.0, 39.5, 29.5, "brown_conrady")
COLOR_INTR = Intrinsics(96, 72, 90.0, 90.5, 47.2, 35.9, "inverse_brown_conrady")
SHIFT = Extrinsics(np.eye(3), np.array([15.0, 0.0, 0.5]))


def scene(seed=0):
    rng = np.random.default_rng(seed)
    depth = np.full(DEPTH_INTR.shape, 1500, dtype=np.uint16)
    depth[20:40, 25:55] = 900
    depth[rng.random(depth.shape) < 0.02] = 0
    color = rng.integers(0, 255, size=(*COLOR_INTR.shape, 3), dtype=np.uint8)
    return color, depth


def write_frame(folder, color, depth, calib, color_name="color.png"):
    folder.mkdir(parents=True, exist_ok=True)
    cv2.imwrite(str(folder / color_name), cv2.cvtColor(color, cv2.COLOR_RGB2BGR))
    cv2.imwrite(str(folder / "depth.png"), depth)
    (folder / "calibration.json").write_text(json.dumps(calib))
    return folder


def raw_calibration(depth_intr=DEPTH_INTR, color_intr=COLOR_INTR, extr=SHIFT, scale=0.001):
    return {
        "depth_scale": scale,
        "depth_intrinsics": depth_intr.to_dict(),
        "color_intrinsics": color_intr.to_dict(),
        "depth_to_color": extr.to_dict(),
    }


def test_frame_folder_is_aligned_on_load(tmp_path):
    color, depth = scene()
    folder = write_frame(tmp_path / "f", color, depth, raw_calibration())
    frame = load_frame(folder)
    assert isinstance(frame, Frame)
    assert frame.color.shape == (72, 96, 3) and frame.color.dtype == np.uint8
    assert np.array_equal(frame.color, color)  # PNG is lossless; RGB order kept
    assert frame.depth.shape == (72, 96) and frame.depth.dtype == np.uint16
    expected = align_depth_to_color(depth, DEPTH_INTR, COLOR_INTR, SHIFT, 0.001)
    assert np.array_equal(frame.depth, expected)
    assert frame.intrinsics == COLOR_INTR and frame.depth_scale == 0.001
    assert frame.depth_to_color == SHIFT and frame.camera_frame == "depth_camera"
    assert frame.source == str(folder)
    # Output points go back to the depth camera's frame: p_d = R^T (p_c - t).
    assert np.allclose(frame.to_depth_camera([[15.0, 0.0, 1000.5]]), [[0.0, 0.0, 1000.0]])


def test_aligned_frame_folder_needs_only_colour_intrinsics(tmp_path):
    vv, uu = np.mgrid[0:72, 0:96]
    color = np.stack([uu * 2, vv * 3, np.full_like(uu, 200)], axis=-1).astype(np.uint8)  # smooth: JPEG-able
    depth = np.full(COLOR_INTR.shape, 1234, dtype=np.uint16)
    calib = {"aligned": True, "depth_scale": 0.00025, "color_intrinsics": COLOR_INTR.to_dict()}
    frame = load_frame(write_frame(tmp_path / "f", color, depth, calib, "color.jpg"))
    assert np.array_equal(frame.depth, depth) and frame.depth_scale == 0.00025
    assert frame.depth_mm[0, 0] == pytest.approx(308.5)
    assert frame.depth_to_color is None and frame.camera_frame == "color_camera"
    assert np.abs(frame.color.astype(int) - color).mean() < 3  # JPEG, lossy; RGB order kept


def test_aligned_frame_folder_with_extrinsics_reports_depth_camera_points(tmp_path):
    depth = np.full(COLOR_INTR.shape, 1000, dtype=np.uint16)
    color = np.zeros((*COLOR_INTR.shape, 3), np.uint8)
    calib = {"aligned": True, "depth_scale": 0.001, "color_intrinsics": COLOR_INTR.to_dict(),
             "depth_to_color": SHIFT.to_dict()}
    frame = load_frame(write_frame(tmp_path / "f", color, depth, calib))
    assert frame.depth_to_color == SHIFT and frame.camera_frame == "depth_camera"
    assert np.allclose(frame.to_depth_camera([[15.0, 0.0, 1000.5]]), [[0.0, 0.0, 1000.0]])


def test_sequence_of_frame_folders_in_sorted_order(tmp_path):
    for i in (2, 0, 1):
        color, depth = scene(seed=i)
        write_frame(tmp_path / "seq" / f"{i:06d}", color, depth, raw_calibration())
    (tmp_path / "seq" / "notes.txt").write_text("ignored")
    frames = list(load_frames(tmp_path / "seq"))
    assert [f.index for f in frames] == [0, 1, 2]
    assert [f.source.rsplit("/", 1)[1] for f in frames] == ["000000", "000001", "000002"]
    for i, f in enumerate(frames):
        assert np.array_equal(f.color, scene(seed=i)[0])


def test_a_bad_frame_in_a_sequence_can_be_skipped(tmp_path):
    for i in range(3):
        color, depth = scene(seed=i)
        write_frame(tmp_path / "seq" / f"{i:06d}", color, depth, raw_calibration())
    (tmp_path / "seq" / "000001" / "depth.png").write_bytes(b"\x89PNG\r\n\x1a\nbroken")
    got = list(load_frames(tmp_path / "seq", errors="yield"))
    assert [type(g).__name__ for g in got] == ["Frame", "FrameError", "Frame"]
    assert isinstance(got[1], FrameError) and "truncated" in str(got[1].error)
    with pytest.raises(InputError, match="truncated"):
        list(load_frames(tmp_path / "seq"))
    # A resumed batch names the frames it has: they are not read (the broken one raises nothing).
    rest = list(load_frames(tmp_path / "seq", skip={frame_key(got[1].source), frame_key(got[0].source)}))
    assert [(f.source, f.index) for f in rest] == [(got[2].source, 2)]


def test_frame_key_is_one_for_every_spelling_of_a_frames_path(tmp_path, monkeypatch):
    (tmp_path / "a" / "f").mkdir(parents=True)
    monkeypatch.chdir(tmp_path)
    assert frame_key("a/f") == frame_key("./a/../a/f/") == frame_key(str(tmp_path / "a" / "f"))
    assert frame_key("a/rec.bag#3") == frame_key(str(tmp_path / "a" / "rec.bag") + "#3") != frame_key("a/rec.bag#4")
    assert frame_key("a/f#3") == frame_key(str(tmp_path / "a" / "f#3"))  # '#' only splits a bag's frame off


def test_open3d_folder_with_intrinsic_json(tmp_path):
    color, _ = scene()
    depth = np.full(COLOR_INTR.shape, 2000, dtype=np.uint16)
    for sub in ("color", "depth"):
        (tmp_path / sub).mkdir()
    for i in range(2):
        cv2.imwrite(str(tmp_path / "color" / f"{i:05d}.png"), cv2.cvtColor(color, cv2.COLOR_RGB2BGR))
        cv2.imwrite(str(tmp_path / "depth" / f"{i:05d}.png"), depth + i)
    k = [90.0, 0, 0, 0, 90.5, 0, 47.2, 35.9, 1]  # column-major, as Open3D writes it
    (tmp_path / "intrinsic.json").write_text(
        json.dumps({"width": 96, "height": 72, "intrinsic_matrix": k, "depth_scale": 4000.0})
    )
    frames = list(load_frames(tmp_path))
    assert len(frames) == 2 and frames[1].depth[0, 0] == 2001
    assert frames[0].intrinsics == Intrinsics(96, 72, 90.0, 90.5, 47.2, 35.9)
    assert frames[0].depth_scale == pytest.approx(1 / 4000.0)  # Open3D's depth_scale is units per metre
    # images named alike pair by name: one depth image missing and another added is refused, not shifted
    (tmp_path / "depth" / "00001.png").rename(tmp_path / "depth" / "00007.png")
    with pytest.raises(InputError, match="pair by name, and 2 have no partner of the same name in the other "
                                         "folder: 00001, 00007"):
        load_frames(tmp_path)
    # named otherwise (say by timestamps of two clocks), they pair in sorted order, as Open3D pairs them
    for sub, stamps in (("color", ("1.000", "1.033")), ("depth", ("1.002", "1.035"))):
        for old, new in zip(sorted((tmp_path / sub).iterdir()), stamps, strict=True):
            old.rename(old.with_name(new + ".png"))
    assert [f.depth[0, 0] for f in load_frames(tmp_path)] == [2000, 2001]


def test_open3d_image_folder_finds_its_camera_json_one_level_up_or_says_where_it_looked(tmp_path):
    """Open3D's test data keeps camera_primesense.json beside RGBD/: pointed at RGBD/ itself, the loader
    looks in the parent too."""
    color, _ = scene()
    images = tmp_path / "RGBD"
    for sub in ("color", "depth"):
        (images / sub).mkdir(parents=True)
    cv2.imwrite(str(images / "color" / "00000.png"), cv2.cvtColor(color, cv2.COLOR_RGB2BGR))
    cv2.imwrite(str(images / "depth" / "00000.png"), np.full(COLOR_INTR.shape, 1500, dtype=np.uint16))
    with pytest.raises(InputError, match=r"no intrinsic.json \(or other JSON with 'intrinsic_matrix'\) beside color/ "
                                         r"and depth/ or one folder up"):
        list(load_frames(images))
    (tmp_path / "notes.json").write_text(json.dumps({"intrinsic": "not this one"}))
    (tmp_path / "camera.json").write_text(json.dumps(
        {"width": 96, "height": 72, "intrinsic_matrix": [90.0, 0, 0, 0, 90.0, 0, 47.5, 35.5, 1]}))
    for where in (images, tmp_path):  # the image folder itself, or the folder holding it
        frames = list(load_frames(where))
        assert len(frames) == 1 and frames[0].intrinsics == Intrinsics(96, 72, 90.0, 90.0, 47.5, 35.5)
        assert frames[0].depth[0, 0] == 1500 and frames[0].depth_scale == pytest.approx(0.001)


def test_real_open3d_rgbd_folder_matches_open3d_point_cloud(real_data):
    """load_frames + deproject against Open3D's PointCloud.create_from_rgbd_image, point for point."""
    o3d = pytest.importorskip("open3d")
    root = real_data / "open3d-rgbd"
    frames = list(load_frames(root))
    assert len(frames) == 5
    intr = o3d.io.read_pinhole_camera_intrinsic(str(root / "camera_primesense.json"))
    for frame, name in zip(frames[:2], ("00000", "00001"), strict=True):
        color = o3d.io.read_image(str(root / "RGBD" / "color" / f"{name}.jpg"))
        depth = o3d.io.read_image(str(root / "RGBD" / "depth" / f"{name}.png"))
        assert np.array_equal(np.asarray(depth), frame.depth)
        rgbd = o3d.geometry.RGBDImage.create_from_color_and_depth(
            color, depth, depth_scale=1000.0, depth_trunc=1e9, convert_rgb_to_intensity=False
        )
        pcd = o3d.geometry.PointCloud.create_from_rgbd_image(rgbd, intr)
        ours, ours_rgb = frame.point_cloud()
        theirs = np.asarray(pcd.points) * 1000.0
        assert ours.shape == theirs.shape and len(ours) > 200_000
        assert np.abs(ours - theirs).max() < 1e-3  # mm; Open3D works in float32 depth
        assert np.abs(ours_rgb / 255.0 - np.asarray(pcd.colors)).max() < 1e-6


def test_real_bag_gives_plausible_aligned_depth(real_data):
    pytest.importorskip("open3d")
    frames = list(load_frames(real_data / "librealsense-d435" / "single_depth_color_640x480.bag"))
    assert len(frames) >= 1
    f = frames[0]
    assert f.color.shape == (480, 640, 3) and f.depth.shape == (480, 640) and f.depth.dtype == np.uint16
    assert f.intrinsics.fx == pytest.approx(613.2036743, abs=1e-4)  # the colour stream's (SOURCE.txt)
    assert f.intrinsics.ppy == pytest.approx(239.1829987, abs=1e-4)
    assert f.depth_scale == pytest.approx(0.001, rel=1e-6)
    valid = f.depth > 0
    assert 0.85 < valid.mean() < 1.0
    # The raw recording's median valid depth is about 1.47 m; aligned to colour it stays close.
    assert 1300 < np.median(f.depth[valid]) < 1700
    assert f.source.endswith(".bag#0")


def _bag_readers_starting_empty(o3d, monkeypatch, empty):
    """Make Open3D's bag reader deliver no frame in its first ``empty`` playbacks (as on a busy CPU)."""
    real, opened = o3d.t.io.RSBagReader, []

    class Reader:
        def __init__(self):
            self._real, self._empty = real(), len(opened) < empty
            opened.append(self)

        def open(self, path):
            return self._real.open(path)

        @property
        def metadata(self):
            return self._real.metadata

        def is_eof(self):
            return self._empty or self._real.is_eof()

        def next_frame(self):
            return self._real.next_frame()

        def close(self):
            self._real.close()

    monkeypatch.setattr(o3d.t.io, "RSBagReader", Reader)
    return opened


@pytest.mark.parametrize("empty", [1, 2])
def test_bag_playback_that_delivers_nothing_is_played_again(real_data, monkeypatch, empty):
    o3d = pytest.importorskip("open3d")
    opened = _bag_readers_starting_empty(o3d, monkeypatch, empty)
    frames = list(load_frames(real_data / "librealsense-d435" / "single_depth_color_640x480.bag"))
    assert len(frames) == 1 and frames[0].source.endswith(".bag#0")
    assert len(opened) == empty + 1


def test_bag_that_never_delivers_a_frame_fails_after_three_playbacks(real_data, monkeypatch):
    o3d = pytest.importorskip("open3d")
    opened = _bag_readers_starting_empty(o3d, monkeypatch, 99)
    with pytest.raises(InputError, match=r"bag holds no synchronised colour and depth frames \(3 playbacks\)"):
        list(load_frames(real_data / "librealsense-d435" / "single_depth_color_640x480.bag"))
    assert len(opened) == 3


# ------------------------------------------------------------------------------------------ errors


def test_errors_name_the_file_and_the_problem(tmp_path):
    color, depth = scene()
    good = write_frame(tmp_path / "good", color, depth, raw_calibration())

    def broken(name, edit):
        folder = tmp_path / name
        shutil.copytree(good, folder)
        edit(folder)
        return folder

    cases = [
        (
            broken("trunc", lambda f: (f / "depth.png").write_bytes((f / "depth.png").read_bytes()[:300])),
            "depth.png",
            "truncated",
        ),
        (
            broken("eight", lambda f: cv2.imwrite(str(f / "depth.png"), (depth // 8).astype(np.uint8))),
            "depth.png",
            "8-bit",
        ),
        (broken("size", lambda f: cv2.imwrite(str(f / "depth.png"), depth[:50])), "depth.png", "80x50"),
        (
            broken("keys", lambda f: (f / "calibration.json").write_text('{"depth_scale": 0.001}')),
            "calibration.json",
            "missing key",
        ),
        (
            broken(
                "nan",
                lambda f: (f / "calibration.json").write_text(
                    json.dumps(raw_calibration()).replace('"fx": 70.0', '"fx": NaN')
                ),
            ),
            "calibration.json",
            "finite",
        ),
        (
            broken(
                "neg",
                lambda f: (f / "calibration.json").write_text(
                    json.dumps(raw_calibration()).replace('"fy": 70.0', '"fy": -70.0')
                ),
            ),
            "calibration.json",
            "positive",
        ),
        (broken("nodepth", lambda f: (f / "depth.png").unlink()), "nodepth", "missing depth.png"),
    ]
    for folder, where, problem in cases:
        with pytest.raises(InputError) as err:
            list(load_frames(folder))
        assert where in str(err.value) and problem in str(err.value), str(err.value)
    (tmp_path / "empty").mkdir()
    with pytest.raises(InputError, match="empty"):
        load_frames(tmp_path / "empty")
    (tmp_path / "x.txt").write_text("hi")
    with pytest.raises(InputError, match="unknown input file kind '.txt'"):
        load_frames(tmp_path / "x.txt")
    with pytest.raises(InputError, match="no such file"):
        load_frames(tmp_path / "missing")


def test_read_depth_checks_png_integrity(tmp_path):
    path = tmp_path / "d.png"
    cv2.imwrite(str(path), np.full((10, 10), 7, dtype=np.uint16))
    data = bytearray(path.read_bytes())
    assert read_depth(path)[0, 0] == 7
    data[40] ^= 0xFF  # flip a byte inside a chunk
    path.write_bytes(bytes(data))
    with pytest.raises(InputError, match="damaged|truncated"):
        read_depth(path)


def test_colour_and_depth_decoded_together_equal_the_separate_reads_and_keep_their_errors(tmp_path):
    color, depth = scene(3)
    folder = write_frame(tmp_path / "f", color, depth, raw_calibration())
    got_color, got_depth = read_color_depth(folder / "color.png", folder / "depth.png")
    np.testing.assert_array_equal(got_color, read_color(folder / "color.png"))
    np.testing.assert_array_equal(got_depth, depth)
    for name in ("bad_color.png", "bad_depth.png"):
        (tmp_path / name).write_bytes(b"\x89PNG\r\n\x1a\n")
    with pytest.raises(InputError, match="bad_depth.png: PNG is truncated"):
        read_color_depth(folder / "color.png", tmp_path / "bad_depth.png")
    with pytest.raises(InputError, match="bad_color.png: PNG is truncated"):  # both bad: the colour one is named
        read_color_depth(tmp_path / "bad_color.png", tmp_path / "bad_depth.png")
    with pytest.raises(InputError, match="colour image not found"):
        read_color_depth(tmp_path / "missing.png", folder / "depth.png")


def test_a_folder_without_frames_lists_what_it_found_and_points_into_a_synth_set(tmp_path):
    (tmp_path / "notes").mkdir()
    (tmp_path / "a.txt").write_text("x")
    with pytest.raises(InputError, match=r"no frames: not a frame folder .* \(found: a.txt, notes\)$"):
        load_frames(tmp_path)
    # the root of a 'yolobanana synth' set: its frames are one folder down
    shutil.copytree(sample_dir(), tmp_path / "frames" / "000000")
    (tmp_path / "dataset.json").write_text("{}")
    with pytest.raises(InputError, match="a 'yolobanana synth' set keeps its RGB-D frames in .*frames$"):
        load_frames(tmp_path)
    assert len(list(load_frames(tmp_path / "frames"))) == 1


def test_load_frames_and_calibration_take_one_path():
    with pytest.raises(InputError, match="load_frames takes one path .* got list"):
        load_frames(["a", "b"])
    with pytest.raises(InputError, match="got int"):
        load_frames(42)
    with pytest.raises(InputError, match="Calibration.load takes a path .* got NoneType"):
        Calibration.load(None)

"""Registration on the real Open3D pair, the synthetic sucker pipeline, the CLI and its errors."""

from __future__ import annotations

import json

import numpy as np
import pytest

from yolobanana.cli import main
from yolobanana.errors import InputError
from yolobanana.sucker.cloud import read_cloud, write_cloud
from yolobanana.sucker.register import evaluate, random_pose, register, rotation_angle_deg, transform
from yolobanana.sucker.synthetic import synthetic_sucker


@pytest.fixture(scope="module")
def room_pair(real_data):
    d = real_data / "open3d-rgbd" / "pointclouds"
    if not (d / "cloud_bin_0.pcd").is_file():
        pytest.skip("cloud_bin pair absent")
    return read_cloud(d / "cloud_bin_0.pcd"), read_cloud(d / "cloud_bin_1.pcd"), d


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_real_pair_registers_back(room_pair, seed):
    target, source, _ = room_pair
    moved = random_pose(np.random.default_rng(seed), 30.0, 500.0)
    r = register(transform(source, moved), target, voxel=30.0, seed=seed)
    err = r.transformation @ moved  # identity when the stored alignment is recovered
    assert rotation_angle_deg(err[:3, :3]) < 2.0
    assert np.linalg.norm(err[:3, 3]) < 30.0
    fitness, _ = evaluate(transform(source, moved), target, r.transformation, 50.0)
    assert fitness >= 0.7


def test_registration_repeats_with_seed(room_pair):
    target, source, _ = room_pair
    moved = random_pose(np.random.default_rng(5), 30.0, 500.0)
    a = register(transform(source, moved), target, voxel=30.0, seed=7)
    b = register(transform(source, moved), target, voxel=30.0, seed=7)
    # Open3D's RANSAC runs threads: seeded runs agree to ICP precision, not bit for bit
    d = a.transformation @ np.linalg.inv(b.transformation)
    assert rotation_angle_deg(d[:3, :3]) < 0.1 and np.linalg.norm(d[:3, 3]) < 1.0


@pytest.fixture(scope="module")
def sucker():
    return synthetic_sucker(2)


def test_visible_leaf_area_bounds(sucker):
    """The area in view is at most the truth, grows with the second camera, and exceeds the area of
    the leaf triangles the Kinect's own rays happen to hit."""
    from yolobanana.sucker.synthetic import SuckerSample, triangle_areas, visible_leaf_area

    t = sucker.truth
    both = visible_leaf_area(sucker, supersample=2)
    front = visible_leaf_area(SuckerSample(t, sucker.views[:1]), supersample=2)
    assert front < both <= t.leaf_area
    first = len(t.plant.triangles) - sum(len(m.triangles) for m in t.leaves)
    ids = np.unique(np.concatenate([v.triangle[v.triangle >= first] for v in sucker.views]))
    ids = ids[ids < len(t.plant.triangles)]
    assert triangle_areas(t.plant.vertices, t.plant.triangles[ids]).sum() < both


def test_synthetic_is_repeatable():
    a, b = synthetic_sucker(9, views=1), synthetic_sucker(9, views=1)
    assert np.array_equal(a.views[0].points, b.views[0].points)
    assert 30.0 <= a.truth.params["base_diameter"] <= 80.0
    assert 3 <= a.truth.n_leaves <= 8


def test_read_cloud_errors(tmp_path):
    with pytest.raises(InputError, match="no such file"):
        read_cloud(tmp_path / "missing.ply")
    with pytest.raises(InputError, match="unsupported point-cloud extension"):
        read_cloud(tmp_path / "x.xyz")
    bad = tmp_path / "empty.ply"
    bad.write_text("ply\nformat ascii 1.0\nelement vertex 0\nproperty float x\nproperty float y\n"
                   "property float z\nend_header\n")
    with pytest.raises(InputError, match="empty"):
        read_cloud(bad)


def test_read_write_round_trip_units(tmp_path):
    pts = np.random.default_rng(0).uniform(-1000, 1000, (100, 3))
    write_cloud(tmp_path / "a.ply", pts, units="m")
    assert np.allclose(read_cloud(tmp_path / "a.ply"), pts, atol=1e-3)  # auto: metres -> mm
    write_cloud(tmp_path / "b.pcd", pts)
    assert np.allclose(read_cloud(tmp_path / "b.pcd", "mm"), pts, atol=1e-3)


@pytest.mark.slow
def test_cli_synthetic_json_and_plot(tmp_path, capsys):
    """The whole pipeline on a synthetic front/back pair, through the CLI."""
    out = tmp_path / "s.ply"
    rc = main(["sucker", "--synthetic", str(out), "--seed", "2", "--json", "--plot", str(tmp_path / "fig")])
    assert rc == 0
    res = json.loads(capsys.readouterr().out)
    truth = json.loads((tmp_path / "s.truth.json").read_text())
    # the two views register to the known pose (written clouds read back), and the measures agree
    err = np.asarray(res["registration"]["transformation"]) @ np.linalg.inv(truth["pose_back_to_front"])
    assert rotation_angle_deg(err[:3, :3]) < 2.0
    assert np.linalg.norm(err[:3, 3]) < 20.0
    assert res["registration"]["fitness"] > 0.5
    assert abs(res["height_mm"] - truth["height_mm"]) / truth["height_mm"] < 0.05
    assert abs(res["stem_diameter_mm"] - truth["stem_diameter_mm"]) / truth["stem_diameter_mm"] < 0.10
    assert 0.7 * truth["leaf_area_mm2"] < res["leaf_area_mm2"] < 1.05 * truth["leaf_area_mm2"]
    assert res["leaf_area_mesh_mm2"] > 0
    assert (tmp_path / "fig" / "s.sucker.png").stat().st_size > 10000
    assert (tmp_path / "s_back.ply").is_file()


def test_cli_errors(tmp_path, capsys):
    assert main(["sucker", str(tmp_path / "nope.pcd")]) == 2
    assert "nope.pcd: no such file" in capsys.readouterr().err
    assert main(["sucker", str(tmp_path / "a.obj")]) == 2
    assert "unsupported point-cloud extension" in capsys.readouterr().err


def test_cli_on_real_rooms(room_pair, capsys):
    _, _, d = room_pair
    assert main(["sucker", str(d / "cloud_bin_0.pcd"), str(d / "cloud_bin_1.pcd"), "--json"]) == 1
    res = json.loads(capsys.readouterr().out)
    assert res["registration"]["fitness"] > 0.7
    assert res["notes"] and not res["found"]  # not a sucker: says so instead of inventing numbers


def test_import_does_not_pull_open3d():
    from tests.helpers.blocked import run_blocked

    r = run_blocked("import yolobanana, yolobanana.sucker, yolobanana.commands.sucker\nprint('ok')")
    assert r.returncode == 0 and "ok" in r.stdout, r.stderr


def test_measure_sucker_takes_one_array_as_one_view_and_refuses_a_path_or_flat_points(tmp_path):
    pytest.importorskip("open3d")
    from yolobanana.sucker.measure import measure_sucker

    one = synthetic_sucker(2, views=1, clutter=False).views[0].points
    assert measure_sucker(one).height == pytest.approx(measure_sucker([one]).height, abs=1e-9)
    with pytest.raises(InputError, match="takes points, not a file: read it with yolobanana.sucker.cloud.read_cloud"):
        measure_sucker(str(tmp_path / "sucker.ply"))
    with pytest.raises(InputError, match=r"a cloud is an \(N, 3\) array of points in mm, got shape \(10, 2\)"):
        measure_sucker([np.zeros((10, 2))])
    with pytest.raises(InputError, match="give one or two clouds, got 3"):
        measure_sucker([one, one, one])


def _o3d_write(path, pts, ascii_):
    o3d = pytest.importorskip("open3d")
    assert o3d.io.write_point_cloud(str(path), o3d.geometry.PointCloud(o3d.utility.Vector3dVector(pts)),
                                    write_ascii=ascii_)


@pytest.mark.parametrize("ext", [".ply", ".pcd"])
@pytest.mark.parametrize("ascii_", [False, True])
def test_read_cloud_refuses_a_truncated_file(tmp_path, ext, ascii_):
    pts = np.random.default_rng(0).uniform(-1000, 1000, (1000, 3))
    whole = tmp_path / f"whole{ext}"
    _o3d_write(whole, pts, ascii_)
    data = whole.read_bytes()
    cut = tmp_path / f"cut{ext}"
    cut.write_bytes(data[: len(data) * 3 // 5])
    what = "vertices" if ext == ".ply" else "points"
    with pytest.raises(InputError, match=rf"cut{ext}: truncated {ext[1:].upper()}: header declares 1000 {what}, "
                                         r"file holds (\d+)$") as err:
        read_cloud(cut)
    assert 400 < int(str(err.value).rsplit(" ", 1)[1]) < 700
    assert len(read_cloud(whole)) == 1000


def test_cli_bad_clouds_give_one_line_and_no_open3d_warning(tmp_path, capfd):
    pts = np.random.default_rng(0).uniform(-1000, 1000, (5000, 3))
    write_cloud(tmp_path / "s.ply", pts)
    (tmp_path / "trunc.ply").write_bytes((tmp_path / "s.ply").read_bytes()[:100000])
    (tmp_path / "junk.ply").write_text("not a point cloud\n")
    for name, msg in (("trunc.ply", "truncated PLY: header declares 5000 vertices, file holds 4160"),
                      ("junk.ply", "empty or unreadable")):
        assert main(["sucker", str(tmp_path / name)]) == 2
        out, err = capfd.readouterr()
        assert out == "" and "Open3D" not in err and "RPly" not in err
        assert err.count("\n") == 1 and msg in err, err


def test_cli_refuses_a_cloud_with_synthetic(tmp_path, capsys):
    assert main(["sucker", str(tmp_path / "a.ply"), "--synthetic", str(tmp_path / "x.ply")]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "either CLOUD or --synthetic" in err, err
    assert not list(tmp_path.iterdir())  # nothing written


@pytest.fixture(scope="module")
def fragment(real_data):
    p = real_data / "open3d-rgbd" / "pointclouds" / "fragment.pcd"
    if not p.is_file():
        pytest.skip("fragment.pcd absent")
    return p


def test_cli_says_no_sucker_in_a_living_room(fragment, capsys):
    assert main(["sucker", str(fragment), "--json"]) == 1
    cap = capsys.readouterr()
    res = json.loads(cap.out)
    assert res["found"] is False and res["height_mm"] is None and res["stem_diameter_mm"] is None
    assert any(n.startswith("no sucker found: no stem cylinder 40–160 mm above the ground") for n in res["notes"])
    assert "check radius range" not in cap.out + cap.err and "note: no sucker found" in cap.err
    assert main(["sucker", str(fragment)]) == 1
    out = capsys.readouterr().out
    assert "no sucker found" in out and "plant height               : n/a" in out


def test_units_cm_and_an_implausible_result_is_flagged(tmp_path, sucker, capsys):
    front = sucker.views[0].points
    write_cloud(tmp_path / "cm.ply", front, units="cm")
    assert np.allclose(read_cloud(tmp_path / "cm.ply", "cm"), front, atol=1e-6)
    with pytest.raises(ValueError, match="units must be one of"):
        read_cloud(tmp_path / "cm.ply", "inch")
    assert main(["sucker", str(tmp_path / "cm.ply"), "--units", "cm", "--json"]) == 0
    res = json.loads(capsys.readouterr().out)
    assert abs(res["height_mm"] - sucker.truth.height) / sucker.truth.height < 0.15
    assert not any("implausible" in n for n in res["notes"])
    assert main(["sucker", str(tmp_path / "cm.ply"), "--json"]) == 0  # auto reads it as mm: 10 x too small
    cap = capsys.readouterr()
    res = json.loads(cap.out)
    assert res["height_mm"] < 100
    assert "note: implausible for a sucker: stem diameter" in cap.err and "--units" in cap.err


def test_no_shadow_filter_measures_a_world_frame_cloud_as_in_its_camera_frame(tmp_path, sucker, capsys):
    with pytest.raises(SystemExit):
        main(["sucker", "--help"])
    assert "expected in its camera's frame (origin at the camera" in " ".join(capsys.readouterr().out.split())
    front = sucker.views[0].points
    write_cloud(tmp_path / "cam.ply", front)
    write_cloud(tmp_path / "world.ply", transform(front, random_pose(np.random.default_rng(0), 60.0, 3000.0)))
    res = []
    for name in ("cam.ply", "world.ply"):
        assert main(["sucker", str(tmp_path / name), "--no-shadow-filter", "--json"]) == 0
        res.append(json.loads(capsys.readouterr().out))
    a, b = res
    assert b["height_mm"] == pytest.approx(a["height_mm"], rel=0.01)
    assert b["stem_diameter_mm"] == pytest.approx(a["stem_diameter_mm"], rel=0.02)
    assert b["leaf_area_mm2"] == pytest.approx(a["leaf_area_mm2"], rel=0.02)


def test_crop_flags_cut_a_neighbour_away(tmp_path, sucker, capsys):
    """A leaf of a taller neighbour floats 1.5 m to the side, facing the camera: it joins the plant
    (a cluster wholly above 200 mm) until --crop-x cuts it away."""
    view = sucker.views[0]
    w2c = view.world_to_camera
    base = w2c[:3, 3]  # the stem's foot (world origin) in the camera frame
    up = w2c[:3, :3] @ [0.0, 0.0, 1.0]
    g = np.stack(np.meshgrid(np.arange(-80, 80, 3.0), np.arange(-80, 80, 3.0)), -1).reshape(-1, 2)
    leaf = base + [1500.0, 0, 0] + 1150.0 * up + np.c_[g, np.zeros(len(g))]
    write_cloud(tmp_path / "two.ply", np.concatenate([view.points, leaf]))
    lo, hi = base[0] - 1000, base[0] + 1000
    heights = []
    for crop in ([], ["--crop-x", f"{lo:.0f}", f"{hi:.0f}"]):
        assert main(["sucker", str(tmp_path / "two.ply"), "--json", *crop]) == 0
        heights.append(json.loads(capsys.readouterr().out)["height_mm"])
    t = sucker.truth.height
    assert heights[0] > 1.3 * t and abs(heights[1] - t) / t < 0.15
    assert main(["sucker", str(tmp_path / "two.ply"), "--crop-x", "5", "-5"]) == 2
    assert "--crop-x: MIN 5 is not below MAX -5" in capsys.readouterr().err
    assert main(["sucker", str(tmp_path / "two.ply"), "--crop-z", "1e6", "2e6", "--plot", str(tmp_path)]) == 2
    assert "two.ply: no point lies inside the --crop-x/y/z box" in capsys.readouterr().err


def test_plot_is_named_after_the_cloud_and_framed_on_the_plant(tmp_path, sucker, capsys):
    from yolobanana.sucker.measure import measure_sucker
    from yolobanana.sucker.plot import measurement_figure

    write_cloud(tmp_path / "front.ply", sucker.views[0].points)
    assert main(["sucker", str(tmp_path / "front.ply"), "--plot", str(tmp_path / "fig"), "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["figure"] == str(tmp_path / "fig" / "front.sucker.png")
    assert (tmp_path / "fig" / "front.sucker.png").stat().st_size > 10000
    m = measure_sucker(sucker.views[0].points)
    fig = measurement_figure(m)
    h = m.height
    for ax in fig.axes[:2]:  # side views: the plant and a margin, not the whole ground plane
        (x0, x1), (y0, y1) = ax.get_xlim(), ax.get_ylim()
        assert h < y1 < 1.5 * h and -0.3 * h < y0 <= 0 and x1 - x0 < 2.5 * h


def test_ascii_values_are_counted_chunk_by_chunk_as_a_split_counts_them(tmp_path):
    """The truncation check of an ASCII cloud counts its values a chunk at a time, so a token cut by a
    chunk's end is counted once."""
    import random

    from yolobanana.sucker.cloud import _count_tokens

    rng = random.Random(0)
    text = "".join(rng.choice(["1.5", "-2e3", " ", "\n", "  ", "\t", "7", "\r\n"]) for _ in range(5000)).encode()
    path = tmp_path / "values.txt"
    path.write_bytes(text)
    for start in (0, 3):
        for chunk in (1, 2, 5, 64, 1 << 20):
            assert _count_tokens(path, start, chunk) == len(text[start:].split()), (start, chunk)

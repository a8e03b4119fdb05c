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
    assert (tmp_path / "fig" / "sucker.png").stat().st_size > 10000
    assert (tmp_path / "s_back.ply").is_file()


def test_cli_errors(tmp_path, capsys):
    assert main(["sucker", str(tmp_path / "nope.pcd")]) == 2
    assert "nope.pcd: no such file" in capsys.readouterr().err
    assert main(["sucker", str(tmp_path / "a.obj")]) == 2
    assert "unsupported point-cloud extension" in capsys.readouterr().err


def test_cli_on_real_rooms(room_pair, capsys):
    _, _, d = room_pair
    assert main(["sucker", str(d / "cloud_bin_0.pcd"), str(d / "cloud_bin_1.pcd"), "--json"]) == 0
    res = json.loads(capsys.readouterr().out)
    assert res["registration"]["fitness"] > 0.7
    assert res["notes"]  # not a sucker: says so instead of inventing numbers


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

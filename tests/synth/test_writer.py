"""Dataset folders: layout, determinism across worker counts, resume, loader, CLI errors."""

from __future__ import annotations

import hashlib
import json
import os
import stat

import cv2
import numpy as np
import pytest

from yolobanana.cli import main

from .conftest import SCALE, SEED, N

FRAME_FILES = ("color.png", "depth.png", "calibration.json", "truth.json", "instances.png")


def _digest(root, skip=("data.yaml",)):
    """sha256 of every file under ``root`` (relative path -> hex), data.yaml (absolute path) left out."""
    out = {}
    for dirpath, _, files in os.walk(root):
        for name in files:
            path = os.path.join(dirpath, name)
            rel = os.path.relpath(path, root)
            if rel in skip:
                continue
            with open(path, "rb") as f:
                out[rel] = hashlib.sha256(f.read()).hexdigest()
    return out


def test_layout_follows_developing_md(dataset):
    umask = os.umask(0)
    os.umask(umask)
    meta = json.loads((dataset / "dataset.json").read_text())
    assert meta["preset"] == "train" and meta["seed"] == SEED and meta["n"] == N
    assert meta["names"] == ["bunch", "stalk"]
    assert meta["splits"]["train"] == ["000000", "000001", "000002", "000003"] and meta["splits"]["val"] == []
    for i in range(N):
        fid = f"{i:06d}"
        for f in FRAME_FILES:
            assert (dataset / "frames" / fid / f).is_file()
        img = cv2.imread(str(dataset / "images" / "train" / f"{fid}.jpg"))
        assert img.shape == (90, 160, 3)  # --imgsz 160, aspect kept
        assert (dataset / "labels" / "train" / f"{fid}.txt").is_file()
        # written through temporaries, yet with the modes of a folder and a file made in place
        assert stat.S_IMODE((dataset / "frames" / fid).stat().st_mode) == 0o777 & ~umask
        assert stat.S_IMODE((dataset / "images" / "train" / f"{fid}.jpg").stat().st_mode) == 0o666 & ~umask
    calib = json.loads((dataset / "frames" / "000000" / "calibration.json").read_text())
    assert set(calib) >= {"depth_scale", "depth_intrinsics", "color_intrinsics", "depth_to_color"}
    assert len(calib["depth_to_color"]["rotation"]) == 9
    assert calib["depth_to_color"]["translation_m"][0] == pytest.approx(0.015, abs=0.0005)
    text = (dataset / "data.yaml").read_text()
    assert "train: images/train" in text and "val: images/val" in text and "0: bunch" in text


def test_labels_load_as_a_training_loop_needs_them(dataset):
    """YOLO txt + COCO JSON: every non-ignored truth box is a label; coordinates agree."""
    pycocotools = pytest.importorskip("pycocotools.coco")
    coco = pycocotools.COCO(str(dataset / "annotations" / "train.json"))
    assert sorted(coco.getImgIds()) == list(range(N))
    n_labels = 0
    for i in range(N):
        fid = f"{i:06d}"
        truth = json.loads((dataset / "frames" / fid / "truth.json").read_text())
        rows = np.loadtxt(dataset / "labels" / "train" / f"{fid}.txt", ndmin=2)
        expected = []
        for b in truth["bunches"]:
            if b["box"] is not None and not b["ignore"]:
                expected.append((0, b["box"]))
            if b["stalk_box"] is not None and not b["stalk_ignore"]:
                expected.append((1, b["stalk_box"]))
        assert len(rows) == len(expected)
        for row, (cls, (x1, y1, x2, y2)) in zip(rows, expected, strict=True):
            assert row[0] == cls
            assert np.allclose(row[1:], [(x1 + x2) / 640, (y1 + y2) / 360, (x2 - x1) / 320, (y2 - y1) / 180], atol=2e-6)
        n_labels += len(rows)
        anns = coco.loadAnns(coco.getAnnIds(imgIds=[i]))
        assert sum(1 for a in anns if not a["iscrowd"]) == len(rows)
        for a in anns:
            x, y, w, h = a["bbox"]
            assert 0 <= x and x + w <= 160.001 and 0 <= y and y + h <= 90.001
    assert n_labels >= 2


def _synth(out, *extra) -> int:
    """Run ``yolobanana synth`` with the shared fixture's options on ``out``."""
    argv = ["synth", "--out", str(out), "--n", str(N), "--seed", str(SEED), "--imgsz", "160"]
    return main([*argv, "--sensor-scale", str(SCALE), "--quiet", *extra])


def test_same_seed_same_bytes_whatever_the_worker_count(dataset, tmp_path):
    out = tmp_path / "w2"
    assert _synth(out, "--workers", "2") == 0
    a, b = _digest(dataset), _digest(out)
    assert a == b and len(a) > 5 * N


def test_resume_skips_complete_frames_and_restores_missing_ones(dataset, tmp_path):
    import shutil

    out = tmp_path / "copy"
    shutil.copytree(dataset, out)
    before = _digest(out)
    keep = out / "frames" / "000000" / "color.png"
    mtime = keep.stat().st_mtime_ns
    shutil.rmtree(out / "frames" / "000002")
    (out / "labels" / "train" / "000003.txt").unlink()
    (out / "frames" / ".000001.tmpjunk").mkdir()  # debris of an interrupted run
    assert _synth(out) == 0
    assert _digest(out) == before
    assert keep.stat().st_mtime_ns == mtime  # frame 0 was not rewritten


def test_different_seeds_differ():
    from yolobanana.data_synth.frame import synthesize
    from yolobanana.data_synth.presets import PRESETS

    a = synthesize(1, 0, PRESETS["train"], sensor_scale=0.1)
    b = synthesize(2, 0, PRESETS["train"], sensor_scale=0.1)
    assert not np.array_equal(a.color, b.color)


def test_benchmark_preset_is_a_fixed_mixture():
    from yolobanana.data_synth.presets import BENCHMARK_SEED, PRESETS

    p = PRESETS["benchmark"]
    conds = [p.conditions(np.random.default_rng(0), i) for i in range(300)]
    d = np.array([c["distance_mm"] for c in conds])
    occ = np.array([c["occlusion"] for c in conds])
    assert d.min() >= 500 and d.max() <= 2500 and np.histogram(d, bins=4, range=(500, 2500))[0].min() >= 70
    assert occ.min() >= 0 and occ.max() <= 0.6
    assert sum(c["light"] == "back" for c in conds) == 150
    assert p.split(5) == "test" and p.default_seed == BENCHMARK_SEED


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (["--n", "0"], "--n must be at least 1"),
        (["--n", "2", "--workers", "0"], "--workers must be at least 1"),
        (["--n", "2", "--imgsz", "8"], "--imgsz must be at least 32"),
        (["--n", "2", "--preset", "benchmark", "--seed", "3"], "benchmark preset's seed is fixed"),
        ([], "give --n"),
    ],
)
def test_cli_errors_are_one_line(tmp_path, capsys, argv, message):
    assert main(["synth", "--out", str(tmp_path / "x"), *argv]) == 2
    err = capsys.readouterr().err.strip()
    assert message in err and "\n" not in err and err.startswith("yolobanana synth: error:")


def test_cli_refuses_to_mix_datasets(dataset, tmp_path, capsys):
    assert main(["synth", "--out", str(dataset), "--n", "4", "--seed", "8", "--imgsz", "160", "--quiet"]) == 2
    assert "existing dataset has seed=7, not 8" in capsys.readouterr().err
    # a smaller --n would leave frames on disk that the annotations no longer list
    before = (dataset / "dataset.json").read_text()
    assert main(["synth", "--out", str(dataset), "--n", "2", "--seed", "7", "--imgsz", "160", "--sensor-scale", "0.25",
                 "--quiet"]) == 2
    err = capsys.readouterr().err
    assert "holds frames up to 000003, more than --n 2: give --n 4 or more (a set only grows)" in err
    assert (dataset / "dataset.json").read_text() == before
    f = tmp_path / "file"
    f.write_text("x")
    assert main(["synth", "--out", str(f), "--n", "1"]) == 2
    assert "not a folder" in capsys.readouterr().err


def test_preview_writes_sheet_and_distributions(tmp_path, capsys):
    out = tmp_path / "prev"
    assert main(["synth", "--preview", "2", "--out", str(out), "--sensor-scale", "0.15", "--quiet"]) == 0
    report = json.loads(capsys.readouterr().out)
    sheet = cv2.imread(report["preview"])
    assert sheet.shape == (360, 1280, 3)
    summary = json.loads((out / "truth_summary.json").read_text())
    assert summary["frames"] == 2 and summary["weight_kg"]["min"] > 3
    assert (out / "truth_summary.png").stat().st_size > 1000


def test_synth_without_open3d_exits_3_naming_the_extra(tmp_path):
    from tests.helpers.blocked import run_blocked

    r = run_blocked(f"""
import sys
from yolobanana.cli import main
sys.exit(main(["synth", "--out", {str(tmp_path / "x")!r}, "--n", "1"]))
""")
    assert r.returncode == 3, r.stderr
    assert "yolobanana[synth]" in r.stderr and "Traceback" not in r.stderr


def test_the_trainers_dataset_reads_it(dataset):
    """yolobanana.train's DetectionDataset (another part of the package) loads the split and its boxes."""
    mod = pytest.importorskip("yolobanana.train.dataset")
    ds = mod.DetectionDataset(dataset, "train", imgsz=160)
    assert len(ds) == N
    for i in range(N):
        truth = json.loads((dataset / "frames" / f"{i:06d}" / "truth.json").read_text())
        boxes = [b["box"] for b in truth["bunches"] if b["box"] is not None and not b["ignore"]]
        got = ds.boxes_px(i)
        bunch = got[got[:, 0] == 0, 1:]
        assert len(bunch) == len(boxes)
        if boxes:
            assert np.allclose(bunch, np.array(boxes) * 0.5, atol=1e-3)  # 320 -> 160 px

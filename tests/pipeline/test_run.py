import csv
import json

import numpy as np
import pytest

from yolobanana.cli import main
from yolobanana.commands.measure import sample_dir
from yolobanana.digest import file_sha256
from yolobanana.frames import load_frame
from yolobanana.pipeline import Pipeline
from yolobanana.results_io import done_frames, settings_path
from yolobanana.weight import WeightModel


def _records(text):
    return [json.loads(line) for line in text.splitlines() if line.strip()]


def test_pipeline_matches_measure_on_the_same_boxes(sample_onnx, capsys):
    assert main(["measure", "--sample", "--json"]) == 0
    want = _records(capsys.readouterr().out)[0]["bunches"][0]
    record = Pipeline.default(sample_onnx, tighten_stalks=False).run(load_frame(sample_dir()))
    got = record["bunches"][0]
    assert record["status"] == "ok" and got["status"] == "ok"
    np.testing.assert_allclose(got["bunch_box"], want["bunch_box"], atol=0.05)
    np.testing.assert_allclose(got["stalk_box"], want["stalk_box"], atol=0.05)
    np.testing.assert_allclose(got["stalk_xyz_mm"], want["stalk_xyz_mm"], atol=0.5)
    assert got["weight_kg"] == pytest.approx(want["weight_kg"], abs=0.01)


def test_plane_offset_measures_the_sizes_behind_the_papers_plane_in_run_and_measure(sample_onnx, tmp_path, capsys):
    base = ["run", str(sample_dir()), "--model", str(sample_onnx), "--json", "--no-progress"]
    assert main(base) == 0
    paper = _records(capsys.readouterr().out)[0]["bunches"][0]
    assert main([*base, "--plane-offset", "0.25"]) == 0
    captured = capsys.readouterr()
    behind = _records(captured.out)[0]["bunches"][0]
    scale = (paper["bunch_depth_mm"] + 0.25 * paper["w_mm"]) / paper["bunch_depth_mm"]
    assert behind["h_mm"] == pytest.approx(paper["h_mm"] * scale, abs=0.1)
    assert behind["w_mm"] == pytest.approx(paper["w_mm"] * scale, abs=0.1)
    assert behind["P"] == paper["P"] and behind["stalk_xyz_mm"] == paper["stalk_xyz_mm"]
    assert "the weights come from the paper's coefficients, which were fitted on its own plane" in captured.err
    assert main(["measure", "--sample", "--json", "--plane-offset", "0.25"]) == 0  # the boxes given, same plane
    captured = capsys.readouterr()
    assert _records(captured.out)[0]["bunches"][0]["w_mm"] > paper["w_mm"] and "own plane" in captured.err
    fitted = tmp_path / "w.json"
    WeightModel(("h",), (0.02,), -2.0).save(fitted)
    assert main([*base, "--plane-offset", "0.25", "--weight-model", str(fitted)]) == 0
    assert "own plane" not in capsys.readouterr().err  # a model of one's own: fitted on whatever plane it was
    assert main([*base, "--plane-offset", "1.5"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err == ["yolobanana run: error: the plane offset must lie in [0, 1] (a fraction of the bunch's width), "
                   "got 1.5"]


def test_the_pipeline_measures_its_stalk_boxes_tightened_to_the_stalks_depth(sample_onnx, capsys):
    from yolobanana.stalk_box import EDGE_PAD_PX, tighten_stalk_box

    frame = load_frame(sample_dir())
    pipeline = Pipeline.default(sample_onnx, refine_stalks=False)  # the refiner's second look: test_refiner.py
    assert pipeline.tighten_stalks and pipeline.refiner is None
    stalk = next(d for d in pipeline.detect(frame) if d.cls == 1)
    got = pipeline.run(frame)["bunches"][0]
    assert got["stalk_box"] == pytest.approx(tighten_stalk_box(frame.depth_mm, stalk.xyxy), abs=0.01)
    assert got["stalk_box"][1::2] == pytest.approx(stalk.xyxy[1::2], abs=0.01)  # rows kept
    # the sample's stalk box frames its pixels exactly (centres 660..706): they stay, plus the pad
    assert got["stalk_box"][0::2] == pytest.approx([660 - EDGE_PAD_PX, 707 + EDGE_PAD_PX])
    assert main(["run", str(sample_dir()), "--model", str(sample_onnx), "--json", "--no-progress",
                 "--detector-stalk-boxes"]) == 0
    kept = _records(capsys.readouterr().out)[0]["bunches"][0]
    assert kept["stalk_box"] == pytest.approx(stalk.xyxy, abs=0.01)


def test_run_table_json_and_vis(sample_onnx, tmp_path, capsys):
    assert main(["run", str(sample_dir()), "--model", str(sample_onnx), "--no-progress"]) == 0
    captured = capsys.readouterr()
    table = captured.out
    assert "stalk XYZ (mm)" in table and "weight (kg)" in table
    assert "1 frame done, 0 failed" in captured.err
    assert main(["run", str(sample_dir()), "--model", str(sample_onnx), "--json", "--vis",
                 str(tmp_path / "vis"), "--no-progress"]) == 0
    rec = _records(capsys.readouterr().out)[0]
    assert rec["bunches"][0]["weight_kg"] > 0
    assert len(list((tmp_path / "vis").glob("*.jpg"))) == 1


def test_run_imgsz_other_than_a_fixed_models_is_refused_before_any_frame(sample_onnx, capsys):
    code = main(["run", str(sample_dir()), "--model", str(sample_onnx), "--imgsz", "480", "--no-progress"])
    assert code == 2
    err = capsys.readouterr().err
    assert "exported for a fixed 416x416 input; export it with --dynamic to run at another size" in err


def test_batch_survives_a_corrupt_frame(sample_onnx, frame_set, tmp_path, capsys):
    (frame_set / "000001" / "depth.png").write_bytes(b"\x89PNG\r\n\x1a\n truncated")
    out = tmp_path / "res.jsonl"
    code = main(["run", str(frame_set), "--model", str(sample_onnx), "--json", "--out", str(out),
                 "--no-progress"])
    captured = capsys.readouterr()
    assert code == 1 and "2 frames done, 1 failed; median per frame: detect " in captured.err
    recs = _records(out.read_text())
    assert [r["status"] for r in recs] == ["ok", "error", "ok"]
    assert "depth.png" in recs[1]["error"]
    # the results went to a pipe, not a terminal: the reason is on stderr too, one line
    (reason,) = [line for line in captured.err.splitlines() if line.startswith("yolobanana run: error: ")]
    assert reason == f"yolobanana run: error: {recs[1]['error']}"


def test_a_bag_without_open3d_is_an_error_record_and_the_batch_goes_on(sample_onnx, frame_set, tmp_path,
                                                                        monkeypatch, capsys):
    import yolobanana.errors
    from yolobanana.errors import MissingExtraError

    def no_open3d(module, extra, what=""):
        raise MissingExtraError(module, extra, what)

    monkeypatch.setattr(yolobanana.errors, "require", no_open3d)
    bag = tmp_path / "rec.bag"
    bag.write_bytes(b"")
    out = tmp_path / "r.jsonl"
    code = main(["run", str(bag), str(frame_set), "--model", str(sample_onnx), "--out", str(out), "--no-progress"])
    assert code == 1 and "3 frames done, 1 failed" in capsys.readouterr().err
    first, *rest = _records(out.read_text())
    assert first["frame"] == str(bag) and first["status"] == "error"
    assert "open3d is needed for reading RealSense .bag files" in first["error"] and "yolobanana[3d]" in first["error"]
    assert [r["status"] for r in rest] == ["ok"] * 3


@pytest.mark.parametrize("suffix", [".jsonl", ".csv"])
def test_resume_after_a_kill_gives_each_frame_once(sample_onnx, frame_set, tmp_path, suffix, capsys):
    full = tmp_path / f"full{suffix}"
    args = ["run", str(frame_set), "--model", str(sample_onnx), "--no-progress"]
    assert main([*args, "--out", str(full)]) == 0
    lines = full.read_text().splitlines(keepends=True)
    keep = 2 if suffix == ".csv" else 1  # header + first record
    part = tmp_path / f"part{suffix}"
    part.write_text("".join(lines[:keep]) + lines[keep][: len(lines[keep]) // 2])  # torn mid-record
    assert len(done_frames(part)) == 1
    settings_path(part).write_text(settings_path(full).read_text())
    assert main(["run", str(frame_set), "--model", str(sample_onnx), "--out", str(part), "--resume",
                 "--no-progress"]) == 0
    err = capsys.readouterr().err
    assert "already in" in err and "settings" not in err
    assert part.read_text() == full.read_text()


def test_out_refuses_a_file_that_holds_results_unless_resumed(sample_onnx, frame_set, tmp_path, capsys):
    out = tmp_path / "precious.jsonl"
    out.write_text('{"frame": "mine", "status": "ok", "bunches": []}\n')
    before = out.read_text()
    assert main(["run", str(frame_set), "--model", str(sample_onnx), "--out", str(out), "--no-progress"]) == 2
    err = capsys.readouterr().err
    assert "precious.jsonl: already holds results: pass --resume to continue it, or write to another --out" in err
    assert out.read_text() == before
    (tmp_path / "model.txt").write_text("x")  # a file where --out wants a folder
    assert main(["run", str(frame_set), "--model", str(sample_onnx), "--out", str(tmp_path / "model.txt" / "r.csv"),
                 "--no-progress"]) == 2
    assert f"cannot be written: {tmp_path / 'model.txt'} is a file, not a folder" in capsys.readouterr().err
    empty = tmp_path / "empty.csv"
    empty.write_text("")  # an empty file holds nothing to lose
    assert main(["run", str(frame_set), "--model", str(sample_onnx), "--out", str(empty), "--no-progress"]) == 0
    assert len(done_frames(empty)) == 3


def test_resume_knows_a_frame_by_its_path_however_it_is_spelt(sample_onnx, frame_set, tmp_path, monkeypatch,
                                                               capsys):
    monkeypatch.chdir(frame_set.parent)
    out = tmp_path / "r.csv"
    args = ["--model", str(sample_onnx), "--out", str(out), "--no-progress", "--json"]
    assert main(["run", "frames/000000", *args]) == 0  # relative
    capsys.readouterr()
    assert main(["run", str(frame_set), *args, "--resume"]) == 0  # absolute, the whole set
    captured = capsys.readouterr()
    assert "2 frames done, 0 failed, 1 already in" in captured.err
    assert sorted(r["frame"] for r in _records(captured.out)) == [str(frame_set / "000001"),
                                                                  str(frame_set / "000002")]
    assert len(list(csv.DictReader(out.open()))) == 3  # one row a frame (one bunch each)


@pytest.mark.parametrize("suffix", [".jsonl", ".csv"])
def test_resume_tries_again_the_frames_that_failed(sample_onnx, frame_set, tmp_path, suffix, capsys):
    depth = frame_set / "000001" / "depth.png"
    good = depth.read_bytes()
    depth.write_bytes(good[: len(good) // 2])  # torn: the frame fails
    out = tmp_path / f"r{suffix}"
    args = ["run", str(frame_set), "--model", str(sample_onnx), "--out", str(out), "--no-progress"]
    assert main(args) == 1
    depth.write_bytes(good)  # mended
    capsys.readouterr()
    assert main([*args, "--resume"]) == 0
    err = capsys.readouterr().err
    assert "1 frame done, 0 failed, 2 already in" in err and "(1 that had failed tried again)" in err
    if suffix == ".jsonl":
        statuses = {r["frame"]: r["status"] for r in _records(out.read_text())}
        assert len(_records(out.read_text())) == 3
    else:
        statuses = {r["frame"]: r["status"] for r in csv.DictReader(out.open())}
        assert len(list(csv.DictReader(out.open()))) == 3
    assert statuses == {str(frame_set / f"{i:06d}"): "ok" for i in range(3)}
    assert main([*args, "--resume"]) == 0  # nothing left to do
    assert "0 frames done, 0 failed, 3 already in" in capsys.readouterr().err


def test_results_file_keeps_its_settings_and_resume_refuses_others(sample_onnx, frame_set, tmp_path, capsys):
    out = tmp_path / "results.jsonl"
    args = ["run", str(frame_set), "--model", str(sample_onnx), "--out", str(out), "--no-progress"]
    assert main([*args, "--conf", "0.3"]) == 0
    kept = json.loads(settings_path(out).read_text())
    assert kept["detector"]["file"] == sample_onnx.name and kept["detector"]["conf"] == 0.3
    assert kept["detector"]["sha256"] == file_sha256(sample_onnx)
    assert kept["plane_offset"] == 0.0 and kept["weight_model"]["name"] == "h+Vp"
    before = out.read_text()
    capsys.readouterr()
    assert main([*args, "--resume", "--conf", "0.3", "--plane-offset", "0.25"]) == 2
    err = capsys.readouterr().err
    assert "made with other settings (plane_offset 0.0 -> 0.25); resume with the flags that made them" in err
    assert main([*args, "--resume"]) == 2
    assert "(detector: conf 0.3 -> 0.25)" in capsys.readouterr().err
    assert out.read_text() == before and json.loads(settings_path(out).read_text()) == kept
    assert main([*args, "--resume", "--conf", "0.3"]) == 0
    assert "3 already in" in capsys.readouterr().err


def test_resume_refuses_a_file_of_records_made_the_way_before_bags_came_out_in_the_depth_camera(
        sample_onnx, frame_set, tmp_path, capsys):
    from yolobanana.record import RECORD_VERSION

    out = tmp_path / "results.jsonl"
    args = ["run", str(frame_set), "--model", str(sample_onnx), "--out", str(out), "--no-progress"]
    assert main(args) == 0
    kept = json.loads(settings_path(out).read_text())
    assert kept["record_version"] == RECORD_VERSION == 2
    del kept["record_version"]  # a results file of 2026-12-21
    settings_path(out).write_text(json.dumps(kept))
    capsys.readouterr()
    assert main([*args, "--resume"]) == 2
    assert "made with other settings (record_version null -> 2)" in capsys.readouterr().err


def test_resume_of_a_file_without_settings_says_it_cannot_check_them(sample_onnx, frame_set, tmp_path, capsys):
    out = tmp_path / "results.jsonl"
    args = ["run", str(frame_set), "--model", str(sample_onnx), "--out", str(out), "--no-progress"]
    assert main(args) == 0
    settings_path(out).unlink()
    assert main([*args, "--resume"]) == 0
    assert "has no settings file beside it (written before they were kept)" in capsys.readouterr().err
    assert settings_path(out).exists()  # kept from now on


def test_unreadable_settings_file_is_one_line_error(sample_onnx, frame_set, tmp_path, capsys):
    out = tmp_path / "results.csv"
    args = ["run", str(frame_set), "--model", str(sample_onnx), "--out", str(out), "--no-progress"]
    assert main(args) == 0
    settings_path(out).write_text("{torn")
    assert main([*args, "--resume"]) == 2
    assert "cannot read the settings of results.csv" in capsys.readouterr().err


def test_resume_refuses_a_csv_with_other_columns(sample_onnx, frame_set, tmp_path, capsys):
    """A CSV from a version with other columns: appending rows of this layout would misalign them."""
    from yolobanana.results_io import CSV_KEYS

    old = tmp_path / "old.csv"
    old.write_text(",".join(k for k in CSV_KEYS if k != "stalk_hidden") + "\n" + "f0,0,ok" + "," * 21 + "\n")
    before = old.read_text()
    assert main(["run", str(frame_set), "--model", str(sample_onnx), "--out", str(old), "--resume",
                 "--no-progress"]) == 2
    assert "its columns are not this version's" in capsys.readouterr().err
    assert old.read_text() == before


def test_resume_needs_out(sample_onnx, frame_set, capsys):
    assert main(["run", str(frame_set), "--model", str(sample_onnx), "--resume"]) == 2
    assert "--resume needs --out" in capsys.readouterr().err


def test_missing_path_is_an_error_record(sample_onnx, tmp_path, capsys):
    code = main(["run", str(tmp_path / "nope"), "--model", str(sample_onnx), "--json", "--no-progress"])
    captured = capsys.readouterr()
    rec = _records(captured.out)[0]
    assert code == 1 and rec["status"] == "error" and "no such file" in rec["error"]
    assert "0 frames done, 1 failed" in captured.err


def test_run_works_with_torch_blocked(sample_onnx):
    from tests.helpers.blocked import run_blocked

    proc = run_blocked(f"""
        import sys
        from yolobanana.cli import main
        code = main(["run", {str(sample_dir())!r}, "--model", {str(sample_onnx)!r}, "--json",
                     "--no-progress"])
        assert "torch" not in sys.modules and "open3d" not in sys.modules
        sys.exit(code)
    """)
    assert proc.returncode == 0, proc.stderr
    assert json.loads(proc.stdout.splitlines()[0])["bunches"][0]["status"] == "ok"


def test_bunch_conf_drops_weak_bunches_but_not_stalks(sample_onnx, sample_boxes, capsys):
    from yolobanana.errors import InputError
    from yolobanana.pipeline import BUNCH_CONF

    frame = load_frame(sample_dir())
    bunch_score = next(b["score"] for b in sample_boxes if b["cls"] == "bunch")
    stalks = sum(b["cls"] == "stalk" for b in sample_boxes)
    assert bunch_score >= BUNCH_CONF  # the sample's bunch is measured by default
    kept = Pipeline.default(sample_onnx).detect(frame)
    assert sum(d.cls == 0 for d in kept) == 1 and sum(d.cls == 1 for d in kept) == stalks
    strict = Pipeline.default(sample_onnx, bunch_conf=min(1.0, bunch_score + 0.01)).detect(frame)
    assert sum(d.cls == 0 for d in strict) == 0 and sum(d.cls == 1 for d in strict) == stalks
    assert main(["run", str(sample_dir()), "--model", str(sample_onnx), "--json", "--no-progress",
                 "--bunch-conf", str(min(1.0, bunch_score + 0.01))]) == 0
    assert _records(capsys.readouterr().out)[0]["bunches"] == []
    with pytest.raises(InputError, match="bunch_conf must lie in"):
        Pipeline.default(sample_onnx, bunch_conf=1.5)


def test_a_bunch_smaller_than_min_bunch_mm_is_listed_as_rejected(sample_onnx, tmp_path, capsys):
    from yolobanana.errors import InputError
    from yolobanana.pipeline import MIN_BUNCH_MM

    frame = load_frame(sample_dir())
    measured = Pipeline.default(sample_onnx).run(frame)
    bunch = measured["bunches"][0]
    larger = max(bunch["h_mm"], bunch["w_mm"])
    assert larger > MIN_BUNCH_MM and measured["rejected"] == []  # the sample's bunch is a bunch
    just_above = larger + 1.0
    strict = Pipeline.default(sample_onnx, min_bunch_mm=just_above).run(frame)
    assert strict["status"] == "no_bunches" and strict["bunches"] == []
    assert [r["status"] for r in strict["rejected"]] == ["too_small"]
    assert strict["rejected"][0]["h_mm"] == bunch["h_mm"]  # still measured, so a user can see why
    assert Pipeline.default(sample_onnx, min_bunch_mm=larger - 1.0).run(frame)["bunches"] != []
    assert main(["run", str(sample_dir()), "--model", str(sample_onnx), "--no-progress",
                 "--min-bunch-mm", str(just_above)]) == 0
    table = capsys.readouterr().out
    assert "no_bunches" in table and "not a bunch" in table
    assert f"{bunch['h_mm']:.0f} x {bunch['w_mm']:.0f} mm" in table
    out = tmp_path / "r.csv"  # the CSV keeps the rejected detection too, marked as such
    assert main(["run", str(sample_dir()), "--model", str(sample_onnx), "--no-progress", "--out", str(out),
                 "--min-bunch-mm", str(just_above)]) == 0
    (row,) = csv.DictReader(out.open())
    assert (row["status"], row["bunch"], row["bunch_status"]) == ("no_bunches", "", "too_small")
    assert float(row["h_mm"]) == pytest.approx(bunch["h_mm"], abs=1e-3)
    with pytest.raises(InputError, match="min_bunch_mm must be 0 or more"):
        Pipeline.default(sample_onnx, min_bunch_mm=-1)


def test_vis_names_are_safe_and_never_hidden(tmp_path, monkeypatch):
    from yolobanana.draw import vis_name

    monkeypatch.chdir(tmp_path)
    assert vis_name(str(tmp_path / "run1" / "000001"), 1) == "run1_000001_00001.jpg"  # relative to here
    demo = "/venv/site-packages/yolobanana/assets/samples/01_raw_000009"  # elsewhere: its last parts
    assert vis_name(demo, 1) == "assets_samples_01_raw_000009_00001.jpg"
    assert vis_name("/data/RGBD/color/00004.jpg", 4) == "RGBD_color_00004_00004.jpg"  # an Open3D colour image
    assert vis_name("/data/rec.bag#7", 7) == "data_rec.bag_00007.jpg"

    assert vis_name("../shared/data/x.bag", 3) == "shared_data_x.bag_00003.jpg"
    assert vis_name("/abs/frames/000001", None) == "abs_frames_000001.jpg"
    assert vis_name("...", None) == "frame.jpg"


def test_vis_labels_a_bunch_cut_by_the_bottom_of_the_frame_inside_the_image():
    from yolobanana.draw import BUNCH_COLOR, annotate

    color = np.zeros((360, 640, 3), dtype=np.uint8)
    bunch = {"bunch_box": [500.0, 100.0, 640.0, 360.0], "weight_kg": None, "h_mm": None, "w_mm": None,
             "stalk_box": None, "stalk_xyz_mm": None, "status": "cut_by_frame"}
    img = annotate(color, {"bunches": [bunch]})
    label = np.all(img[-20:] == BUNCH_COLOR, axis=-1)  # the filled label box, in the bottom rows
    assert label.sum() > 500
    cols = np.nonzero(label.any(axis=0))[0]
    assert cols.min() < 500  # shifted left so the whole text fits


def test_vis_label_says_when_the_stalk_point_lies_on_what_hides_the_stalk():
    from yolobanana.draw import STALK_COLOR, annotate

    color = np.zeros((360, 640, 3), dtype=np.uint8)
    bunch = {"bunch_box": [200.0, 150.0, 400.0, 340.0], "weight_kg": 12.0, "h_mm": 600.0, "w_mm": 400.0,
             "stalk_box": [280.0, 60.0, 300.0, 150.0], "stalk_xyz_mm": [10.0, -300.0, 1500.0], "status": "ok"}

    def label_width(hidden):
        img = annotate(color, {"bunches": [{**bunch, "stalk_hidden": hidden}]})
        label = np.all(img[:60] == STALK_COLOR, axis=-1).any(axis=0)  # the filled label box above the stalk
        return int(label.sum())

    assert label_width(True) > label_width(False) + 100 and label_width(None) == label_width(False)


def test_vis_marks_no_point_on_a_stalk_box_without_one_and_says_why(monkeypatch):
    import yolobanana.draw as draw
    from yolobanana.draw import POINT_COLOR, STALK_COLOR, annotate

    color = np.zeros((360, 640, 3), dtype=np.uint8)
    bunch = {"bunch_box": [200.0, 150.0, 400.0, 340.0], "weight_kg": 12.0, "h_mm": 600.0, "w_mm": 400.0,
             "stalk_box": [280.0, 60.0, 300.0, 150.0], "stalk_score": 0.13, "stalk_xyz_mm": None,
             "status": "stalk_low_score"}
    for record, cross in (({**bunch, "stalk_xyz_mm": [10.0, -300.0, 1500.0], "status": "ok"}, True),
                          (bunch, False)):
        img = annotate(color, {"bunches": [record]})
        assert np.all(img == POINT_COLOR, axis=-1).any() == cross  # the paper's point only where there is one
        assert np.all(img[:60] == STALK_COLOR, axis=-1).any()  # labelled either way
    labels = []
    monkeypatch.setattr(draw, "_label", lambda img, text, x, y, c: labels.append(text))
    annotate(color, {"bunches": [bunch]})
    annotate(color, {"bunches": [{**bunch, "status": "stalk_no_depth", "stalk_score": 0.8}]})
    assert [t for t in labels if t.startswith("stalk")] == ["stalk? score 0.13, no point", "stalk? no point"]


def test_vis_outlines_the_pixels_a_box_covers():
    """Boxes are image coordinates (pixel u covers [u, u + 1)): the outline runs through the first and
    last pixel a box covers, so a drawn line is as thick outside a box as inside it, on every side."""
    from yolobanana.draw import BUNCH_COLOR, STALK_COLOR, annotate, outline

    assert outline([10.0, 20.0, 30.0, 40.0]) == ((10, 20), (29, 39))
    assert outline([10.4, 20.6, 29.6, 40.5]) == ((10, 21), (29, 39))
    assert outline([10.2, 5.0, 10.4, 9.0]) == ((10, 5), (10, 8))  # thinner than a pixel: its nearest one
    color = np.zeros((360, 640, 3), dtype=np.uint8)
    bunch = {"bunch_box": [200.0, 250.0, 400.0, 340.0], "weight_kg": 12.0, "h_mm": 600.0, "w_mm": 400.0,
             "stalk_box": [300.0, 100.0, 340.0, 200.0], "stalk_xyz_mm": None, "status": "stalk_no_depth"}
    img = annotate(color, {"bunches": [bunch]})
    cols = np.nonzero(np.all(img[120:180] == STALK_COLOR, axis=-1).any(axis=0))[0]
    rows = np.nonzero(np.all(img[240:341, 250:350] == BUNCH_COLOR, axis=-1).any(axis=1))[0] + 240
    assert cols.min() < 300 and cols.min() + cols.max() == 300 + 339
    assert rows.min() < 250 and rows.min() + rows.max() == 250 + 339


def test_vis_marks_the_stalk_axis_point_where_it_projects():
    """With the frame, the axis point (a cutter's target) is drawn where it projects, which for a hidden or
    curved stalk is not the stalk box's centre; without the frame only the box centre is marked."""
    from yolobanana.camera import Intrinsics
    from yolobanana.draw import AXIS_COLOR, annotate
    from yolobanana.frames import Frame

    intr = Intrinsics(640, 360, 320.0, 320.0, 320.0, 180.0)
    frame = Frame(np.zeros((360, 640, 3), np.uint8), np.zeros((360, 640), np.uint16), 0.001, intr, "test")
    axis = intr.deproject(np.array([[400.0, 150.0]]), np.array([1500.0]))[0]
    bunch = {"bunch_box": [250.0, 200.0, 450.0, 350.0], "weight_kg": 10.0, "h_mm": 800.0, "w_mm": 400.0,
             "stalk_box": [300.0, 100.0, 340.0, 200.0], "stalk_xyz_mm": [0.0, 0.0, 1400.0],
             "stalk_axis_xyz_mm": axis.tolist(), "status": "ok"}
    marked = np.all(annotate(frame.color, {"bunches": [bunch]}, frame) == AXIS_COLOR, axis=-1)
    v, u = np.nonzero(marked)
    assert len(u) > 0 and np.abs(u - 400).max() <= 12 and np.abs(v - 150).max() <= 12
    assert not np.all(annotate(frame.color, {"bunches": [bunch]}) == AXIS_COLOR, axis=-1).any()


@pytest.mark.parametrize("argv", [["run", "x"], ["demo"], ["export", "--weights", "w.pt", "--out", "m.onnx"]])
def test_command_line_thresholds_default_to_the_detectors(argv):
    """The parsers keep their imports light, so they spell the defaults out; this keeps them in step."""
    import inspect

    from yolobanana.cli import build_parser
    from yolobanana.detector import NMS_IOU, Detector

    args = build_parser().parse_args(argv)
    assert args.iou == NMS_IOU
    assert args.conf == inspect.signature(Detector).parameters["conf"].default


@pytest.mark.parametrize("flags, problem", [
    (["--conf", "1.5"], "the score threshold (conf) must lie in [0, 1], got 1.5"),
    (["--iou", "-0.1"], "the NMS IoU threshold (iou) must lie in [0, 1], got -0.1"),
    (["--threads", "0"], "threads must be 1 or more (unset: the runtime's default), got 0"),
])
def test_bad_detector_settings_are_one_line_that_names_the_setting_not_the_model(sample_onnx, flags, problem,
                                                                                 capsys):
    assert main(["run", str(sample_dir()), "--model", str(sample_onnx), "--no-progress", *flags]) == 2
    assert capsys.readouterr().err.strip().splitlines() == [f"yolobanana run: error: {problem}"]


def test_csv_gives_each_coordinate_a_column_of_its_own(sample_onnx, tmp_path, capsys):
    out = tmp_path / "r.csv"
    assert main(["run", str(sample_dir()), "--model", str(sample_onnx), "--no-progress", "--json",
                 "--out", str(out)]) == 0
    bunch = _records(capsys.readouterr().out)[0]["bunches"][0]
    (row,) = csv.DictReader(out.open())
    assert row["camera_frame"] == "depth_camera"
    for key, columns in (("bunch_box", ("bunch_x1", "bunch_y1", "bunch_x2", "bunch_y2")),
                         ("stalk_box", ("stalk_x1", "stalk_y1", "stalk_x2", "stalk_y2")),
                         ("stalk_xyz_mm", ("stalk_x_mm", "stalk_y_mm", "stalk_z_mm")),
                         ("stalk_axis_xyz_mm", ("stalk_axis_x_mm", "stalk_axis_y_mm", "stalk_axis_z_mm"))):
        assert [float(row[c]) for c in columns] == bunch[key], key  # every digit the record has
    assert float(row["weight_kg"]) == bunch["weight_kg"] and "stalk_xyz_mm" not in row


def test_pipeline_run_takes_a_frame_and_says_how_to_read_one(sample_onnx):
    from yolobanana.errors import InputError

    with pytest.raises(InputError, match="Pipeline.run takes a Frame .yolobanana.frames.load_frames or load_frame "
                                         "reads one from a path., got str"):
        Pipeline.default(sample_onnx).run(str(sample_dir()))


def test_pipeline_default_says_which_argument_takes_a_path(sample_onnx):
    from yolobanana.detector import Detector
    from yolobanana.errors import InputError

    for call, message in ((lambda: Pipeline.default(42), "the detector .model. takes a path .* got int"),
                          (lambda: Pipeline.default(sample_onnx, weight_model=0.5),
                           "WeightModel.load takes a path .* got float"),
                          (lambda: Pipeline.default(sample_onnx, refiner=[sample_onnx]),
                           "the stalk refiner takes a path .* got list"),
                          (lambda: Detector(None), "Detector takes a path .* got NoneType"),
                          (lambda: Pipeline.default(""), "the detector .model.: the path is empty"),
                          (lambda: Pipeline.default(sample_onnx, weight_model=" "),
                           "WeightModel.load: the path is empty")):
        with pytest.raises(InputError, match=message):
            call()


@pytest.mark.parametrize("suffix", [".jsonl", ".csv"])
def test_a_record_reaches_the_file_in_one_write_so_a_kill_cannot_keep_part_of_a_frame(tmp_path, suffix,
                                                                                      monkeypatch):
    import yolobanana.results_io as results_io

    bunch = {"status": "ok", "bunch_box": [1.0, 2.0, 3.0, 4.0], "weight_kg": 12.5}
    record = {"frame": "f", "index": 0, "status": "ok", "bunches": [bunch, {**bunch, "weight_kg": 9.0}],
              "rejected": [{"status": "too_small", "bunch_box": [5.0, 6.0, 7.0, 8.0]}]}
    writes = []

    class Recorded:  # the file the writer opens, each write it makes seen on its way to the OS
        def __init__(self, f):
            self.f = f

        def write(self, data):
            writes.append(data if isinstance(data, str) else bytes(data).decode())
            return self.f.write(data)

        def __getattr__(self, name):
            return getattr(self.f, name)

    monkeypatch.setattr(results_io, "open", lambda *a, **k: Recorded(open(*a, **k)), raising=False)
    with results_io.ResultWriter(tmp_path / f"r{suffix}") as writer:
        before = len(writes)
        writer.write(record)
    assert len(writes) == before + 1  # the whole record, its three CSV rows included
    text = (tmp_path / f"r{suffix}").read_bytes().decode()
    assert text.endswith(writes[-1]) and writes[-1].count("\n") == (3 if suffix == ".csv" else 1)


def test_the_default_weight_model_is_read_from_the_shipped_file(sample_onnx, tmp_path, monkeypatch):
    import yolobanana.pipeline as pipeline_module
    from yolobanana.errors import InputError
    from yolobanana.weight import WeightModel

    edited = WeightModel(("h",), (0.02,), -1.0, source="edited by hand")
    edited.save(tmp_path / "w.json")
    monkeypatch.setattr(pipeline_module, "shipped_weight_model_path", lambda: tmp_path / "w.json")
    assert Pipeline.default(sample_onnx).weight_model == edited
    monkeypatch.setattr(pipeline_module, "shipped_weight_model_path", lambda: tmp_path / "gone.json")
    with pytest.raises(InputError, match="the shipped weight model is missing from this installation; pass "
                                         "--weight-model"):
        Pipeline.default(sample_onnx)

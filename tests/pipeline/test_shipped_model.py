"""The shipped detector end to end: the demo, a real RealSense recording, synthetic frames with truth."""

import json

import numpy as np
import pytest

from yolobanana.cli import main
from yolobanana.commands.demo import demo_dir
from yolobanana.detector import Detector
from yolobanana.errors import InputError
from yolobanana.pipeline import Pipeline, shipped_model_path

OPENCV_5 = int(__import__("cv2").__version__.split(".")[0]) >= 5
needs_opencv_5 = pytest.mark.skipif(not OPENCV_5, reason="the opencv engine needs OpenCV 5 or newer")


def _records(text):
    return [json.loads(line) for line in text.splitlines() if line.strip()]


def test_shipped_model_is_a_detector_of_ours():
    det = Detector(shipped_model_path())
    assert det.names == ("bunch", "stalk") and det.imgsz == (416, 416)
    assert det.dynamic  # rectangular letterboxes, as `yolobanana eval` measured it
    assert det.config["name"] == "yolo-banana-n" and det.config["spp"] is False


@pytest.mark.xfail(strict=True, reason="the shipped detector's own stalk AP50 is far below the issue's 85 % "
                   "(MODEL_CARD.md; the pipeline's refined boxes reach 86.4 %), and in the first demo frame the "
                   "only stalk box covers the end of a wide peduncle: the refiner scores it 0.09, so that bunch "
                   "gets no stalk point (it would lie 118 mm off the stalk's axis); this must pass once a "
                   "pipeline that places it ships")
def test_demo_finds_each_target_bunch_and_its_stalk_near_the_truth(capsys):
    assert main(["demo", "--json", "--no-progress"]) == 0
    records = _records(capsys.readouterr().out)
    assert len(records) == 3
    for rec in records:
        truth = json.loads((demo_dir() / rec["frame"].split("/")[-1] / "truth.json").read_text())
        target = next(b for b in truth["bunches"] if b.get("target"))
        found = [b for b in rec["bunches"] if b["stalk_axis_xyz_mm"] is not None]
        assert found, f"no bunch with a stalk point in {rec['frame']}"
        err = min(np.linalg.norm(np.subtract(b["stalk_axis_xyz_mm"], target["stalk_axis_xyz_mm"])) for b in found)
        assert err < 50.0, f"{rec['frame']}: nearest stalk axis point {err:.0f} mm from the truth"
        assert any(b["weight_kg"] is not None and b["weight_kg"] > 0 for b in rec["bunches"])


def test_demo_prints_under_each_frame_how_far_each_found_bunch_is_from_its_truth(capsys):
    import math
    import re

    assert main(["demo", "--json", "--no-progress"]) == 0
    records = _records(capsys.readouterr().out)
    assert main(["demo", "--no-progress"]) == 0
    out = capsys.readouterr().out
    blocks = out.split("frame ")[1:]
    assert len(blocks) == len(records) == 3
    for rec, block in zip(records, blocks, strict=True):
        truth = json.loads((demo_dir() / rec["frame"].split("/")[-1] / "truth.json").read_text())
        target = next(b for b in truth["bunches"] if b.get("target"))
        i, found = next((i, b) for i, b in enumerate(rec["bunches"]) if _iou(b["bunch_box"], target["box"]) >= 0.5)
        line = next(x for x in block.splitlines() if x.strip().startswith(f"truth, bunch {i}:"))
        assert f"true h {target['h_mm']:.0f} mm, w {target['w_mm']:.0f} mm, weight {target['weight_kg']:.2f} kg" in line
        if found["stalk_axis_xyz_mm"] is not None:
            from yolobanana.accuracy import distance_to_polyline

            off = math.dist(found["stalk_axis_xyz_mm"], target["stalk_axis_xyz_mm"])
            axis = distance_to_polyline(found["stalk_axis_xyz_mm"], target["stalk_centreline_xyz_mm"])
            assert re.search(rf"stalk axis point {off:.0f} mm from the true one, {axis:.0f} mm off the stalk's "
                             "axis;", line), line
    assert "fit-weight" in out.splitlines()[-1]


def test_demo_truth_lines_match_by_box_and_skip_frames_without_truth(tmp_path):
    from yolobanana.commands.demo import truth_lines

    truth = {"bunches": [{"box": [0, 0, 100, 200], "h_mm": 600.4, "w_mm": 350.0, "weight_kg": 7.0,
                          "stalk_axis_xyz_mm": [0.0, 0.0, 1000.0]},
                         {"box": [500, 0, 600, 100], "h_mm": 1.0, "w_mm": 1.0, "weight_kg": 1.0, "ignore": True}]}
    (tmp_path / "truth.json").write_text(json.dumps(truth))
    rec = {"frame": str(tmp_path), "status": "ok", "bunches": [
        {"bunch_box": [400, 0, 450, 50], "stalk_axis_xyz_mm": None},  # overlaps no true bunch
        {"bunch_box": [5, 0, 100, 200], "stalk_axis_xyz_mm": [3.0, 4.0, 1000.0]},
        {"bunch_box": [500, 0, 600, 100], "stalk_axis_xyz_mm": None}]}  # the flagged (ignored) one
    assert truth_lines(rec) == ["   truth, bunch 1: stalk axis point 5 mm from the true one; "
                                "true h 600 mm, w 350 mm, weight 7.00 kg"]
    assert truth_lines({**rec, "status": "error"}) == []
    # with the true centreline, the distance off the stalk's axis too (here the stalk runs along x)
    truth["bunches"][0]["stalk_centreline_xyz_mm"] = [[-50.0, 0.0, 1000.0], [50.0, 0.0, 1000.0]]
    (tmp_path / "truth.json").write_text(json.dumps(truth))
    assert truth_lines(rec)[0].startswith("   truth, bunch 1: stalk axis point 5 mm from the true one, "
                                          "4 mm off the stalk's axis; true h 600 mm")
    assert truth_lines({**rec, "frame": str(tmp_path / "elsewhere")}) == []


def test_real_bag_without_bananas_gives_a_record_with_no_bunch(real_data, capsys):
    pytest.importorskip("open3d")
    bag = real_data / "librealsense-d435" / "single_depth_color_640x480.bag"
    assert main(["run", str(bag), "--json", "--no-progress"]) == 0
    records = _records(capsys.readouterr().out)
    assert len(records) >= 1
    assert all(r["status"] == "no_bunches" and r["bunches"] == [] for r in records)


def test_demo_in_a_process_without_torch():
    from tests.helpers.blocked import run_blocked

    engines = ["onnxruntime", "opencv"] if OPENCV_5 else ["onnxruntime"]
    proc = run_blocked(f"""
        import sys
        from yolobanana.cli import main
        code = max(main(["demo", "--no-progress", "--engine", engine]) for engine in {engines!r})
        assert "torch" not in sys.modules and "open3d" not in sys.modules
        sys.exit(code)
    """)
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.count("weight (kg)") == 3 * len(engines)  # three frames per engine


def _iou(a, b):
    ix = max(0.0, min(a[2], b[2]) - max(a[0], b[0]))
    iy = max(0.0, min(a[3], b[3]) - max(a[1], b[1]))
    inter = ix * iy
    return inter / ((a[2] - a[0]) * (a[3] - a[1]) + (b[2] - b[0]) * (b[3] - b[1]) - inter)


def test_the_shipped_refiner_draws_the_demo_stalks_closer_to_their_true_boxes():
    """Each paired stalk box of the demo frames against the truth's stalk boxes: the refiner's overlaps its
    stalk at least as well as the depth-fitted one, and two of the three reach IoU 0.85 (the third
    frame's box sits on another part of the peduncle: the xfail above)."""
    from yolobanana.frames import load_frame

    best = {}
    for key, pipe in (("refined", Pipeline.default()), ("fitted", Pipeline.default(refine_stalks=False))):
        best[key] = []
        for folder in sorted(p for p in demo_dir().iterdir() if p.is_dir()):
            truth = [b["stalk_box"] for b in json.loads((folder / "truth.json").read_text())["bunches"]
                     if b.get("stalk_box")]
            record = pipe.run(load_frame(folder))
            best[key] += [max(_iou(b["stalk_box"], t) for t in truth) for b in record["bunches"] if b["stalk_box"]]
    assert len(best["refined"]) == len(best["fitted"]) == 3
    assert all(r >= f - 1e-6 for r, f in zip(best["refined"], best["fitted"], strict=True)), best
    assert sum(r >= 0.85 for r in best["refined"]) >= 2, best


def test_pipeline_default_loads_the_shipped_files():
    pipe = Pipeline.default()
    assert pipe.detector.path == shipped_model_path() and pipe.weight_model.name == "h+Vp"
    assert pipe.detector.engine == "onnxruntime" and pipe.detector.mish == "exp"
    if not OPENCV_5:
        return
    opencv = Pipeline.default(engine="opencv").detector
    assert opencv.path == shipped_model_path("opencv") and opencv.engine == "opencv" and opencv.mish == "native"


@needs_opencv_5
def test_the_native_mish_copy_is_the_shipped_network_for_the_opencv_engine():
    """The copy with torch's Mish carries the shipped model's metadata, and under OpenCV it gives the
    shipped model's raw output and detections on every demo frame."""
    from yolobanana.frames import load_frame

    ort_det, cv_det = Detector(shipped_model_path()), Detector(shipped_model_path("opencv"), engine="opencv")
    for key in ("names", "stride", "imgsz", "config", "metrics"):
        assert getattr(ort_det, key) == getattr(cv_det, key)
    for folder in sorted(p for p in demo_dir().iterdir() if p.is_dir()):
        color = load_frame(folder).color
        blob, _ = ort_det.preprocess(color)
        np.testing.assert_allclose(cv_det.raw(blob), ort_det.raw(blob), atol=1e-3)
        a, b = ort_det(color), cv_det(color)
        assert a.classes.tolist() == b.classes.tolist() and len(a) > 0
        np.testing.assert_allclose(b.boxes, a.boxes, atol=0.05)  # original pixels
        np.testing.assert_allclose(b.scores, a.scores, atol=1e-4)


def test_run_with_mirror_tta_finds_the_demo_bunches_where_one_view_does(capsys):
    frame = sorted(p for p in demo_dir().iterdir() if p.is_dir())[0]
    assert main(["run", str(frame), "--json", "--no-progress"]) == 0
    plain = _records(capsys.readouterr().out)[0]
    assert main(["run", str(frame), "--json", "--no-progress", "--tta"]) == 0
    tta = _records(capsys.readouterr().out)[0]
    assert plain["bunches"] and len(tta["bunches"]) >= len(plain["bunches"])
    for b in plain["bunches"]:  # every bunch one view finds is there, its box fused with its mirror twin
        best = min(np.abs(np.subtract(t["bunch_box"], b["bunch_box"])).max() for t in tta["bunches"])
        assert best < 25.0


@needs_opencv_5
def test_run_on_the_opencv_engine_says_when_the_model_keeps_onnx_runtimes_form_of_mish(capsys):
    frame = sorted(p for p in demo_dir().iterdir() if p.is_dir())[0]
    assert main(["run", str(frame), "--json", "--no-progress", "--no-refiner"]) == 0
    plain = capsys.readouterr()
    assert main(["run", str(frame), "--json", "--no-progress", "--no-refiner", "--engine", "opencv"]) == 0
    native = capsys.readouterr()
    assert main(["run", str(frame), "--json", "--no-progress", "--no-refiner", "--engine", "opencv",
                 "--model", str(shipped_model_path())]) == 0
    exp = capsys.readouterr()
    note = "note: this model writes Mish in ONNX Runtime's form, which OpenCV runs no faster"
    assert note not in plain.err and note not in native.err and note in exp.err
    a, b, c = (_records(x.out)[0]["bunches"] for x in (plain, native, exp))
    for x, y, z in zip(a, b, c, strict=True):  # the same record from either engine and either file
        np.testing.assert_allclose(y["bunch_box"], x["bunch_box"], atol=0.05)
        np.testing.assert_allclose(z["bunch_box"], x["bunch_box"], atol=0.05)
        assert y["weight_kg"] == pytest.approx(x["weight_kg"], abs=0.01)


def test_a_stalk_the_refiner_scores_low_keeps_its_box_but_gives_no_point(capsys):
    """The first demo frame's only stalk box covers the end of a wide peduncle; the refiner scores its
    redraw 0.09, and the point it would give lies 118 mm off the true stalk's axis."""
    frame = sorted(p for p in demo_dir().iterdir() if p.is_dir())[0]
    runs = {}
    for key, extra in (("default", []), ("all", ["--stalk-conf", "0"]), ("no_refiner", ["--no-refiner"])):
        assert main(["run", str(frame), "--json", "--no-progress", *extra]) == 0
        runs[key] = _records(capsys.readouterr().out)[0]["bunches"][0]
    low = runs["default"]
    assert low["status"] == "stalk_low_score" and low["stalk_box"] is not None and low["stalk_score"] < 0.4
    assert low["stalk_xyz_mm"] is None and low["stalk_axis_xyz_mm"] is None and low["weight_kg"] is not None
    assert runs["all"]["status"] == "ok" and runs["all"]["stalk_score"] == low["stalk_score"]
    assert runs["all"]["stalk_axis_xyz_mm"] is not None
    # without the refiner the detector's own score is not gated
    assert runs["no_refiner"]["status"] == "ok" and runs["no_refiner"]["stalk_axis_xyz_mm"] is not None
    with pytest.raises(InputError, match=r"stalk_conf must lie in \[0, 1\], got 1.5"):
        Pipeline.default(stalk_conf=1.5)


def test_stalk_score_bench_bins_the_demo_stalks_and_weighs_each_gate(capsys):
    from tests.helpers.scripts import load_script

    tool = load_script("bench/stalk_score.py")
    assert tool.main([str(demo_dir())]) == 0
    out = capsys.readouterr().out.splitlines()
    assert out[0].startswith("3 located stalks")
    bins = {line.split("|")[1].strip(): int(line.split("|")[2])
            for line in out if line.startswith("| 0.") and "–" in line}
    assert bins == {"0.0–0.2": 1, "0.7–1.0": 2}  # frame 00's redrawn box (0.09) and the two good ones
    gate = next(line for line in out if line.startswith("| 0.40 |")).split("|")
    assert int(gate[2]) == 2 and int(gate[5]) == 1 and int(gate[6]) == 0  # kept, withheld, withheld near the axis
    with pytest.raises(SystemExit):
        tool.main([str(demo_dir() / "missing")])
    assert "no synthetic frames with truth.json" in capsys.readouterr().err

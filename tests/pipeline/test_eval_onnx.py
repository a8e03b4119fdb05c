"""``yolobanana eval`` on an exported ONNX model: AP and the measurement sections without PyTorch."""

import json
import shutil

import pytest

from tests.helpers.blocked import run_blocked
from yolobanana.commands.measure import sample_dir

pytest.importorskip("pycocotools")


@pytest.fixture
def onnx_set(tmp_path):
    """A one-image 'test' split made of the packaged sample: its colour image, its truth boxes as COCO
    ground truth, and its frame folder for the measurement."""
    sample = sample_dir()
    shutil.copytree(sample, tmp_path / "frames" / "000000")
    (tmp_path / "images" / "test").mkdir(parents=True)
    shutil.copy(sample / "color.jpg", tmp_path / "images" / "test" / "000000.jpg")
    truth = json.loads((sample / "truth.json").read_text())["bunches"][0]
    anns = [{"id": k + 1, "image_id": 0, "category_id": k + 1, "iscrowd": 0,
             "bbox": [b[0], b[1], b[2] - b[0], b[3] - b[1]], "area": (b[2] - b[0]) * (b[3] - b[1])}
            for k, b in enumerate((truth["box"], truth["stalk_box"]))]
    (tmp_path / "annotations").mkdir()
    (tmp_path / "annotations" / "test.json").write_text(json.dumps({
        "images": [{"id": 0, "file_name": "000000.jpg", "width": 1280, "height": 720}], "annotations": anns,
        "categories": [{"id": 1, "name": "bunch"}, {"id": 2, "name": "stalk"}]}))
    return tmp_path


def _eval(onnx_set, sample_onnx, out, *flags) -> dict:
    proc = run_blocked(f"""
        import sys
        from yolobanana.cli import main
        sys.exit(main(["eval", "--data", {str(onnx_set)!r}, "--weights", {str(sample_onnx)!r},
                       "--out", {str(out)!r}, *{list(flags)!r}]))
    """)
    assert proc.returncode == 0, proc.stderr[-2000:]
    return proc, json.loads((out / "eval.json").read_text())


def test_eval_of_an_onnx_model_runs_without_torch(onnx_set, sample_onnx, tmp_path):
    """The fixed-prediction model returns exactly the sample's boxes, so AP is 100 % for both classes, and
    with the detector's stalk boxes its measured stalk is the one the truth-box measurement finds."""
    out = tmp_path / "eval"
    proc, report = _eval(onnx_set, sample_onnx, out, "--detector-stalk-boxes")
    assert "ONNX Runtime" in proc.stdout
    assert report["command"] == (f"yolobanana eval --data {onnx_set} --weights {sample_onnx} --out {out} "
                                 "--detector-stalk-boxes")  # what bench/accuracy.py records
    det = report["detection"]
    assert det["runtime"] == "onnxruntime" and det["images"] == 1 and det["imgsz"] == 416
    assert [det["per_class"][c]["AP50"] for c in ("bunch", "stalk")] == pytest.approx([1.0, 1.0])
    ours, truth = report["measurement_detector"]["stalk"]["axis"], report["measurement_truth_boxes"]["stalk"]["axis"]
    assert ours["n"] == truth["n"] == 1 and ours["mean_mm"] == pytest.approx(truth["mean_mm"], abs=0.5)
    assert "detection_pipeline" not in report


def test_eval_scores_the_pipelines_tightened_stalk_boxes_on_the_frames(onnx_set, sample_onnx, tmp_path):
    """By default the pipeline's boxes are scored too. The sample's stalk box frames its pixels exactly;
    tightened, it keeps them and gains the 2 px pad each side (47 -> 51 px wide, IoU 0.92 with the truth):
    a match at IoU 0.50-0.90 and not at 0.95, so AP50:95 is 0.9 where the detector's own box scores 1, on
    the images and on the frames alike. The pipeline's boxes are those redrawn by the shipped stalk
    refiner; ``--no-refiner`` scores the tightened ones as the pipeline's."""
    proc, report = _eval(onnx_set, sample_onnx, tmp_path / "eval")
    assert "Detection with the pipeline's boxes" in proc.stdout
    assert "Detection on the frames at full resolution, the detector's own boxes" in proc.stdout
    own = report["detection_pipeline"]["detector_boxes"]["per_class"]
    assert own["stalk"]["AP50_95"] == pytest.approx(1.0) and own["bunch"]["AP50"] == pytest.approx(1.0)
    det, piped = report["detection"], report["detection_pipeline"]
    assert piped["images"] == 1 and piped["imgsz"] == 416
    assert piped["per_class"]["bunch"] == pytest.approx(det["per_class"]["bunch"])
    tight = piped["tightened_boxes"]["per_class"]["stalk"]
    assert tight["AP50"] == pytest.approx(1.0) and tight["AP50_95"] == pytest.approx(0.9)
    assert det["per_class"]["stalk"]["AP50_95"] == pytest.approx(1.0)
    assert "redrawn and rescored by the stalk refiner stalk-refiner.onnx and NMS, 2 passes" in piped["boxes"]
    assert "redrawn by the stalk refiner stalk-refiner.onnx, 2 passes" in proc.stdout and piped["refiner_passes"] == 2
    assert 0 <= piped["per_class"]["stalk"]["AP50_95"] <= 1
    assert report["measurement_detector"]["statuses"].get("stalk_low_score", 0) == 0
    _, strict = _eval(onnx_set, sample_onnx, tmp_path / "strict", "--stalk-conf", "1")  # no refined score reaches 1
    statuses = strict["measurement_detector"]["statuses"]
    assert statuses.get("stalk_low_score", 0) >= 1 and statuses.get("ok", 0) == 0
    proc, plain = _eval(onnx_set, sample_onnx, tmp_path / "plain", "--no-refiner", "--no-measure")
    piped = plain["detection_pipeline"]
    assert "tightened_boxes" not in piped and "refiner" not in piped["boxes"]
    assert piped["per_class"]["stalk"]["AP50"] == pytest.approx(1.0)
    assert piped["per_class"]["stalk"]["AP50_95"] == pytest.approx(0.9)


def test_eval_of_a_checkpoint_still_needs_torch(onnx_set, tmp_path):
    proc = run_blocked(f"""
        import sys
        from yolobanana.cli import main
        sys.exit(main(["eval", "--data", {str(onnx_set)!r}, "--weights", {str(tmp_path / 'w.pt')!r}]))
    """)
    assert proc.returncode == 3 and "an exported .onnx model needs no torch" in proc.stderr


def test_eval_of_an_onnx_model_without_pycocotools_names_the_extra(onnx_set, sample_onnx):
    proc = run_blocked(f"""
        import sys
        from yolobanana.cli import main
        sys.exit(main(["eval", "--data", {str(onnx_set)!r}, "--weights", {str(sample_onnx)!r}, "--no-measure"]))
    """, blocked=("torch", "torchvision", "open3d", "pycocotools"))
    assert proc.returncode == 3 and "yolobanana[eval]" in proc.stderr, proc.stderr[-1000:]


@pytest.mark.parametrize("flags, problem", [
    (["--weight-fit-data", "NOFRAMES"], "--weight-fit-data: no RGB-D frames with truth"),
    (["--weight-fit-data", "SET", "--weight-fit-limit", "0", "--weight-fit-split", "all"],
     "--weight-fit-limit must be at least 1, got 0"),
    (["--weight-fit-data", "SET"], "--weight-fit-split: no split 'train' (images/train); it has: test, or use 'all'"),
])
def test_eval_refuses_a_weight_fit_folder_without_frames_or_a_bad_limit(onnx_set, sample_onnx, tmp_path, capfd,
                                                                        flags, problem):
    from yolobanana.cli import main

    (tmp_path / "noframes").mkdir()
    flags = [{"NOFRAMES": str(tmp_path / "noframes"), "SET": str(onnx_set)}.get(f, f) for f in flags]
    rc = main(["eval", "--data", str(onnx_set), "--weights", str(sample_onnx), "--out", str(tmp_path / "e"), *flags])
    err = capfd.readouterr().err.strip().splitlines()
    assert rc == 2 and len(err) == 1 and problem in err[0], err
    assert not (tmp_path / "e" / "eval.json").exists()


def test_eval_fits_the_weight_on_another_folder_through_the_command_line(onnx_set, sample_onnx, tmp_path):
    """The one-frame set fitting itself: one bunch cannot fit a model, and each section says so."""
    proc, report = _eval(onnx_set, sample_onnx, tmp_path / "eval", "--no-measure", "--weight-fit-data",
                         str(onnx_set), "--weight-fit-split", "all")
    assert "measurement_detector" not in report  # --no-measure: nothing to fit for
    proc, report = _eval(onnx_set, sample_onnx, tmp_path / "eval2", "--weight-fit-data", str(onnx_set),
                         "--weight-fit-split", "all", "--weight-fit-limit", "1")
    for section in ("measurement_truth_boxes", "measurement_detector"):
        entry = report[section]["weight"]["fit h, other set"]
        assert entry == {"error": "1 training rows cannot fit 2 parameters (at least 3 are needed, one more than "
                                  "the parameters)"}, entry
    assert ("| weight, fit h, other set | - | - | - | - | 1 training rows cannot fit 2 parameters (at least 3 are "
            "needed, one more than the parameters) |") in proc.stdout


@pytest.mark.skipif(int(__import__("cv2").__version__.split(".")[0]) < 5, reason="the opencv engine needs OpenCV 5")
def test_eval_on_the_opencv_engine_scores_what_onnx_runtime_scores(onnx_set, sample_onnx, tmp_path):
    """``--engine opencv`` runs every torch-free section on OpenCV's DNN module, as ``run --engine opencv``
    does; the fixed-prediction model gives the same AP and the same measurement on both runtimes."""
    flags = ("--detector-stalk-boxes", "--no-refiner")
    _, ort = _eval(onnx_set, sample_onnx, tmp_path / "ort", *flags)
    proc, cv = _eval(onnx_set, sample_onnx, tmp_path / "cv", *flags, "--engine", "opencv")
    assert "OpenCV DNN" in proc.stdout and "ONNX Runtime" not in proc.stdout
    assert cv["engine"] == "opencv" and ort["engine"] == "onnxruntime"
    assert cv["detection"]["runtime"] == "opencv"
    for c in ("bunch", "stalk"):
        assert cv["detection"]["per_class"][c] == pytest.approx(ort["detection"]["per_class"][c])
        assert cv["detection"]["per_class"][c]["AP50"] == pytest.approx(1.0)
    got, want = cv["measurement_detector"], ort["measurement_detector"]
    assert got["statuses"] == want["statuses"]
    assert got["stalk"]["axis"]["mean_mm"] == pytest.approx(want["stalk"]["axis"]["mean_mm"], abs=0.01)


def test_eval_of_a_model_with_nms_inside_says_it_needs_one_without(onnx_set, sample_boxes, tmp_path, capsys):
    from tests.pipeline.conftest import export_fixed_detector
    from yolobanana.cli import main

    nms = export_fixed_detector(sample_boxes, tmp_path / "nms.onnx", nms=True)
    assert main(["eval", "--data", str(onnx_set), "--weights", str(nms), "--out", str(tmp_path / "e"),
                 "--no-measure"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err[-1] == (f"yolobanana eval: error: {nms}: eval needs the detections down to a score of 0.001 through "
                       "NMS at IoU 0.6, which this model, NMS in its graph, cannot give: evaluate the model exported "
                       "without --nms")


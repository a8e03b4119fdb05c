"""Accuracy against synthetic truth, on copies of the packaged sample frame (which carries truth.json)."""

import json
import shutil
from dataclasses import replace

import numpy as np
import pytest

from yolobanana.accuracy import distance_to_polyline, evaluate, format_report, plot_report, truth_detections
from yolobanana.commands.measure import sample_dir
from yolobanana.errors import InputError


@pytest.fixture
def truth_set(tmp_path):
    """DATA/frames/<id>/ with three copies of the sample; the third has a flagged second bunch."""
    for i in range(3):
        shutil.copytree(sample_dir(), tmp_path / "frames" / f"{i:06d}")
    t = tmp_path / "frames" / "000002" / "truth.json"
    truth = json.loads(t.read_text())
    truth["bunches"].append({**truth["bunches"][0], "box": [0, 0, 40, 40], "ignore": True})
    t.write_text(json.dumps(truth))
    return tmp_path


def test_truth_boxes_reproduce_the_sample_truth(truth_set, tmp_path):
    report = evaluate(truth_set, boxes="truth")
    assert report.frames == 3 and report.truth_bunches == 3 and report.matched == 3  # flagged one left out
    axis, surface = report.stalk["axis"], report.stalk["surface"]
    assert axis["n"] == 3 and axis["mean_mm"] < 3.0 and surface["mean_mm"] < 3.0
    h = report.size["h_mm"]
    assert h["n"] == 3 and abs(h["bias"]) < 0.05 * 671.0  # the object plane sits at the front fingers
    assert report.weight["paper h+Vp"]["n"] == 3
    text = format_report(report)
    assert "axis point | 3 |" in text and "bunch height h (mm)" in text
    assert "off the stalk's axis" not in text  # the sample's truth has no centreline
    pngs = plot_report(report, tmp_path / "plots")
    assert all(p.stat().st_size > 1000 for p in pngs)
    behind = evaluate(truth_set, boxes="truth", plane_offset=0.25)  # the true boxes measured on a plane behind
    assert behind.size["h_mm"]["bias"] > h["bias"] + 40 and behind.stalk == report.stalk


def test_distance_to_polyline_by_hand():
    line = [[0.0, 0.0, 0.0], [10.0, 0.0, 0.0], [10.0, 10.0, 0.0]]
    assert distance_to_polyline([5.0, 3.0, 4.0], line) == pytest.approx(5.0)  # beside the first segment
    assert distance_to_polyline([12.0, 5.0, 0.0], line) == pytest.approx(2.0)  # beside the second
    assert distance_to_polyline([-3.0, 4.0, 0.0], line) == pytest.approx(5.0)  # beyond an end
    assert distance_to_polyline([20.0, 20.0, 0.0], line) == pytest.approx(200**0.5)
    assert distance_to_polyline([1.0, 2.0, 2.0], [[1.0, 0.0, 0.0]]) == pytest.approx(8**0.5)  # one point
    assert distance_to_polyline([1.0, 1.0, 1.0], [[0.0, 0.0, 0.0], [0.0, 0.0, 0.0]]) == pytest.approx(3**0.5)


def test_off_axis_distance_and_share_inside_the_stalk(truth_set):
    """With a centreline in the truth: the axis point's distance to it, whatever its place along the stalk."""
    for i, shift in enumerate((0.0, 0.0, 60.0)):
        t = truth_set / "frames" / f"{i:06d}" / "truth.json"
        truth = json.loads(t.read_text())
        b = truth["bunches"][0]
        axis = np.array(b["stalk_axis_xyz_mm"]) + [shift, 0.0, 0.0]
        b["stalk_centreline_xyz_mm"] = [(axis + [0.0, dy, 0.0]).tolist() for dy in (-150.0, 0.0, 150.0)]
        b["stalk_radius_mm"] = 40.0
        t.write_text(json.dumps(truth))
    report = evaluate(truth_set, boxes="truth")
    off = report.stalk["off_axis"]
    assert off["n"] == 3 and off["inside_stalk"] == pytest.approx(2 / 3)  # 60 mm > the sample's stalk radius
    # frames 0 and 1 are the same measurement, at the median's distance d < 3 mm; frame 2's is 60 ± d
    assert off["median_mm"] < 3.0 and 57.0 < 3 * off["mean_mm"] - 2 * off["median_mm"] < 63.0
    text = format_report(type(report).from_dict(json.loads(json.dumps(report.as_dict()))))
    assert "axis point, off the stalk's axis | 3 |" in text and "67 % of 3" in text
    assert off["hidden"]["n"] == 0 and off["shown"]["n"] == 3  # the sample's stalk shows at its centre
    assert "Found hidden" not in text
    off["hidden"] = {"n": 1, "mean_mm": 60.0, "median_mm": 60.0}
    off["shown"] = {"n": 2, "mean_mm": 2.0, "median_mm": 2.0}
    assert ("Found hidden at the box centre (`stalk_hidden`): 1 of 3, off the axis by 60.0 mm on average (median "
            "60.0); the others 2.0 mm (median 2.0).") in format_report(report)


def test_clear_view_subset_keeps_only_well_visible_objects(truth_set):
    t = truth_set / "frames" / "000001" / "truth.json"
    truth = json.loads(t.read_text())
    truth["bunches"][0].update(visible_fraction=0.5, stalk_visible_fraction=0.95)
    t.write_text(json.dumps(truth))
    t = truth_set / "frames" / "000000" / "truth.json"
    truth = json.loads(t.read_text())
    truth["bunches"][0].update(visible_fraction=0.95, stalk_visible_fraction=0.4)
    t.write_text(json.dumps(truth))
    report = evaluate(truth_set, boxes="truth")
    assert report.size["h_mm"]["n"] == 3 and report.stalk["axis"]["n"] == 3
    assert report.clear["size"]["h_mm"]["n"] == 2 and report.clear["stalk"]["axis"]["n"] == 2
    assert report.weight["paper h+Vp"]["n"] == 3 and report.clear["weight"]["paper h+Vp"]["n"] == 2
    again = type(report).from_dict(json.loads(json.dumps(report.as_dict())))
    assert json.dumps(again.clear) == json.dumps(report.clear)  # (NaN != NaN, so compare the JSON)
    text = format_report(again)
    assert "axis point, clear view (≥ 90 % visible) | 2 |" in text
    assert "bunch width w (mm), clear view (≥ 90 % visible) | 2 |" in text
    assert "weight (kg), paper h+Vp (all), clear view (≥ 90 % visible) | 2 |" in text


def test_accuracy_by_occlusion_bins_each_object_by_its_own_share(truth_set, tmp_path):
    """Bunches by their occlusion, stalks by theirs; ``occlusion_fraction`` where the truth has it (a set
    without it falls back to ``1 − visible_fraction``, and the table says which)."""
    shares = {0: (0.05, 0.6), 1: (0.35, 0.05), 2: (0.6, 0.2)}  # frame: (bunch, stalk) occluded
    for i, (bunch, stalk) in shares.items():
        t = truth_set / "frames" / f"{i:06d}" / "truth.json"
        truth = json.loads(t.read_text())
        truth["bunches"][0].update(occlusion_fraction=bunch, stalk_occlusion_fraction=stalk,
                                   visible_fraction=0.1, stalk_visible_fraction=0.1)  # not what it bins by
        t.write_text(json.dumps(truth))
    report = evaluate(truth_set, boxes="truth")
    table = report.by_occlusion
    assert table["source"] == "occlusion_fraction"
    assert [(b["bunches"], b["stalks"]) for b in table["bins"]] == [(1, 1), (0, 1), (1, 0), (1, 1)]
    # the three frames are the same measurement: each bin that holds one shows the same errors
    full = report.size["h_mm"]["mape"]
    assert all(b["h_mm_mape"] == pytest.approx(full) for b in table["bins"] if b["bunches"])
    assert table["bins"][1]["axis_mean_mm"] == pytest.approx(report.stalk["axis"]["mean_mm"])
    text = format_report(type(report).from_dict(json.loads(json.dumps(report.as_dict()))))
    assert "from the truth's occlusion_fraction" in text
    assert "| [10, 30) % | 0 | - | - | 1 |" in text and "| [50, 100] % | 1 |" in text
    plots = {p.name: p for p in plot_report(report, tmp_path / "plots")}
    assert plots["error_by_occlusion.png"].stat().st_size > 1000
    for i in shares:  # an older set: the visible fraction stands in
        t = truth_set / "frames" / f"{i:06d}" / "truth.json"
        truth = json.loads(t.read_text())
        for key in ("occlusion_fraction", "stalk_occlusion_fraction"):
            truth["bunches"][0].pop(key)
        t.write_text(json.dumps(truth))
    older = evaluate(truth_set, boxes="truth").by_occlusion
    assert older["source"] == "1 - visible_fraction"
    assert [(b["bunches"], b["stalks"]) for b in older["bins"]] == [(0, 0), (0, 0), (0, 0), (3, 3)]


def test_a_bunch_cut_by_the_frame_is_counted_but_not_sized(truth_set):
    t = truth_set / "frames" / "000001" / "truth.json"
    truth = json.loads(t.read_text())
    calib = json.loads((truth_set / "frames" / "000001" / "calibration.json").read_text())
    truth["bunches"][0]["box"][3] = calib["color_intrinsics"]["height"]  # the box now reaches the bottom
    t.write_text(json.dumps(truth))
    report = evaluate(truth_set, boxes="truth")
    assert report.matched == 3 and report.statuses["cut_by_frame"] == 1
    assert report.size["h_mm"]["n"] == 2 and report.weight["paper h+Vp"]["n"] == 2
    assert report.stalk["axis"]["n"] == 3  # its stalk is still located
    again = type(report).from_dict(json.loads(json.dumps(report.as_dict())))
    assert again.statuses == report.statuses
    assert "cut_by_frame 1" in format_report(again) and "scored on the 2 the pipeline sized" in format_report(again)


def test_weight_ceiling_fits_the_true_sizes(tmp_path):
    """The true-size fit scores the truth's own h and w: exact when weight is linear in h and w²h."""
    from yolobanana.accuracy import TRUE_SIZE_FIT, MatchedBunch, _weight_stats

    rng = np.random.default_rng(0)
    rows = []
    for i in range(40):
        h, w = rng.uniform(600, 1400), rng.uniform(350, 650)
        record = {"h_mm": 0.9 * h, "w_mm": 0.8 * w + rng.normal(0, 40), "P": 0.6, "weight_kg": 10.0}
        truth = {"h_mm": h, "w_mm": w, "weight_kg": 1.0 + 0.01 * h + 3e-8 * w * w * h}
        rows.append(MatchedBunch(str(i), record, truth, 1.0))
    stats = _weight_stats(rows, 0.3, 0)
    assert stats[TRUE_SIZE_FIT]["r2"] == pytest.approx(1.0, abs=1e-9)
    assert stats[TRUE_SIZE_FIT]["n"] == 12 and stats[TRUE_SIZE_FIT]["n_fit"] == 28
    assert stats["fit h+Vp"]["r2"] < 0.99  # the noisy measured width


def _weighed_rows(rng, n, h_range):
    from yolobanana.accuracy import MatchedBunch

    rows = []
    for i in range(n):
        h = rng.uniform(*h_range)
        record = {"h_mm": h, "w_mm": 0.5 * h, "P": 0.6, "weight_kg": 10.0}
        rows.append(MatchedBunch(str(i), record, {"weight_kg": -2.0 + 0.02 * h}, 1.0))
    return rows


def test_weight_models_fitted_on_another_set_score_every_bunch_of_this_one():
    """Fitted on one set (all of it) and scored on another: an exact linear law in h is recovered
    from bunches of other heights, and every test bunch is scored."""
    from yolobanana.accuracy import TRUE_SIZE_FIT, MatchedBunch, weight_transfer_stats

    rng = np.random.default_rng(1)
    train, test = _weighed_rows(rng, 30, (600, 900)), _weighed_rows(rng, 12, (1000, 1400))
    test.append(MatchedBunch("cut", {"h_mm": None, "weight_kg": None}, {"weight_kg": 5.0}, 1.0))  # not sized
    stats = weight_transfer_stats(train, test, "30 frames of train_v2/train")
    h = stats["fit h, other set"]
    assert h["n"] == 12 and h["n_fit"] == 30 and h["fit_on"] == "30 frames of train_v2/train"
    assert h["r2"] == pytest.approx(1.0, abs=1e-9) and h["coef"] == pytest.approx([0.02])
    assert h["intercept"] == pytest.approx(-2.0)
    assert set(stats) == {f"fit {m}, other set" for m in ("h+Vp", "h+w+P", "Vp", "h")}  # no true sizes here
    for r in train + test:
        r.truth.update(h_mm=r.record["h_mm"] or 1000.0, w_mm=r.record.get("w_mm") or 500.0)
    ceiling = weight_transfer_stats(train, test, "x")[f"{TRUE_SIZE_FIT}, other set"]
    assert ceiling["n_fit"] == 30 and ceiling["n"] == 12 and ceiling["r2"] > 0.999
    few = weight_transfer_stats(train, test[:1], "x")
    assert few["fit h, other set"] == {"error": "1 weighed bunches to score"}
    assert "error" in weight_transfer_stats(train[:2], test, "x")["fit h+w+P, other set"]  # too few to fit


def test_evaluate_fits_the_weight_on_another_folder_and_labels_it(truth_set, tmp_path):
    other = tmp_path / "other"
    shutil.copytree(truth_set / "frames", other / "frames")
    report = evaluate(truth_set, boxes="truth", fit_data=other, fit_split=None, fit_limit=3)
    entry = report.weight["fit h, other set"]
    assert entry["n"] == 3 and entry["n_fit"] == 3 and entry["fit_on"] == "3 frames of other"
    assert "fit h, other set" in report.clear["weight"]
    text = format_report(report)
    assert "| weight (kg), fit h (fit on 3 bunches of 3 frames of other; all) | 3 |" in text
    # two bunches would fit h's two parameters exactly: refused, and the report says so
    few = evaluate(truth_set, boxes="truth", fit_data=other, fit_split=None, fit_limit=2)
    assert few.weight["fit h, other set"] == {"error": "2 training rows cannot fit 2 parameters (at least 3 are "
                                                       "needed, one more than the parameters)"}
    with pytest.raises(InputError, match="in split 'train'"):
        evaluate(truth_set, boxes="truth", fit_data=other)  # no images/train in that folder


def test_detector_boxes_match_truth_boxes(truth_set, sample_onnx):
    from yolobanana.pipeline import Pipeline

    det = evaluate(truth_set, Pipeline.default(sample_onnx, tighten_stalks=False), boxes="detector")
    ref = evaluate(truth_set, boxes="truth")
    assert det.matched == 3
    assert det.stalk["axis"]["mean_mm"] == pytest.approx(ref.stalk["axis"]["mean_mm"], abs=0.5)


def test_truth_detections_skip_flagged_objects():
    truth = {"bunches": [{"box": [0, 0, 10, 10], "stalk_box": [2, 0, 4, 2], "ignore": False},
                         {"box": [20, 20, 30, 30], "stalk_box": None, "ignore": True}]}
    dets = truth_detections(truth)
    assert [d.cls for d in dets] == [0, 1]
    np.testing.assert_allclose(dets[1].xyxy, [2, 0, 4, 2])


def test_errors(tmp_path):
    with pytest.raises(InputError, match="no synthetic frames"):
        evaluate(tmp_path, boxes="truth")
    with pytest.raises(ValueError, match="needs a pipeline"):
        evaluate(tmp_path, boxes="detector")


def test_ap_table_rows_per_class_and_all():
    from yolobanana.accuracy import ap_table

    det = {"mAP50": 0.6, "mAP50_95": 0.3, "per_class": {"bunch": {"AP50": 0.95, "AP50_95": 0.5, "AP30": 0.97},
                                                        "stalk": {"AP50": 0.25, "AP50_95": 0.1, "AP30": float("nan")}}}
    rows = ap_table(det)
    assert rows[2:] == ["| bunch | 95.0 % | 50.0 % | 97.0 % |", "| stalk | 25.0 % | 10.0 % | - |",
                        "| all | 60.0 % | 30.0 % | |"]
    assert ap_table({}) == rows[:2]


def test_bench_accuracy_writes_a_tta_or_named_report_to_its_own_section(truth_set, tmp_path, monkeypatch):
    from tests.helpers.scripts import load_script

    bench = load_script("bench/accuracy.py")
    report = evaluate(truth_set, boxes="truth")
    written, targets = {}, set()

    def write_section(name, body, path):
        written[name] = body
        targets.add(path)

    monkeypatch.setattr(bench, "write_section", write_section)
    for tta in (False, True):
        data = {"data": "D", "split": "test", "weights": "W.pt", "measurement_truth_boxes": report.as_dict(),
                "detection": {"tta": tta, "per_class": {"stalk": {"AP50": 0.5, "AP50_95": 0.2, "AP30": 0.7}}},
                **({"command": "yolobanana eval --data D --weights W.pt --tta"} if tta else {})}
        path = tmp_path / f"eval_{tta}.json"
        path.write_text(json.dumps(data))
        assert bench.main([str(path)]) == 0
    data["detection"] = {"tta": False, "imgsz": 512, "per_class": {}}
    path.write_text(json.dumps(data))
    assert bench.main([str(path), "--section", "accuracy_512"]) == 0
    assert set(written) == {"accuracy", "accuracy_tta", "accuracy_512"}
    assert targets == {bench.RESULTS}  # bench/RESULTS.md unless --results names another
    assert bench.main([str(path), "--section", "accuracy_512", "--results", str(tmp_path / "R.md")]) == 0
    assert targets == {bench.RESULTS, tmp_path / "R.md"}
    assert written["accuracy_tta"].startswith("## Accuracy on the benchmark set, mirror test-time augmentation")
    assert "Command: `yolobanana eval --data D --weights W.pt --tta`, then" in written["accuracy_tta"]  # eval.json's
    assert "Command: `yolobanana eval --data D --weights W.pt`, then" in written["accuracy"]  # rebuilt without it
    assert written["accuracy_512"].startswith("## Accuracy on the benchmark set, detector input side 512 px")
    for runtime, plane, want in (("opencv", 0.0, ", the ONNX model on OpenCV's DNN module (`--engine opencv`)\n"),
                                 ("onnxruntime", 0.25, ", the exported ONNX model through ONNX Runtime, the object "
                                  "plane 0.25 × the bunch's width behind the paper's (`--plane-offset 0.25`)\n")):
        path.write_text(json.dumps({**data, "detection": {"runtime": runtime, "per_class": {}}, "plane_offset": plane}))
        assert bench.main([str(path), "--section", "accuracy_x"]) == 0
        assert written["accuracy_x"].startswith("## Accuracy on the benchmark set" + want)
        assert f"then `python bench/accuracy.py {path} --section accuracy_x`" in written["accuracy_x"]
        before = written["accuracy"]
        assert bench.main([str(path)]) == 0  # by default a runtime's or another plane's report has its own section
        assert written["accuracy"] == before and ("accuracy_plane" if plane else f"accuracy_{runtime}") in written
    assert f"then `python bench/accuracy.py {tmp_path / 'eval_False.json'}`" in written["accuracy"]
    assert "| stalk | 50.0 % | 20.0 % | 70.0 % |" in written["accuracy"]
    assert "the pipeline measures" not in written["accuracy"]
    data["detection_pipeline"] = {"images": 3, "imgsz": 416, "per_class": {"stalk": {"AP50": 0.6, "AP50_95": 0.25}}}
    path.write_text(json.dumps(data))
    assert bench.main([str(path), "--section", "accuracy"]) == 0
    assert "Detection with the boxes the pipeline measures (3 frames at full resolution, 416 px)" in written["accuracy"]
    assert "| stalk | 60.0 % | 25.0 % | - |" in written["accuracy"]
    assert "own boxes" not in written["accuracy"]
    data["detection_pipeline"]["detector_boxes"] = {"per_class": {"stalk": {"AP50": 0.55, "AP50_95": 0.2}}}
    path.write_text(json.dumps(data))
    assert bench.main([str(path), "--section", "accuracy"]) == 0
    own = written["accuracy"].split("The detector's own boxes on the same full-resolution frames")[1]
    assert "| stalk | 55.0 % | 20.0 % | - |" in own


def test_pipeline_detections_tighten_stalk_boxes_and_scale_to_the_coco_images(tmp_path):
    """The fixed detector returns the packaged sample's boxes on its 1280x720 frame, and the stalk once
    more, wider and scoring lower; the COCO image is the half-size copy, so boxes come back halved, the
    stalk's with its sides fitted to depth, and the second stalk box, the same once tightened, goes."""
    from yolobanana.accuracy import pipeline_coco_detections
    from yolobanana.detector import Detections
    from yolobanana.frames import load_frame
    from yolobanana.stalk_box import tighten_stalk_box

    shutil.copytree(sample_dir(), tmp_path / "frames" / "000007")
    boxes = json.loads((sample_dir() / "boxes.json").read_text())
    xyxy = np.array([b["xyxy"] for b in boxes], np.float32)
    classes = np.array([0 if b["cls"] == "bunch" else 1 for b in boxes])
    wide = xyxy[classes == 1][0] + np.array([-15.0, 0.0, 15.0, 0.0], np.float32)
    scores = np.append(np.full(len(xyxy), 0.9, np.float32), 0.5)

    def detector(color):
        assert color.shape == (720, 1280, 3)
        return Detections(np.vstack([xyxy, wide]), scores, np.append(classes, 1), ("bunch", "stalk"))

    detector.iou = 0.45

    gt = {"images": [{"id": 3, "file_name": "000007.jpg", "width": 640, "height": 360}],
          "categories": [{"id": 1, "name": "bunch"}, {"id": 2, "name": "stalk"}], "annotations": []}
    out = pipeline_coco_detections(tmp_path, gt, detector)
    assert sorted(d["category_id"] for d in out) == sorted(1 + c for c in classes)  # one stalk left
    assert {d["image_id"] for d in out} == {3}
    assert next(d for d in out if d["category_id"] == 2)["score"] == pytest.approx(0.9)
    stalk = next(d for d in out if d["category_id"] == 2)
    x1, y1, x2, y2 = tighten_stalk_box(load_frame(sample_dir()).depth_mm, xyxy[classes == 1][0])
    np.testing.assert_allclose(stalk["bbox"], [x1 / 2, y1 / 2, (x2 - x1) / 2, (y2 - y1) / 2], atol=1e-4)
    bunch = next(d for d in out if d["category_id"] == 1)
    b = xyxy[classes == 0][0]
    np.testing.assert_allclose(bunch["bbox"], [b[0] / 2, b[1] / 2, (b[2] - b[0]) / 2, (b[3] - b[1]) / 2], atol=1e-4)
    gt["images"][0]["file_name"] = "000008.jpg"
    with pytest.raises(InputError, match="no frame folder for image 000008.jpg"):
        pipeline_coco_detections(tmp_path, gt, detector)


def test_several_refiners_redraw_the_same_tightened_boxes_from_one_detector_run_a_frame(tmp_path):
    from yolobanana.accuracy import frame_coco_detections
    from yolobanana.detector import Detections

    for name in ("000007", "000008"):
        shutil.copytree(sample_dir(), tmp_path / "frames" / name)
    boxes = json.loads((sample_dir() / "boxes.json").read_text())
    xyxy = np.array([b["xyxy"] for b in boxes], np.float32)
    classes = np.array([0 if b["cls"] == "bunch" else 1 for b in boxes])
    calls = []

    def detector(color):
        calls.append(color.shape)
        return Detections(xyxy, np.full(len(xyxy), 0.9, np.float32), classes, ("bunch", "stalk"))

    detector.iou = 0.45

    class Shift:  # a refiner that moves every stalk box right by `dx` px and halves its score
        def __init__(self, dx):
            self.dx, self.seen = dx, []

        def refine(self, color, depth_mm, stalks, iou):
            self.seen.append([s.xyxy for s in stalks])
            return [replace(s, xyxy=tuple(np.add(s.xyxy, [self.dx, 0, self.dx, 0])), score=s.score / 2)
                    for s in stalks], None

    gt = {"images": [{"id": i, "file_name": f"{n}.jpg", "width": 1280, "height": 720}
                     for i, n in enumerate(("000007", "000008"))],
          "categories": [{"id": 1, "name": "bunch"}, {"id": 2, "name": "stalk"}], "annotations": []}
    refiners = [Shift(0.0), Shift(10.0)]
    own, tightened, refined = frame_coco_detections(tmp_path, gt, detector, refiners=refiners)
    assert len(calls) == 2  # one detector run a frame, for both refiners
    assert len(refined) == 2 and all(len(r) == len(tightened) for r in refined)
    assert refiners[0].seen and all(np.array_equal(a, b) for a, b in zip(*(r.seen for r in refiners), strict=True))
    stalk_boxes = [[d["bbox"] for d in r if d["category_id"] == 2] for r in (tightened, *refined)]
    np.testing.assert_allclose(stalk_boxes[1], stalk_boxes[0])  # dx = 0: the tightened boxes
    np.testing.assert_allclose(np.array(stalk_boxes[2])[:, 0], np.array(stalk_boxes[0])[:, 0] + 10.0, atol=1e-4)
    assert all(d["score"] == pytest.approx(0.45) for d in refined[1] if d["category_id"] == 2)
    assert frame_coco_detections(tmp_path, gt, detector)[2] == []  # no refiner, no redrawn lists

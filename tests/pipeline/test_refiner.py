"""The stalk refiner: crop geometry, the runtime on ONNX Runtime, training, export and the pipeline's use."""

import json

import numpy as np
import pytest
import torch

from tests.pipeline.conftest import export_refiner_net, write_sample_frame_set
from yolobanana.boxes import Detection
from yolobanana.cli import main
from yolobanana.commands.measure import sample_dir
from yolobanana.detector import NMS_IOU
from yolobanana.errors import InputError
from yolobanana.frames import load_frame
from yolobanana.pipeline import Pipeline, shipped_model_path
from yolobanana.stalk_box import kept_tightened
from yolobanana.stalk_refine import (
    PASSES,
    CropGeometry,
    StalkRefiner,
    apply_moves,
    blended_score,
    crop_window,
    from_window,
    pipeline_stalk_boxes,
    shipped_refiner_path,
    stalk_crop,
    to_window,
)


@pytest.fixture(scope="module")
def untrained_refiner(tmp_path_factory):
    """A refiner straight from its initialisation: moves nothing, predicts IoU 0.5 for every box."""
    return export_refiner_net(tmp_path_factory.mktemp("refiner") / "untrained.onnx")


def _stalk(boxes):
    from yolobanana.boxes import Detection

    b = next(b for b in boxes if b["cls"] == "stalk")
    return Detection(1, tuple(b["xyxy"]), b["score"])


def test_window_coordinates_round_trip_and_centre_the_box():
    rng = np.random.default_rng(0)
    for _ in range(50):
        x1, y1 = rng.uniform(-50, 1200, 2)
        ref = (x1, y1, x1 + rng.uniform(2, 80), y1 + rng.uniform(5, 300))
        box = tuple(np.array(ref) + rng.normal(0, 10, 4))
        assert from_window(to_window(box, ref), ref) == pytest.approx(box, abs=1e-3)
        t = to_window(ref, ref)
        assert (t[0] + t[2]) / 2 == pytest.approx(0.5) and (t[1] + t[3]) / 2 == pytest.approx(0.5)
    x0, y0, w, h = crop_window((100, 50, 120, 150))  # 20 × 100 px: 2.5·20 + 16 by 1.5·100 + 16
    assert (w, h) == (66, 166) and (x0, y0) == (77, 17)
    moved = apply_moves([(100, 50, 120, 150)], np.array([[0.1, 0.0, -0.1, 0.0]]))[0]
    assert moved == pytest.approx((106.6, 50, 113.4, 150))


def test_the_crop_sees_the_stalk_at_its_own_depth_and_nothing_outside_the_image():
    frame = load_frame(sample_dir())
    stalk = _stalk(json.loads((sample_dir() / "boxes.json").read_text()))
    crop = stalk_crop(frame.color, frame.depth_mm, stalk.xyxy)
    geometry = CropGeometry()
    assert crop.shape == (5, geometry.out_h, geometry.out_w) and crop.dtype == np.float32
    assert -0.5 <= crop[:3].min() and crop[:3].max() <= 0.5
    # the box's centre column is the stalk: valid depth, at the stalk's depth
    centre = crop[:, geometry.out_h // 2, geometry.out_w // 2]
    assert centre[4] == 1 and abs(centre[3]) < 0.1
    # the stalk box starts 2.5 px below the top of the image: the window's top rows lie above it
    top = crop[:, 0, :]
    assert np.all(top[4] == 0) and np.all(top[3] == 0) and np.allclose(top[:3], -0.5)
    with_nan = stalk_crop(frame.color, frame.depth_mm, stalk.xyxy, z_mm=float("nan"))
    assert np.all(with_nan[3] == 0) and np.array_equal(with_nan[4], crop[4])


def test_an_untrained_refiner_moves_nothing_and_blends_the_score(untrained_refiner):
    frame = load_frame(sample_dir())
    stalk = _stalk(json.loads((sample_dir() / "boxes.json").read_text()))
    refiner = StalkRefiner(untrained_refiner, passes=1)
    assert refiner.geometry == CropGeometry()
    kept, index = refiner.refine(frame.color, frame.depth_mm, [stalk, stalk])
    assert index == [0]  # the two copies are one box after NMS
    assert kept[0].xyxy == pytest.approx(stalk.xyxy, abs=1e-3)
    assert kept[0].score == pytest.approx(blended_score(0.88, 0.5)) == pytest.approx((0.88 * 0.5) ** 0.5)
    twice = StalkRefiner(untrained_refiner)  # each pass starts from the last one's box and score
    assert twice.passes == PASSES == 2
    kept, index = twice.refine(frame.color, frame.depth_mm, [stalk, stalk])
    assert index == [0] and kept[0].score == pytest.approx(blended_score(blended_score(0.88, 0.5), 0.5))
    for bad in (0, 1.5, True):
        with pytest.raises(InputError, match="passes must be a whole number of 1 or more"):
            StalkRefiner(untrained_refiner, passes=bad)
    refiner = StalkRefiner(untrained_refiner, passes=1)
    assert refiner.refine(frame.color, frame.depth_mm, []) == ([], [])
    tight, _ = kept_tightened(frame.depth_mm, [stalk])
    assert pipeline_stalk_boxes(None, frame.depth_mm, [stalk]) == kept_tightened(frame.depth_mm, [stalk])
    refined, _ = pipeline_stalk_boxes(frame.color, frame.depth_mm, [stalk], refiner=refiner)
    assert refined[0].xyxy == pytest.approx(tight[0].xyxy, abs=1e-3)
    with pytest.raises(ValueError, match="colour image"):
        pipeline_stalk_boxes(None, frame.depth_mm, [stalk], refiner=refiner)


def test_a_box_the_refiner_moves_past_the_border_is_clipped_to_the_image(untrained_refiner, monkeypatch):
    """The sample's stalk box starts 2.5 px below the image's top; moved 0.1 of its window further up (and
    its right edge far past the image's right side), it stops at the border, as the detector's boxes do."""
    frame = load_frame(sample_dir())
    stalk = _stalk(json.loads((sample_dir() / "boxes.json").read_text()))
    refiner = StalkRefiner(untrained_refiner, passes=1)
    monkeypatch.setattr(refiner, "predict", lambda crops: (np.array([[0.0, -0.1, 50.0, 0.0]]), np.array([0.9])))
    (kept,), _ = refiner.refine(frame.color, frame.depth_mm, [stalk])
    assert kept.xyxy[1] == 0.0 and kept.xyxy[2] == frame.depth_mm.shape[1]
    assert kept.xyxy[0] == pytest.approx(stalk.xyxy[0]) and kept.xyxy[3] == pytest.approx(stalk.xyxy[3])
    monkeypatch.setattr(refiner, "predict", lambda crops: (np.array([[-50.0, 0.0, -40.0, 0.0]]), np.array([0.9])))
    (kept,), _ = refiner.refine(frame.color, frame.depth_mm, [stalk])  # wholly outside: collapsed, kept as it was
    assert kept.xyxy == pytest.approx(stalk.xyxy)


def test_a_detector_or_a_missing_file_is_not_a_refiner(tmp_path):
    with pytest.raises(InputError, match="not a yolobanana stalk refiner"):
        StalkRefiner(shipped_model_path())
    with pytest.raises(InputError, match="not found"):
        StalkRefiner(tmp_path / "nothing.onnx")
    (tmp_path / "junk.onnx").write_bytes(b"not onnx")
    with pytest.raises(InputError, match="not a readable ONNX model"):
        StalkRefiner(tmp_path / "junk.onnx")


def test_the_shipped_refiner_loads_and_says_how_it_was_trained():
    refiner = StalkRefiner(shipped_refiner_path())
    assert refiner.geometry == CropGeometry()
    assert refiner.metrics["hit_out"] > refiner.metrics["hit_in"]  # it learned: more boxes at IoU >= 0.5
    pipeline = Pipeline.default()
    assert pipeline.refiner is not None and pipeline.refiner.path == shipped_refiner_path()
    assert Pipeline.default(refine_stalks=False).refiner is None
    assert Pipeline.default(tighten_stalks=False).refiner is None


def _bar_samples(n, rng):
    """Crops of a bright vertical bar on noise; the label is the bar, the input box a jittered copy."""
    from yolobanana.train.refiner import Samples

    g = CropGeometry()
    crops = rng.normal(0, 0.05, (n, 5, g.out_h, g.out_w)).astype(np.float16)
    targets, inputs = [], []
    for k in range(n):
        ref = (100.0, 100.0, 100.0 + rng.uniform(10, 30), 100.0 + rng.uniform(60, 160))
        t = to_window(ref, ref) + np.append(rng.normal(0, 0.06, 2), rng.normal(0, 0.06, 2)).astype(np.float32)
        t[2], t[3] = max(t[2], t[0] + 0.05), max(t[3], t[1] + 0.1)
        c0, c1 = int(round(t[0] * g.out_w)), int(round(t[2] * g.out_w))
        r0, r1 = int(round(t[1] * g.out_h)), int(round(t[3] * g.out_h))
        crops[k, :3, r0:r1, c0:c1] = 0.45
        crops[k, 3, r0:r1, c0:c1] = 0.0
        crops[k, 4] = 1
        targets.append(np.array([c0 / g.out_w, r0 / g.out_h, c1 / g.out_w, r1 / g.out_h], np.float32))
        inputs.append(to_window(ref, ref))
    return Samples(crops, np.array(targets), np.array(inputs), np.zeros(n, bool))


def test_training_learns_to_move_the_box_onto_the_bar(tmp_path):
    from yolobanana.train.refiner import RefinerOptions, train_refiner

    torch.set_num_threads(1)
    samples = _bar_samples(640, np.random.default_rng(1))
    lines = []
    ckpt = train_refiner(samples, RefinerOptions(epochs=6, batch=32, width=8, lr=3e-3), tmp_path,
                         progress=False, log=lines.append)
    m = ckpt["metrics"]
    assert m["iou_out"] > m["iou_in"] + 0.1 and m["hit_out"] > m["hit_in"]
    assert len(lines) == 6 and "held-out IoU" in lines[-1]
    assert (tmp_path / "refiner.pt").is_file() and (tmp_path / "metrics.csv").read_text().count("\n") == 7
    from yolobanana.export.refiner import export_refiner

    report = export_refiner(tmp_path / "refiner.pt", tmp_path / "r.onnx")
    assert report.parity_ok and report.check_shape[0] == 3
    refiner = StalkRefiner(tmp_path / "r.onnx")
    assert refiner.metrics["iou_out"] == pytest.approx(m["iou_out"])
    moves, quality = refiner.predict(samples.crops[:4].astype(np.float32))
    assert moves.shape == (4, 4) and np.all((quality > 0) & (quality < 1))


def test_too_few_samples_is_an_error():
    from yolobanana.train.refiner import train_refiner

    with pytest.raises(InputError, match="too few refiner samples"):
        train_refiner(_bar_samples(1, np.random.default_rng(0)))


@pytest.fixture
def sample_synth_folder(tmp_path, sample_boxes):
    """The sample frame as a one-frame 'yolobanana synth' folder, its stalk labelled at half size."""
    stalk = next(b for b in sample_boxes if b["cls"] == "stalk")["xyxy"]
    label = [stalk[0] / 2 + 1, stalk[1] / 2, (stalk[2] - stalk[0]) / 2 - 2, (stalk[3] - stalk[1]) / 2]
    root = write_sample_frame_set(tmp_path / "ds", "train", [
        {"id": 1, "image_id": 0, "category_id": 2, "bbox": label, "iscrowd": 0, "ignore": 0,
         "area": label[2] * label[3]},
        {"id": 2, "image_id": 0, "category_id": 2, "bbox": [10, 10, 3, 8], "iscrowd": 1, "ignore": 1, "area": 24}])
    return root, [2 * v for v in (label[0], label[1], label[0] + label[2], label[1] + label[3])]


def test_samples_are_the_detectors_matched_boxes_and_jittered_labels(sample_onnx, sample_synth_folder,
                                                                    untrained_refiner):
    from yolobanana.detector import Detector
    from yolobanana.train.refiner import JITTERS, collect_samples

    root, label = sample_synth_folder
    detector = Detector(sample_onnx)
    samples = collect_samples(root, "train", detector, seed=3)
    assert (detector.conf, detector.iou) == (0.25, NMS_IOU)  # restored
    # one detector box matches the label; the flagged label makes no samples
    assert len(samples) == 1 + JITTERS and samples.jittered.tolist() == [False] + [True] * JITTERS
    frame = load_frame(sample_dir())
    tight, _ = kept_tightened(frame.depth_mm, [d for d in Detector(sample_onnx, conf=0.001)(frame.color)
                                               .as_detections() if d.cls == 1])
    assert samples.inputs[0] == pytest.approx(to_window(tight[0].xyxy, tight[0].xyxy))
    assert samples.targets[0] == pytest.approx(to_window(label, tight[0].xyxy), abs=1e-5)
    assert np.allclose(samples.crops[0], stalk_crop(frame.color, frame.depth_mm, tight[0].xyxy), atol=2e-3)
    # with a refiner, each matched box's first pass is one more sample (an untrained one moves nothing)
    second = collect_samples(root, "train", detector, seed=3, refiner=StalkRefiner(untrained_refiner, passes=1))
    assert len(second) == 2 + JITTERS and second.jittered.tolist() == [False, False] + [True] * JITTERS
    assert second.inputs[1] == pytest.approx(second.inputs[0])
    assert second.targets[1] == pytest.approx(samples.targets[0])
    g = CropGeometry()
    for i, t in zip(samples.inputs[1:], samples.targets[1:], strict=True):  # the jittered copies
        assert (i[0] + i[2]) / 2 == pytest.approx(0.5) and not np.allclose(i, t)
        # the window's size follows from the input box's share of it (w = scale · w_box + pad) ...
        width = g.pad_px / (1 - g.width_scale * (i[2] - i[0]))
        height = g.pad_px / (1 - g.height_scale * (i[3] - i[1]))
        # ... and in it the target spans the label's own size
        assert (t[2] - t[0]) * width == pytest.approx(label[2] - label[0], rel=1e-3)
        assert (t[3] - t[1]) * height == pytest.approx(label[3] - label[1], rel=1e-3)


def test_negatives_are_the_unmatched_boxes_best_first(sample_boxes, sample_synth_folder, tmp_path):
    from tests.pipeline.conftest import export_fixed_detector
    from yolobanana.detector import Detector
    from yolobanana.train.refiner import JITTERS, collect_samples, rowwise_iou

    root, label = sample_synth_folder
    x1, y1, x2, y2 = label
    h = y2 - y1
    others = [{"cls": "stalk", "score": 0.3, "xyxy": [x1, y2 - 0.15 * h, x2, y2 + 1.5 * h]},  # the label's foot
              {"cls": "stalk", "score": 0.6, "xyxy": [40.0, 400.0, 80.0, 500.0]},  # far from it
              {"cls": "stalk", "score": 0.2, "xyxy": [12.0, 12.0, 24.0, 36.0]}]  # over the flagged label: none
    detector = Detector(export_fixed_detector([*sample_boxes, *others], tmp_path / "d.onnx"))
    plain = collect_samples(root, "train", detector, seed=3)
    samples = collect_samples(root, "train", detector, seed=3, negatives=True)
    assert len(plain) == 1 + JITTERS and plain.positive.all()
    assert samples.positive.tolist() == [True] * (1 + JITTERS) + [False] * 2
    assert np.array_equal(samples.crops[:len(plain)], plain.crops)
    frame = load_frame(sample_dir())
    tight, _ = kept_tightened(frame.depth_mm, [Detection(1, tuple(o["xyxy"]), o["score"]) for o in others[:2]])
    far, near = sorted(tight, key=lambda d: -d.score)  # the higher score first
    assert samples.inputs[-2] == pytest.approx(to_window(far.xyxy, far.xyxy))
    assert float(rowwise_iou(torch.from_numpy(samples.inputs[-2:-1]), torch.from_numpy(samples.targets[-2:-1]))) == 0
    assert samples.inputs[-1] == pytest.approx(to_window(near.xyxy, near.xyxy))
    assert samples.targets[-1] == pytest.approx(to_window(label, near.xyxy), abs=1e-5)  # the nearest label


def test_the_loss_moves_no_box_for_a_negative():
    from yolobanana.train.refiner import refiner_loss

    out = torch.zeros(2, 5, requires_grad=True)
    inputs = torch.tensor([[0.3, 0.2, 0.7, 0.8], [0.3, 0.2, 0.7, 0.8]])
    targets = torch.tensor([[0.35, 0.25, 0.6, 0.7], [0.35, 0.25, 0.6, 0.7]])
    loss, iou = refiner_loss(out, inputs, targets, torch.tensor([True, False]))
    loss.backward()
    assert out.grad[0, :4].abs().sum() > 0 and torch.all(out.grad[1, :4] == 0)
    assert out.grad[1, 4] != 0  # the IoU output of a negative is still taught (here: down to its IoU)
    same, _ = refiner_loss(out.detach(), inputs, targets, torch.tensor([True, True]))
    assert float(same) == pytest.approx(float(refiner_loss(out.detach(), inputs, targets)[0]))


def test_train_refiner_command_writes_a_refiner_and_reuses_its_samples(sample_onnx, sample_synth_folder, tmp_path,
                                                                       capsys):
    root, _ = sample_synth_folder
    argv = ["train-refiner", "--data", str(root), "--out", str(tmp_path / "r"), "--detector", str(sample_onnx),
            "--epochs", "1", "--batch", "2", "--no-progress", "--threads", "1"]
    assert main(argv) == 0
    out = capsys.readouterr().out
    assert "4 samples (3 jittered labels, 0 negatives)" in out
    assert "parity ONNX Runtime vs torch" in out and ": ok" in out
    assert StalkRefiner(tmp_path / "r" / "stalk-refiner.onnx").geometry == CropGeometry()
    assert main(argv) == 0
    assert "reusing 4 samples" in capsys.readouterr().out
    (tmp_path / "r" / "samples.npz").write_bytes(b"half a file")  # an interrupted copy, say: made again
    assert main(argv) == 0
    out = capsys.readouterr().out
    assert "is unreadable; collecting the samples again" in out and "4 samples (3 jittered labels, 0 negatives)" in out
    assert main([*argv, "--negatives"]) == 0  # another set of samples: collected, not reused
    out = capsys.readouterr().out
    assert "reusing" not in out and "samples (3 jittered labels, " in out and " negatives)" in out
    assert main([*argv, "--epochs", "0"]) == 2
    assert "--epochs must be 1 or more" in capsys.readouterr().err
    refiner_pt = tmp_path / "r" / "refiner.pt"  # not a detector: export and eval say what it is
    assert main(["export", "--weights", str(refiner_pt), "--out", str(tmp_path / "x.onnx")]) == 2
    assert f"{refiner_pt}: a stalk refiner's checkpoint ('yolobanana train-refiner'" in capsys.readouterr().err
    # a detector exported anew to the same path draws other boxes: its samples are not reused
    onnx = pytest.importorskip("onnx")
    detector = tmp_path / "det.onnx"
    detector.write_bytes(sample_onnx.read_bytes())
    again = [*argv[:argv.index("--detector") + 1], str(detector), *argv[argv.index("--detector") + 2:]]
    assert main(again) == 0
    capsys.readouterr()
    model = onnx.load(str(detector))
    model.doc_string = "exported again"
    onnx.save(model, str(detector))
    assert main(again) == 0
    assert "reusing" not in capsys.readouterr().out


def test_the_pipeline_redraws_its_tightened_stalk_boxes_with_the_refiner(sample_onnx, untrained_refiner, capsys):
    frame = load_frame(sample_dir())
    pipeline = Pipeline.default(sample_onnx, refiner=untrained_refiner)
    stalk = next(d for d in pipeline.detect(frame) if d.cls == 1)
    tight, _ = kept_tightened(frame.depth_mm, [stalk])
    got = pipeline.run(frame)["bunches"][0]
    assert got["stalk_box"] == pytest.approx(tight[0].xyxy, abs=1e-3)  # an untrained refiner moves nothing
    assert got["stalk_score"] == pytest.approx(blended_score(blended_score(stalk.score, 0.5), 0.5), abs=1e-4)
    once = Pipeline.default(sample_onnx, refiner=untrained_refiner, refiner_passes=1).run(frame)["bunches"][0]
    assert once["stalk_score"] == pytest.approx(blended_score(stalk.score, 0.5), abs=1e-4)
    assert main(["run", str(sample_dir()), "--model", str(sample_onnx), "--json", "--no-progress",
                 "--no-refiner"]) == 0
    plain = json.loads(capsys.readouterr().out.splitlines()[0])["bunches"][0]
    assert plain["stalk_score"] == pytest.approx(stalk.score, abs=1e-4)
    assert main(["run", str(sample_dir()), "--model", str(sample_onnx), "--no-progress", "--refiner",
                 str(sample_onnx)]) == 2
    assert "not a yolobanana stalk refiner" in capsys.readouterr().err


def test_the_results_lines_give_the_refined_boxes_then_the_tightened_ones():
    from yolobanana.accuracy import pipeline_ap_lines

    def section(stalk):
        return {"per_class": {"stalk": {"AP50": stalk, "AP50_95": 0.2, "AP30": 0.8}}, "mAP50": stalk, "mAP50_95": 0.2}

    piped = {**section(0.7), "images": 3, "imgsz": 416, "tightened_boxes": section(0.6),
             "detector_boxes": section(0.5)}
    text = "\n".join(pipeline_ap_lines({"detection_pipeline": piped}))
    assert "then redrawn and rescored by the stalk refiner (`yolobanana.stalk_refine`), 1 pass." in text
    order = [text.index(f"| stalk | {v} %") for v in ("70.0", "60.0", "50.0")]
    assert order == sorted(order) and "before the refiner (`--no-refiner`)" in text
    del piped["tightened_boxes"]
    text = "\n".join(pipeline_ap_lines({"detection_pipeline": piped}))
    assert "refiner" not in text and "| stalk | 70.0 %" in text

"""bench/refiner_bootstrap.py: stalk AP50 of several refiners, with a paired bootstrap over the frames."""

import json

import pytest

from tests.helpers.scripts import ROOT, load_script
from tests.pipeline.conftest import write_sample_frame_set
from yolobanana.commands.measure import sample_dir
from yolobanana.pipeline import shipped_model_path

pytest.importorskip("pycocotools")


def _tool():
    return load_script("bench/refiner_bootstrap.py")


def _gt():
    images = [{"id": i, "file_name": f"{i:06d}.jpg", "width": 640, "height": 360} for i in range(2)]
    anns = [{"id": i + 1, "image_id": i, "category_id": 2, "bbox": [100, 50, 10, 40], "area": 400.0, "iscrowd": 0}
            for i in range(2)]
    return {"images": images, "annotations": anns,
            "categories": [{"id": 1, "name": "bunch"}, {"id": 2, "name": "stalk"}]}


def _sample_set(tmp_path):
    """The one-frame sample set, its packaged boxes as the truth (at the half-size COCO images)."""
    boxes = json.loads((sample_dir() / "boxes.json").read_text())
    anns = [{"id": i + 1, "image_id": 0, "category_id": 1 + (b["cls"] == "stalk"), "iscrowd": 0,
             "bbox": [b["xyxy"][0] / 2, b["xyxy"][1] / 2, (b["xyxy"][2] - b["xyxy"][0]) / 2,
                      (b["xyxy"][3] - b["xyxy"][1]) / 2], "area": 1.0} for i, b in enumerate(boxes)]
    return write_sample_frame_set(tmp_path / "ds", "test", anns)


def _hit(image_id):
    return {"image_id": image_id, "category_id": 2, "bbox": [100, 50, 10, 40], "score": 0.9}


def test_a_drawn_frame_counts_as_often_as_it_is_drawn():
    tool, gt = _tool(), _gt()
    only_first = [_hit(0)]  # finds the stalk of frame 0, misses frame 1's
    assert tool.resampled_ap50(gt, only_first, [0, 1], 2) == pytest.approx(0.5, abs=0.01)
    assert tool.resampled_ap50(gt, only_first, [0, 0], 2) == pytest.approx(1.0)
    assert tool.resampled_ap50(gt, only_first, [1, 1], 2) == 0.0


def test_the_bootstrap_gives_each_refiners_difference_from_the_first_with_its_interval():
    tool, gt = _tool(), _gt()
    got = tool.bootstrap(gt, [[_hit(0)], [_hit(0), _hit(1)], [_hit(0)]], draws=40, seed=0, category_id=2)
    assert got["ap50"] == pytest.approx([0.5, 1.0, 0.5], abs=0.01)
    (d1, lo1, hi1), (d2, lo2, hi2) = got["diff"]
    assert d1 == pytest.approx(0.5, abs=0.01) and 0.0 <= lo1 < d1 < hi1 <= 1.0  # draws of [0, 0] tie, [1, 1] win
    assert d2 == lo2 == hi2 == 0.0  # the same boxes: no difference on any draw


def test_the_command_scores_a_frame_set_and_writes_its_section(tmp_path, capsys):
    root = _sample_set(tmp_path)
    shipped = str(ROOT / "yolobanana" / "assets" / "models" / "stalk-refiner.onnx")
    results = tmp_path / "RESULTS.md"
    assert _tool().main(["--set", f"one={root}:test", "--refiners", shipped, shipped, "--draws", "3",
                         "--results", str(results)]) == 0
    text = results.read_text()
    assert "<!-- section: refiner_bootstrap -->" in text and "over 3 draws" in text
    row = next(line for line in text.splitlines() if line.startswith("| one | 1 |"))
    assert "(+0.0 [+0.0, +0.0])" in row
    with pytest.raises(SystemExit):
        _tool().main(["--set", "no-equals-sign", "--refiners", shipped, shipped])
    assert "a set is NAME=DATA:SPLIT" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        _tool().main(["--set", f"one={root}:test", "--refiners", shipped])
    assert "give two refiners or detectors or more" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        _tool().main(["--set", f"one={root}:test", "--detectors", str(shipped_model_path()),
                      str(tmp_path / "nope.onnx"), "--refiners", shipped, "--results", str(results)])
    assert "nope.onnx: model file not found" in capsys.readouterr().err


def test_the_command_compares_detectors_before_one_refiner(tmp_path):
    root = _sample_set(tmp_path)
    refiner = str(ROOT / "yolobanana" / "assets" / "models" / "stalk-refiner.onnx")
    det = str(shipped_model_path())
    results = tmp_path / "RESULTS.md"
    assert _tool().main(["--set", f"one={root}:test", "--detectors", det, det, "--refiners", refiner,
                         "--draws", "2", "--results", str(results), "--section", "detector_bootstrap"]) == 0
    text = results.read_text()
    assert "<!-- section: detector_bootstrap -->" in text and "## Detectors and stalk refiners compared" in text
    assert "Each detector at its own input side" in text and f"--detectors {det} {det} --refiners" in text
    head = next(line for line in text.splitlines() if line.startswith("| set | frames |"))
    assert head.count("`yolo-banana-n.onnx + stalk-refiner.onnx`") == 2
    row = next(line for line in text.splitlines() if line.startswith("| one | 1 |"))
    assert "(+0.0 [+0.0, +0.0])" in row

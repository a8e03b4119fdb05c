"""bench/inference_size.py: AP and latency of one checkpoint at several input sides."""

from __future__ import annotations

from pathlib import Path

import pytest

from tests.helpers.scripts import ROOT, load_script
from tests.train.conftest import write_dataset

torch = pytest.importorskip("torch")


def _tool():
    return load_script("bench/inference_size.py")


def test_scores_each_side_on_both_sets_and_times_each_letterbox(tmp_path):
    tool = _tool()
    data = write_dataset(tmp_path / "data", {"val": 3, "test": 3})
    results = tmp_path / "RESULTS.md"
    results.write_text("# Benchmark results\n")
    ckpt = ROOT / "yolobanana" / "assets" / "models" / "yolo-banana-n.pt"
    code = tool.main([str(ckpt), "--val", str(data), "--bench", str(data), "--sizes", "320", "416",
                      "--repeats", "1", "--plot", str(tmp_path / "plot.png"), "--results", str(results)])
    assert code == 0 and (tmp_path / "plot.png").stat().st_size > 0
    text = results.read_text()
    assert "<!-- section: inference_size -->" in text and "## Detector input side" in text
    assert "![input side vs AP50](plot.png)" in text  # linked from the results file's folder
    rows = [line for line in text.splitlines() if line.startswith("| 320 ") or line.startswith("| 416 ")]
    assert len(rows) == 2
    assert rows[0].split(" | ")[1] == "320x192" and rows[1].split(" | ")[1] == "416x256"  # 1280x720 letterboxes
    assert rows[1].startswith("| 416 (trained) |") and not rows[0].startswith("| 320 (trained)")
    assert all(float(r.split(" | ")[2]) > 0 for r in rows)


def test_a_size_off_the_stride_is_refused(tmp_path, capsys):
    assert _tool().main(["x.pt", "--val", "v", "--bench", "b", "--sizes", "416", "500"]) == 2
    assert "multiple of 32, got [416, 500]" in capsys.readouterr().err


def test_markdown_names_the_side_with_the_best_val_stalk_ap():
    tool = _tool()
    ap = lambda s: {c: {"AP50": s, "AP50_95": s / 2, "AP30": s} for c in ("bunch", "stalk")}  # noqa: E731
    rows = [{"side": 416, "input": "416x256", "ms": 20.0, "val": ap(0.5), "bench": ap(0.4)},
            {"side": 480, "input": "480x288", "ms": 26.0, "val": ap(0.6), "bench": ap(0.45)}]
    text = tool.markdown(rows, "cmd", Path("c.pt"), 416, "../docs/x.png")
    assert "| 416 (trained) | 416x256 | 20.0 | 50.0 / 25.0 % | 50.0 / 25.0 % | 40.0 / 20.0 % |" in text
    assert "Highest val stalk AP50: side 480." in text and "![input side vs AP50](../docs/x.png)" in text


def test_markdown_adds_the_pipelines_stalk_ap_and_its_best_side():
    tool = _tool()
    ap = lambda s: {c: {"AP50": s, "AP50_95": s / 2, "AP30": s} for c in ("bunch", "stalk")}  # noqa: E731
    rows = [{"side": 416, "input": "416x256", "ms": 20.0, "val": ap(0.5), "bench": ap(0.4),
             "fitted": {"val": ap(0.7)["stalk"], "bench": ap(0.62)["stalk"]},
             "refined": {"val": ap(0.8)["stalk"], "bench": ap(0.82)["stalk"]}},
            {"side": 512, "input": "512x288", "ms": 26.0, "val": ap(0.6), "bench": ap(0.45),
             "fitted": {"val": ap(0.69)["stalk"], "bench": ap(0.65)["stalk"]},
             "refined": {"val": ap(0.84)["stalk"], "bench": ap(0.83)["stalk"]}}]
    text = tool.markdown(rows, "cmd", Path("c.pt"), 416, "../docs/x.png")
    assert ("| benchmark stalk AP30 | val stalk, fitted | benchmark stalk, fitted | val stalk, refined | "
            "benchmark stalk, refined |") in text
    assert "| 40.0 % | 70.0 / 35.0 % | 62.0 / 31.0 % | 80.0 / 40.0 % | 82.0 / 41.0 % |" in text
    assert "Highest val stalk AP50: side 512. With the pipeline's boxes, fitted: side 416." in text
    assert "With the pipeline's boxes, refined: side 512." in text and "*refined*: then the stalk refiner" in text
    without = tool.markdown([{k: v for k, v in r.items() if k != "refined"} for r in rows], "cmd", Path("c.pt"),
                            416, "../docs/x.png")
    assert "refined" not in without and "| 62.0 / 31.0 % |\n" in without


def test_the_pipelines_boxes_are_scored_fitted_and_refined(tmp_path):
    """--pipeline on a one-frame set (the packaged sample frame): both readings at each side."""
    import json

    from tests.pipeline.conftest import write_sample_frame_set
    from yolobanana.commands.measure import sample_dir
    from yolobanana.stalk_refine import load_stalk_refiner

    boxes = json.loads((sample_dir() / "boxes.json").read_text())
    anns = [{"id": i + 1, "image_id": 0, "category_id": 1 + (b["cls"] == "stalk"), "iscrowd": 0,
             "bbox": [b["xyxy"][0] / 2, b["xyxy"][1] / 2, (b["xyxy"][2] - b["xyxy"][0]) / 2,
                      (b["xyxy"][3] - b["xyxy"][1]) / 2], "area": 1.0} for i, b in enumerate(boxes)]
    root = write_sample_frame_set(tmp_path / "ds", "test", anns)
    ckpt = ROOT / "yolobanana" / "assets" / "models" / "yolo-banana-n.pt"
    got = _tool().pipeline_stalk_ap(ckpt, {"bench": (root, "test")}, [320, 416], load_stalk_refiner())
    assert set(got) == {320, 416} and all(set(v) == {"fitted", "refined"} for v in got.values())
    assert all(0 <= v[k]["bench"]["AP50"] <= 1 for v in got.values() for k in v)
    alone = _tool().pipeline_stalk_ap(ckpt, {"bench": (root, "test")}, [416])
    assert set(alone[416]) == {"fitted"} and alone[416]["fitted"] == got[416]["fitted"]


def test_exported_ap_detectors_run_one_export_at_each_side_with_the_ap_thresholds():
    from yolobanana.benchmarks.common import exported_ap_detectors
    from yolobanana.coco_eval import AP_CONF, AP_IOU

    ckpt = ROOT / "yolobanana" / "assets" / "models" / "yolo-banana-n.pt"
    with exported_ap_detectors(ckpt, [320, 416]) as dets:
        assert {s: d.imgsz for s, d in dets.items()} == {320: (320, 320), 416: (416, 416)}
        assert all((d.conf, d.iou) == (AP_CONF, AP_IOU) for d in dets.values())
        assert dets[320].path == dets[416].path and dets[320].path.is_file()
    assert not dets[320].path.exists()  # the temporary export is gone after the block

"""`yolobanana bench detector`: the end-to-end timing rows and the Markdown they become."""

from pathlib import Path

import numpy as np
import pytest

from yolobanana.benchmarks import detector as bench
from yolobanana.detector import Detector, letterbox
from yolobanana.pipeline import shipped_model_path


def test_end_to_end_times_every_stage_and_the_report_names_the_letterbox(tmp_path):
    e2e = bench._end_to_end(shipped_model_path(), 2, tmp_path, log=lambda msg: None)
    for key in ("network_square", "network", "detector", "detector_tta", "load_aligned", "load_raw", "alignment_ms",
                "e2e_aligned", "e2e_raw", "sequence", "sequence_read_ahead", "tta_over_detector",
                "load_aligned_opencv", "sequence_read_ahead_opencv", "color_png", "color_png_opencv"):
        assert e2e[key] > 0, key
    side = Detector(shipped_model_path()).imgsz
    padded, _ = letterbox(np.zeros((720, 1280, 3), np.uint8), side, auto=True)
    assert padded.shape[1] == side[1] and padded.shape[0] < side[0]  # 16:9 keeps its shape, not a square
    want = f"{padded.shape[1]}x{padded.shape[0]}"
    assert e2e["input"] == want  # the 1280x720 demo frame, letterboxed without padding to a square
    assert e2e["measured"] >= 1  # the timed frame is measured in full: a bunch sized, weighed, its stalk located
    assert e2e["refined_stalks"] >= 1 and e2e["refiner"] > 0  # the shipped refiner's second look is timed
    # The stages nest. Compared by each stage's fastest run, which other work on the CPU can only slow
    # down: the medians of two runs invert more easily. Both need a CPU that is not saturated.
    fastest = e2e["fastest"]
    assert fastest["e2e_aligned"] > fastest["detector"] > fastest["network"]
    assert fastest["detector_tta"] > fastest["detector"]  # two views cost more than one
    assert fastest["e2e_raw"] > fastest["load_raw"] and fastest["e2e_aligned"] > fastest["load_aligned"]
    assert all(fastest[k] <= e2e[k] + 1e-9 for k in ("network", "detector", "e2e_aligned", "sequence"))
    row = {"size": "n", "yolo_banana_ms": 10.0, "yolov4_ms": 20.0, "ratio": 0.5, "yolo_banana_params_m": 1.0,
           "yolov4_params_m": 2.0}
    text = bench._markdown({"machine": "m", "date": "d", "repeats": 2, "imgsz": 416, "latency": [row],
                            "end_to_end": e2e, "shipped_model": True})
    assert "| n | 10.0 | 20.0 | 0.50 | 1.00 | 2.00 |" in text
    assert "next frame read ahead" in text and "per frame of a sequence read ahead" in text
    assert f"network only, this frame's letterbox ({want.replace('x', '×')})" in text
    assert "The model's input is dynamic" in text
    assert "| the same, the depth PNG decoded by OpenCV (as before 2026-12-22) |" in text
    assert "rather than OpenCV takes the aligned frame's load to " in text
    assert "| the frame's colour image written as a PNG by OpenCV, decoded / by OpenCV |" in text
    from yolobanana import png

    assert png.ENABLED  # switched back on after the OpenCV timings
    n = e2e["refined_stalks"]
    assert f"| stalk refiner ({n} stalk box{'es' if n != 1 else ''}: crops, network, NMS) |" in text


def test_activation_table_times_the_specified_mish_first_and_every_other_activation(tmp_path):
    rows = bench._activation_table(1, tmp_path, log=lambda msg: None)
    assert [r["activation"] for r in rows] == ["mish", "leaky", "silu", "relu"]
    assert rows[0]["spec"] and rows[0]["ratio"] == 1.0 and not any(r["spec"] for r in rows[1:])
    assert all(r["ms"] > 0 for r in rows)
    text = "\n".join(bench._activation_lines({"imgsz": 416, "activations": rows}))
    assert "| mish (specified, shipped) |" in text and "| relu |" in text
    assert bench._activation_lines({"imgsz": 416}) == []  # summaries written before the table existed


def test_four_scale_table_times_n4_and_l4_against_their_three_scale_models(tmp_path, monkeypatch):
    from yolobanana.models import build

    built = []
    monkeypatch.setattr("yolobanana.models.build", lambda name: built.append(name) or build(name.replace("-l", "-n")))
    rows = bench._four_scale_table(1, tmp_path, log=lambda msg: None)
    assert built == ["yolo-banana-n", "yolo-banana-n4", "yolo-banana-l", "yolo-banana-l4"]
    assert [r["size"] for r in rows] == ["n", "l"]
    assert all(r["three_ms"] > 0 and r["four_ms"] > 0 and r["ratio"] == r["four_ms"] / r["three_ms"] for r in rows)
    text = "\n".join(bench._four_scale_lines({"imgsz": 416, "four_scale": rows}))
    assert "| n / n4 |" in text and "| l / l4 |" in text
    assert bench._four_scale_lines({"imgsz": 416}) == []  # summaries written before the table existed
    built.clear()  # the models exported in this folder (by the latency table in a full run) are timed as they are
    assert len(bench._four_scale_table(1, tmp_path, log=lambda msg: None)) == 2 and built == []


def test_l_against_yolov4_l_is_timed_with_each_backbone_activation(tmp_path, monkeypatch):
    from yolobanana.models import yolo

    real = yolo.config_for
    asked = []
    monkeypatch.setattr(yolo, "config_for", lambda name: asked.append(name) or real(name.replace("-l", "-n")))
    rows = bench._l_activation_table(1, tmp_path, log=lambda msg: None)
    assert sorted(set(asked)) == ["yolo-banana-l", "yolov4-l"]
    assert [(r["activation"], r["spec"]) for r in rows] == [("mish", True), ("leaky", False)]
    assert all(r["ratio"] == r["yolo_banana_ms"] / r["yolov4_ms"] for r in rows)
    assert rows[0]["ratio_to_specified_yolov4"] == rows[0]["ratio"]
    text = "\n".join(bench._l_activation_lines({"imgsz": 416, "l_activation": rows}))
    assert "| mish (specified, shipped) |" in text and "| leaky |" in text
    assert "YOLO-Banana-l with a leaky backbone against YOLOv4-l as specified: " in text
    assert bench._l_activation_lines({"imgsz": 416}) == []  # summaries written before the table existed
    asked.clear()  # the specified pair, exported in this folder by the latency table in a full run, is timed as is
    for family in ("yolo-banana", "yolov4"):
        (tmp_path / f"{family}-l-mish-backbone.onnx").rename(tmp_path / f"{family}-l.onnx")
    assert len(bench._l_activation_table(1, tmp_path, log=lambda msg: None)) == 2
    assert not (tmp_path / "yolo-banana-l-mish-backbone.onnx").exists() and "yolo-banana-l" in asked


def test_the_n_network_timed_in_several_tables_is_reported_as_the_noise():
    s = {"latency": [{"size": "n", "yolo_banana_ms": 38.9}, {"size": "s", "yolo_banana_ms": 88.0}],
         "activations": [{"activation": "mish", "ms": 35.2, "spec": True}, {"activation": "relu", "ms": 18.0,
                                                                             "spec": False}],
         "four_scale": [{"size": "n", "three_ms": 49.1}, {"size": "l", "three_ms": 395.0}]}
    (line,) = [x for x in bench._noise_lines(s) if x]
    assert "timed in 3 of these tables: 38.9, 35.2, 49.1 ms" in line
    assert bench._noise_lines({"latency": s["latency"]}) == []  # one table: nothing to compare


def test_compare_latency_times_every_model_on_the_same_stages(capsys):
    from tests.helpers.scripts import load_script

    tool = load_script("bench/compare_latency.py")
    path = shipped_model_path()
    assert tool.main([str(path), str(path), "--repeats", "2", "--rounds", "1", "--sequence", "2"]) == 0
    out = capsys.readouterr().out.splitlines()
    assert out[0].endswith("medians of 2 interleaved runs") and out[1] == "round 1:"
    stages = [line.split(":")[0].strip() for line in out[2:]]
    assert stages == ["network 416x416", "network on the frame's letterbox", "detector on the frame",
                      "pipeline on the frame, decoded", "per frame of 2 read ahead"]
    assert all(f"1:{path} [letterbox 416x256] " in line and f"2:{path} [letterbox 416x256] " in line
               and "(1.00×)" in line for line in out[2:])
    assert tool.main([str(path), f"{path}@512", "--repeats", "1", "--rounds", "1", "--sequence", "1"]) == 0
    out = capsys.readouterr().out.splitlines()
    assert "yolo-banana-n.onnx [letterbox 416x256] " in out[3]
    assert "yolo-banana-n.onnx@512 [letterbox 512x288] " in out[3]
    assert tool._model_arg("m.onnx@512+spin") == (Path("m.onnx"), 512, {"spinning": True})
    assert tool._model_arg("m.onnx+spin") == (Path("m.onnx"), None, {"spinning": True})
    assert tool._model_arg("a@b.onnx") == (Path("a@b.onnx"), None, {})
    both = {"spinning": True, "engine": "opencv"}
    assert tool._model_arg("m.onnx@320+opencv+spin") == tool._model_arg("m.onnx@320+spin+opencv") == (
        Path("m.onnx"), 320, both)
    native = shipped_model_path("opencv")
    assert tool.main([str(path), f"{path}+spin", f"{native}+opencv", "--repeats", "1", "--rounds", "1",
                      "--sequence", "1"]) == 0
    out = capsys.readouterr().out
    assert "yolo-banana-n.onnx+spin [letterbox 416x256] " in out
    assert "yolo-banana-n.native-mish.onnx+opencv [letterbox 416x256] " in out
    with pytest.raises(SystemExit):
        tool.main([str(path), "missing.onnx"])
    assert "no such model: missing.onnx" in capsys.readouterr().err


def test_profile_detector_reports_each_operator_types_share_of_the_kernel_time(capsys):
    from tests.helpers.scripts import load_script

    tool = load_script("bench/profile_detector.py")
    ms, nodes, runs = tool.profile(shipped_model_path(), 2, 224)
    assert runs == 2 and ms["Conv"] > 0 and nodes["Conv"] == 65  # the shipped n has 65; the warm-up run is left out
    assert {"Exp", "Div"} <= set(ms)  # Mish as exported (export.onnx.OnnxMish)
    text = tool.table({"Conv": 3.0, "Mul": 1.0}, {"Conv": 2, "Mul": 5})
    assert text.splitlines()[2:] == ["| Conv | 3.00 | 75.0 % | 2 |", "| Mul | 1.00 | 25.0 % | 5 |",
                                     "| all | 4.00 | 100 % | 7 |"]
    assert tool.main(["--runs", "1", "--imgsz", "160"]) == 0
    out = capsys.readouterr().out
    assert out.startswith("yolo-banana-n.onnx, 160×160, 1 runs") and "| Conv |" in out

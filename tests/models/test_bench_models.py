"""`yolobanana bench models` at toy scale (n-size table, 1 step of batch 2 at 64 px), and bench/models.py calling it."""

from __future__ import annotations

import json
import shutil

import pytest

from tests.helpers.scripts import ROOT, load_script
from yolobanana.benchmarks.common import BenchResult
from yolobanana.cli import main

torch = pytest.importorskip("torch")


def test_bench_models_writes_the_table_and_training_throughput_section(tmp_path, monkeypatch, capsys):
    import yolobanana.models

    monkeypatch.setattr(yolobanana.models, "MODELS", ("yolo-banana-n", "yolov4-n"))  # the table, small
    results = tmp_path / "RESULTS.md"
    results.write_text("# Benchmark results\n\n<!-- section: models -->\nold\n<!-- /section: models -->\n")
    shutil.copy(ROOT / "bench" / "results_md.py", tmp_path)
    threads = torch.get_num_threads()
    argv = ["bench", "models", "--steps", "1", "--batch", "2", "--imgsz", "64", "--threads", "1", "--json",
            "--results", str(results)]
    assert main(argv) == 0
    assert torch.get_num_threads() == threads  # the timed thread counts are not left behind
    s = json.loads(capsys.readouterr().out)
    assert {"command", "machine", "date", "torch", "table_imgsz", "models", "train"} <= set(s)
    assert s["command"].endswith("yolobanana bench models --steps 1 --batch 2 --imgsz 64 --threads 1")
    assert [r["name"] for r in s["models"]] == ["yolo-banana-n", "yolov4-n"] and s["table_imgsz"] == 416
    (speed,) = s["train"]["speed"]
    assert speed["threads"] == 1 and speed["images_per_s"] > 0 and len(speed["step_s"]) == 1
    assert {k: s["train"][k] for k in ("model", "imgsz", "batch", "steps")} == {
        "model": "yolo-banana-n", "imgsz": 64, "batch": 2, "steps": 1}
    text = results.read_text()
    assert "old" not in text
    assert "<!-- section: models -->\n## Model family: parameters, GFLOPs, training throughput, AP\n\n`" in text
    assert "yolo-banana-n          1.60        1.90   no  slim      8/16/32     0.49x" in text
    assert "Training throughput of `yolo-banana-n` at 64 × 64, batch 2" in text
    assert f"| 1 | {speed['images_per_s']:.2f} | {speed['step_s'][0]:.2f} |" in text


def test_bench_models_script_passes_its_options_and_command_line_to_the_package(monkeypatch, capsys):
    from yolobanana.benchmarks import models

    calls = []

    def fake(steps, batch, imgsz, threads, command=None, log=None):
        calls.append((steps, batch, imgsz, threads, command))
        return BenchResult("models", "## Model family\n", {})

    monkeypatch.setattr(models, "run", fake)
    assert load_script("bench/models.py").main(["--threads", "1", "--no-write"]) == 0
    (*options, command), = calls
    assert options == [6, 8, 416, [1]] and command.endswith("python bench/models.py --threads 1 --no-write")
    assert capsys.readouterr().out.startswith("## Model family")
    monkeypatch.undo()
    with pytest.raises(SystemExit) as done:
        load_script("bench/models.py").main(["--imgsz", "100", "--no-write"])
    assert done.value.code == 2
    assert "error: --imgsz must be a positive multiple of 32, got 100" in capsys.readouterr().err


def test_the_section_is_the_checked_in_one_given_its_figures():
    from yolobanana.benchmarks.models import _markdown

    results = (ROOT / "bench" / "RESULTS.md").read_text()
    body = results.split("<!-- section: models -->\n", 1)[1].split("<!-- /section: models -->", 1)[0].strip()
    table = body.split("```\n", 2)[1].splitlines()[1:]
    rows = [{"name": name, "params_M": float(p), "gflops": float(g), "spp": spp == "yes", "neck": neck,
             "strides": [int(x) for x in strides.split("/")], "params_vs_yolov4": float(ratio.rstrip("x"))}
            for name, p, g, spp, neck, strides, ratio in (line.split() for line in table)]
    speed = [{"threads": 1, "images_per_s": 3.01, "step_s": [3.01, 2.84, 2.83, 2.40, 2.49, 2.25]},
             {"threads": 2, "images_per_s": 5.53, "step_s": [1.59, 1.68, 1.37, 1.44, 1.46, 1.40]}]
    s = {"command": "python bench/models.py", "machine": "2-core CPU (AMD EPYC), load average 1.1 at the start",
         "date": "2026-12-17", "torch": "2.14.1+cu130", "table_imgsz": 416, "models": rows,
         "train": {"model": "yolo-banana-n", "imgsz": 416, "batch": 8, "steps": 6, "speed": speed}}
    assert _markdown(s) == body

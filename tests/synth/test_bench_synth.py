"""`yolobanana bench synth` at toy scale (2 frames, cameras at 0.05 × the D435i's), and bench/synth.py calling it."""

from __future__ import annotations

import json
import shutil

import pytest

from tests.helpers.scripts import ROOT, load_script
from yolobanana.benchmarks.common import BenchResult
from yolobanana.cli import main


def test_bench_synth_times_one_worker_against_two_and_rewrites_its_section(tmp_path, capsys):
    results = tmp_path / "RESULTS.md"
    results.write_text("# Benchmark results\n\n<!-- section: synth -->\nold\n<!-- /section: synth -->\n")
    shutil.copy(ROOT / "bench" / "results_md.py", tmp_path)
    argv = ["bench", "synth", "--frames", "2", "--workers", "2", "--sensor-scale", "0.05", "--json",
            "--results", str(results)]
    assert main(argv) == 0
    s = json.loads(capsys.readouterr().out)
    assert {"command", "machine", "date", "frames", "workers", "sensor_scale", "depth_size", "color_size", "runs",
            "idle_frames_per_s", "goal_met", "truth"} <= set(s)
    assert s["command"].endswith("yolobanana bench synth --frames 2 --workers 2 --sensor-scale 0.05")
    assert [r["workers"] for r in s["runs"]] == [1, 2] and all(r["wall_s"] > 0 and r["cpu_s"] > 0 for r in s["runs"])
    assert s["depth_size"] == [42, 24] and s["color_size"] == [64, 36] and s["truth"]["frames"] == 2
    text = results.read_text()
    assert "old" not in text and "<!-- section: synth -->\n## Synthetic scene generation\n\n`" in text
    assert "Frames at 0.05 × the D435i's size (42×24 depth, 64×36 colour,\npreset `train`, seed 0)" in text
    assert "| 1 | 2 |" in text and "| 2 | 2 |" in text and "| distance (m) |" in text


def test_bench_synth_script_passes_its_options_and_command_line_to_the_package(monkeypatch, capsys):
    from yolobanana.benchmarks import synth

    calls = []

    def fake(frames, workers, command=None, log=None):
        calls.append((frames, workers, command))
        return BenchResult("synth", "## Synthetic scene generation\n", {})

    monkeypatch.setattr(synth, "run", fake)
    script = load_script("bench/synth.py")
    assert script.main(["--frames", "3", "--no-write"]) == 0
    (frames, workers, command), = calls
    assert (frames, workers) == (3, 2) and command.endswith("python bench/synth.py --frames 3 --no-write")
    assert capsys.readouterr().out.startswith("## Synthetic scene generation")
    monkeypatch.undo()
    with pytest.raises(SystemExit) as done:
        load_script("bench/synth.py").main(["--workers", "1", "--no-write"])
    assert done.value.code == 2
    assert "error: --workers is the count compared with one worker: 2 or more, got 1" in capsys.readouterr().err


def test_the_section_is_the_checked_in_one_given_its_figures():
    from yolobanana.benchmarks.synth import _markdown

    results = (ROOT / "bench" / "RESULTS.md").read_text()
    body = results.split("<!-- section: synth -->\n", 1)[1].split("<!-- /section: synth -->", 1)[0].strip()
    keys = ("distance_m", "occlusion", "out_of_frame", "stalk_occlusion", "stalk_out_of_frame", "h_mm", "w_mm",
            "weight_kg", "fingers")
    rows = [line for line in body.splitlines() if line.startswith("| ") and line.count(" / ") == 4]
    truth = {key: dict(zip(("min", "p10", "median", "p90", "max"), map(float, row.split("|")[2].split(" / ")),
                           strict=True))
             for key, row in zip(keys, rows, strict=True)}
    truth |= {"frames": 20, "light": {"front": 9, "back": 11},
              "objects": {"bunch_boxes": 40, "bunch_ignored": 6, "stalk_boxes": 35, "stalk_ignored": 8}}
    runs = [{"wall_s": wall, "cpu_s": cpu, "frames_per_s": 20 / wall} for wall, cpu in ((23.6, 31.6), (16.34, 31.85))]
    s = {"command": "nice -n 10 python bench/synth.py --frames 20 --workers 2",
         "machine": "2-core CPU (AMD EPYC, AVX2)", "date": "2026-12-22", "load_end": 1.6, "frames": 20,
         "workers": 2, "sensor_scale": 1.0,
         "depth_size": [848, 480], "color_size": [1280, 720], "preset": "train", "seed": 0, "runs": runs,
         "goal_met": False, "truth": truth}
    assert _markdown(s).strip() == body

"""bench/stem.py: the per-clutter breakdown of the benchmark's fits."""

import math
from types import SimpleNamespace

import numpy as np

from tests.helpers.scripts import load_script
from yolobanana.stem.beam import predict_range
from yolobanana.stem.cluster import BACKGROUND, STEM
from yolobanana.stem.ellipse import Ellipse


def _plant(clutter, long_axis, short_axis, circumference):
    return SimpleNamespace(clutter=clutter, long_axis_mm=long_axis, short_axis_mm=short_axis,
                           circumference_mm=circumference)


def test_clutter_rows_group_errors_by_planted_clutter():
    bench = load_script("bench/stem.py")
    fit = Ellipse(0.0, 300.0, 50.0, 40.0, 0.0)  # long 100, short 80
    c = fit.perimeter
    sim = SimpleNamespace(plants=[
        _plant("none", 100.0, 80.0, c),  # exact
        _plant("pole+leaf", 90.0, 80.0, c - 30.0),  # L +10, C +30
        _plant("pole+leaf", 104.0, 84.0, c + 10.0),  # L -4, S -4, C -10
        _plant("none", 98.0, 81.0, c - 2.0),  # L +2, S -1, C +2
        _plant("weeds", 0.0, 0.0, 0.0),  # not matched: left out
    ])
    best = {j: SimpleNamespace(ellipse=fit, status=s) for j, s in enumerate(("ok", "uncertain", "uncertain", "ok"))}
    rows = bench.clutter_rows(sim, best)
    assert rows == [
        "| none | 2 | 0 | 1.00 / 0.50 / 1.00 | 1.00 / 0.50 / 1.00 |",
        "| pole + leaf | 2 | 2 | 7.00 / 2.00 / 20.00 | 7.00 / 2.00 / 20.00 |",
    ]
    assert bench.CLUTTER_HEADER.count("|---") == rows[0].count(" | ") + 1


def test_ambiguity_finds_the_truth_cheaper_than_a_fit_that_explains_nothing_and_skips_small_errors():
    bench = load_script("bench/stem.py")
    half = math.radians(13.5)
    truth = Ellipse(1000.0, 350.0, 60.0, 45.0, 0.4)
    x = np.arange(700.0, 1300.0, 2.5)
    r = predict_range(truth, x, half)
    points = np.stack([x, np.where(np.isfinite(r), np.round(r), 1200.0)], 1)
    labels = np.where(np.isfinite(r), STEM, BACKGROUND)
    plant = SimpleNamespace(a_mm=60.0, b_mm=45.0, angle_deg=math.degrees(0.4), x_encoder_mm=1004.0, y_mm=340.0,
                            circumference_mm=truth.perimeter)
    wrong = Ellipse(1000.0, 250.0, 25.0, 24.0, 0.0)  # a pole-sized ellipse in front: every reading lies behind it
    near = Ellipse(1000.0, 350.5, 60.5, 45.0, 0.4)  # within 30 mm of circumference: not looked at
    clus = SimpleNamespace(labels=labels)
    sim = SimpleNamespace(plants=[plant, plant])
    best = {0: SimpleNamespace(ellipse=wrong, points=points, clustering=clus),
            1: SimpleNamespace(ellipse=near, points=points, clustering=clus)}
    out = bench.ambiguity(sim, best, half)
    assert out["n"] == 1 and out["truth_no_better"] == 0
    # The wrong ellipse costs more than one unexplained reading per reading; the truth (found from 10 mm off) ~0.
    assert out["median_readings"] < -0.9 * np.isfinite(r).sum()


def test_goal_check_compares_each_mae_with_the_seed_and_counts_the_stems():
    bench = load_script("bench/stem.py")
    summary = {"L": {"mae_mm": 3.61}, "S": {"mae_mm": 5.13}, "C": {"mae_mm": 9.92}}
    text = bench._goal_check("row", summary, {"matched": 212})
    assert "212 stems (enough)" in text
    assert "L 3.61 < 4.58" in text and "S 5.13 ≥ 5.13" in text and "C 9.92 ≥ 8.75" in text
    assert "(fewer than the goal's 200)" in bench._goal_check("row", summary, {"matched": 86})


def test_sweep_row_counts_cluttered_plants_and_checks_the_goal_for_all_and_confident_fits():
    bench = load_script("bench/stem.py")
    sim = SimpleNamespace(plants=[_plant(c, 0, 0, 0) for c in ("none", "pole", "weeds+leaf", "none")])

    def ev(l, s, c):
        return SimpleNamespace(summary=lambda: {"L": {"mae_mm": l}, "S": {"mae_mm": s}, "C": {"mae_mm": c}})

    row = bench.sweep_row(0.1, sim, {"matched": 4, "plants": 4}, ev(4.0, 5.0, 9.0),
                          {"matched": 2, "plants": 4}, ev(4.0, 5.0, 8.0))
    assert row == "| 0.10 | 2 | 4/4 | 4.00 / 5.00 / 9.00 | no | 2/4 | 4.00 / 5.00 / 8.00 | yes |"
    assert bench.SWEEP_HEADER.count("|---") == row.count(" | ") + 1


def test_versions_names_each_installed_release_and_marks_a_missing_one():
    from importlib import metadata

    from yolobanana.benchmarks.common import versions

    assert versions("numpy", "scipy") == f"numpy {metadata.version('numpy')}, scipy {metadata.version('scipy')}"
    assert versions("no-such-distribution-yb") == "no-such-distribution-yb absent"


def test_machine_names_the_cpu_and_its_widest_vector_extension(monkeypatch, tmp_path):
    from yolobanana.benchmarks import common

    cpuinfo = tmp_path / "cpuinfo"
    cpuinfo.write_text("processor\t: 0\nmodel name\t: Test CPU\nflags\t\t: fpu sse2 avx2 fma\n\n"
                       "processor\t: 1\nmodel name\t: Other\nflags\t\t: avx512f\n")
    real_path = common.Path
    monkeypatch.setattr(common, "Path", lambda p: cpuinfo if p == "/proc/cpuinfo" else real_path(p))
    monkeypatch.setattr(common.os, "cpu_count", lambda: 2)
    assert common.machine(load=False) == "2-core CPU (Test CPU, AVX2)"
    cpuinfo.write_text("model name\t: Test CPU\nflags\t\t: avx2 avx512f avx512bw\n")
    assert common.machine(load=False) == "2-core CPU (Test CPU, AVX-512)"

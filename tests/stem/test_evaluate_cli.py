import json
from pathlib import Path

import numpy as np
import pytest

from tests.helpers.blocked import run_blocked
from yolobanana.cli import main
from yolobanana.stem.evaluate import evaluate, plot_fit, plot_manual_vs_system

# Seed 000, Table 1: manual L, S, C then system L, S, C (mm), plants 1-15.
TABLE1 = np.array(
    [
        [69.30, 52.90, 189.00, 74.39, 46.91, 202.32],
        [72.10, 63.00, 216.00, 70.41, 60.85, 210.29],
        [76.80, 64.70, 237.00, 79.77, 60.14, 228.19],
        [79.40, 53.60, 219.00, 88.50, 45.09, 228.47],
        [121.70, 71.30, 304.00, 119.38, 65.35, 313.36],
        [109.10, 97.20, 312.00, 106.15, 93.97, 319.43],
        [107.10, 92.50, 329.00, 112.84, 96.52, 335.87],
        [123.80, 104.80, 365.00, 121.56, 99.55, 356.76],
        [123.50, 89.10, 348.00, 132.02, 83.43, 359.15],
        [124.10, 98.60, 364.00, 127.26, 103.68, 372.72],
        [129.80, 102.60, 377.00, 131.20, 104.13, 381.28],
        [133.90, 112.70, 395.00, 132.20, 122.61, 404.37],
        [136.10, 126.30, 419.00, 140.62, 131.29, 430.91],
        [150.30, 138.20, 467.00, 155.13, 140.98, 471.20],
        [167.50, 138.40, 497.00, 179.95, 131.00, 509.45],
    ]
)


def _table1():
    return evaluate(
        {q: TABLE1[:, i] for i, q in enumerate("LSC")}, {q: TABLE1[:, 3 + i] for i, q in enumerate("LSC")}
    )


def test_table1_summary_row_reproduces():
    ev = _table1()
    got = [round(ev.per_quantity[q].mae, 2) for q in "LSC"]
    assert got == [4.58, 5.13, 8.75]
    assert [round(ev.per_quantity[q].mean_abs_relative_pct, 2) for q in "LSC"] == [4.17, 6.12, 2.86]
    assert round(ev.total_mae, 2) == 6.16 and round(ev.total_relative_pct, 2) == 4.38
    assert ev.per_quantity["L"].errors[0] == pytest.approx(5.09)
    assert ev.per_quantity["S"].relative_pct[3] == pytest.approx(-15.88, abs=0.01)
    assert (
        "| average | 114.97 | 93.73 | 335.87 | 118.09 | 92.37 | 341.58 | 4.58 | 5.13 | 8.75 |" in ev.table()
    )


def test_table1_reproduces_eq16_18():
    ev = _table1()
    # Eq. 16-18 are manual-on-system lines with the adjusted R².
    for q, (slope, icpt, r2) in {
        "L": (0.94932, 2.85978, 0.97511),
        "S": (0.89153, 11.37893, 0.97318),
        "C": (0.97449, 2.99675, 0.99375),
    }.items():
        line = ev.per_quantity[q].paper_line
        assert (round(line.slope, 5), round(line.intercept, 5), round(line.r2, 5)) == (slope, icpt, r2)


def test_plots(tmp_path):
    ev = _table1()
    plot_manual_vs_system(ev, tmp_path / "m.png", title="Table 1")
    from yolobanana.stem.ellipse import Ellipse

    e = Ellipse(64.2, 222.0, 53.0, 47.0, 2.4)
    pts = np.vstack([e.points(t=np.linspace(3.3, 6.1, 30)), [[0, 1000], [150, 1000]]])
    plot_fit(pts, [0] * 30 + [2, 2], e, tmp_path / "f.png", truth=e)
    assert (tmp_path / "m.png").stat().st_size > 5000 and (tmp_path / "f.png").stat().st_size > 3000


def test_cli_simulate_then_measure(tmp_path, capsys):
    out = tmp_path / "row.csv"
    assert main(["stem", "--simulate", str(out), "--plants", "3", "--seed", "5", "--fov", "5"]) == 0
    truth = json.loads(out.with_suffix(".truth.json").read_text())
    assert len(truth["plants"]) == 3 and truth["settings"]["fov_deg"] == 5.0
    assert out.with_suffix(".truth.csv").read_text().startswith("index,x_mm,")
    capsys.readouterr()
    calib = str(out.with_suffix(".calib.json"))
    assert main(["stem", str(out), "--calib", calib, "--plot", str(tmp_path / "plots")]) == 0
    lines = capsys.readouterr().out.strip().splitlines()
    assert lines[0].split()[:6] == ["plant", "photo", "long_mm", "short_mm", "circ_mm", "n_pts"]
    assert len(lines) >= 4 and len(list((tmp_path / "plots").glob("*.png"))) == len(lines) - 1
    assert main(["stem", str(out), "--calib", calib, "--json", "--method", "direct"]) == 0
    recs = [json.loads(x) for x in capsys.readouterr().out.splitlines()]
    ok = [r for r in recs if r["status"] == "ok"]
    assert ok and any(40 < r["long_axis_mm"] < 300 for r in ok)
    assert {"photo", "long_axis_mm", "short_axis_mm", "circumference_mm", "n_points"} <= set(ok[0])
    # without --calib the calibration --simulate wrote beside the log is used, and the run says so
    assert main(["stem", str(out), "--calib", calib, "--json"]) == 0
    beam = [json.loads(x) for x in capsys.readouterr().out.splitlines()]
    assert main(["stem", str(out), "--json"]) == 0
    captured = capsys.readouterr()
    assert [json.loads(x) for x in captured.out.splitlines()] == beam
    assert f"calibration: {calib} (beside the log; --calib gives another)" in captured.err
    tally = ", ".join(f"{n} {s}" for s in ("ok", "uncertain", "rejected", "no_fit")
                      if (n := sum(r["status"] == s for r in beam)))
    assert f"readings, {len(beam)} trigger segments, one row each ({tally}; " in captured.err
    Path(calib).unlink()  # then the defaults, named as such: a 27° beam where this row's was 5°
    assert main(["stem", str(out), "--json"]) == 0
    captured = capsys.readouterr()
    assert "calibration: the defaults (wheel_diameter_mm 125, gear_ratio 1.5," in captured.err
    wrong = [json.loads(x) for x in captured.out.splitlines()]
    assert [r.get("long_axis_mm") for r in wrong] != [r.get("long_axis_mm") for r in beam]


def test_cli_bad_input(tmp_path, capsys):
    bad = tmp_path / "bad.csv"
    for text, msg in [
        ("", "scan log is empty"),
        ("t_ms,pulses\n", "lacks column(s) range_mm"),
        ("t_ms,pulses,range_mm\n1,x,3\n", "pulses is not a number"),
    ]:
        bad.write_text(text)
        assert main(["stem", str(bad)]) == 2
        err = capsys.readouterr().err.strip()
        assert err.startswith(f"yolobanana stem: error: {bad}: ") and msg in err and "\n" not in err
    assert main(["stem"]) == 2
    assert "give a scan log" in capsys.readouterr().err
    assert main(["stem", "--simulate", str(tmp_path / "x.csv"), "--plants", "0"]) == 2


def test_stem_works_without_torch_and_open3d():
    proc = run_blocked("""
        import numpy as np
        from yolobanana.stem import simulate as sm
        from yolobanana.stem.pipeline import measure_scan
        sim = sm.simulate(sm.SimSettings(n_plants=1, seed=0, fov_deg=5.0))
        res = measure_scan(sim.log, sim.settings.calibration(), method="direct")
        import sys
        assert "torch" not in sys.modules and "open3d" not in sys.modules
        print("OK", len(res))
    """)
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.startswith("OK")

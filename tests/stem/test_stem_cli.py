"""``yolobanana stem``'s messages on logs that measure nothing, its calibration line, and its plots."""

import json
import math

import matplotlib.pyplot as plt
import numpy as np
import pytest

from yolobanana.cli import main
from yolobanana.stem.beam import predict_range
from yolobanana.stem.ellipse import Ellipse
from yolobanana.stem.evaluate import plot_fit
from yolobanana.stem.pipeline import measure_scan
from yolobanana.stem.scanlog import Calibration, ScanLog, write_scan
from yolobanana.stem.simulate import SimSettings, simulate


def _log(range_mm) -> ScanLog:
    r = np.asarray(range_mm, dtype=np.float64)
    return ScanLog(np.arange(len(r)) * 25.0, np.arange(len(r)) * 10.0, r)


def test_direct_fit_of_a_segment_without_stem_readings_says_so():
    # 16 readings alternating 200 / 500 mm fire the trigger; each jumps 300 mm from its neighbours: all noise.
    log = _log(np.r_[np.full(30, 1000.0), np.tile([200.0, 500.0], 8), np.full(30, 1000.0)])
    for method in ("direct", "envelope"):
        (res,) = measure_scan(log, Calibration(), method=method)
        assert (res.status, res.ellipse) == ("no_fit", None)
        assert res.message == "no reading was classed as stem (16 noise, 30 background)"


def test_log_without_trigger_segment_exits_1(tmp_path, capsys):
    path = tmp_path / "empty.csv"
    write_scan(path, _log(np.r_[np.full(20, 1000.0), [650, 0, 640, 700], np.zeros(20)]))
    assert main(["stem", str(path), "--json"]) == 1
    captured = capsys.readouterr()
    assert captured.out == ""
    assert captured.err.splitlines()[-1] == (
        f"yolobanana stem: error: {path}: no plant measured: no run of 3 readings below threshold_mm 600 mm "
        "in 44 readings (nearest reading 640 mm)"
    )


def test_given_calibration_is_printed_with_the_keys_that_took_defaults(tmp_path, capsys):
    path = tmp_path / "empty.csv"
    write_scan(path, _log(np.full(10, 1000.0)))
    calib = tmp_path / "cart.json"
    calib.write_text('{"fov_deg": 15, "wheel_diameter_mm": 150}')
    assert main(["stem", str(path), "--calib", str(calib)]) == 1  # an empty log: the line comes first
    assert (f"calibration: {calib}: wheel_diameter_mm 150, gear_ratio 1.5, pulses_per_rev 1000, threshold_mm 600, "
            "background_mm 1000, fov_deg 15, margin_mm 40; defaults for the keys it leaves out: gear_ratio, "
            "pulses_per_rev, threshold_mm, background_mm, margin_mm\n") in capsys.readouterr().err
    Calibration(fov_deg=5.0).save(calib)  # every key given: no defaults named
    assert main(["stem", str(path), "--calib", str(calib)]) == 1  # an empty log: the line comes first
    assert (f"calibration: {calib}: wheel_diameter_mm 125, gear_ratio 1.5, pulses_per_rev 1000, threshold_mm 600, "
            "background_mm 1000, fov_deg 5, margin_mm 40\n") in capsys.readouterr().err


def _capture_figures(monkeypatch) -> list:
    """Keep the figures ``plot_fit`` closes, to look at what it drew."""
    figs = []
    monkeypatch.setattr(plt, "close", figs.append)
    return figs


def _lines(fig) -> dict:
    return {line.get_label(): line for line in fig.axes[0].get_lines()}


def test_plot_says_raw_readings_and_overlays_the_predicted_ones(tmp_path, monkeypatch):
    figs = _capture_figures(monkeypatch)
    e, half_fov = Ellipse(0.0, 300.0, 60.0, 45.0, 0.3), math.radians(13.5)
    sx = np.arange(-160.0, 160.0, 2.5)
    r = predict_range(e, sx, half_fov)
    seen = np.isfinite(r)
    pts = np.stack([sx, np.where(seen, r, 1000.0)], axis=1)
    plot_fit(pts, np.where(seen, 0, 2), e, tmp_path / "f.png", half_fov=half_fov)
    (fig,) = figs
    legend = fig.axes[0].get_legend()
    assert legend.get_title().get_text() == "points: raw readings (nearest\nsurface in the sensor's cone)"
    predicted = _lines(fig)["fit's predicted readings"]
    assert np.array_equal(predicted.get_xdata(), sx)
    assert np.allclose(predicted.get_ydata()[seen], r[seen]) and np.isnan(predicted.get_ydata()[~seen]).all()
    plot_fit(pts, np.where(seen, 0, 2), e, tmp_path / "g.png")  # no half_fov: no prediction drawn
    assert set(_lines(figs[1])) == {"fit"}


def test_plot_folder_keeps_older_plots_and_says_so(tmp_path, capsys, monkeypatch):
    sim = simulate(SimSettings(n_plants=3, seed=5, fov_deg=5.0, p_pole=0.0, p_weeds=0.0, p_leaf=0.0))
    path = tmp_path / "row.csv"
    sim.save(path)
    sim.settings.calibration().save(tmp_path / "row.calib.json")
    plots = tmp_path / "plots"
    plots.mkdir()
    for k in range(10):  # an earlier, longer log's plots, and a file of the user's
        (plots / f"plant_{k:03d}.png").write_bytes(b"old")
    (plots / "notes.txt").write_text("mine")
    figs = _capture_figures(monkeypatch)
    assert main(["stem", str(path), "--method", "envelope", "--json", "--plot", str(plots)]) == 0
    captured = capsys.readouterr()
    assert len([json.loads(line) for line in captured.out.splitlines()]) == 3
    assert captured.err.splitlines()[-1] == (
        f"note: {plots} also holds 7 older plant plot(s) this run did not write (plant_003.png … plant_009.png); "
        "they are left as they were"
    )
    assert [(plots / f"plant_{k:03d}.png").read_bytes()[:4] for k in range(4)] == [b"\x89PNG"] * 3 + [b"old"]
    assert len(list(plots.iterdir())) == 11 and (plots / "notes.txt").read_text() == "mine"
    assert len(figs) == 3 and all("fit's predicted readings" in _lines(f) for f in figs)  # envelope: a cone fit
    figs.clear()
    assert main(["stem", str(path), "--method", "direct", "--plot", str(plots)]) == 0
    assert len(figs) == 3 and not any("fit's predicted readings" in _lines(f) for f in figs)
    assert "older plant plot(s)" in capsys.readouterr().err


@pytest.mark.parametrize("flag", ["--json", "--plot"])
def test_help_says_what_it_writes(capsys, flag):
    with pytest.raises(SystemExit):
        main(["stem", "--help"])
    text = " ".join(capsys.readouterr().out.split())
    want = {"--json": '"rejected" counts the readings of the plant\'s window classed noise and background, left '
                      'out of the fit: it is not the "status"',
            "--plot": "raw readings and fit (plant_NNN.png; other files in DIR are kept)"}[flag]
    assert want in text


@pytest.fixture(scope="module")
def simulated_row(tmp_path_factory):
    """A simulated row of 6 plants (log, truth, calibration) and the records its plants give."""
    folder = tmp_path_factory.mktemp("row")
    assert main(["stem", "--simulate", str(folder / "row.csv"), "--plants", "6", "--seed", "4"]) == 0
    return folder


def _evaluation(out: str) -> dict:
    return json.loads(out.strip().splitlines()[-1])["evaluation"]


def test_manual_by_position_is_table_1_of_the_fits_nearest_each_plant(simulated_row, capsys):
    """Against the simulator's truth (keyed by x_encoder_mm): the same statistics as pairing each plant
    with the fit nearest its position by hand."""
    import csv

    from yolobanana.stem.evaluate import evaluate

    row, truth = simulated_row / "row.csv", simulated_row / "row.truth.csv"
    assert main(["stem", str(row), "--json", "--manual", str(truth)]) == 0
    out = capsys.readouterr().out
    records, got = [json.loads(line) for line in out.strip().splitlines()[:-1]], _evaluation(out)
    plants = list(csv.DictReader(truth.open()))
    fitted = [r for r in records if r["status"] in ("ok", "uncertain")]
    pairs = {}
    for i, p in enumerate(plants):
        near = min(fitted, key=lambda r: abs(r["cx_mm"] - float(p["x_encoder_mm"])))
        if abs(near["cx_mm"] - float(p["x_encoder_mm"])) <= 150:
            pairs[i] = near
    manual = {q: np.array([float(plants[i][c]) for i in pairs]) for q, c in
              (("L", "long_axis_mm"), ("S", "short_axis_mm"), ("C", "circumference_mm"))}
    system = {q: np.array([pairs[i][k] for i in pairs]) for q, k in
              (("L", "long_axis_mm"), ("S", "short_axis_mm"), ("C", "circumference_mm"))}
    want = evaluate(manual, system).summary()
    assert got["by"] == "x_encoder_mm" and got["all fits"]["matched"] == len(pairs) >= 4
    for q in "LSC":  # the records carry 3 decimals, the evaluation the full fits
        assert got["all fits"][q]["mae_mm"] == pytest.approx(want[q]["mae_mm"], abs=2e-3)
        assert got["all fits"][q]["r2"] == pytest.approx(want[q]["r2"], abs=1e-3)


def test_manual_by_photo_pairs_each_row_with_its_photos_fit(simulated_row, tmp_path, capsys):
    row = simulated_row / "row.csv"
    assert main(["stem", str(row), "--json"]) == 0
    records = [json.loads(line) for line in capsys.readouterr().out.strip().splitlines()]
    fitted = [r for r in records if r["status"] in ("ok", "uncertain") and r["photo"] is not None]
    manual = tmp_path / "calipers.csv"  # each plant measured 2 mm larger than the system says, rows shuffled
    lines = ["photo,long_axis_mm,short_axis_mm,circumference_mm,note"]
    lines += [f"{r['photo']},{r['long_axis_mm'] + 2},{r['short_axis_mm'] + 2},{r['circumference_mm'] + 2},x"
              for r in reversed(fitted)]
    manual.write_text("\ufeff" + "\n".join(lines) + "\n")
    assert main(["stem", str(row), "--manual", str(manual), "--plot", str(tmp_path / "plots")]) == 0
    out = capsys.readouterr().out
    assert f"all fits: {len(fitted)} of {len(fitted)} plants matched, 0 fit(s) matching no row" in out
    assert out.count("MAE   2.00 mm") >= 3  # the three quantities, all fits
    assert (tmp_path / "plots" / "manual_vs_system.png").read_bytes().startswith(b"\x89PNG")
    # the same rows numbered from 1, as camera files often are: each meets the next plant, and a note says so
    lines[1:] = [f"{r['photo'] + 1},{r['long_axis_mm']},{r['short_axis_mm']},{r['circumference_mm']},x" for r in fitted]
    manual.write_text("\n".join(lines) + "\n")
    assert main(["stem", str(row), "--manual", str(manual)]) == 0
    err = capsys.readouterr().err
    assert f"note: {manual}: no row has photo 0, which the first trigger took: photos are numbered from 0" in err


@pytest.mark.parametrize("text, problem", [
    ("photo,long_axis_mm,short_axis_mm\n0,80,60\n", "manual measurements need circumference_mm"),
    ("long_axis_mm,short_axis_mm,circumference_mm\n80,60,220\n", "need photo or x_encoder_mm"),
    ("photo,long_axis_mm,short_axis_mm,circumference_mm\n0,80,sixty,220\n", "line 2: short_axis_mm is not a number"),
    ("photo,long_axis_mm,short_axis_mm,circumference_mm\n0,80,-60,220\n",
     "line 2: short_axis_mm must be a positive number, got '-60'"),
])
def test_bad_manual_files_are_one_line_before_anything_is_measured(simulated_row, tmp_path, capsys, text,
                                                                   problem):
    manual = tmp_path / "m.csv"
    manual.write_text(text)
    assert main(["stem", str(simulated_row / "row.csv"), "--manual", str(manual)]) == 2
    captured = capsys.readouterr()
    assert captured.out == "" and problem in captured.err and str(manual) in captured.err

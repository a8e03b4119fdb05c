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

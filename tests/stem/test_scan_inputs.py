"""What a real log can hold that a simulated one does not: an encoder counting down, a logger whose trigger
threshold is not the calibration's, ranges in metres or centimetres, an Excel byte-order mark."""

import dataclasses
import json
import warnings

import numpy as np
import pytest

from yolobanana.cli import main
from yolobanana.errors import InputError
from yolobanana.stem.pipeline import measure_scan
from yolobanana.stem.scanlog import Calibration, read_scan, write_scan
from yolobanana.stem.simulate import SimSettings, simulate
from yolobanana.stem.trigger import Segment, match_triggers


@pytest.fixture(scope="module")
def row():
    """Three clean stems seen by a 5° beam (the direct fit is then close): a log and its calibration."""
    sim = simulate(SimSettings(n_plants=3, seed=5, fov_deg=5.0, p_pole=0.0, p_weeds=0.0, p_leaf=0.0))
    return sim.log, sim.settings.calibration()


def _axes(results):
    return [(r.status, r.segment.start, r.segment.stop, round(r.ellipse.long_axis, 6)) for r in results]


def test_encoder_counting_down_is_measured_mirrored(row):
    log, calib = row
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # a forward log raises no note
        forward = measure_scan(log, calib, method="direct")
    # Wired the other way, from a counter that started high: x decreases over the log.
    down = dataclasses.replace(log, pulses=100000.0 - log.pulses, source="down.csv")
    with pytest.warns(UserWarning, match=r"^down\.csv: the encoder counts down over the log: measured the mirrored "
                                         r"row, x = −pulses·π d/\(f i\), so x and cx_mm grow along the travel"):
        mirrored = measure_scan(down, calib, method="direct")
    assert _axes(mirrored) == _axes(forward)
    shift = 100000.0 * calib.mm_per_pulse  # x' = −(100000 − pulses)·mm/pulse = x − 100000·mm/pulse
    assert [r.ellipse.cx for r in mirrored] == pytest.approx([r.ellipse.cx - shift for r in forward], abs=1e-6)
    assert all(np.isclose(m.ellipse.angle, f.ellipse.angle) for m, f in zip(mirrored, forward, strict=True))


def test_encoder_roll_backs_keep_working(row):
    log, calib = row
    pulses = log.pulses.copy()
    pulses[[100, 600, 1200]] -= 3  # three readings rolled back a few pulses (below the previous count)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        rolled = measure_scan(dataclasses.replace(log, pulses=pulses), calib, method="direct")
    assert [r.status for r in rolled] == ["ok", "ok", "uncertain"]
    there_and_back = np.concatenate([log.pulses[:800], log.pulses[800] - (log.pulses[800:] - log.pulses[800])])
    with pytest.raises(InputError, match=r"^x\.csv: the encoder goes neither mostly forward nor mostly back "
                                         r"\(\d+ mm up, \d+ mm down\): pulses must count the travel one way$"):
        measure_scan(dataclasses.replace(log, pulses=there_and_back, source="x.csv"), calib, method="direct")


def test_match_triggers_crafted():
    segs = [Segment(10, 20, 12, 0), Segment(30, 40, 32, 1), Segment(50, 60, 52, 2)]
    flags = np.zeros(70, dtype=np.int8)
    flags[[5, 33, 37, 55]] = 1  # one before any plant, two in the second segment, none in the first
    got, notes = match_triggers(segs, flags)
    assert got == [Segment(10, 20, 12, None), Segment(30, 40, 33, 1), Segment(50, 60, 55, 3)]
    assert notes == ["1 trigger segment(s) with no logged trigger, so no photo (readings 10-19)",
                     "2 logged trigger(s) match no trigger segment (photo 0 at reading 5, 2 at reading 37)"]
    assert match_triggers(segs, np.isin(np.arange(70), [12, 32, 52])) == (segs, [])


def test_photos_follow_the_trigger_column(row, tmp_path, capsys):
    log, calib = row
    flags = log.trigger.copy()
    fired = np.flatnonzero(flags)
    flags[fired[0]] = 0  # the logger (a lower threshold) did not fire at the first plant ...
    flags[5] = 1  # ... but fired once in front of the row
    flags[fired[1] + 4] = 1  # ... and later than the re-segmentation at the second
    flags[fired[1]] = 0
    path = tmp_path / "row.csv"
    write_scan(path, dataclasses.replace(log, trigger=flags))
    calib.save(tmp_path / "row.calib.json")
    assert main(["stem", str(path), "--json", "--method", "direct"]) == 0
    captured = capsys.readouterr()
    recs = [json.loads(line) for line in captured.out.splitlines()]
    assert [r["photo"] for r in recs] == [None, 1, 2]
    assert [r["long_axis_mm"] for r in recs] == pytest.approx([151.3, 122.9, 126.8], abs=0.1)  # the fits stay
    notes = [line for line in captured.err.splitlines() if line.startswith("note: ")]
    hint = "; photos follow the trigger column (does the logger's threshold differ from threshold_mm 600?)"
    assert notes == [
        f"note: {path}: 1 trigger segment(s) with no logged trigger, so no photo (readings {recs[0]['start']}-"
        f"{recs[0]['stop'] - 1}){hint}",
        f"note: {path}: 1 logged trigger(s) match no trigger segment (photo 0 at reading 5){hint}",
    ]
    assert main(["stem", str(path), "--method", "direct"]) == 0
    table = capsys.readouterr().out.splitlines()
    assert [line.split()[1] for line in table[1:]] == ["-", "1", "2"]


def test_a_trigger_column_of_zeros_leaves_the_photos_to_the_segmentation(row, tmp_path, capsys):
    log, calib = row
    path = tmp_path / "row.csv"
    write_scan(path, dataclasses.replace(log, trigger=np.zeros_like(log.trigger)))
    calib.save(tmp_path / "row.calib.json")
    assert main(["stem", str(path), "--json", "--method", "direct"]) == 0
    captured = capsys.readouterr()
    assert [json.loads(line)["photo"] for line in captured.out.splitlines()] == [0, 1, 2]
    assert (f"note: {path}: the trigger column holds no trigger: photos are numbered by the segmentation at "
            "threshold_mm 600") in captured.err


@pytest.mark.parametrize("scale, fmt, why", [
    (1000.0, "{:.3f}", r"median of the valid readings \d\.\d+"),
    (10.0, "{:.1f}", r"\d+ % of the valid readings are not whole numbers"),
])
def test_range_in_metres_or_centimetres_is_refused(row, tmp_path, capsys, scale, fmt, why):
    log, _ = row
    path = tmp_path / "m.csv"
    lines = ["t_ms,pulses,range_mm"] + [f"{t:.0f},{p:.0f},{fmt.format(r / scale)}"
                                         for t, p, r in zip(log.t_ms, log.pulses, log.range_mm, strict=True)]
    path.write_text("\n".join(lines) + "\n")
    msg = (f"^{path}: range_mm looks like metres or centimetres \\({why}\\): it must be whole millimetres, "
           "as the VL53L1X reports them$")
    with pytest.raises(InputError, match=msg):
        read_scan(path)
    assert main(["stem", str(path)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "range_mm looks like metres or centimetres" in err


def test_excel_byte_order_mark(tmp_path):
    path = tmp_path / "excel.csv"
    path.write_text("\ufefft_ms,pulses,range_mm,trigger\r\n0,0,1000,0\r\n25,10,321,1\r\n", encoding="utf-8")
    log = read_scan(path)
    assert log.range_mm.tolist() == [1000, 321] and log.trigger.tolist() == [0, 1]
    calib = tmp_path / "c.json"
    calib.write_text('\ufeff{"fov_deg": 15}', encoding="utf-8")
    assert Calibration.load(calib).fov_deg == 15
    calib.write_bytes(b'{"fov_deg": "\xff"}')
    with pytest.raises(InputError, match="calibration is not UTF-8 text"):
        Calibration.load(calib)
    path.write_text("t_ms,pulses,range_mm,trigger\n0,0,1000,2\n")
    with pytest.raises(InputError, match="line 2: trigger must be 0 or 1, got 2$"):
        read_scan(path)


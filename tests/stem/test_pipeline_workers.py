"""measure_scan over several processes, its progress hook, and the CLI's --workers."""

import json

import numpy as np
import pytest

from yolobanana.cli import main
from yolobanana.stem.pipeline import measure_scan
from yolobanana.stem.simulate import SimSettings, simulate


@pytest.fixture(scope="module")
def row():
    return simulate(SimSettings(n_plants=3, seed=5, fov_deg=5.0, p_pole=0.0, p_weeds=0.0, p_leaf=0.0))


def _same(a, b):
    assert [r.record() for r in a] == [r.record() for r in b]
    for x, y in zip(a, b, strict=True):
        np.testing.assert_array_equal(x.points, y.points)
        np.testing.assert_array_equal(x.clustering.labels, y.clustering.labels)


def test_workers_give_the_serial_results_and_progress_sees_every_plant(row):
    calib = row.settings.calibration()
    serial = measure_scan(row.log, calib)
    seen = []

    def progress(plants, total):
        seen.append(total)
        for p in plants:
            seen.append(p.index)
            yield p

    parallel = measure_scan(row.log, calib, workers=2, progress=progress)
    assert len(serial) >= 3
    _same(serial, parallel)
    assert seen == [len(serial), *range(len(serial))]


def test_workers_must_be_positive(row):
    with pytest.raises(ValueError, match="workers must be at least 1, got 0"):
        measure_scan(row.log, row.settings.calibration(), workers=0)


def test_measure_scan_says_what_it_takes(row):
    from yolobanana.errors import InputError

    with pytest.raises(InputError, match="takes a ScanLog .yolobanana.stem.scanlog.read_scan reads one"):
        measure_scan("row.csv", row.settings.calibration())
    with pytest.raises(InputError, match=r"a simulation's is sim.settings.calibration\(\)\), got NoneType"):
        measure_scan(row.log, None)


def test_cli_workers(tmp_path, capsys, row):
    out = tmp_path / "row.csv"
    row.save(out)
    row.settings.calibration().save(out.with_suffix(".calib.json"))
    calib = str(out.with_suffix(".calib.json"))
    capsys.readouterr()
    assert main(["stem", str(out), "--calib", calib, "--json", "--method", "direct"]) == 0
    one = [json.loads(x) for x in capsys.readouterr().out.splitlines()]
    assert main(["stem", str(out), "--calib", calib, "--json", "--method", "direct", "--workers", "2"]) == 0
    assert [json.loads(x) for x in capsys.readouterr().out.splitlines()] == one
    assert main(["stem", str(out), "--workers", "0"]) == 2
    assert "--workers must be at least 1, got 0" in capsys.readouterr().err

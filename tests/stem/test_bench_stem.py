"""bench/stem.py: the per-clutter breakdown of the benchmark's fits."""

from types import SimpleNamespace

from tests.helpers.scripts import load_script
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

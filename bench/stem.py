"""Simulated pseudo-stem benchmark (seed 000): accuracy of long axis, short axis, circumference.

    nice -n 19 python bench/stem.py [--plants 200] [--quick] [--workers 2]
    nice -n 19 python bench/stem.py --clutter-sweep [--plants 200] [--workers 2]

Simulates rows of plants with :mod:`yolobanana.stem.simulate` (settings printed into the results),
runs the whole pipeline (trigger segmentation, K-means clustering, ellipse fit) on each log, matches
every segment to the nearest simulated plant along the travel (within 150 mm of its encoder x) and
evaluates as the seed's Table 1. Writes the ``stem`` section of ``bench/RESULTS.md`` and
``docs/stem/manual_vs_system.png``; ``--clutter-sweep`` instead reruns the default row with each clutter
kind's probability set to each of :data:`SWEEP_RATES` and writes the ``stem_clutter`` section. The
results do not depend on ``--workers`` (processes measuring plants in parallel), only the wall time does.
"""

from __future__ import annotations

import argparse
import datetime as dt
import os
import sys
import time
from dataclasses import asdict
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from bench.results_md import RESULTS, command_line, write_section  # noqa: E402
from yolobanana.benchmarks.common import machine, versions  # noqa: E402
from yolobanana.stem.evaluate import match_plants, plot_manual_vs_system  # noqa: E402
from yolobanana.stem.pipeline import measure_scan  # noqa: E402
from yolobanana.stem.simulate import SimSettings, simulate  # noqa: E402

PAPER = {"L": 4.58, "S": 5.13, "C": 8.75}
HEADER = (
    "| configuration | fit | matched | spurious | MAE L | MAE S | MAE C | median abs err L / S / C "
    "| mean abs rel % L / S / C | R² L / S / C | line L / S / C | wall s / segment |\n"
    "|---|---|---|---|---|---|---|---|---|---|---|---|"
)
SEED = 2024
BIG_ROW = 500  # plants of the last configuration (its confident fits number over 200)
SWEEP_HEADER = (
    "| clutter rate (each kind) | plants with clutter | all fits: matched | all fits: MAE L / S / C | meets "
    "| confident: matched | confident: MAE L / S / C | meets |\n|---|---|---|---|---|---|---|---|"
)
#: The libraries the fits run on: the cluttered rows' all-fits figures move with their releases (docs/stem/README.md).
LIBRARIES = ("numpy", "scipy", "scikit-learn", "numba")
SWEEP_RATES = (0.0, 0.02, 0.05, 0.1, 0.2, 0.3)  # probability of each of pole, weeds, leaf (default 0.3)


def run_config(settings: SimSettings, method: str, workers: int = 1):
    """Simulate a row and run the pipeline on it: ``(sim, results, wall seconds of the pipeline)``."""
    sim = simulate(settings)
    t0 = time.perf_counter()
    results = measure_scan(sim.log, settings.calibration(), method=method, workers=workers)
    return sim, results, time.perf_counter() - t0


def score(sim, results, secs: float, statuses=("ok", "uncertain")):
    """Match the fits whose status is in ``statuses`` to the simulated plants and evaluate them."""
    rows = [asdict(p) for p in sim.plants]
    m = match_plants(results, positions_mm=[p.x_encoder_mm for p in sim.plants], statuses=statuses)
    ev = m.evaluation(rows)
    counts = dict(
        plants=len(sim.plants),
        matched=len(m.pairs),
        segments=len(results),
        spurious=m.unmatched,
        failed=m.not_fitted,
        seconds=secs,
    )
    return ev, counts, dict(m.pairs)


CLUTTER_HEADER = (
    "| clutter at the plant | matched | uncertain | MAE L / S / C | median abs err L / S / C |\n|---|---|---|---|---|"
)


def clutter_rows(sim, best) -> list[str]:
    """Table rows of the matched fits grouped by the clutter planted at their plant, most common first."""
    groups: dict[str, list[int]] = {}
    for j in sorted(best):
        groups.setdefault(sim.plants[j].clutter, []).append(j)
    out = []
    for clutter, idx in sorted(groups.items(), key=lambda kv: (-len(kv[1]), kv[0])):
        err = np.abs([[best[j].ellipse.long_axis - sim.plants[j].long_axis_mm,
                       best[j].ellipse.short_axis - sim.plants[j].short_axis_mm,
                       best[j].ellipse.perimeter - sim.plants[j].circumference_mm] for j in idx])
        doubtful = sum(best[j].status == "uncertain" for j in idx)
        mae, med = err.mean(axis=0), np.median(err, axis=0)
        out.append(f"| {clutter.replace('+', ' + ')} | {len(idx)} | {doubtful} | "
                   f"{mae[0]:.2f} / {mae[1]:.2f} / {mae[2]:.2f} | {med[0]:.2f} / {med[1]:.2f} / {med[2]:.2f} |")
    return out


LARGE_C_ERROR_MM = 30.0  # circumference errors above this are the ones the ambiguity check looks at


def ambiguity(sim, best, half_fov: float) -> dict:
    """Could the readings have told the true stem from the fit? For the fits off by > ``LARGE_C_ERROR_MM``.

    The true stem's ellipse (the simulator's semi-axes and orientation) is placed where it explains
    the window best (its centre searched by Nelder–Mead from the plant's encoder x and three
    distances: the cart drifts sideways), and its :func:`~yolobanana.stem.beam.window_cost` compared
    with the fit's, over the same readings (all below the threshold) and free space. Returns the
    count of such fits, how many the truth explains no better than the fit, and the median cost
    difference in readings left unexplained (:func:`~yolobanana.stem.beam.unexplained_cost`).
    """
    from scipy.optimize import minimize

    from yolobanana.stem.beam import unexplained_cost, window_cost
    from yolobanana.stem.cluster import BACKGROUND
    from yolobanana.stem.ellipse import Ellipse
    from yolobanana.stem.outline import free_space_positions

    diffs = []
    for j in sorted(best):
        r, plant = best[j], sim.plants[j]
        if abs(r.ellipse.perimeter - plant.circumference_mm) <= LARGE_C_ERROR_MM:
            continue
        q = r.points[r.clustering.labels != BACKGROUND]
        free = free_space_positions(r.points, r.clustering.labels)
        angle = np.radians(plant.angle_deg)

        def truth_cost(v, plant=plant, angle=angle, q=q, free=free):
            return window_cost(Ellipse(v[0], v[1], plant.a_mm, plant.b_mm, angle), q, half_fov, free_x=free)

        truth = min(
            minimize(truth_cost, [plant.x_encoder_mm, plant.y_mm + dy], method="Nelder-Mead",
                     options=dict(xatol=0.5, fatol=0.1, maxiter=400)).fun
            for dy in (-30.0, 0.0, 30.0)
        )
        diffs.append((truth - window_cost(r.ellipse, q, half_fov, free_x=free)) / unexplained_cost())
    d = np.array(diffs)
    return dict(n=len(d), truth_no_better=int(np.sum(d >= 0.0)), median_readings=float(np.median(d)) if len(d) else 0.0)


def row(name, method, ev, c):
    s = ev.summary()
    med = [float(np.median(np.abs(ev.per_quantity[q].errors))) for q in "LSC"]
    return (
        f"| {name} | {method} | {c['matched']}/{c['plants']} | {c['spurious']} | "
        f"{s['L']['mae_mm']:.2f} | {s['S']['mae_mm']:.2f} | {s['C']['mae_mm']:.2f} | "
        f"{med[0]:.2f} / {med[1]:.2f} / {med[2]:.2f} | "
        f"{s['L']['mean_abs_relative_pct']:.2f} / {s['S']['mean_abs_relative_pct']:.2f} / "
        f"{s['C']['mean_abs_relative_pct']:.2f} | {s['L']['r2']:.3f} / {s['S']['r2']:.3f} / {s['C']['r2']:.3f} | "
        + " / ".join(f"{s[q]['slope']:.3f}x{s[q]['intercept']:+.1f}" for q in "LSC")
        + f" | {c['seconds'] / max(c['segments'], 1):.2f} |"
    )


def _link(figure: Path, results: Path) -> str:
    """``figure`` as a markdown link from the folder of ``results``."""
    return Path(os.path.relpath(figure.resolve(), results.resolve().parent)).as_posix()


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--plants", type=int, default=200)
    ap.add_argument("--quick", action="store_true", help="main configuration only")
    ap.add_argument("--workers", type=int, default=1, help="processes measuring plants in parallel")
    ap.add_argument("--clutter-sweep", action="store_true", help="the default row at each clutter rate instead")
    ap.add_argument("--results", type=Path, default=RESULTS, help="RESULTS.md to update (default: bench/RESULTS.md)")
    ap.add_argument("--plots", type=Path, default=ROOT / "docs" / "stem",
                    help="folder of the section's two figures (default: docs/stem)")
    args = ap.parse_args(argv)
    command = command_line("stem.py", argv)
    if args.clutter_sweep:
        return clutter_sweep(args.plants, args.workers, command, args.results)
    base = SimSettings(n_plants=args.plants, seed=SEED)
    both = ("direct", "beam")
    configs = [("default (FOV 27°, clutter)", base, both)]
    if not args.quick:
        configs += [
            ("FOV 27°, no clutter", base.with_(p_pole=0.0, p_weeds=0.0, p_leaf=0.0), both),
            ("FOV 15° (4×4 ROI), clutter", base.with_(fov_deg=15.0), both),
            # The goal asks for ≥ 200 stems: enough plants that the confident subset alone has them.
            (f"default, another row: seed {SEED + 1}, {BIG_ROW} plants", base.with_(n_plants=BIG_ROW, seed=SEED + 1),
             ("beam",)),
        ]
    where = machine()
    t_start = time.perf_counter()
    rows, main_run = [], None
    for name, s, methods in configs:
        for method in methods:
            sim, results, secs = run_config(s, method, args.workers)
            ev, c, best = score(sim, results, secs)
            rows.append(row(name, method, ev, c))
            print(rows[-1], flush=True)
            if method == "beam":
                if main_run is None:
                    main_run = (name, ev, sim, best, s)
                    by_clutter = clutter_rows(sim, best)
                    amb = ambiguity(sim, best, s.calibration().half_fov)
                    print(f"ambiguity: {amb}", flush=True)
                ev_ok, c_ok, _ = score(sim, results, secs, statuses=("ok",))
                rows.append(row(name, "beam, confident", ev_ok, c_ok))
                last_confident = (name, ev_ok.summary(), c_ok)
                print(rows[-1], flush=True)
    total = time.perf_counter() - t_start
    docs = args.plots
    docs.mkdir(parents=True, exist_ok=True)
    name, ev, sim, best, s = main_run
    plot_manual_vs_system(ev, docs / "manual_vs_system.png", title=f"simulated benchmark, {name}, beam fit, all fits")
    _plot_median_plant(sim, best, docs / "fitted_stem.png")
    settings = ", ".join(f"{k}={v}" for k, v in asdict(base).items() if k not in ("n_plants", "seed"))
    big = "" if args.quick else f" (the last: seed {SEED + 1}, {BIG_ROW} plants, beam fit only)"
    goal_check = _goal_check(*last_confident)
    figures = [_link(docs / f, args.results) for f in ("manual_vs_system.png", "fitted_stem.png")]
    body = f"""## Pseudo-stem phenotypes (simulated benchmark)

Command: `{command}` · machine: {where} ·
date: {dt.date.today()} · {versions(*LIBRARIES)} · simulator seed {SEED}, {args.plants} plants per
configuration{big}, {total:.0f} s in all.

Each configuration simulates a row of {args.plants} plants (`yolobanana.stem.simulate`), runs trigger
segmentation, K-means clustering and the ellipse fit, and compares with the simulated *manual*
measurements (caliper max/min width and convex-hull tape length of the irregular stem outline).
`direct` = the seed's direct least-squares fit of the raw (x, range) points; `beam` (the default) =
the fit of the ranges under the cone sensor model (`yolobanana.stem.beam`) with the outline-consistency
step of `yolobanana.stem.outline`: a one-sided loss over the whole window (clutter can only shorten a
reading), a free-space term (where the sensor read background, no fitted ellipse may enter its cone),
a refit for a stem behind an occluder, a split into two convex objects at concave creases
of the range profile (a pole or leaf beside the stem), and a size prior (a fit shorter than any pseudo-stem
gives way to a stem-sized one that explains the window within three readings' cost). MAE in mm;
**goal: below the seed's field result {PAPER["L"]} / {PAPER["S"]} / {PAPER["C"]} mm (L / S / C)**. Matched =
plants with a segment whose fitted centre lies within 150 mm of the plant; spurious = other segments
with an accepted fit (clutter that fired the trigger; the seed weeds them out with the synchronous
photos; fits with a long axis under 40 mm are rejected as weeds/poles and not counted). Line =
least-squares `system = slope · manual + intercept`. `beam` rows count every accepted fit, also those
the pipeline marks `uncertain` (`yolobanana.stem.pipeline.doubts`: five readings of another object, or
two in a row, within a cone footprint of the stem, or an axis ratio at the fit's bound); `beam, confident`
counts only the fits with status `ok`, so its matched column is the share of plants measured without a doubt and its
errors are what a user gets from those records.

{HEADER}
{chr(10).join(rows)}

{goal_check}

What limits the all-fits rows: the clutter beside or in front of the stem. The `beam` fits of the
first configuration by the clutter the simulator planted at the plant (`Plant.clutter`; MAE and
median absolute error in mm, L / S / C):

{CLUTTER_HEADER}
{chr(10).join(by_clutter)}

Could the readings alone have told? For the {amb["n"]} `beam` fits of the first configuration whose circumference is
off by more than {LARGE_C_ERROR_MM:.0f} mm, the true stem's ellipse was placed where it explains the window best and
its cost compared with the fit's (`bench/stem.py: ambiguity`, the cost the beam fit minimises, over the same
readings and free space): in **{amb["truth_no_better"]} of {amb["n"]}** the true stem explains the window no better
than the wrong fit (median cost difference {amb["median_readings"]:+.1f} unexplained readings' worth; > 0: the
truth is costlier; the true ellipse leaves out the outline's small irregularity and the cart's heading, so it is
not quite the best the truth could do). There the readings are as well or better explained by the wrong object (a
pole taken for the stem, a leaf sheath merged with it): no search for a lower cost can get these plants right, only
knowledge from outside the readings (a prior on the stem's size, the seed's synchronous photo). The rest are
failures of the search, which a better fit could fix.

Simulator settings (`SimSettings` defaults; sources and reasoning in `docs/stem/README.md`): {settings}.

![manual vs system]({figures[0]}) ![fitted stem]({figures[1]})
"""
    write_section("stem", body, args.results)
    print(f"wrote {args.results} section 'stem', {docs}/*.png ({total:.0f} s)")
    return 0


def sweep_row(rate: float, sim, counts: dict, ev, counts_ok: dict, ev_ok) -> str:
    """One row of the clutter sweep: the share of cluttered plants, all fits and the confident ones."""
    cluttered = sum(p.clutter != "none" for p in sim.plants)
    cells = []
    for c, e in ((counts, ev), (counts_ok, ev_ok)):
        mae = e.summary()
        meets = all(mae[q]["mae_mm"] < PAPER[q] for q in "LSC")
        cells.append(f"{c['matched']}/{c['plants']} | " + " / ".join(f"{mae[q]['mae_mm']:.2f}" for q in "LSC")
                     + f" | {'yes' if meets else 'no'}")
    return f"| {rate:.2f} | {cluttered} | {cells[0]} | {cells[1]} |"


def clutter_sweep(plants: int, workers: int, command: str, results: Path = RESULTS) -> int:
    """The default row (seed :data:`SEED`, beam fit) with pole, weeds and leaf each at every rate of
    :data:`SWEEP_RATES`: how the errors grow with the clutter the simulator plants."""
    where, t_start, rows = machine(), time.perf_counter(), []
    for rate in SWEEP_RATES:
        s = SimSettings(n_plants=plants, seed=SEED).with_(p_pole=rate, p_weeds=rate, p_leaf=rate)
        sim, results, secs = run_config(s, "beam", workers)
        ev, counts, _ = score(sim, results, secs)
        ev_ok, counts_ok, _ = score(sim, results, secs, statuses=("ok",))
        rows.append(sweep_row(rate, sim, counts, ev, counts_ok, ev_ok))
        print(rows[-1], flush=True)
    total = time.perf_counter() - t_start
    body = f"""## Pseudo-stem phenotypes against the clutter rate (simulated)

Command: `{command}` · machine: {where} ·
date: {dt.date.today()} · {versions(*LIBRARIES)} · simulator seed {SEED}, {plants} plants per rate, `beam`
fit, {total:.0f} s in all.

The first configuration of the section above with the probability that a plant has a support pole, weeds,
a fallen leaf (each drawn on its own; default 0.3 each, `SimSettings.p_pole / p_weeds / p_leaf`) set to
the rate of each row; everything else as there. MAE L / S / C in mm; *meets* = all three below the seed's
field result {PAPER["L"]} / {PAPER["S"]} / {PAPER["C"]} mm. The seed's own figures come from plants it checked
against its synchronous photos, so which rate stands for its field is an open question
(`docs/stem/README.md`).

{SWEEP_HEADER}
{chr(10).join(rows)}
"""
    write_section("stem_clutter", body, results)
    print(f"wrote bench/RESULTS.md section 'stem_clutter' ({total:.0f} s)")
    return 0


def _goal_check(name: str, summary: dict, counts: dict) -> str:
    """A sentence on the goal (≥ 200 stems below the seed's MAE) for the confident fits of one configuration."""
    verdict = " / ".join(
        f"{q} {summary[q]['mae_mm']:.2f} {'<' if summary[q]['mae_mm'] < PAPER[q] else '≥'} {PAPER[q]}" for q in "LSC"
    )
    enough = "enough" if counts["matched"] >= 200 else "fewer than the goal's 200"
    return f"Goal check, confident fits of `{name}`: {counts['matched']} stems ({enough}), MAE {verdict} mm."


def _plot_median_plant(sim, best, path) -> None:
    """The plant whose circumference error is the median one: a typical fit, not a chosen one."""
    import math

    from yolobanana.stem.ellipse import Ellipse
    from yolobanana.stem.evaluate import plot_fit

    errs = {j: abs(r.ellipse.perimeter - sim.plants[j].circumference_mm) for j, r in best.items()}
    order = sorted(errs, key=errs.get)
    j = order[len(order) // 2]
    r, p = best[j], sim.plants[j]
    truth = Ellipse(p.x_encoder_mm, p.y_mm, p.a_mm, p.b_mm, math.radians(p.angle_deg))
    plot_fit(
        r.points, r.clustering.labels, r.ellipse, path, truth=truth,
        title=f"plant {j} ({p.clutter}): median |dC| = {errs[j]:.1f} mm (truth: no drift offset)",
    )


if __name__ == "__main__":
    sys.exit(main())

"""``yolobanana stem``: pseudo-stem long axis, short axis and circumference from a cart scan log."""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np

from ..errors import InputError

HELP = "pseudo-stem phenotypes (long/short axis, circumference) from a range-sensor scan log"


def add_arguments(parser) -> None:
    parser.add_argument("scan", nargs="?", help="scan log CSV (t_ms, pulses, range_mm[, trigger])")
    parser.add_argument(
        "--calib",
        help="calibration JSON (wheel diameter, gear ratio, pulses, threshold, FOV; default: SCAN.calib.json "
        "beside the log if there is one, as --simulate writes it, else the built-in defaults)",
    )
    parser.add_argument(
        "--method",
        choices=("beam", "envelope", "direct"),
        default="beam",
        help="ellipse fit: beam-aware range fit (default), direct fit of beam-corrected "
        "points, or the seed's direct fit of the raw points",
    )
    parser.add_argument(
        "--workers", type=int, default=1, help="processes measuring plants in parallel (results do not depend on it)"
    )
    parser.add_argument(
        "--json",
        action="store_true",
        help='one JSON record per plant on stdout (keys: docs/stem/README.md; "rejected" counts the readings '
        'of the plant\'s window classed noise and background, left out of the fit: it is not the "status")',
    )
    parser.add_argument(
        "--plot",
        metavar="DIR",
        help="write one PNG of each plant's raw readings and fit (plant_NNN.png; other files in DIR are kept)",
    )
    parser.add_argument(
        "--manual",
        metavar="MANUAL.csv",
        help="compare with caliper and tape measurements as the seed's Table 1: columns long_axis_mm, "
        "short_axis_mm, circumference_mm and either photo (the photo number of each plant's trigger, from 0, as "
        "the plant table's photo column) or "
        "x_encoder_mm (its position along the travel, as a --simulate OUT.truth.csv has); prints MAE, relative "
        "error, R² and the fitted line for all fits and the confident ones (with --json one last line "
        '{"evaluation": ...}; with --plot also manual_vs_system.png)',
    )
    parser.add_argument(
        "--simulate",
        metavar="OUT.csv",
        help="write a simulated scan log (and OUT.truth.csv/.json beside it) instead",
    )
    parser.add_argument("--plants", type=int, default=20, help="plants to simulate (default 20)")
    parser.add_argument("--seed", type=int, default=0, help="simulation seed (default 0)")
    parser.add_argument(
        "--fov",
        type=float,
        default=None,
        help="simulated sensor field of view in degrees (default: the simulator's)",
    )


def run(args) -> int:
    if args.simulate:
        return _simulate(args)
    if not args.scan:
        raise InputError("give a scan log CSV, or --simulate OUT.csv")
    from ..stem.pipeline import measure_scan
    from ..stem.scanlog import read_scan
    from ..stem.trigger import RUN

    if args.workers < 1:
        raise InputError(f"--workers must be at least 1, got {args.workers}")
    log = read_scan(args.scan)
    manual = _read_manual(args.manual) if args.manual else None
    calib = _calibration(args.scan, args.calib)
    results = measure_scan(log, calib, method=args.method, workers=args.workers, progress=_bar,
                           note=lambda line: print(f"note: {line}", file=sys.stderr))
    if not results:
        valid = log.range_mm[log.range_mm > 0]
        nearest = f"nearest reading {valid.min():g} mm" if valid.size else "no valid reading"
        print(f"yolobanana stem: error: {args.scan}: no plant measured: no run of {RUN} readings below threshold_mm "
              f"{calib.threshold_mm:g} mm in {len(log)} readings ({nearest})", file=sys.stderr)
        return 1
    from collections import Counter

    counts = Counter(r.status for r in results)
    tally = ", ".join(f"{counts[s]} {s}" for s in ("ok", "uncertain", "rejected", "no_fit") if counts[s])
    print(f"{Path(args.scan).name}: {len(log)} readings, {len(results)} trigger segments, one row each "
          f"({tally}; a support pole or weeds can fire the trigger too, so a row need not be a plant)",
          file=sys.stderr)
    if args.json:
        for r in results:
            print(json.dumps(_rounded(r.record())))
    else:
        print(f"{'plant':>5} {'photo':>5} {'long_mm':>8} {'short_mm':>8} {'circ_mm':>8} {'n_pts':>5}  status")
        for r in results:
            e, photo = r.ellipse, "-" if r.photo is None else r.photo
            if e is None:
                print(f"{r.index:>5} {photo:>5} {'-':>8} {'-':>8} {'-':>8} {r.n_points:>5}  {r.message}")
            else:
                print(
                    f"{r.index:>5} {photo:>5} {e.long_axis:8.1f} {e.short_axis:8.1f} "
                    f"{e.perimeter:8.1f} {r.n_points:>5}  {r.status}{': ' + r.message if r.message else ''}"
                )
    if args.plot:
        _plot(results, Path(args.plot), calib.half_fov if args.method != "direct" else None)
    if manual is not None:
        return _against_manual(results, manual, args)
    return 0


def _read_manual(path: str) -> tuple[list[dict], str]:
    """The rows of a ``--manual`` CSV and the column that keys them (``photo`` or ``x_encoder_mm``)."""
    import csv

    from ..stem.evaluate import MANUAL_COLUMNS

    try:
        with open(path, newline="", encoding="utf-8-sig") as f:
            rows = list(csv.DictReader(f))
    except OSError as exc:
        raise InputError(f"cannot read the manual measurements: {exc.strerror or exc}", path) from None
    except UnicodeDecodeError:
        raise InputError("the manual measurements are not UTF-8 text", path) from None
    header = list(rows[0]) if rows else []
    missing = [c for c in MANUAL_COLUMNS.values() if c not in header]
    key = next((k for k in ("photo", "x_encoder_mm") if k in header), None)
    if not rows or missing or key is None:
        need = ", ".join(missing + ([] if key else ["photo or x_encoder_mm"])) or "a row"
        raise InputError(f"manual measurements need {need} (header: {','.join(header) or 'none'})", path)
    for n, row in enumerate(rows, 2):
        for col in (*MANUAL_COLUMNS.values(), key):
            try:
                value = float(row[col])
            except (TypeError, ValueError):
                raise InputError(f"line {n}: {col} is not a number ({row[col]!r})", path) from None
            if not np.isfinite(value) or (col != key and value <= 0):
                raise InputError(f"line {n}: {col} must be a positive number, got {row[col]!r}", path)
    return rows, key


def _against_manual(results, manual, args) -> int:
    """Table 1 of the fits against ``--manual``: all fits (``ok`` and ``uncertain``) and the confident ones."""
    from ..stem.evaluate import NAMES, QUANTITIES, match_plants, plot_manual_vs_system

    rows, key = manual
    values = [float(r[key]) for r in rows]
    by = {"photos": values} if key == "photo" else {"positions_mm": values}
    out, evaluations = {}, {}
    for label, statuses in (("all fits", ("ok", "uncertain")), ("confident fits", ("ok",))):
        m = match_plants(results, statuses=statuses, **by)
        ev = m.evaluation(rows) if len(m.pairs) >= 2 else None
        evaluations[label] = ev
        out[label] = {"matched": len(m.pairs), "of": len(rows), "matching no row": m.unmatched,
                      **({} if ev is None else _rounded(ev.summary()))}
    if args.json:
        print(json.dumps({"evaluation": {"manual": str(args.manual), "by": key, **out}}))
    else:
        print(f"\nagainst {args.manual} (by {key}):")
        for label, ev in evaluations.items():
            c = out[label]
            print(f"{label}: {c['matched']} of {c['of']} plants matched, {c['matching no row']} fit(s) matching no row")
            if ev is None:
                print("  (fewer than 2 matched: no statistics)")
                continue
            for q in QUANTITIES:
                r = ev.per_quantity[q]
                print(f"  {NAMES[q]:<13} MAE {r.mae:6.2f} mm  mean |rel| {r.mean_abs_relative_pct:5.2f} %  "
                      f"R² {r.r2:6.3f} (against y = x); line {r.line}")
    matched = out["all fits"]["matched"]
    first = any(r.photo == 0 for r in results) and min(values) > 0
    if key == "photo" and (first or matched < len(rows) / 2):
        why = "no row has photo 0, which the first trigger took" if first else \
            f"only {matched} of {len(rows)} rows met a fit"
        print(f"note: {args.manual}: {why}: photos are numbered from 0 in the order the trigger fired (the plant "
              "table's photo column); numbered otherwise (from 1, say), rows meet the wrong plants", file=sys.stderr)
    if args.plot and evaluations["all fits"] is None:
        print("no manual_vs_system.png: fewer than 2 plants matched", file=sys.stderr)
    if args.plot and evaluations["all fits"] is not None:
        path = Path(args.plot) / "manual_vs_system.png"
        plot_manual_vs_system(evaluations["all fits"], path, title=f"{Path(args.scan).name} against "
                              f"{Path(args.manual).name}, all fits")
        print(f"wrote {path}", file=sys.stderr)
    return 0


def _plot(results, out: Path, half_fov: float | None) -> None:
    """One ``plant_NNN.png`` per result in ``out``; says how many older plant plots it holds that this run
    did not rewrite (an earlier, longer log's), which it leaves alone: they may be the user's to keep."""
    import re

    from ..stem.evaluate import plot_fit

    out.mkdir(parents=True, exist_ok=True)
    names = {f"plant_{r.index:03d}.png" for r in results}
    older = sorted(f.name for f in out.iterdir() if re.fullmatch(r"plant_\d{3,}\.png", f.name) and f.name not in names)
    for r in results:
        plot_fit(r.points, r.clustering.labels, r.ellipse, out / f"plant_{r.index:03d}.png", half_fov=half_fov,
                 title=f"plant {r.index} (photo {'-' if r.photo is None else r.photo}): {r.status}")
    print(f"plots written to {out}", file=sys.stderr)
    if older:
        print(f"note: {out} also holds {len(older)} older plant plot(s) this run did not write ({older[0]} … "
              f"{older[-1]}); they are left as they were", file=sys.stderr)


def _calibration(scan: str, given: str | None):
    """The calibration ``--calib`` names, else the one beside the log, else the defaults; says which and
    its values."""
    from ..stem.scanlog import Calibration

    beside = Path(scan).with_suffix(".calib.json")
    if not given and not beside.is_file():
        calib = Calibration()
        print(f"calibration: the defaults ({_values(calib)}); --calib CALIB.json gives your cart's", file=sys.stderr)
        return calib
    path, where = (given, "") if given else (beside, " (beside the log; --calib gives another)")
    calib, defaulted = Calibration.read(path)
    left = f"; defaults for the keys it leaves out: {', '.join(defaulted)}" if defaulted else ""
    print(f"calibration: {path}{where}: {_values(calib)}{left}", file=sys.stderr)
    return calib


def _values(calib) -> str:
    """The calibration's fields as ``name value, ...`` (the line every calibration path prints)."""
    from dataclasses import asdict

    return ", ".join(f"{k} {v:g}" for k, v in asdict(calib).items())


def _bar(plants, total: int):
    """A progress bar over the plants being measured, on stderr and only on a terminal."""
    from tqdm import tqdm

    return tqdm(plants, total=total, unit="plant", desc="stem", file=sys.stderr, disable=None, leave=False)


def _simulate(args) -> int:
    from ..stem.simulate import SimSettings, simulate

    if args.plants < 1:
        raise InputError(f"--plants must be at least 1, got {args.plants}")
    settings = SimSettings(n_plants=args.plants, seed=args.seed)
    if args.fov is not None:
        if not 0 <= args.fov < 90:
            raise InputError(f"--fov must be in [0, 90) degrees, got {args.fov}")
        settings = settings.with_(fov_deg=args.fov)
    sim = simulate(settings)
    truth_csv, truth_json = sim.save(args.simulate)
    calib_path = Path(args.simulate).with_suffix(".calib.json")
    settings.calibration().save(calib_path)
    print(
        f"wrote {args.simulate} ({len(sim.log)} readings, {len(sim.plants)} plants), "
        f"{truth_csv.name}, {truth_json.name}, {calib_path.name}",
        file=sys.stderr,
    )
    return 0


def _rounded(obj):
    if isinstance(obj, float):
        return round(obj, 3)
    if isinstance(obj, dict):
        return {k: _rounded(v) for k, v in obj.items()}
    return obj

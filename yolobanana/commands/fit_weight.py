"""``yolobanana fit-weight``: fit a bunch-weight regression to your own weighed bunches."""

from __future__ import annotations

import argparse

HELP = "fit a weight model (e.g. h+Vp) to a CSV of measurements and weights; report R²/RMSE, save JSON"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("csv", metavar="CSV",
                        help="columns named as the record keys (h_mm, w_mm, P, S_mm2, V_mm3, Sp_mm2, Vp_mm3) "
                        "plus the weighed kilograms (weight_kg, or --target); S/V/Sp/Vp are derived from h_mm, "
                        "w_mm and P when absent; 'yolobanana run --out FILE.csv' with a column of your scale's "
                        "kilograms added works as it is")
    parser.add_argument("--target", default="weight_kg", metavar="COLUMN",
                        help="the column of weighed kilograms (default weight_kg; in a 'run' CSV, whose weight_kg "
                             "is the estimate, the column you added); rows where it is empty are left out")
    parser.add_argument("--model", default="h+Vp", metavar="NAME",
                        help="variables joined by '+': any of w, h, P, S, V, Sc, Vc, Sp, Vp "
                        "(the paper's ten: w, h, S, Sp, V, Vp, h+S, h+V, h+Sp, h+Vp; default h+Vp)")
    parser.add_argument("--out", required=True, metavar="MODEL.json", help="where to write the fitted model")
    plot = parser.add_mutually_exclusive_group()
    plot.add_argument("--plot", metavar="PNG",
                      help="where to draw measured-vs-estimated weight (default: beside --out, MODEL.png)")
    plot.add_argument("--no-plot", action="store_true", help="draw no plot")
    parser.add_argument("--test-size", type=float, default=0.2, metavar="F",
                        help="held-out fraction in [0, 1) (default 0.2; 0 = fit on all rows)")
    parser.add_argument("--seed", type=int, default=0, help="seed of the train/held-out split (default 0)")


def run(args: argparse.Namespace) -> int:
    import sys
    from pathlib import Path

    from ..errors import InputError
    from ..weight import fit_csv, parse_model_name

    try:
        parse_model_name(args.model)
    except ValueError as exc:
        raise InputError(f"--model: {exc}") from None
    if not 0.0 <= args.test_size < 1.0:
        raise InputError(f"--test-size must be in [0, 1), got {args.test_size}")
    plot = None if args.no_plot else args.plot or str(Path(args.out).with_suffix(".png"))
    if plot is not None and Path(plot).resolve() == Path(args.out).resolve():
        raise InputError("--out and the plot would be the same file; give --plot another name", args.out)
    for opt, value in (("--out", args.out), ("--plot", plot)):
        if value and not Path(value).resolve().parent.is_dir():
            raise InputError(f"{opt}: folder does not exist", Path(value).parent)
    result = fit_csv(args.csv, model=args.model, test_size=args.test_size, seed=args.seed, target=args.target)
    model = result.model
    model.save(args.out)
    print(f"model {model.name}: {model}")
    print(f"{'part':<9} {'n':>4} {'R²':>8} {'RMSE (kg)':>10}")
    for part, label in (("train", "train"), ("test", "held-out")):
        m = model.metrics.get(part)
        if m:
            print(f"{label:<9} {m['n']:>4} {m['r2']:>8.4f} {m['rmse_kg']:>10.4f}")
    if model.metrics.get("dropped_rows"):
        print(f"dropped {model.metrics['dropped_rows']} row(s) with missing values", file=sys.stderr)
    if plot is not None:
        result.plot(plot)
        print(f"wrote {plot}", file=sys.stderr)
    print(f"wrote {args.out}", file=sys.stderr)
    return 0

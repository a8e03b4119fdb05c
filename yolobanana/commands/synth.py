"""``yolobanana synth``: write a synthetic RGB-D orchard dataset (SPEC §4.5, layout in docs/DEVELOPING.md).

Documented commands (2 workers on the 2-core machine):

    # the 2,000-frame training set (splits train / val)
    yolobanana synth --out data/synth/train --n 2000 --seed 0 --preset train --workers 2
    # the 300-frame benchmark set (split test; its seed is fixed in yolobanana.data_synth.presets)
    yolobanana synth --out data/synth/benchmark --n 300 --preset benchmark --workers 2
    # a look: 16 frames, contact sheet + truth distributions in /tmp/prev
    yolobanana synth --preview 16 --out /tmp/prev

Rerunning a command resumes it (complete frames are skipped).
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

HELP = "render synthetic RGB-D banana-orchard frames (D435i model) with physical truth and labels"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--out", required=True, type=Path, help="dataset folder (created; resumed if it exists)")
    parser.add_argument(
        "--n",
        type=int,
        default=None,
        help="number of frames (default: 300 for --preset benchmark, else --preview's count)",
    )
    parser.add_argument(
        "--seed",
        type=int,
        default=None,
        help="dataset seed (default 0; the benchmark preset's seed is fixed)",
    )
    parser.add_argument("--preset", choices=("train", "benchmark"), default="train",
                        help="train (default): random conditions, splits train and val; benchmark: the fixed "
                             "difficulty mixture and seed every accuracy figure uses, split test")
    parser.add_argument("--workers", type=int, default=1, help="processes (default 1; output does not depend on it)")
    parser.add_argument("--imgsz", type=int, default=640, help="long side of the training image copies (default 640)")
    parser.add_argument(
        "--sensor-scale",
        type=float,
        default=1.0,
        help="shrink both cameras (tests: 0.25); frames then are not D435i-sized",
    )
    parser.add_argument("--no-noise", action="store_true", help="clean depth and colour (checks)")
    parser.add_argument("--depth-rms", type=float, default=None, metavar="K",
                        help="axial depth noise as a multiple of SPEC §4.5's RMS z²·subpixel/(f·baseline) "
                        "(default 0.8, what the shipped sets were made with; 1 follows the SPEC; only the "
                        "noise's scale changes, not the scene)")
    parser.add_argument(
        "--preview",
        type=int,
        default=0,
        metavar="K",
        help="also write preview.png (first K frames) and truth_summary.json/.png",
    )
    parser.add_argument("--quiet", action="store_true", help="no progress bar")


def run(args) -> int:
    from ..errors import InputError, require

    require("open3d", "synth", "synthetic scenes")
    from ..data_synth.presets import PRESETS
    from ..data_synth.sensor import DEFAULT_DEPTH_RMS
    from ..data_synth.writer import write_dataset

    preset = PRESETS[args.preset]
    seed = args.seed
    if args.preset == "benchmark":
        if seed is not None and seed != preset.default_seed:
            raise InputError(f"the benchmark preset's seed is fixed ({preset.default_seed}); drop --seed")
        seed = preset.default_seed
    elif seed is None:
        seed = 0
    n = args.n
    if n is None:
        n = args.preview if args.preview > 0 else (300 if args.preset == "benchmark" else None)
    if n is None:
        raise InputError("give --n (number of frames) or --preview K")
    if args.preview < 0:
        raise InputError(f"--preview must be positive, got {args.preview}")
    meta = write_dataset(
        args.out,
        n,
        seed,
        args.preset,
        workers=args.workers,
        imgsz=args.imgsz,
        sensor_scale=args.sensor_scale,
        noise=not args.no_noise,
        progress=not args.quiet,
        depth_rms=DEFAULT_DEPTH_RMS if args.depth_rms is None else args.depth_rms,
    )
    report = {
        "out": str(args.out),
        "frames": meta["n"],
        "splits": {k: len(v) for k, v in meta["splits"].items()},
    }
    if args.preview:
        from ..data_synth.preview import contact_sheet, distributions

        k = min(args.preview, n)
        sheet = contact_sheet(args.out, range(k), args.out / "preview.png")
        summary = distributions(args.out, range(n), args.out / "truth_summary.json", args.out / "truth_summary.png")
        report.update({"preview": str(sheet), "summary": summary})
    json.dump(report, sys.stdout, indent=1)
    sys.stdout.write("\n")
    return 0

"""``yolobanana merge-refiners``: one stalk refiner from the edge moves of one and the predicted IoU of another."""

from __future__ import annotations

import argparse

HELP = "merge two stalk refiners into one: the edge moves of --moves, the predicted IoU of --quality"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--moves", required=True, metavar="REFINER.onnx",
                        help="refiner ('yolobanana train-refiner') whose edge moves the merged one makes")
    parser.add_argument("--quality", required=True, metavar="REFINER.onnx",
                        help="refiner whose predicted IoU (the pipeline's rescoring) the merged one gives, "
                             "e.g. one trained with --negatives")
    parser.add_argument("--out", required=True, metavar="OUT.onnx", help="merged refiner to write")


def run(args: argparse.Namespace) -> int:
    from ..refiner_merge import merge_refiners

    report = merge_refiners(args.moves, args.quality, args.out)
    print(f"wrote {report.path}: edge moves of {args.moves}, predicted IoU of {args.quality} (largest "
          f"difference from the parts on a check batch {report.max_abs_diff:.1g}); run it with "
          f"'yolobanana run --refiner {report.path}' or 'eval --refiner {report.path}'")
    return 0

"""``yolobanana quantize``: an INT8 copy of an exported detector, calibrated on synthetic frames."""

from __future__ import annotations

import argparse

HELP = "quantise an exported ONNX detector to INT8 (calibrated on a 'yolobanana synth' folder)"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("model", metavar="MODEL.onnx", help="detector written by 'yolobanana export'")
    parser.add_argument("--calib", required=True, metavar="DIR",
                        help="'yolobanana synth' folder: its images/train calibrate, its images/val check the drift")
    parser.add_argument("--out", required=True, metavar="OUT.onnx", help="INT8 model to write")
    parser.add_argument("--frames", type=int, default=32, help="calibration images (default 32)")
    parser.add_argument("--held-out", type=int, default=16,
                        help="validation images on which the drift from the float model is reported (default 16)")
    parser.add_argument("--layout", default=None,
                        help="what is quantised, a key of yolobanana.int8.LAYOUTS "
                             "(default: 'QOperator, convolutions and LeakyReLU, heads in float')")


def run(args: argparse.Namespace) -> int:
    import math

    from ..int8 import DEFAULT_LAYOUT, DRIFT_CONF, quantize_detector

    report = quantize_detector(args.model, args.out, args.calib, frames=args.frames, held_out=args.held_out,
                               layout=args.layout or DEFAULT_LAYOUT)
    print(f"wrote {report.path} ({report.layout}; calibrated on {report.calib_images} images of {args.calib})")
    if report.held_out_images:
        kept = (f"{100 * report.kept:.1f} % of the float model's detections (score >= {DRIFT_CONF}) kept"
                if not math.isnan(report.kept) else f"the float model detects nothing (score >= {DRIFT_CONF}) "
                "there, so none to keep")
        print(f"drift on {report.held_out_images} validation images: {kept}, max |score change| "
              f"{report.max_drift:.3f}; check its AP with 'yolobanana eval --weights {report.path}'")
    return 0

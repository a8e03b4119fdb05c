"""``yolobanana export``: a training checkpoint to an ONNX detector the torch-free runtime can load."""

from __future__ import annotations

import argparse
import sys

HELP = "export a YOLO-Banana checkpoint to ONNX (with metadata, optional NMS, parity check)"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--weights", required=True, metavar="CKPT", help="checkpoint written by 'yolobanana train'")
    parser.add_argument("--out", required=True, metavar="MODEL.onnx", help="ONNX file to write")
    parser.add_argument("--imgsz", type=int, default=None, help="input size (default: the training size)")
    parser.add_argument("--dynamic", action="store_true",
                        help="dynamic height and width (batch is always dynamic; a fixed-size export's parity "
                             "check runs on another batch size only)")
    parser.add_argument("--nms", action="store_true", help="end the graph in score filtering and class-wise NMS")
    parser.add_argument("--conf", type=float, default=0.25, help="score threshold baked in with --nms (default 0.25)")
    parser.add_argument("--iou", type=float, default=0.45, help="NMS IoU threshold baked in with --nms (default 0.45)")
    parser.add_argument("--native-mish", action="store_true",
                        help="keep torch's Mish (Softplus, Tanh, Mul) for runtimes that fuse it into the convolution "
                             "(OpenCV DNN >= 5, OpenVINO); ONNX Runtime's CPU provider runs it about 2.7x slower")
    parser.add_argument("--no-check", action="store_true", help="skip the ONNX Runtime vs torch parity check")


def run(args: argparse.Namespace) -> int:
    from ..errors import InputError, require

    require("torch", "train", "export")
    require("onnx", "train", "export")
    from ..export import export_checkpoint

    if args.imgsz is not None and (args.imgsz <= 0 or args.imgsz % 32):
        raise InputError(f"--imgsz must be a positive multiple of 32, got {args.imgsz}")
    kwargs = {"dynamic": args.dynamic, "nms": args.nms, "conf": args.conf, "iou": args.iou,
              "check": not args.no_check, "native_mish": args.native_mish}
    if args.imgsz:
        kwargs["imgsz"] = args.imgsz
    report = export_checkpoint(args.weights, args.out, **kwargs)
    shape = "(batch, 3, height, width)" if args.dynamic else str(report.input_shape)
    traced = "" if not args.dynamic else f", traced at {report.input_shape}"
    print(f"wrote {report.path} (input {shape}{traced}, {'NMS in graph' if args.nms else 'raw output0'})")
    if kwargs["check"]:
        verdict = "ok" if report.parity_ok else "FAILED"
        compared = "" if report.nms_rows is None else (
            f", raw predictions before NMS and {report.nms_rows} detection row"
            f"{'s' if report.nms_rows != 1 else ''} after it")
        print(f"parity ONNX Runtime vs torch on {report.check_shape}{compared}: max |diff| "
              f"{report.max_abs_diff:.2e} (rtol 1e-3, atol 1e-4): {verdict}")
        if not report.parity_ok:
            print("yolobanana export: error: parity check failed", file=sys.stderr)
            return 1
    return 0

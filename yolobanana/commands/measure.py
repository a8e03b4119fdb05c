"""``yolobanana measure``: stalk XYZ, bunch size, P and weight for given boxes on one RGB-D input."""

from __future__ import annotations

import argparse
import sys
from importlib import resources
from pathlib import Path

HELP = "measure stalk XYZ, bunch h/w, effective pixel ratio and weight for boxes you give (BOXES.json)"

SAMPLE = "sample"


def sample_dir() -> Path:
    """The packaged sample frame folder (``yolobanana/assets/samples/frame_000``)."""
    return Path(str(resources.files("yolobanana") / "assets" / "samples" / "frame_000"))


def add_arguments(parser: argparse.ArgumentParser) -> None:
    from .run import add_plane_argument

    parser.add_argument(
        "frame", nargs="?", metavar="FRAME",
        help="frame folder, Open3D RGB-D folder, folder of frame folders or .bag; "
        f"'{SAMPLE}' for the packaged sample frame",
    )
    parser.add_argument(
        "--boxes", metavar="BOXES.json",
        help='list of {"cls": "bunch"|"stalk", "xyxy": [x1, y1, x2, y2], "score": s} in colour pixels '
        "(default with the sample: its boxes.json)",
    )
    parser.add_argument("--sample", action="store_true",
                        help="measure the packaged sample frame and its boxes")
    parser.add_argument("--json", action="store_true",
                        help="print one JSON record per frame instead of a table")
    parser.add_argument("--weight-model", metavar="MODEL.json",
                        help="weight model saved by 'yolobanana fit-weight' (default: the paper's h+Vp)")
    parser.add_argument("--index", type=int, metavar="I",
                        help="measure only the I-th frame (0-based) of a sequence or recording")
    parser.add_argument("--tighten-stalks", action="store_true",
                        help="first fit each stalk box's left and right edges to the stalk's depth, as "
                             "'yolobanana run' does with its detector's boxes (default: your boxes as given)")
    add_plane_argument(parser)


def run(args: argparse.Namespace) -> int:
    from ..boxes import load_boxes
    from ..bunch import check_plane_offset
    from ..errors import InputError
    from ..frames import load_frames
    from ..record import format_table, measure_frame, to_json_line
    from ..weight import WeightModel
    from .run import plane_note

    frame_arg = args.frame
    if args.sample or frame_arg == SAMPLE:
        if args.sample and frame_arg not in (None, SAMPLE):
            raise InputError("give either FRAME or --sample, not both", frame_arg)
        frame_arg = str(sample_dir())
        boxes_arg = args.boxes or str(sample_dir() / "boxes.json")
    else:
        if frame_arg is None:
            raise InputError(f"FRAME is required (or --sample / '{SAMPLE}' for the packaged sample)")
        if not args.boxes:
            raise InputError("--boxes BOXES.json is required", frame_arg)
        boxes_arg = args.boxes
    if args.index is not None and args.index < 0:
        raise InputError(f"--index must be >= 0, got {args.index}")
    model = WeightModel.load(args.weight_model) if args.weight_model else WeightModel.paper()
    plane_offset = check_plane_offset(args.plane_offset)
    note = plane_note(plane_offset, model)
    if note:
        print(note, file=sys.stderr)

    frames = load_frames(frame_arg)
    count = 0
    for i, frame in enumerate(frames):
        if args.index is not None and i != args.index:
            continue
        detections = load_boxes(boxes_arg, image_size=(frame.intrinsics.width, frame.intrinsics.height))
        record = measure_frame(frame, detections, model, tighten_stalks=args.tighten_stalks,
                               plane_offset=plane_offset)
        print(to_json_line(record) if args.json else format_table(record), flush=True)
        count += 1
        if args.index is not None:
            break
    if count == 0:
        problem = "no frame to measure" if args.index is None else f"has no frame {args.index}"
        raise InputError(problem, frame_arg)
    if not args.json:
        print(f"weight model: {model.name} ({model.source}): {model}", file=sys.stderr)
    return 0

"""``yolobanana run``: detect, measure and weigh bunches on RGB-D frames, folders and .bag recordings."""

from __future__ import annotations

import argparse
import statistics
import sys
from pathlib import Path

HELP = "detect bunches and stalks and print stalk XYZ (mm) and bunch weight (kg) per frame"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("paths", nargs="+", metavar="PATH",
                        help="frame folder, folder of frame folders, Open3D RGB-D folder or RealSense .bag")
    add_pipeline_arguments(parser)


def add_pipeline_arguments(parser: argparse.ArgumentParser) -> None:
    """The flags ``run`` and ``demo`` share."""
    parser.add_argument("--json", action="store_true", help="print one JSON record per frame")
    parser.add_argument("--out", metavar="FILE", help="write records to FILE.jsonl or FILE.csv, each as soon as "
                        "its frame is done (a file that already holds records needs --resume)")
    parser.add_argument("--resume", action="store_true",
                        help="skip the frames --out already holds, try again those that failed, and append the "
                             "rest")
    parser.add_argument("--vis", metavar="DIR", help="write annotated colour images into DIR")
    parser.add_argument("--model", metavar="MODEL.onnx", help="detector exported by 'yolobanana export' "
                        "(default: the shipped YOLO-Banana-n)")
    parser.add_argument("--weight-model", metavar="MODEL.json",
                        help="weight model from 'yolobanana fit-weight' (default: the paper's h+Vp)")
    parser.add_argument("--conf", type=float, default=0.25, help="score threshold (default 0.25)")
    parser.add_argument("--bunch-conf", type=float, default=None,
                        help="score a bunch detection needs to be measured (default: pipeline.BUNCH_CONF = 0.5)")
    parser.add_argument("--min-bunch-mm", type=float, default=None,
                        help="a bunch whose larger side measures less is listed as rejected "
                             "(default: pipeline.MIN_BUNCH_MM = 120; 0 keeps every one)")
    parser.add_argument("--iou", type=float, default=0.45, help="NMS IoU threshold (default 0.45)")
    parser.add_argument("--imgsz", type=int, default=None,
                        help="detector input side, a multiple of 32 (default: the model's own); larger finds "
                             "thin stalks better and takes longer")
    parser.add_argument("--tta", action="store_true",
                        help="mirror test-time augmentation: detect on the frame and its mirror and fuse the two "
                             "(finds more stalks; about 1.7x the detector's time)")
    parser.add_argument("--detector-stalk-boxes", action="store_true",
                        help="measure the stalk boxes as the detector drew them (default: their left and right "
                             "edges are first fitted to the stalk's depth, which makes them tighter)")
    add_refiner_arguments(parser)
    add_engine_argument(parser)
    add_plane_argument(parser)
    parser.add_argument("--threads", type=int, default=None,
                        help="ONNX Runtime intra-op threads (with --engine opencv, OpenCV's threads too)")
    parser.add_argument("--no-progress", action="store_true", help="no progress bar on stderr")


def add_plane_argument(parser: argparse.ArgumentParser) -> None:
    """``--plane-offset`` (``run``, ``demo``, ``measure`` and ``eval``)."""
    from ..bunch import SUGGESTED_PLANE_OFFSET

    parser.add_argument("--plane-offset", type=float, default=0.0, metavar="K",
                        help="measure each bunch's height and width on a plane K times its width behind the "
                             "paper's (default 0, the paper's plane, which its weight coefficients assume; "
                             f"{SUGGESTED_PLANE_OFFSET} comes nearer the true sizes: fit your own weight model "
                             "on sizes measured with it)")


def plane_note(plane_offset: float, weight_model) -> str | None:
    """A note for sizes measured off the paper's plane and weighed with the paper's coefficients."""
    from ..weight import PAPER_SOURCE

    if plane_offset and weight_model.source == PAPER_SOURCE:
        return (f"note: sizes are measured on a plane {plane_offset:g} x the width behind the paper's, but the "
                "weights come from the paper's coefficients, which were fitted on its own plane; fit a weight "
                "model ('yolobanana fit-weight') on sizes measured with the same --plane-offset")
    return None


def add_engine_argument(parser: argparse.ArgumentParser) -> None:
    """``--engine`` (``run``, ``demo`` and ``eval``)."""
    from ..detector import ENGINES

    parser.add_argument("--engine", choices=ENGINES, default="onnxruntime",
                        help="the detector's runtime (default onnxruntime); opencv (OpenCV >= 5) fuses Mish into "
                             "the convolutions and runs the shipped network in about 0.6-0.7x the time, on its "
                             "copy with torch's Mish (export your own with --native-mish)")


def mish_note(detector) -> str | None:
    """A note for a detector on OpenCV whose model writes Mish in ONNX Runtime's form (none otherwise)."""
    if detector.engine == "opencv" and detector.mish != "native" and detector.config.get("activation") == "mish":
        return ("note: this model writes Mish in ONNX Runtime's form, which OpenCV runs no faster; for --engine "
                "opencv export it with 'yolobanana export --native-mish'")
    return None


def add_refiner_arguments(parser: argparse.ArgumentParser) -> None:
    """``--refiner``, ``--no-refiner``, ``--stalk-conf`` and ``--refiner-passes`` (``run``, ``demo`` and
    ``eval``)."""
    from ..stalk_refine import PASSES

    parser.add_argument("--refiner", type=Path, default=None, metavar="REFINER.onnx",
                        help="stalk refiner that redraws the fitted stalk boxes from a crop of colour and depth "
                             "('yolobanana train-refiner'; default: the shipped one)")
    parser.add_argument("--no-refiner", action="store_true",
                        help="keep the stalk boxes as fitted to depth, without the refiner's second look")
    parser.add_argument("--stalk-conf", type=float, default=None,
                        help="a paired stalk the refiner scores below this keeps its box but gets no stalk point "
                             "(status stalk_low_score; default: pipeline.STALK_CONF = 0.4; 0 measures every one)")
    parser.add_argument("--refiner-passes", type=int, default=None, metavar="N",
                        help=f"how often the refiner redraws each stalk box, each time from its last box "
                             f"(default {PASSES})")


def process(paths, args: argparse.Namespace, notes=None) -> int:
    """Run the pipeline over ``paths`` as the flags in ``args`` say; returns the exit code.

    ``notes(record)``: lines printed under each frame's table (not with ``--json``)."""
    from tqdm import tqdm

    from ..draw import write_vis
    from ..errors import InputError, MissingExtraError
    from ..frames import FrameError, load_frames
    from ..pipeline import Pipeline
    from ..prefetch import prefetch
    from ..record import error_record, format_table, to_json_line
    from ..results_io import ResultWriter, check_output, check_settings, resume_frames, write_settings

    if args.resume and not args.out:
        raise InputError("--resume needs --out FILE (the results file to continue)")
    if args.out:
        check_output(args.out, args.resume)
    rules = {k: v for k, v in (("bunch_conf", args.bunch_conf), ("min_bunch_mm", args.min_bunch_mm),
                               ("stalk_conf", args.stalk_conf)) if v is not None}
    # unset rule flags keep the pipeline's defaults
    pipeline = Pipeline.default(args.model, args.weight_model, conf=args.conf, iou=args.iou,
                                threads=args.threads, imgsz=args.imgsz, tta=args.tta,
                                tighten_stalks=not args.detector_stalk_boxes, refiner=args.refiner,
                                refine_stalks=not args.no_refiner, refiner_passes=args.refiner_passes,
                                engine=args.engine, plane_offset=args.plane_offset, **rules)
    for note in (mish_note(pipeline.detector), plane_note(pipeline.plane_offset, pipeline.weight_model)):
        if note:
            print(note, file=sys.stderr)
    writer = None
    done = set()
    retried = 0
    if args.out:
        settings = pipeline.settings()
        if args.resume and Path(args.out).exists():
            if not check_settings(args.out, settings):
                print(f"note: {args.out} has no settings file beside it (written before they were kept): "
                      "cannot check that these flags made its records", file=sys.stderr)
            done, retried = resume_frames(args.out)
        writer = ResultWriter(args.out, append=args.resume)
        write_settings(args.out, settings)
    counts = {"ok": 0, "error": 0}
    timings = []
    bar = tqdm(desc="frames", unit="frame", file=sys.stderr, disable=args.no_progress or None,
               dynamic_ncols=True)
    try:
        for path in paths:
            try:
                items = load_frames(path, errors="yield", skip=done)
            except (InputError, MissingExtraError) as exc:  # a .bag without open3d, too: the batch goes on
                items = [FrameError(str(path), 0, exc)]
            for item in prefetch(items):  # the next frame is read while this one is detected
                source = item.source
                if isinstance(item, FrameError):
                    record = error_record(source, item.error, item.index)
                else:
                    try:
                        record = pipeline.run(item)
                        timings.append(pipeline.last_timing)
                    except InputError as exc:
                        record = error_record(source, exc, item.index)
                counts["error" if record["status"] == "error" else "ok"] += 1
                print(to_json_line(record) if args.json else format_table(record), flush=True)
                if record["status"] == "error" and not sys.stdout.isatty():  # results go elsewhere: say why
                    bar.write(f"yolobanana {args.command}: error: {record['error']}", file=sys.stderr)
                lines = notes(record) if notes is not None and not args.json else []
                if lines:
                    print("\n".join(lines), flush=True)
                if writer is not None:
                    writer.write(record)
                if args.vis and not isinstance(item, FrameError) and record["status"] != "error":
                    write_vis(args.vis, record, item)
                bar.update()
    finally:
        bar.close()
        if writer is not None:
            writer.close()
    summary = f"{counts['ok']} frame{'s' if counts['ok'] != 1 else ''} done, {counts['error']} failed"
    if done:
        summary += f", {len(done)} already in {args.out}"
    if retried:
        summary += f" ({retried} that had failed tried again)"
    if timings:
        detect = statistics.median(t.detect for t in timings)
        measure = statistics.median(t.measure for t in timings)
        summary += f"; median per frame: detect {1000 * detect:.1f} ms, measure {1000 * measure:.1f} ms"
    print(summary, file=sys.stderr)
    return 1 if counts["error"] else 0


def run(args: argparse.Namespace) -> int:
    return process(args.paths, args)

"""``yolobanana eval``: accuracy of a trained detector on a synthetic dataset split.

Built from sections, each ``(name, function(context) -> dict | None)`` that prints its table and
returns its numbers (all collected in ``OUT/eval.json``). Present: ``detection`` (AP50 and AP50:95
per class, COCOeval; PR curves PNG), ``detection_pipeline`` (the same for the boxes the pipeline
measures: stalk sides fitted to the stalk's depth, on the RGB-D frames), ``measurement (truth
boxes)`` (stalk localisation, bunch h/w and weight against the physical truth with the true boxes:
the measurement alone) and ``measurement (detector)`` (the same with the checkpoint exported to ONNX
and run through the torch-free pipeline, as a user runs it). Tables and plots from :mod:`yolobanana.accuracy`.
"""

from __future__ import annotations

import json
import shlex
from dataclasses import dataclass, field
from pathlib import Path

from ..atomic import write_text
from ..errors import InputError, require

HELP = ("evaluate a detector (training checkpoint, or an exported ONNX model without PyTorch) on a synthetic "
        "dataset (AP50, AP50:95 per class, PR curves, measurement accuracy)")


@dataclass
class EvalContext:
    """What every section may use: the arguments, the output folder and values shared between sections."""

    data: Path
    weights: Path
    split: str
    out: Path
    imgsz: int | None
    batch: int
    device: str
    measure: bool = True
    bunches: str = "target"
    conf: float = 0.25
    tta: bool = False
    detector_stalk_boxes: bool = False
    refiner: Path | None = None
    refine: bool = True
    refiner_passes: int | None = None
    stalk_conf: float | None = None  # None: the pipeline's STALK_CONF
    engine: str = "onnxruntime"  # the torch-free sections' detector runtime (detector.ENGINES)
    plane_offset: float = 0.0  # the object plane behind the paper's (bunch.bunch_size)
    weight_fit_data: Path | None = None
    weight_fit_split: str | None = "train"
    weight_fit_limit: int | None = None
    shared: dict = field(default_factory=dict)


def add_arguments(parser) -> None:
    from .run import add_engine_argument, add_plane_argument, add_refiner_arguments

    parser.add_argument("--data", type=Path, required=True, help="dataset folder written by 'yolobanana synth'")
    parser.add_argument("--weights", type=Path, required=True,
                        help="checkpoint (.pt) from 'yolobanana train', or an ONNX model from 'yolobanana export' "
                             "(no PyTorch needed; run as the runtime detector runs it)")
    parser.add_argument("--split", default=None, help="split to evaluate (default: test if present, else val)")
    parser.add_argument("--out", type=Path, default=Path("runs/eval"),
                        help="folder for eval.json and plots (default runs/eval); a checkpoint's ONNX export, "
                             "which the measurement runs, is written there too as model.onnx")
    parser.add_argument("--imgsz", type=int, default=None,
                        help="inference side (default: the training size, or an ONNX model's own)")
    parser.add_argument("--batch", type=int, default=8, help="images per forward pass of a checkpoint (default 8)")
    parser.add_argument("--device", default="cpu", help="torch device for a checkpoint: cpu (default), cuda, ...")
    parser.add_argument("--no-measure", action="store_true", help="AP only: skip the measurement sections")
    parser.add_argument("--all-bunches", action="store_true",
                        help="score every visible bunch, not only each frame's target bunch")
    parser.add_argument("--conf", type=float, default=0.25, help="detector score threshold for the measurement")
    parser.add_argument("--tta", action="store_true",
                        help="mirror test-time augmentation, for AP and for the detector's measurement")
    parser.add_argument("--detector-stalk-boxes", action="store_true",
                        help="measure the stalk boxes as the detector drew them, as 'run --detector-stalk-boxes' "
                             "does (default: as 'run' does, their sides fitted to the stalk's depth)")
    add_refiner_arguments(parser)
    add_engine_argument(parser)
    add_plane_argument(parser)
    parser.add_argument("--weight-fit-data", type=Path, default=None, metavar="DIR",
                        help="another synthetic folder (e.g. the training set): its bunches, measured the same "
                             "way, fit the weight models that are then scored on every bunch of --data")
    parser.add_argument("--weight-fit-split", default="train",
                        help="split of --weight-fit-data to fit on (default: train; 'all' for every frame)")
    parser.add_argument("--weight-fit-limit", type=int, default=None, metavar="N",
                        help="fit on at most the first N frames of that split")


def _is_onnx(path: Path) -> bool:
    return path.suffix.lower() == ".onnx"


def detection_section(ctx: EvalContext) -> dict:
    """AP50 / AP50:95 per class (COCOeval) and PR curves (``OUT/pr_curves.png``)."""
    if _is_onnx(ctx.weights):
        return _onnx_detection(ctx)
    import torch

    from ..coco_eval import load_coco_gt
    from ..train.checkpoint import load_checkpoint, model_from_checkpoint
    from ..train.dataset import DetectionDataset
    from ..train.evaluate import evaluate_dataset

    ckpt = load_checkpoint(ctx.weights)
    model = model_from_checkpoint(ckpt, path=ctx.weights).to(torch.device(ctx.device))
    imgsz = ctx.imgsz or int(ckpt.get("train_options", {}).get("imgsz", 416))
    if imgsz < 32 or imgsz % 32:
        raise InputError(f"--imgsz must be a positive multiple of 32, got {imgsz}")
    ds = DetectionDataset(ctx.data, ctx.split, imgsz, model.config.num_classes, None, stride=model.stride)
    gt = load_coco_gt(ctx.data, ctx.split, ds)
    ap = evaluate_dataset(model, ds, gt, model.config.names, batch=ctx.batch, device=ctx.device, progress=True,
                          tta=ctx.tta)
    ctx.shared["model"] = model
    return _ap_report(ctx, ap, len(ds), imgsz, model.config.name)


RUNTIME_NAMES = {"onnxruntime": "ONNX Runtime", "opencv": "OpenCV DNN"}


def _ap_report(ctx: EvalContext, ap, images: int, imgsz: int, model: str, onnx: bool = False) -> dict:
    """Print the AP table, write the PR curves, and return the section's numbers (``onnx``: scored
    through the torch-free detector, on ``ctx.engine``)."""
    from ..coco_eval import plot_pr_curves

    how = (", mirror TTA" if ctx.tta else "") + f", {model}" + (f", {RUNTIME_NAMES[ctx.engine]}" if onnx else "")
    print(f"Detection ({ctx.split}, {images} images, {imgsz} px{how}):")
    print(ap.table())
    png = plot_pr_curves(ap, ctx.out / "pr_curves.png")
    return {**ap.as_dict(), "images": images, "imgsz": imgsz, "tta": ctx.tta, "model": model,
            **({"runtime": ctx.engine} if onnx else {}), "pr_curves": str(png) if png else None}


def _onnx_detection(ctx: EvalContext) -> dict:
    """:func:`detection_section` for an ONNX model: the runtime :class:`~yolobanana.detector.Detector` on
    the split's ``images/<split>`` files (the COCO ground truth's pixels), no torch."""
    import cv2
    import numpy as np
    from tqdm import tqdm

    from ..coco_eval import AP_CONF, AP_IOU, coco_ap, load_coco_gt, to_coco_detections

    require("pycocotools", "eval", "AP evaluation")
    det = _detector(ctx, ctx.weights, conf=AP_CONF, iou=AP_IOU, imgsz=ctx.imgsz)
    folder = ctx.data / "images" / ctx.split
    files = sorted(p for p in folder.glob("*") if p.suffix.lower() in (".jpg", ".jpeg", ".png"))
    if not files:
        raise InputError(f"no images in images/{ctx.split}", ctx.data)
    gt = load_coco_gt(ctx.data, ctx.split)
    dets = []
    for f in tqdm(files, desc="eval", unit="image", disable=None):
        image = cv2.imread(str(f), cv2.IMREAD_COLOR)
        if image is None:
            raise InputError("unreadable image", f)
        d = det(cv2.cvtColor(image, cv2.COLOR_BGR2RGB))
        dets.append(np.column_stack([d.boxes, d.scores, d.classes]).astype(np.float64))
    ap = coco_ap(gt, to_coco_detections(dets, files, gt), det.names)
    return _ap_report(ctx, ap, len(files), det.imgsz[0], det.config.get("name", ctx.weights.stem), onnx=True)


def _detector(ctx: EvalContext, model: Path, **kwargs):
    """The torch-free :class:`~yolobanana.detector.Detector` on ``ctx.engine``; the first one prints the
    note ``run`` prints for an OpenCV engine given a model in ONNX Runtime's form of Mish."""
    from ..detector import NMS_IOU, BakedNmsError, Detector
    from .run import mish_note

    try:
        det = Detector(model, tta=ctx.tta, engine=ctx.engine, **kwargs)
    except BakedNmsError:
        raise InputError(f"eval needs the detections down to a score of {kwargs.get('conf', 0.25):g} through NMS at "
                         f"IoU {kwargs.get('iou', NMS_IOU):g}, which this model, NMS in its graph, cannot give: "
                         "evaluate the model exported without --nms", model) from None
    note = mish_note(det)
    if note and "mish_note" not in ctx.shared:
        ctx.shared["mish_note"] = True
        print(note)
    return det


def _onnx_model(ctx: EvalContext) -> tuple[Path, int | None]:
    """The ONNX model the torch-free sections run and the input side to run it at: the model given, or
    the checkpoint exported once into ``OUT/model.onnx`` (at ``--imgsz``, so run at its own side; for the
    OpenCV engine with torch's form of Mish, which OpenCV fuses)."""
    if _is_onnx(ctx.weights):
        return ctx.weights, ctx.imgsz
    if "onnx" not in ctx.shared:
        from ..export.onnx import export_checkpoint

        path = ctx.out / "model.onnx"
        export_checkpoint(ctx.weights, path, check=False, native_mish=ctx.engine == "opencv",
                          **({"imgsz": ctx.imgsz} if ctx.imgsz else {}))
        ctx.shared["onnx"] = path
    return ctx.shared["onnx"], None


def pipeline_detection_section(ctx: EvalContext) -> dict | None:
    """AP50 / AP50:95 per class of the boxes the pipeline measures: the ONNX detector on each frame of the
    split (``frames/<id>``, full-resolution colour), each stalk box's sides fitted to the stalk's depth and
    NMS run again (:func:`~yolobanana.accuracy.pipeline_coco_detections`), scored in the ``images/<split>``
    pixels against the same COCO truth. Skipped without frames and with ``--detector-stalk-boxes``."""
    if ctx.detector_stalk_boxes or not (ctx.data / "frames").is_dir():
        return None
    from tqdm import tqdm

    from ..accuracy import frame_coco_detections
    from ..coco_eval import AP_CONF, AP_IOU, coco_ap, load_coco_gt

    require("pycocotools", "eval", "AP evaluation")
    model, imgsz = _onnx_model(ctx)
    det = _detector(ctx, model, conf=AP_CONF, iou=AP_IOU, imgsz=imgsz)
    gt = load_coco_gt(ctx.data, ctx.split)
    refiner = _refiner(ctx)
    own, tightened, refined = frame_coco_detections(
        ctx.data, gt, det, progress=lambda xs: tqdm(xs, desc="eval (pipeline boxes)", unit="frame", disable=None),
        refiners=[] if refiner is None else [refiner])
    raw, tight = coco_ap(gt, own, det.names), coco_ap(gt, tightened, det.names)
    how = ", mirror TTA" if ctx.tta else ""
    where = f"{ctx.split}, {len(gt['images'])} frames at full resolution, {det.imgsz[0]} px{how}"
    print(f"\nDetection on the frames at full resolution, the detector's own boxes ({where}):")
    print(raw.table())
    print(f"\nDetection with the stalk sides fitted to the stalk's depth ({where}):")
    print(tight.table())
    extra = {"detector_boxes": raw.as_dict()}
    boxes = "stalk sides fitted to the stalk's depth, then NMS (stalk_box.tighten_stalk_boxes)"
    ap = tight
    if refiner is not None:
        ap = coco_ap(gt, refined[0], det.names)
        print(f"\nDetection with the pipeline's boxes ({where}; stalk boxes fitted to depth, then redrawn by "
              f"the stalk refiner {refiner.path.name}, {refiner.passes} pass{'es' if refiner.passes > 1 else ''}):")
        print(ap.table())
        extra["tightened_boxes"] = tight.as_dict()
        boxes += (f", then redrawn and rescored by the stalk refiner {refiner.path.name} and NMS, "
                  f"{refiner.passes} pass{'es' if refiner.passes > 1 else ''} (stalk_refine)")
        extra["refiner_passes"] = refiner.passes
    return {**ap.as_dict(), "images": len(gt["images"]), "imgsz": det.imgsz[0], "tta": ctx.tta,
            "boxes": boxes, **extra}


def _refiner(ctx: EvalContext):
    """The stalk refiner the pipeline would use, or ``None`` with ``--no-refiner``."""
    if not ctx.refine:
        return None
    from ..stalk_refine import load_stalk_refiner

    if "refiner" not in ctx.shared:
        ctx.shared["refiner"] = load_stalk_refiner(ctx.refiner, passes=ctx.refiner_passes)
    return ctx.shared["refiner"]


def _measurement(ctx: EvalContext, boxes: str, pipeline=None) -> dict:
    from tqdm import tqdm

    from ..accuracy import evaluate, format_report, plot_report

    report = evaluate(ctx.data, pipeline, boxes=boxes, bunches=ctx.bunches, split=ctx.split,
                      progress=lambda xs: tqdm(xs, desc=f"measure ({boxes} boxes)", unit="frame", disable=None),
                      fit_data=ctx.weight_fit_data, fit_split=ctx.weight_fit_split, fit_limit=ctx.weight_fit_limit,
                      plane_offset=ctx.plane_offset)
    plane = f", the object plane {ctx.plane_offset:g} × the width behind the paper's" if ctx.plane_offset else ""
    print(f"\nMeasurement with {boxes} boxes ({ctx.split}{plane}):")
    print(format_report(report))
    plots = plot_report(report, ctx.out / f"measurement_{boxes}")
    return {**report.as_dict(), "plots": [str(p) for p in plots]}


def _can_measure(ctx: EvalContext) -> bool:
    if not ctx.measure:
        return False
    if not (ctx.data / "frames").is_dir():
        if "measure_note" not in ctx.shared:
            ctx.shared["measure_note"] = True
            print("\nNo RGB-D frames with truth (DATA/frames/): measurement sections skipped.")
        return False
    return True


def truth_boxes_section(ctx: EvalContext) -> dict | None:
    """Stalk, size and weight accuracy with the true boxes (isolates the measurement)."""
    return _measurement(ctx, "truth") if _can_measure(ctx) else None


def detector_section(ctx: EvalContext) -> dict | None:
    """The same with the checkpoint exported to ONNX (or the ONNX model given) and run by the torch-free
    pipeline."""
    if not _can_measure(ctx):
        return None
    from ..pipeline import STALK_CONF, Pipeline

    model, imgsz = _onnx_model(ctx)
    return _measurement(ctx, "detector", Pipeline.default(model, conf=ctx.conf, tta=ctx.tta, imgsz=imgsz,
                                                          tighten_stalks=not ctx.detector_stalk_boxes,
                                                          refiner=ctx.refiner, refine_stalks=ctx.refine,
                                                          refiner_passes=ctx.refiner_passes,
                                                          stalk_conf=STALK_CONF if ctx.stalk_conf is None
                                                          else ctx.stalk_conf, engine=ctx.engine,
                                                          plane_offset=ctx.plane_offset))


SECTIONS = [("detection", detection_section), ("detection_pipeline", pipeline_detection_section),
            ("measurement_truth_boxes", truth_boxes_section), ("measurement_detector", detector_section)]


def run(args) -> int:
    from ..bunch import check_plane_offset

    if not _is_onnx(Path(args.weights)):
        require("torch", "train", "evaluation of a checkpoint (an exported .onnx model needs no torch)")
    if not Path(args.data).is_dir():
        raise InputError("dataset folder not found", args.data)
    split = args.split
    if split is None:
        split = "test" if (Path(args.data) / "images" / "test").is_dir() else "val"
    fit_data = args.weight_fit_data  # a Path (argparse) or None
    if fit_data is not None and not (fit_data / "frames").is_dir():
        raise InputError("--weight-fit-data: no RGB-D frames with truth (expected DIR/frames/<id>/truth.json)",
                         fit_data)
    fit_split = None if args.weight_fit_split == "all" else args.weight_fit_split
    if fit_data is not None and fit_split is not None and not (fit_data / "images" / fit_split).is_dir():
        have = sorted(p.name for p in (fit_data / "images").glob("*") if p.is_dir())
        raise InputError(f"--weight-fit-split: no split '{fit_split}' (images/{fit_split}); it has: "
                         f"{', '.join(have) or 'none'}, or use 'all'", fit_data)
    if args.weight_fit_limit is not None and args.weight_fit_limit < 1:
        raise InputError(f"--weight-fit-limit must be at least 1, got {args.weight_fit_limit}")
    ctx = EvalContext(Path(args.data), Path(args.weights), split, Path(args.out), args.imgsz, args.batch, args.device,
                      measure=not args.no_measure, bunches="all" if args.all_bunches else "target", conf=args.conf,
                      tta=args.tta, detector_stalk_boxes=args.detector_stalk_boxes, refiner=args.refiner,
                      refine=not args.no_refiner, refiner_passes=args.refiner_passes, stalk_conf=args.stalk_conf,
                      engine=args.engine, plane_offset=check_plane_offset(args.plane_offset),
                      weight_fit_data=fit_data, weight_fit_split=fit_split, weight_fit_limit=args.weight_fit_limit)
    ctx.out.mkdir(parents=True, exist_ok=True)
    report = {"command": "yolobanana " + shlex.join(getattr(args, "_argv", ["eval"])), "data": str(args.data),
              "split": split, "weights": str(args.weights), "engine": args.engine, "plane_offset": ctx.plane_offset}
    for name, section in SECTIONS:
        result = section(ctx)
        if result is not None:
            report[name] = result
    path = ctx.out / "eval.json"
    write_text(path, json.dumps(report, indent=2))
    print(f"wrote {path}")
    return 0

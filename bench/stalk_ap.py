"""Where stalk AP50 is lost: ``python bench/stalk_ap.py CKPT --data BENCH [--imgsz 416 ...] [--results FILE]``.

Scores a checkpoint on the benchmark set's test split (COCOeval, as ``yolobanana eval``) and breaks the
stalk class down:

- **AP by subset**: by the stalk's visible fraction and by its box width at the network's input
  (terciles). A subset's AP counts only its own truth boxes; the others become COCO "crowd" regions, so a
  detection on them is neither a hit nor a false positive.
- **Width bias**: for each truth stalk, the stalk detection (score ≥ 0.1) of highest IoU; over the pairs
  with IoU ≥ 0.3, the median relative error of the predicted width and height, by width tercile. A
  regressor that cannot resolve a thin box pulls every width towards the mean: narrow stalks come out
  too wide and wide ones too narrow.

``--pipeline`` also scores the boxes the pipeline measures: the checkpoint exported to ONNX, run by the
runtime detector on the full-resolution frames, each stalk box's sides fitted to the stalk's depth
(``yolobanana.stalk_box``) and redrawn by the shipped stalk refiner (``yolobanana.stalk_refine``;
``--no-refiner`` leaves it out), as ``yolobanana eval``'s ``detection_pipeline`` section.

Writes the ``stalk_ap`` section of ``bench/RESULTS.md``.
"""

from __future__ import annotations

import argparse
import datetime as dt
import math
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from bench.results_md import RESULTS, write_section  # noqa: E402
from yolobanana.benchmarks.common import machine  # noqa: E402
from yolobanana.boxes import box_iou  # noqa: E402

VISIBLE_BANDS = ((0.2, 0.5), (0.5, 0.8), (0.8, 1.01))


def subset_ap(gt: dict, detections: list[dict], names, category_id: int, keep) -> dict:
    """``{AP50, AP50_95, AP30}`` of class ``category_id`` counting only the truth boxes where ``keep(ann)``."""
    from yolobanana.coco_eval import coco_ap

    anns = [dict(a, iscrowd=1) if a["category_id"] == category_id and not keep(a) else a for a in gt["annotations"]]
    result = coco_ap({**gt, "annotations": anns}, detections, names)
    return result.per_class[names[sorted(c["id"] for c in gt["categories"]).index(category_id)]]


def size_errors(gt: dict, detections: list[dict], category_id: int, min_score: float = 0.1) -> np.ndarray:
    """Per truth box of ``category_id`` (not crowd): ``(best IoU, gt w, gt h, pred w, pred h)``, zeros when no
    detection of that class (score ≥ ``min_score``) is in its image."""
    by_image: dict[int, list] = {}
    for d in detections:
        if d["category_id"] == category_id and d["score"] >= min_score:
            by_image.setdefault(d["image_id"], []).append(d["bbox"])
    rows = []
    for a in gt["annotations"]:
        if a["category_id"] != category_id or a.get("iscrowd"):
            continue
        x, y, w, h = a["bbox"]
        cand = np.array(by_image.get(a["image_id"], []), float).reshape(-1, 4)
        if not len(cand):
            rows.append((0.0, w, h, 0.0, 0.0))
            continue
        xyxy = np.c_[cand[:, :2], cand[:, :2] + cand[:, 2:]]
        iou = box_iou([x, y, x + w, y + h], xyxy)[0]
        j = int(iou.argmax())
        rows.append((float(iou[j]), w, h, cand[j, 2], cand[j, 3]))
    return np.array(rows, float).reshape(-1, 5)


def analyse(gt: dict, detections: list[dict], names, imgsz: int, category_id: int = 2) -> dict:
    """The breakdown of the module docstring; widths in input pixels at ``imgsz``."""
    scale = {im["id"]: imgsz / max(im["width"], im["height"]) for im in gt["images"]}
    stalks = [a for a in gt["annotations"] if a["category_id"] == category_id and not a.get("iscrowd")]
    width = {a["id"]: a["bbox"][2] * scale[a["image_id"]] for a in stalks}
    cuts = np.percentile(list(width.values()), [100 / 3, 200 / 3])
    width_bands = ((0.0, cuts[0]), (cuts[0], cuts[1]), (cuts[1], np.inf))
    out = {"all": subset_ap(gt, detections, names, category_id, lambda a: True), "n": len(stalks),
           "visible": [], "width": [], "bias": []}
    for lo, hi in VISIBLE_BANDS:
        def keep(a, lo=lo, hi=hi):
            return lo <= a.get("visible_fraction", 1.0) < hi
        out["visible"].append({"band": (lo, min(hi, 1.0)), "n": sum(map(keep, stalks)),
                               **subset_ap(gt, detections, names, category_id, keep)})
    for lo, hi in width_bands:
        def keep(a, lo=lo, hi=hi):
            return a["id"] in width and lo <= width[a["id"]] < hi
        out["width"].append({"band": (lo, hi), "n": sum(map(keep, stalks)),
                             **subset_ap(gt, detections, names, category_id, keep)})
    err = size_errors(gt, detections, category_id)
    w_in = np.array([width[a["id"]] for a in stalks])
    def median(values):
        return float(np.median(values)) if len(values) else float("nan")

    for lo, hi in width_bands:
        band = (w_in >= lo) & (w_in < hi)
        m = band & (err[:, 0] >= 0.3)
        out["bias"].append({"band": (lo, hi), "pairs": int(m.sum()), "iou": median(err[band, 0]),
                            "dw": median(err[m, 3] / err[m, 1] - 1), "dh": median(err[m, 4] / err[m, 2] - 1)})
    return out


def _band(lo, hi, unit=""):
    return f"≥ {lo:.1f}{unit}" if not np.isfinite(hi) else f"{lo:.1f}–{hi:.1f}{unit}"


def markdown(results: dict, cmd: str, where: str, piped: dict | None = None) -> str:
    """The section: one block per input side of ``results`` (``{side: analyse(...)}``), each followed by
    the pipeline's boxes at that side when ``piped`` has them."""
    lines = [
        "## Stalk AP by visibility and size",
        "",
        f"Command: `{cmd}`. Machine: {where}. Date: {dt.date.today().isoformat()}. A subset's AP counts only its "
        "own truth stalks (the others become COCO crowd regions). Width terciles are of the box width at the "
        "network's input, so at every side they hold the same stalks.",
    ]
    for imgsz, res in results.items():
        lines += ["", *side_block(res, imgsz)]
        if piped and imgsz in piped:
            how = piped.get("how", "stalk sides fitted to depth")
            lines += ["", *side_block(piped[imgsz], imgsz, f", the pipeline's boxes ({how})")]
    return "\n".join(lines)


def _signed_pct(v: float) -> str:
    """``v`` as a whole signed percentage; a value that rounds to zero reads "+0 %", never "-0 %", and
    NaN (a band without pairs) "–"."""
    return "–" if math.isnan(v) else f"{round(100 * v) + 0:+d} %"


def side_block(res: dict, imgsz: int, boxes: str = "") -> list[str]:
    pct = lambda v: f"{100 * v:.1f} %"  # noqa: E731
    lines = [
        f"### Input side {imgsz} px{boxes}",
        "",
        f"{res['n']} truth stalks; all: AP50 {pct(res['all']['AP50'])}, AP30 {pct(res['all']['AP30'])}.",
        "",
        "| subset | truth stalks | AP50 | AP30 |",
        "| --- | ---: | ---: | ---: |",
    ]
    for r in res["visible"]:
        lines.append(f"| visible fraction {r['band'][0]:.1f}–{r['band'][1]:.1f} | {r['n']} | {pct(r['AP50'])} | "
                     f"{pct(r['AP30'])} |")
    for r in res["width"]:
        lines.append(f"| box width {_band(*r['band'], ' px')} | {r['n']} | {pct(r['AP50'])} | {pct(r['AP30'])} |")
    lines += [
        "",
        "Size of the best-overlapping stalk detection against the truth (pairs with IoU ≥ 0.3), by truth width:",
        "",
        "| truth width | pairs | median best IoU | median width error | median height error |",
        "| --- | ---: | ---: | ---: | ---: |",
    ]
    for r in res["bias"]:
        lines.append(f"| {_band(*r['band'], ' px')} | {r['pairs']} | {r['iou']:.2f} | {_signed_pct(r['dw'])} | "
                     f"{_signed_pct(r['dh'])} |")
    return lines


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("ckpt", type=Path)
    p.add_argument("--data", type=Path, required=True, help="benchmark set folder (its test split is scored)")
    p.add_argument("--imgsz", type=int, nargs="+", default=[416], help="network input side(s), px")
    p.add_argument("--results", type=Path, default=RESULTS, help="the Markdown file to write the section into")
    p.add_argument("--pipeline", action="store_true",
                   help="also score the pipeline's boxes (stalk sides fitted to depth, then the stalk refiner) "
                        "on the frames")
    p.add_argument("--no-refiner", action="store_true",
                   help="with --pipeline: the stalk boxes fitted to depth only, without the shipped stalk refiner")
    args = p.parse_args(argv)

    from yolobanana.coco_eval import load_coco_gt, to_coco_detections
    from yolobanana.train.checkpoint import model_from_checkpoint
    from yolobanana.train.dataset import DetectionDataset
    from yolobanana.train.evaluate import predict

    where = machine()
    model = model_from_checkpoint(args.ckpt)
    results = {}
    for imgsz in args.imgsz:
        ds = DetectionDataset(args.data, "test", imgsz, model.config.num_classes, None, stride=model.stride)
        gt = load_coco_gt(args.data, "test", ds)
        detections = to_coco_detections(predict(model, ds, progress=True), ds.files, gt)
        results[imgsz] = analyse(gt, detections, model.config.names, imgsz)
    piped = _pipeline_results(args, results) if args.pipeline else None
    cmd = (f"python bench/stalk_ap.py {args.ckpt} --data {args.data} --imgsz {' '.join(map(str, args.imgsz))}"
           + (" --pipeline" if args.pipeline else "") + (" --no-refiner" if args.pipeline and args.no_refiner else ""))
    text = markdown(results, cmd, where, piped)
    print(text)
    write_section("stalk_ap", text, args.results)
    print(f"wrote the stalk_ap section of {args.results}")
    return 0


def _pipeline_results(args, results: dict) -> dict:
    """``{side: analyse(...)}`` of the pipeline's boxes: the checkpoint exported (dynamic input) into a
    temporary folder, the runtime detector at each side, stalk boxes tightened on the frames' depth."""
    from tqdm import tqdm

    from yolobanana.accuracy import pipeline_coco_detections
    from yolobanana.benchmarks.common import exported_ap_detectors
    from yolobanana.coco_eval import load_coco_gt
    from yolobanana.stalk_refine import load_stalk_refiner

    gt = load_coco_gt(args.data, "test")
    refiner = None if args.no_refiner else load_stalk_refiner()
    out = {"how": "stalk sides fitted to depth" + ("" if refiner is None else ", then the stalk refiner")}
    with exported_ap_detectors(args.ckpt, results) as detectors:
        for imgsz, det in detectors.items():
            detections = pipeline_coco_detections(args.data, gt, det, progress=lambda xs: tqdm(xs, unit="frame"),
                                                  refiner=refiner)
            out[imgsz] = analyse(gt, detections, det.names, imgsz)
    return out


if __name__ == "__main__":
    sys.exit(main())

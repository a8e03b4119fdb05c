"""Is one stalk refiner, or one detector before it, better than another?

    python bench/refiner_bootstrap.py --set NAME=DATA:SPLIT ... --refiners A.onnx B.onnx ...
    python bench/refiner_bootstrap.py --set NAME=DATA:SPLIT ... --detectors D.onnx E.onnx ... --refiners A.onnx

For each set, each detector (the shipped one unless ``--detectors``; ONNX Runtime, AP thresholds) runs
once on the full-resolution frames and its stalk boxes are fitted to depth, as ``yolobanana eval`` does
for the pipeline's boxes. Each refiner then redraws them (its default passes), and stalk AP50 is scored
with COCOeval for every detector and refiner pair. A paired bootstrap over the frames follows: each draw
resamples the frames with replacement and scores every pair on the same draw. It gives a 95 % interval
for each pair's difference from the first one. The
frames of a set are not independent of each other's stalks, so read the interval as the spread over
*frames like these*, not over other generators.

Writes the ``refiner_bootstrap`` section of ``bench/RESULTS.md``.
"""

from __future__ import annotations

import argparse
import datetime as dt
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from bench.results_md import RESULTS, write_section  # noqa: E402
from yolobanana.benchmarks.common import machine  # noqa: E402


def resampled_ap50(gt: dict, detections: list[dict], draw, category_id: int) -> float:
    """AP50 of class ``category_id`` over the frames ``draw`` (image ids, repeats allowed): each drawn frame
    becomes an image of its own, with its truth and its detections."""
    from yolobanana.coco_eval import coco_ap

    images = {im["id"]: im for im in gt["images"]}
    truth, found = {}, {}
    for a in gt["annotations"]:
        truth.setdefault(a["image_id"], []).append(a)
    for d in detections:
        found.setdefault(d["image_id"], []).append(d)
    new_images, anns, dets = [], [], []
    for new_id, old in enumerate(draw):
        new_images.append(dict(images[old], id=new_id))
        anns += [dict(a, image_id=new_id, id=len(anns) + k + 1) for k, a in enumerate(truth.get(old, []))]
        dets += [dict(d, image_id=new_id) for d in found.get(old, [])]
    names = [c["name"] for c in sorted(gt["categories"], key=lambda c: c["id"])]
    result = coco_ap({**gt, "images": new_images, "annotations": anns}, dets, names)
    return result.per_class[names[sorted(c["id"] for c in gt["categories"]).index(category_id)]]["AP50"]


def bootstrap(gt: dict, per_refiner: list[list[dict]], draws: int, seed: int, category_id: int) -> dict:
    """``{"ap50": [...], "diff": [(difference, low, high) per refiner after the first]}`` (fractions)."""
    ids = [im["id"] for im in gt["images"]]
    full = [resampled_ap50(gt, d, ids, category_id) for d in per_refiner]
    rng = np.random.default_rng(seed)
    scores = np.array([[resampled_ap50(gt, d, draw, category_id) for d in per_refiner]
                       for draw in (list(rng.choice(ids, len(ids), replace=True)) for _ in range(draws))])
    diff = [(full[k] - full[0], *np.percentile(scores[:, k] - scores[:, 0], [2.5, 97.5]))
            for k in range(1, len(per_refiner))]
    return {"ap50": full, "diff": [tuple(float(v) for v in d) for d in diff]}


def markdown(rows: dict, pipelines: list[str], cmd: str, where: str, draws: int, detectors: str = "the shipped detector"
             ) -> str:
    """The section: one column per compared pipeline (``pipelines``: their labels, the reference first)."""
    title = "Stalk refiners" if detectors == "the shipped detector" else "Detectors and stalk refiners"
    title += " compared"
    head = [f"## {title}: paired bootstrap over frames", "",
            f"Command: `{cmd}`. Machine: {where}. Date: {dt.date.today().isoformat()}. {detectors[0].upper()}"
            f"{detectors[1:]} at its own input side, stalk boxes fitted to depth, then each refiner (its passes); "
            f"stalk AP50 of those boxes, COCOeval. Intervals: 2.5th–97.5th percentile of the paired difference "
            f"from `{pipelines[0]}` over {draws} draws of the frames with replacement.", "",
            "| set | frames | " + " | ".join(f"`{r}`" for r in pipelines) + " |",
            "| --- | ---: | " + " | ".join("---:" for _ in pipelines) + " |"]
    for name, row in rows.items():
        cells = [f"{100 * row['ap50'][0]:.1f} %"]
        cells += [f"{100 * a:.1f} % ({100 * d:+.1f} [{100 * lo:+.1f}, {100 * hi:+.1f}])"
                  for a, (d, lo, hi) in zip(row["ap50"][1:], row["diff"], strict=True)]
        head.append(f"| {name} | {row['frames']} | " + " | ".join(cells) + " |")
    return "\n".join(head) + "\n"


def _set(text: str) -> tuple[str, Path, str]:
    name, _, rest = text.partition("=")
    data, _, split = rest.rpartition(":")
    if not (name and data and split):
        raise argparse.ArgumentTypeError(f"a set is NAME=DATA:SPLIT, got {text!r}")
    return name, Path(data), split


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--set", type=_set, action="append", required=True, metavar="NAME=DATA:SPLIT",
                   help="a 'yolobanana synth' folder and split to score on (repeat for several)")
    p.add_argument("--refiners", nargs="+", required=True, metavar="REFINER.onnx",
                   help="stalk refiners; the first is the one the others are compared with")
    p.add_argument("--detectors", nargs="+", default=None, metavar="MODEL.onnx",
                   help="exported detectors, each run with every refiner (default: the shipped one); the "
                        "first detector with the first refiner is the reference")
    p.add_argument("--draws", type=int, default=100, help="bootstrap draws (default 100)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--results", type=Path, default=RESULTS, help="the Markdown file to write the section into")
    p.add_argument("--section", default="refiner_bootstrap", help="the section to write (default refiner_bootstrap)")
    args = p.parse_args(argv)
    detectors = args.detectors or []
    if len(args.refiners) * max(1, len(detectors)) < 2 or args.draws < 1:
        p.error("give two refiners or detectors or more, and one draw or more")

    from yolobanana.accuracy import frame_coco_detections
    from yolobanana.coco_eval import AP_CONF, AP_IOU, load_coco_gt
    from yolobanana.detector import Detector
    from yolobanana.errors import InputError
    from yolobanana.pipeline import shipped_model_path
    from yolobanana.stalk_refine import StalkRefiner

    where = machine()
    models = detectors or [str(shipped_model_path())]
    try:  # every file is opened before the long work starts, and a bad one is one line
        runners = [Detector(m, conf=AP_CONF, iou=AP_IOU) for m in models]
        refiners = [StalkRefiner(r) for r in args.refiners]
    except InputError as exc:
        p.error(str(exc))
    labels = ([f"{Path(d).name} + {Path(r).name}" for d in models for r in args.refiners] if detectors
              else args.refiners)
    rows = {}
    for name, data, split in args.set:
        gt = load_coco_gt(data, split)
        stalk_id = next(c["id"] for c in gt["categories"] if c["name"] == "stalk")
        per_pipeline = []
        for detector in runners:  # each detector runs once a frame, for all the refiners
            per_pipeline += frame_coco_detections(data, gt, detector, refiners=refiners)[2]
        rows[name] = {"frames": len(gt["images"]), **bootstrap(gt, per_pipeline, args.draws, args.seed, stalk_id)}
        print(f"{name}: stalk AP50 " + ", ".join(f"{100 * a:.1f} %" for a in rows[name]["ap50"]), flush=True)
    cmd = ("python bench/refiner_bootstrap.py " + " ".join(f"--set {n}={d}:{s}" for n, d, s in args.set)
           + (" --detectors " + " ".join(detectors) if detectors else "")
           + " --refiners " + " ".join(args.refiners) + (f" --draws {args.draws}" if args.draws != 100 else "")
           + (f" --section {args.section}" if args.section != "refiner_bootstrap" else ""))
    text = markdown(rows, labels, cmd, where, args.draws,
                    "each detector" if detectors else "the shipped detector")
    print(text)
    write_section(args.section, text, args.results)
    print(f"wrote the {args.section} section of {args.results}")
    return 0


if __name__ == "__main__":
    sys.exit(main())

"""Accuracy against latency over the detector's input side: ``python bench/inference_size.py CKPT --val DATA ...``.

    python bench/inference_size.py RUN/best.pt --val /work/data/train_v2 --bench /work/data/benchmark2 \
        [--sizes 416 480 512 576 640] [--plot docs/inference_size.png]

A network is fully convolutional, so one checkpoint runs at any multiple of 32. For each side this
scores AP per class (COCOeval, as ``yolobanana eval``) on the **val** split of the training set (where
a size is chosen) and on the benchmark set (what is reported), and times the exported ONNX network on
a 1280×720 frame's letterbox at that side (ONNX Runtime, default threads, spinning off, medians of
interleaved runs). ``--pipeline`` adds the stalk AP of the boxes the pipeline measures at each side
(the exported model on the sets' RGB-D frames, as ``yolobanana eval``'s ``detection_pipeline``): with
the stalk sides fitted to depth, and then redrawn by the shipped stalk refiner (``--no-refiner``: the
first only). Writes the ``inference_size`` section of ``bench/RESULTS.md`` and the plot.
"""

from __future__ import annotations

import argparse
import datetime as dt
import os
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from bench.results_md import RESULTS, write_section  # noqa: E402
from yolobanana.benchmarks.common import interleaved, machine, median_ms  # noqa: E402

SIZES = (416, 480, 512, 576, 640)


def ap_at(model, data: Path, split: str, side: int) -> dict:
    """``{class: {AP50, AP50_95, AP30}}`` of ``model`` on ``data``/``split`` at input side ``side``."""
    from yolobanana.coco_eval import load_coco_gt
    from yolobanana.train.dataset import DetectionDataset
    from yolobanana.train.evaluate import evaluate_dataset

    ds = DetectionDataset(data, split, side, model.config.num_classes, None, stride=model.stride)
    gt = load_coco_gt(data, split, ds)
    return evaluate_dataset(model, ds, gt, model.config.names, progress=True).as_dict()["per_class"]


def pipeline_stalk_ap(ckpt: Path, sets: dict, sizes, refiner=None) -> dict[int, dict]:
    """``{side: {"fitted": {key: AP}, "refined": {key: AP}}}``, AP = ``{AP50, AP50_95, AP30}``: stalk AP
    of the pipeline's boxes on each ``sets[key] = (folder, split)`` at each side (the checkpoint exported
    once, dynamic input), with the sides fitted to depth and then redrawn by ``refiner`` (no
    ``"refined"`` without one)."""
    from yolobanana.accuracy import frame_coco_detections
    from yolobanana.benchmarks.common import exported_ap_detectors
    from yolobanana.coco_eval import coco_ap, load_coco_gt

    out: dict[int, dict] = {}
    with exported_ap_detectors(ckpt, sizes) as detectors:
        for side, det in detectors.items():
            out[side] = {"fitted": {}, **({"refined": {}} if refiner is not None else {})}
            for key, (folder, split) in sets.items():
                print(f"side {side}: {key}, the pipeline's boxes", flush=True)
                gt = load_coco_gt(folder, split)
                refiners = [] if refiner is None else [refiner]
                _, fitted, refined = frame_coco_detections(folder, gt, det, refiners=refiners)
                out[side]["fitted"][key] = coco_ap(gt, fitted, det.names).per_class["stalk"]
                if refined:
                    out[side]["refined"][key] = coco_ap(gt, refined[0], det.names).per_class["stalk"]
    return out


#: The pipeline's two readings: table heading and plot label of each.
PIPELINE_READINGS = {"fitted": "stalk sides fitted to depth", "refined": "then the stalk refiner"}


def latencies(ckpt: Path, sizes, repeats: int) -> dict[int, dict]:
    """Network-only ONNX Runtime latency (ms) on a 1280×720 frame's letterbox at each side, interleaved
    (the network alone: the detectors' score and NMS thresholds play no part)."""
    from yolobanana.benchmarks.common import exported_ap_detectors

    with exported_ap_detectors(ckpt, sizes) as dets:
        frame = np.random.default_rng(0).integers(0, 256, (720, 1280, 3), dtype=np.uint8)
        blobs = {s: d.preprocess(frame)[0] for s, d in dets.items()}
        times = interleaved({s: (lambda s=s: dets[s].raw(blobs[s])) for s in sizes}, repeats)
        return {s: {"ms": median_ms(times[s]), "input": f"{blobs[s].shape[3]}x{blobs[s].shape[2]}"} for s in sizes}


def plot(rows: list[dict], path: Path, train_side: int) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6.4, 5.4))
    ms = [r["ms"] for r in rows]
    for key, style in (("val", "o-"), ("bench", "s--")):
        for cls, colour in (("bunch", "tab:orange"), ("stalk", "tab:green")):
            ax.plot(ms, [100 * r[key][cls]["AP50"] for r in rows], style, color=colour,
                    label=f"{cls} AP50, {'val split' if key == 'val' else 'benchmark'}")
        for reading, colour in (("fitted", "tab:cyan"), ("refined", "tab:blue")):
            if all(reading in r for r in rows):
                ax.plot(ms, [100 * r[reading][key]["AP50"] for r in rows], style, color=colour,
                        label=f"stalk AP50, {PIPELINE_READINGS[reading]}, "
                              f"{'val split' if key == 'val' else 'benchmark'}")
    for r in rows:
        ax.annotate(str(r["side"]), (r["ms"], 100 * r["bench"]["stalk"]["AP50"]), textcoords="offset points",
                    xytext=(0, -12), ha="center", fontsize=8)
    ax.set(xlabel="network latency on a 1280×720 frame (ms, ONNX Runtime, this CPU)", ylabel="AP50 (%)",
           title=f"Input side vs accuracy (trained at {train_side} px)")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7, ncol=2, loc="upper center", bbox_to_anchor=(0.5, -0.14))  # below: the curves span 55-98 %
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def markdown(rows: list[dict], command: str, ckpt: Path, train_side: int, png: str) -> str:
    best = max(rows, key=lambda r: r["val"]["stalk"]["AP50"])
    readings = [k for k in PIPELINE_READINGS if all(k in r for r in rows)]
    lines = [
        "## Detector input side: accuracy against latency",
        "",
        f"Command: `{command}` · machine: {machine()} · date: {dt.date.today().isoformat()} · checkpoint "
        f"`{ckpt}` (trained at {train_side} px).",
        "",
        "AP50 / AP50:95 per class (COCOeval) on the training set's val split (where a side is chosen) and on the "
        "benchmark set (what is reported); latency = the ONNX network alone on a 1280×720 frame's letterbox "
        "(medians of interleaved runs, default threads, spinning off). `yolobanana run --imgsz` picks the side."
        + (" The pipeline's boxes are scored on the sets' RGB-D frames: "
           + "; ".join(f"*{k}*: {PIPELINE_READINGS[k]}" for k in readings) + "." if readings else ""),
        "",
        "| side | letterbox | network (ms) | val bunch | val stalk | benchmark bunch | benchmark stalk | "
        "benchmark stalk AP30 |" + "".join(f" val stalk, {k} | benchmark stalk, {k} |" for k in readings),
        "| ---: | --- | ---: | --- | --- | --- | --- | ---: |" + " --- | --- |" * len(readings),
    ]
    for r in rows:
        v, b = r["val"], r["bench"]
        lines.append(
            f"| {r['side']}{' (trained)' if r['side'] == train_side else ''} | {r['input']} | {r['ms']:.1f} | "
            + " | ".join(f"{100 * d[c]['AP50']:.1f} / {100 * d[c]['AP50_95']:.1f} %" for d in (v, b)
                         for c in ("bunch", "stalk"))
            + f" | {100 * b['stalk']['AP30']:.1f} % |"
            + "".join(f" {100 * r[k][s]['AP50']:.1f} / {100 * r[k][s]['AP50_95']:.1f} % |"
                      for k in readings for s in ("val", "bench")))
    lines += ["", f"Highest val stalk AP50: side {best['side']}."]
    for k in readings:
        best_k = max(rows, key=lambda r, k=k: r[k]["val"]["AP50"])
        lines[-1] += f" With the pipeline's boxes, {k}: side {best_k['side']}."
    lines += ["", f"![input side vs AP50]({png})"]
    return "\n".join(lines)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("ckpt", type=Path)
    p.add_argument("--val", type=Path, required=True, help="training set folder (its val split is scored)")
    p.add_argument("--bench", type=Path, required=True, help="benchmark set folder (its test split is scored)")
    p.add_argument("--sizes", type=int, nargs="+", default=list(SIZES))
    p.add_argument("--repeats", type=int, default=20)
    p.add_argument("--plot", type=Path, default=Path("docs/inference_size.png"),
                   help="PNG to write, relative to the repository unless absolute (default docs/inference_size.png)")
    p.add_argument("--results", type=Path, default=RESULTS, help="the Markdown file to write the section into")
    p.add_argument("--pipeline", action="store_true",
                   help="also score the pipeline's stalk boxes on the sets' frames (sides fitted to depth, then "
                        "the shipped stalk refiner)")
    p.add_argument("--no-refiner", action="store_true", help="with --pipeline: the sides fitted to depth only")
    args = p.parse_args(argv)
    if any(s <= 0 or s % 32 for s in args.sizes):
        print(f"every size must be a positive multiple of 32, got {args.sizes}", file=sys.stderr)
        return 2

    from yolobanana.train.checkpoint import load_checkpoint, model_from_checkpoint

    ckpt = load_checkpoint(args.ckpt)
    model = model_from_checkpoint(ckpt)
    train_side = int(ckpt.get("train_options", {}).get("imgsz", 416))
    rows = []
    for side in args.sizes:
        print(f"side {side}: val, benchmark", flush=True)
        rows.append({"side": side, "val": ap_at(model, args.val, "val", side),
                     "bench": ap_at(model, args.bench, "test", side)})
    if args.pipeline:
        from yolobanana.stalk_refine import load_stalk_refiner

        refiner = None if args.no_refiner else load_stalk_refiner()
        piped = pipeline_stalk_ap(args.ckpt, {"val": (args.val, "val"), "bench": (args.bench, "test")}, args.sizes,
                                  refiner)
        for r in rows:
            r.update(piped[r["side"]])
    timed = latencies(args.ckpt, args.sizes, args.repeats)
    for r in rows:
        r.update(timed[r["side"]])
    png = ROOT / args.plot  # an absolute --plot stays as it is
    plot(rows, png, train_side)
    link = Path(os.path.relpath(png.resolve(), Path(args.results).resolve().parent)).as_posix()
    command = "python bench/inference_size.py " + " ".join(sys.argv[1:] if argv is None else argv)
    write_section("inference_size", markdown(rows, command, args.ckpt, train_side, link), args.results)
    for r in rows:
        print(f"{r['side']:>4} {r['ms']:6.1f} ms  val stalk {100 * r['val']['stalk']['AP50']:.1f}  "
              f"bench bunch {100 * r['bench']['bunch']['AP50']:.1f} stalk {100 * r['bench']['stalk']['AP50']:.1f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())

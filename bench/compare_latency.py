"""Latency of exported detectors side by side: ``python bench/compare_latency.py A.onnx B.onnx[@SIDE] [...]``.

Each model runs through the runtime :class:`~yolobanana.detector.Detector` (ONNX Runtime CPU, default
threads, spinning off) on the same inputs, interleaved so that the machine's drift hits all alike: the
network alone on a 416×416 input (the latency goal's) and on the first demo frame's letterbox, the whole
detector (letterbox, network, NMS) on that frame, the whole pipeline on it (detector, the stalk boxes
fitted to depth and redrawn by the shipped refiner, measurement, weight; the frame already in memory, so
without its decode), and per frame of a sequence of ``--sequence`` (8) copies of it as ``yolobanana
run`` reads one (each frame decoded and aligned while the one before is detected). Prints the medians
and each model's ratio to the first one, for ``--rounds`` rounds of ``--repeats`` runs (a ratio that
holds across rounds is the figure to quote; milliseconds move with the machine's load). ``MODEL@SIDE``
runs that model at input side ``SIDE`` (a multiple of 32; its frame letterbox follows) instead of the
side it was exported for; ``MODEL+spin`` (also ``MODEL@SIDE+spin``) lets ONNX Runtime's threads spin
between operators (``Detector(spinning=True)``); ``MODEL+opencv`` runs the network on OpenCV's DNN
module (``Detector(engine="opencv")``, e.g. on a ``--native-mish`` export). Writes nothing.
"""

from __future__ import annotations

import argparse
import shutil
import sys
import tempfile
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from yolobanana.benchmarks.common import interleaved, machine, median_ms  # noqa: E402

DEMO_FRAME = "00_raw_000003"


def _model_arg(text: str) -> tuple[Path, int | None, dict]:
    """``MODEL.onnx[@SIDE][+spin][+opencv]`` -> (path, side or None, Detector keywords)."""
    options = {}
    for flag, option in (("+opencv", {"engine": "opencv"}), ("+spin", {"spinning": True})) * 2:
        if text.endswith(flag):
            text = text.removesuffix(flag)
            options.update(option)
    head, at, side = text.rpartition("@")
    if at and side.isdigit():
        return Path(head), int(side), options
    return Path(text), None, options


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("models", nargs="+", help="exported .onnx models (MODEL@SIDE: at that input side; MODEL+spin: "
                                              "threads spinning; MODEL+opencv: on OpenCV's DNN module); the "
                                              "first is the reference")
    ap.add_argument("--repeats", type=int, default=30)
    ap.add_argument("--rounds", type=int, default=2)
    ap.add_argument("--sequence", type=int, default=8, help="frames in the read-ahead stage's sequence")
    args = ap.parse_args(argv)
    from yolobanana.commands.demo import demo_dir
    from yolobanana.detector import Detector
    from yolobanana.frames import load_frame, load_frames
    from yolobanana.pipeline import Pipeline
    from yolobanana.prefetch import prefetch
    from yolobanana.stalk_refine import load_stalk_refiner

    frame = load_frame(demo_dir() / DEMO_FRAME)
    scratch = tempfile.TemporaryDirectory()
    sequence = Path(scratch.name)
    for i in range(args.sequence):
        shutil.copytree(demo_dir() / DEMO_FRAME, sequence / f"{i:03d}")

    def read_ahead(pipe):
        for item in prefetch(load_frames(sequence)):
            pipe.run(item)
    square = np.random.default_rng(0).random((1, 3, 416, 416), dtype=np.float32)
    fns, stages = {}, []
    models = [_model_arg(a) for a in args.models]
    for path, _, _ in models:
        if not path.is_file():
            ap.error(f"no such model: {path}")
    names = [p.name + (f"@{side}" if side else "") + ("+spin" if opts.get("spinning") else "")
             + ("+opencv" if opts.get("engine") else "") for p, side, opts in models]
    names = names if len(set(names)) == len(names) else [f"{k + 1}:{a}" for k, a in enumerate(args.models)]
    refiner = load_stalk_refiner()
    for k, (path, side, options) in enumerate(models):
        det = Detector(path, imgsz=side, **options)
        pipe = Pipeline(det, refiner=refiner, stalk_conf=0.0)  # every paired stalk measured: every stage runs
        blob, _ = det.preprocess(frame.color)
        names[k] += f" [letterbox {blob.shape[3]}x{blob.shape[2]}]"
        for stage, fn in (("network 416x416", lambda d=det: d.raw(square)),
                          ("network on the frame's letterbox", lambda d=det, b=blob: d.raw(b)),
                          ("detector on the frame", lambda d=det: d(frame.color)),
                          ("pipeline on the frame, decoded", lambda p=pipe: p.run(frame)),
                          (f"per frame of {args.sequence} read ahead", lambda p=pipe: read_ahead(p))):
            fns[(k, stage)] = fn
            if stage not in stages:
                stages.append(stage)
    print(f"{machine()}; frame {DEMO_FRAME} "
          f"({frame.color.shape[1]}x{frame.color.shape[0]}); medians of {args.repeats} interleaved runs")
    for r in range(args.rounds):
        t = interleaved(fns, args.repeats)
        print(f"round {r + 1}:")
        for stage in stages:
            per = args.sequence if stage.endswith("read ahead") else 1
            cells = [(names[k], median_ms(v) / per) for (k, s), v in t.items() if s == stage]
            ref = cells[0][1]
            print(f"  {stage}: " + "; ".join(f"{name} {ms:.1f} ms ({ms / ref:.2f}×)" for name, ms in cells))
    scratch.cleanup()
    return 0


if __name__ == "__main__":
    sys.exit(main())

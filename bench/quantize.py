"""Does INT8 make the detector faster on this CPU? ``python bench/quantize.py --calib DIR [MODEL.onnx]``.

Quantises the exported detector with ONNX Runtime's static quantisation (calibrated on ``--frames``
training images of ``DIR``, a ``yolobanana synth`` folder, prepared as the runtime detector does) in each
layout of :data:`yolobanana.int8.LAYOUTS`: every quantisable operator in QDQ form, only the convolutions
in QDQ form (Mish stays in float), only the convolutions as QOperator nodes, and the convolutions and
LeakyReLU activations as QOperator nodes (``yolobanana quantize``'s default). Then times the network
alone on a 416×416 input, float and INT8 interleaved (medians, ratios to float in the same run), and
reports how far each INT8 output drifts from the float one on held-out images (max |Δ score|, the share
of float detections kept).
Rewrites the ``int8`` section of ``bench/RESULTS.md`` (or of ``--results FILE``); ``--save DIR`` keeps
the INT8 models.
"""

from __future__ import annotations

import argparse
import datetime as dt
import re
import shutil
import sys
import tempfile
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from bench.results_md import RESULTS, write_section  # noqa: E402
from yolobanana.benchmarks.common import interleaved, machine, median_ms  # noqa: E402
from yolobanana.int8 import LAYOUTS, calibration_inputs, drift, prepare, quantize  # noqa: E402

SHIPPED = ROOT / "yolobanana" / "assets" / "models" / "yolo-banana-n.onnx"
FLOAT = "float (as exported)"


def int8_instructions() -> str:
    """The CPU's dot-product instructions that ONNX Runtime's INT8 kernels use, as a phrase."""
    try:
        flags = next((line.split(":", 1)[1].split() for line in Path("/proc/cpuinfo").read_text().splitlines()
                      if line.startswith("flags")), [])
    except OSError:
        return "instruction set unknown"
    have = [f for f in ("avx512_vnni", "avx_vnni", "amx_int8") if f in flags]
    return ", ".join(have) if have else ("AVX2 without VNNI" if "avx2" in flags else "no AVX2")


def slug(layout: str) -> str:
    """A file name for a layout: ``"QOperator, convolutions only"`` -> ``"qoperator-convolutions-only"``."""
    return re.sub(r"[^a-z0-9]+", "-", layout.lower()).strip("-")


def _results_flag(path: Path) -> str:
    return "" if path.resolve() == RESULTS.resolve() else f" --results {path}"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("model", nargs="?", type=Path, default=SHIPPED, help="exported float model (default: shipped)")
    ap.add_argument("--calib", type=Path, required=True, help="yolobanana synth training folder")
    ap.add_argument("--frames", type=int, default=32, help="calibration images (train split)")
    ap.add_argument("--held-out", type=int, default=16, help="drift images (val split)")
    ap.add_argument("--repeats", type=int, default=30, help="interleaved runs per round")
    ap.add_argument("--rounds", type=int, default=3, help="rounds (the table pools them; each round's ratio "
                                                          "of the fastest layout is listed)")
    ap.add_argument("--save", type=Path, default=None, metavar="DIR",
                    help="keep the INT8 models in DIR (one .onnx per layout, named after it)")
    ap.add_argument("--results", type=Path, default=RESULTS, help="Markdown file whose int8 section is rewritten "
                                                                   "(default: bench/RESULTS.md)")
    args = ap.parse_args(argv)
    from yolobanana.detector import Detector

    dets = {FLOAT: Detector(args.model)}
    calib = calibration_inputs(dets[FLOAT], args.calib, "train", args.frames)
    held_out = calibration_inputs(dets[FLOAT], args.calib, "val", args.held_out)
    square = np.random.default_rng(0).random((1, 3, 416, 416), dtype=np.float32)
    load = machine()
    with tempfile.TemporaryDirectory() as tmp:
        prepared = prepare(args.model, Path(tmp))
        for k, name in enumerate(LAYOUTS):
            print(f"quantising: {name}", file=sys.stderr)
            dets[name] = Detector(quantize(prepared, Path(tmp) / f"int8_{k}.onnx", calib, name))
            if args.save:
                args.save.mkdir(parents=True, exist_ok=True)
                shutil.copyfile(dets[name].path, args.save / f"{slug(name)}.onnx")
        fns = {name: (lambda d=d: d.raw(square)) for name, d in dets.items()}
        rounds = [interleaved(fns, args.repeats) for _ in range(args.rounds)]
        times = {name: [t for r in rounds for t in r[name]] for name in dets}
        rows, ratios = [], {}
        for name, det in dets.items():
            ms = median_ms(times[name])
            worst, kept = (0.0, 1.0) if name == FLOAT else drift(dets[FLOAT], det, held_out)
            ratios[name] = (ms / median_ms(times[FLOAT]), kept)
            rows.append(f"| {name} | {ms:.1f} | {ratios[name][0]:.2f}× | {worst:.3f} | {100 * kept:.1f} % |")
    fastest = min((k for k in ratios if k != FLOAT), key=lambda k: ratios[k][0])
    per_round = ", ".join(f"{median_ms(r[fastest]) / median_ms(r[FLOAT]):.2f}×" for r in rounds)
    body = "\n".join([
        "## INT8 quantisation of the detector",
        "",
        f"Command: `python bench/quantize.py --calib {args.calib} --frames {args.frames} --held-out {args.held_out} "
        f"--repeats {args.repeats} --rounds {args.rounds}{_results_flag(args.results)}` · model "
        f"`{args.model.relative_to(ROOT) if args.model.is_relative_to(ROOT) else args.model}` · machine: {load} · "
        f"date: {dt.date.today().isoformat()}.",
        "",
        f"ONNX Runtime static quantisation (per-channel INT8 weights, UINT8 activations, calibrated on "
        f"{args.frames} training images); the network alone on a 416×416 input, medians of {args.rounds} rounds of "
        f"{args.repeats} interleaved runs, ratio to float in the same runs; drift on {args.held_out} validation images "
        "(score = objectness × class probability).",
        "",
        "| model | network 416×416 (ms) | vs float | max abs. score drift | float detections kept |",
        "| --- | ---: | ---: | ---: | ---: |",
        *rows,
        "",
        f"CPU: {int8_instructions()}. Fastest INT8 layout: {fastest}, {ratios[fastest][0]:.2f}× the float time, "
        f"keeping {100 * ratios[fastest][1]:.1f} % of the float detections; its ratio in each round: {per_round}.",
    ])
    write_section("int8", body, args.results)
    print(body)
    return 0


if __name__ == "__main__":
    sys.exit(main())

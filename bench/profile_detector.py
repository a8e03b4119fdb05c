"""Where a detector's time goes, by operator: ``python bench/profile_detector.py [MODEL.onnx] [--runs N]``.

Runs the model (default: the shipped YOLO-Banana-n) ``--runs`` times through ONNX Runtime's CPU
session with its profiler on (the runtime :class:`~yolobanana.detector.Detector`'s options: default
threads, spinning off, every graph optimisation), on a random ``--imgsz`` square input, and prints a
Markdown table of the kernel time per operator type: milliseconds per run, share, and how many nodes
of that type the optimised graph runs. ``ReorderInput`` / ``ReorderOutput`` are the layout changes
ONNX Runtime puts around operators that cannot run in its blocked (NCHWc) convolution layout, such
as the element-wise passes of Mish. The profiler adds its own overhead, so read the shares, not the
total. Writes nothing (the profiler's JSON goes to a temporary folder).
"""

from __future__ import annotations

import argparse
import collections
import json
import os
import sys
import tempfile
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from yolobanana.benchmarks.common import machine  # noqa: E402


def profile(model: Path, runs: int, imgsz: int) -> tuple[dict[str, float], dict[str, int], int]:
    """``(ms per run by operator type, nodes run per run by type, runs profiled)``; a first, warm-up run of
    the same session is left out."""
    import onnxruntime as ort

    from yolobanana.detector import session_options

    options = session_options()
    blob = np.random.default_rng(0).random((1, 3, imgsz, imgsz), dtype=np.float32)
    with tempfile.TemporaryDirectory(prefix="yolobanana-profile-") as tmp:
        options.enable_profiling = True
        options.profile_file_prefix = os.path.join(tmp, "profile")
        session = ort.InferenceSession(str(model), options, providers=["CPUExecutionProvider"])
        for _ in range(runs + 1):
            session.run(None, {"images": blob})
        events = json.loads(Path(session.end_profiling()).read_text())
    first = min((e for e in events if e.get("name") == "model_run"), key=lambda e: e["ts"])
    warm = first["ts"] + first["dur"]  # kernels that start after the warm-up run ends
    micros: dict[str, float] = collections.defaultdict(float)
    nodes: dict[str, int] = collections.defaultdict(int)
    for e in events:
        if e.get("cat") == "Node" and e.get("name", "").endswith("_kernel_time") and e["ts"] >= warm:
            op = e["args"]["op_name"]
            micros[op] += e["dur"]
            nodes[op] += 1
    return ({op: us / runs / 1e3 for op, us in micros.items()}, {op: n // runs for op, n in nodes.items()}, runs)


def table(ms: dict[str, float], nodes: dict[str, int]) -> str:
    total = sum(ms.values())
    lines = ["| operator | ms per run | share | nodes |", "| --- | ---: | ---: | ---: |"]
    for op, t in sorted(ms.items(), key=lambda kv: -kv[1]):
        lines.append(f"| {op} | {t:.2f} | {100 * t / total:.1f} % | {nodes[op]} |")
    lines.append(f"| all | {total:.2f} | 100 % | {sum(nodes.values())} |")
    return "\n".join(lines)


def main(argv=None) -> int:
    from yolobanana.pipeline import shipped_model_path

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("model", nargs="?", type=Path, default=None, help="exported .onnx (default: the shipped n)")
    ap.add_argument("--runs", type=int, default=40)
    ap.add_argument("--imgsz", type=int, default=416)
    args = ap.parse_args(argv)
    model = args.model or shipped_model_path()
    ms, nodes, runs = profile(model, args.runs, args.imgsz)
    print(f"{model.name}, {args.imgsz}×{args.imgsz}, {runs} runs, ONNX Runtime profiler; {machine()}\n")
    print(table(ms, nodes))
    return 0


if __name__ == "__main__":
    sys.exit(main())

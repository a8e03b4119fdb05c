"""``yolobanana bench TARGET``: run a benchmark, print its results, update its section of RESULTS.md.

Targets live in :data:`TARGETS`: a name, the ``module:function`` that runs it and a line of help. A
target function takes ``repeats`` (``None``: its default), ``data`` (the real-data folder) and ``log``
(a callable for progress lines) and returns a :class:`yolobanana.benchmarks.align.BenchResult`
(section name, markdown starting with its ``## `` heading, JSON-able summary). To add a target, write
that function and add a row here.
"""

from __future__ import annotations

import importlib
import importlib.util
import json
import os
import sys
from pathlib import Path

from ..errors import InputError

HELP = "run a benchmark (align, ...) and update its section of bench/RESULTS.md"

# name -> ("module:function", help)
TARGETS: dict[str, tuple[str, str]] = {
    "align": ("yolobanana.benchmarks.align:run",
              "depth-to-colour alignment: real D435 frame vs librealsense rs.align, 848x480 -> 1280x720"),
    "detector": ("yolobanana.benchmarks.detector:run",
                 "ONNX Runtime latency of every YOLO-Banana size vs its YOLOv4 baseline; end-to-end frame time"),
}


def _default_data() -> Path:
    """``$YOLOBANANA_REAL_DATA``, else ``../shared/data/real`` from the current folder, else from the
    checkout this package runs from (so ``bench/align.py`` finds it from any folder)."""
    env = os.environ.get("YOLOBANANA_REAL_DATA")
    if env:
        return Path(env)
    here = Path.cwd().parent / "shared" / "data" / "real"
    checkout = Path(__file__).resolve().parents[2].parent / "shared" / "data" / "real"
    return here if here.is_dir() or not checkout.is_dir() else checkout


def add_arguments(parser) -> None:
    listing = "; ".join(f"{name}: {help_}" for name, (_, help_) in TARGETS.items())
    parser.add_argument("target", choices=sorted(TARGETS), help=f"what to measure ({listing})")
    parser.add_argument("--repeats", type=int, default=None,
                        help="timed runs per case (default: the target's)")
    parser.add_argument("--data", type=Path, default=None,
                        help="real-data folder (default: $YOLOBANANA_REAL_DATA or ../shared/data/real)")
    parser.add_argument("--results", type=Path, default=None,
                        help="RESULTS.md to update (default: bench/RESULTS.md when run in a checkout)")
    parser.add_argument("--no-results", action="store_true", help="print only; do not touch RESULTS.md")
    parser.add_argument("--json", action="store_true", help="print the summary as JSON instead of markdown")


def _resolve(spec: str):
    module, _, name = spec.partition(":")
    return getattr(importlib.import_module(module), name)


def _write_section(results: Path, name: str, body: str) -> None:
    """Rewrite one section through the checkout's ``bench/results_md.py`` (beside RESULTS.md)."""
    helper = results.parent / "results_md.py"
    if not helper.is_file():
        raise InputError("no results_md.py beside it (run from a yolobanana checkout or use --no-results)",
                         results)
    spec = importlib.util.spec_from_file_location("_yolobanana_results_md", helper)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    module.write_section(name, body, path=results)


def run(args) -> int:
    if args.repeats is not None and args.repeats < 1:
        raise InputError(f"--repeats must be at least 1, got {args.repeats}")
    data = args.data if args.data is not None else _default_data()
    kwargs = {"data": data, "log": lambda msg: print(msg, file=sys.stderr, flush=True)}
    if args.repeats is not None:
        kwargs["repeats"] = args.repeats
    result = _resolve(TARGETS[args.target][0])(**kwargs)
    print(json.dumps(result.summary, indent=2) if args.json else result.markdown)
    results = args.results
    if results is None and not args.no_results:
        candidate = Path.cwd() / "bench" / "RESULTS.md"
        results = candidate if candidate.is_file() else None
    if results is not None and not args.no_results:
        _write_section(results, result.section, result.markdown)
        print(f"bench {args.target}: wrote the '{result.section}' section of {results}", file=sys.stderr)
    return 0

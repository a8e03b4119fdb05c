"""``yolobanana bench TARGET``: run a benchmark, print its results, update its section of RESULTS.md.

Targets live in :data:`TARGETS`: a name, the ``module:function`` that runs it, a line of help and the
target's own flags (``{"--flag": add_argument keywords}``; each is passed to the function by its name,
and a flag left out leaves the function's default). A target function takes ``log`` (a callable for
progress lines) and those options as keywords (``align`` and ``detector``: ``repeats``, ``data``, the
real-data folder), plus ``command``, the command line that ran, when its section records it; it
returns a :class:`yolobanana.benchmarks.common.BenchResult` (section name, markdown starting with its
``## `` heading, JSON-able summary). To add a target, write that function and add a row here.
"""

from __future__ import annotations

import importlib
import importlib.util
import inspect
import json
import os
import shlex
import sys
from pathlib import Path

from ..errors import InputError

# The flags of the real-data timing targets.
TIMED = {
    "--repeats": {"type": int, "metavar": "N", "help": "timed runs per case (default: the target's)"},
    "--data": {"type": Path, "help": "real-data folder (default: $YOLOBANANA_REAL_DATA or ../shared/data/real)"},
}

# name -> ("module:function", help, {flag: add_argument keywords})
TARGETS: dict[str, tuple[str, str, dict[str, dict]]] = {
    "align": ("yolobanana.benchmarks.align:run",
              "depth-to-colour alignment: real D435 frame vs librealsense rs.align, 848x480 -> 1280x720", TIMED),
    "detector": ("yolobanana.benchmarks.detector:run",
                 "ONNX Runtime latency of every YOLO-Banana size vs its YOLOv4 baseline; end-to-end frame time",
                 TIMED),
    "models": ("yolobanana.benchmarks.models:run",
               "model family: parameters and GFLOPs at 416; training images/s of yolo-banana-n (needs torch)", {
                   "--steps": {"type": int, "help": "timed training steps after one warm-up step (default 6)"},
                   "--batch": {"type": int, "help": "images per training step (default 8)"},
                   "--imgsz": {"type": int, "help": "training image side, a multiple of 32 (default 416)"},
                   "--threads": {"type": int, "nargs": "+", "metavar": "N",
                                 "help": "torch thread counts, one throughput each (default 1 2)"},
               }),
    "synth": ("yolobanana.benchmarks.synth:run",
              "synthetic frames/s per worker, 1 worker vs --workers (needs open3d)", {
                  "--frames": {"type": int, "help": "frames written with each worker count (default 20)"},
                  "--workers": {"type": int,
                                "help": "the worker count compared with one worker, 2 or more (default 2)"},
                  "--sensor-scale": {"type": float,
                                     "help": "shrink both cameras (tests: 0.25); frames then are not D435i-sized "
                                             "(default 1)"},
              }),
}

HELP = f"run a benchmark ({', '.join(TARGETS)}) and update its section of bench/RESULTS.md"


def _dest(flag: str, keywords: dict) -> str:
    return keywords.get("dest", flag.lstrip("-").replace("-", "_"))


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
    targets = parser.add_subparsers(dest="target", metavar="TARGET", required=True,
                                    help="what to measure (yolobanana bench TARGET --help: its options)")
    for name, (_, help_, options) in TARGETS.items():
        p = targets.add_parser(name, help=help_, description=help_)
        for flag, keywords in options.items():
            p.add_argument(flag, default=None, **keywords)
        p.add_argument("--results", type=Path, default=None,
                       help="RESULTS.md to update (default: bench/RESULTS.md when run in a checkout)")
        p.add_argument("--no-results", action="store_true", help="print only; do not touch RESULTS.md")
        p.add_argument("--json", action="store_true", help="print the summary as JSON instead of markdown")


OUTPUT_FLAGS = ("--no-results", "--json")  # where the results go, not how they were measured


def command_line(argv) -> str:
    """``yolobanana ARGS``, behind ``nice -n N`` when this process runs niced: the command a section records,
    without the flags that only say where its results go (``--results FILE``, :data:`OUTPUT_FLAGS`)."""
    kept, skip = [], False
    for arg in argv:
        if skip or arg in OUTPUT_FLAGS or arg.startswith("--results="):
            skip = False
            continue
        if arg == "--results":
            skip = True
            continue
        kept.append(arg)
    nice = os.nice(0)
    return f"{f'nice -n {nice} ' if nice else ''}yolobanana {shlex.join(kept)}"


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
    spec, _, options = TARGETS[args.target]
    kwargs = {}
    for flag, keywords in options.items():
        value = getattr(args, _dest(flag, keywords))
        if value is not None:
            kwargs[_dest(flag, keywords)] = value
    if kwargs.get("repeats", 1) < 1:
        raise InputError(f"--repeats must be at least 1, got {kwargs['repeats']}")
    if "--data" in options and "data" not in kwargs:
        kwargs["data"] = _default_data()
    function = _resolve(spec)
    if "command" in inspect.signature(function).parameters:
        kwargs["command"] = command_line(getattr(args, "_argv", sys.argv[1:]))
    result = function(log=lambda msg: print(msg, file=sys.stderr, flush=True), **kwargs)
    print(json.dumps(result.summary, indent=2) if args.json else result.markdown)
    results = args.results
    if results is None and not args.no_results:
        candidate = Path.cwd() / "bench" / "RESULTS.md"
        results = candidate if candidate.is_file() else None
    if results is not None and not args.no_results:
        _write_section(results, result.section, result.markdown)
        print(f"bench {args.target}: wrote the '{result.section}' section of {results}", file=sys.stderr)
    return 0

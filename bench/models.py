"""Model family benchmark: parameters and GFLOPs at 416, and CPU training throughput.

    python bench/models.py [--steps 6] [--batch 8] [--imgsz 416] [--threads 1 2] [--no-write]

The same as ``yolobanana bench models`` (the logic is in :mod:`yolobanana.benchmarks.models`): images
per second of a full training step of ``yolo-banana-n`` on random images, median over ``--steps`` timed
steps after one warm-up step, for each ``--threads`` count; rewrites the ``models`` section of
bench/RESULTS.md with this script's command line.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from bench.results_md import command_line, run_and_write  # noqa: E402
from yolobanana.benchmarks import models  # noqa: E402


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, default=6)
    ap.add_argument("--batch", type=int, default=8)
    ap.add_argument("--imgsz", type=int, default=416)
    ap.add_argument("--threads", type=int, nargs="+", default=[1, 2])
    ap.add_argument("--no-write", action="store_true", help="print only, leave RESULTS.md alone")
    args = ap.parse_args(argv)
    command = command_line("models.py", argv)
    return run_and_write(ap, lambda: models.run(args.steps, args.batch, args.imgsz, args.threads, command=command),
                         not args.no_write)


if __name__ == "__main__":
    sys.exit(main())

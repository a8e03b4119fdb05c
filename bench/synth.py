"""Synthetic scene generation throughput: frames per second per worker, and with 2 workers.

    nice -n 10 python bench/synth.py [--frames 20] [--workers 2] [--no-write]

The same as ``yolobanana bench synth`` (the logic is in :mod:`yolobanana.benchmarks.synth`): writes
``--frames`` full-size D435i frames once with 1 worker and once with ``--workers``, timing the whole
``write_dataset`` call, and summarises their truth; rewrites the ``synth`` section of
``bench/RESULTS.md`` with this script's command line.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from bench.results_md import command_line, run_and_write  # noqa: E402
from yolobanana.benchmarks import synth  # noqa: E402


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=20)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--no-write", action="store_true", help="print only, leave RESULTS.md alone")
    args = ap.parse_args(argv)
    command = command_line("synth.py", argv)
    return run_and_write(ap, lambda: synth.run(args.frames, args.workers, command=command), not args.no_write)


if __name__ == "__main__":
    sys.exit(main())

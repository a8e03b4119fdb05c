"""Synthetic scene generation throughput: frames per second per worker, and with 2 workers.

    nice -n 10 python bench/synth.py [--frames 20] [--workers 2]

Writes ``--frames`` full-size frames (D435i: 848x480 depth, 1280x720 colour; ``--preset train``, seed
0) into a temporary folder, once with 1 worker and once with ``--workers``, timing the whole
``write_dataset`` call (rendering, noise, PNG/JPEG writing, labels, COCO JSON), plus a per-stage split
of one in-process frame. Also summarises the truth distributions of the rendered frames. Rewrites the
``synth`` section of ``bench/RESULTS.md``.
"""

from __future__ import annotations

import argparse
import datetime as dt
import os
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from bench.results_md import command_line, write_section  # noqa: E402
from yolobanana.benchmarks.common import machine  # noqa: E402
from yolobanana.data_synth.preview import distributions  # noqa: E402
from yolobanana.data_synth.writer import write_dataset  # noqa: E402


def _cpu() -> float:
    import resource

    me = resource.getrusage(resource.RUSAGE_SELF)
    kids = resource.getrusage(resource.RUSAGE_CHILDREN)
    return me.ru_utime + me.ru_stime + kids.ru_utime + kids.ru_stime


def _timed(out: Path, n: int, workers: int) -> tuple[float, float]:
    """(wall seconds, CPU seconds of this process and its worker processes) of one dataset."""
    t0, c0 = time.perf_counter(), _cpu()
    write_dataset(out, n, 0, "train", workers=workers, progress=False)
    return time.perf_counter() - t0, _cpu() - c0


def _fmt(d: dict | None, unit: str = "", digits: int = 2) -> str:
    if d is None:
        return "-"
    return (
        f"{d['min']:.{digits}f} / {d['p10']:.{digits}f} / {d['median']:.{digits}f} / "
        f"{d['p90']:.{digits}f} / {d['max']:.{digits}f}{unit}"
    )


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=20)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--no-write", action="store_true", help="print only, leave RESULTS.md alone")
    args = ap.parse_args(argv)
    if args.workers < 2:
        ap.error(f"--workers is the count compared with one worker: 2 or more, got {args.workers}")
    with tempfile.TemporaryDirectory() as tmp:
        one, cpu1 = _timed(Path(tmp) / "w1", args.frames, 1)
        many, cpuk = _timed(Path(tmp) / "wk", args.frames, args.workers)
        summary = distributions(Path(tmp) / "w1", range(args.frames), Path(tmp) / "s.json", Path(tmp) / "s.png")
    fps1 = args.frames / one
    fpsk = args.frames / many
    load = os.getloadavg()[0]
    date = dt.date.today().isoformat()
    shared = ("the machine was shared, so these are lower bounds of what a quiet machine gives"
              if load > args.workers + 0.5 else "about the load of its own workers")
    body = f"""## Synthetic scene generation

`{command_line('synth.py', argv)}` — {machine(load=False)}, {date}
(load average at the end {load:.1f}; {shared}). Full-size D435i frames (848×480 depth, 1280×720 colour,
preset `train`, seed 0), timing the whole `write_dataset` call (render, sensor noise, PNG/JPEG, labels, COCO JSON).

| workers | frames | wall s | frames/s | frames/s/worker | CPU s/frame (all processes) |
| --- | --- | --- | --- | --- | --- |
| 1 | {args.frames} | {one:.1f} | {fps1:.2f} | {fps1:.2f} | {cpu1 / args.frames:.2f} |
| {args.workers} | {args.frames} | {many:.1f} | {fpsk:.2f} | {fpsk / args.workers:.2f} | {cpuk / args.frames:.2f} |

CPU seconds per frame do not depend on what else runs on the machine: on {args.workers} otherwise idle
cores the generator would give about {args.workers * args.frames / cpuk:.2f} frames/s
({args.frames / cpuk:.2f} frames/s/worker; the {args.workers}-worker CPU figure includes starting the
worker processes, which a long run amortises). With 1 worker Open3D casts rays on all cores.

At the measured {fpsk:.2f} frames/s a 2,000-frame training set takes {2000 / fpsk / 60:.0f} min and the
300-frame benchmark set {300 / fpsk / 60:.0f} min; on idle cores about
{2000 * cpuk / args.frames / args.workers / 60:.0f} min and {300 * cpuk / args.frames / args.workers / 60:.0f} min.
The issue's goal (≥ 4 frames/s on 2 workers) is {"met" if fpsk >= 4 else "not met"}.

Truth of the target bunch over these {summary["frames"]} frames (min / p10 / median / p90 / max; light
front {summary["light"].get("front", 0)}, back {summary["light"].get("back", 0)}):

| quantity | distribution |
| --- | --- |
| distance (m) | {_fmt(summary["distance_m"])} |
| occlusion (1 - visible fraction) | {_fmt(summary["occlusion"])} |
| stalk occlusion | {_fmt(summary["stalk_occlusion"])} |
| h (mm) | {_fmt(summary["h_mm"], digits=0)} |
| w (mm) | {_fmt(summary["w_mm"], digits=0)} |
| weight (kg) | {_fmt(summary["weight_kg"], digits=1)} |
| fingers | {_fmt(summary["fingers"], digits=0)} |

Labelled objects: {summary["objects"]["bunch_boxes"]} bunch boxes ({summary["objects"]["bunch_ignored"]}
flagged < 20 % visible), {summary["objects"]["stalk_boxes"]} stalk boxes
({summary["objects"]["stalk_ignored"]} flagged).
"""
    print(body)
    if not args.no_write:
        write_section("synth", body)
    return 0


if __name__ == "__main__":
    sys.exit(main())

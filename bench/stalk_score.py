"""How far off the stalk points lie, by the refined stalk score: ``python bench/stalk_score.py DATA [--split S]``.

Runs the shipped pipeline with every paired stalk measured (``stalk_conf=0``) on a ``yolobanana synth``
folder (or any folder of frame folders with ``truth.json``), matches the records to their truth as
``yolobanana eval`` does (target bunches, IoU 0.5), and prints the axis point's error (to the truth's
axis point, and off the true stalk's axis) per bin of the stalk's refined score, then for each threshold
what a gate there would keep and withhold (how many of the withheld points lay within ``--good`` mm of
the stalk's axis). This is how ``pipeline.STALK_CONF`` was chosen, on ``val_q`` (``--split train``).
Writes nothing.
"""

from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

BINS = (0.0, 0.2, 0.3, 0.4, 0.5, 0.6, 0.7, 1.0001)
THRESHOLDS = tuple(round(t, 2) for t in np.arange(0.0, 0.66, 0.05))


def rows(data: Path, split: str | None) -> np.ndarray:
    """``(N, 3)``: refined stalk score, axis-point error (mm), distance off the true stalk's axis (mm,
    NaN without a centreline), one row per located target stalk."""
    from tqdm import tqdm

    from yolobanana.accuracy import distance_to_polyline, evaluate
    from yolobanana.pipeline import Pipeline

    report = evaluate(data, Pipeline.default(stalk_conf=0.0), split=split,
                      progress=lambda xs: tqdm(xs, desc="frames", unit="frame", disable=None))
    out = []
    for r in report.rows:
        point, truth = r.record.get("stalk_axis_xyz_mm"), r.truth.get("stalk_axis_xyz_mm")
        if point is None or truth is None:
            continue
        line = r.truth.get("stalk_centreline_xyz_mm")
        out.append((r.record["stalk_score"], math.dist(point, truth),
                    distance_to_polyline(point, line) if line else math.nan))
    return np.array(out, dtype=np.float64).reshape(-1, 3)


def table(a: np.ndarray, good_mm: float) -> list[str]:
    lines = [f"{len(a)} located stalks; mean axis-point error {a[:, 1].mean():.1f} mm, "
             f"off the stalk's axis {np.nanmean(a[:, 2]):.1f} mm", "",
             "| refined score | stalks | axis error mean / median (mm) | off the axis mean / median (mm) |",
             "| --- | ---: | ---: | ---: |"]
    for lo, hi in zip(BINS[:-1], BINS[1:], strict=True):
        m = (a[:, 0] >= lo) & (a[:, 0] < hi)
        if m.any():
            lines.append(f"| {lo:.1f}–{min(hi, 1.0):.1f} | {m.sum()} | {a[m, 1].mean():.1f} / {np.median(a[m, 1]):.1f} "
                         f"| {np.nanmean(a[m, 2]):.1f} / {np.nanmedian(a[m, 2]):.1f} |")
    lines += ["", f"| gate | kept | axis error mean / p95 (mm) | off the axis mean (mm) | withheld | "
                  f"withheld within {good_mm:.0f} mm of the axis |", "| ---: | ---: | ---: | ---: | ---: | ---: |"]
    for t in THRESHOLDS:
        keep = a[:, 0] >= t
        if not keep.any():
            continue
        near = int(((~keep) & (a[:, 2] <= good_mm)).sum())
        lines.append(f"| {t:.2f} | {keep.sum()} | {a[keep, 1].mean():.1f} / {np.percentile(a[keep, 1], 95):.1f} "
                     f"| {np.nanmean(a[keep, 2]):.1f} | {(~keep).sum()} | {near} |")
    return lines


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("data", type=Path, help="a 'yolobanana synth' folder")
    ap.add_argument("--split", default=None, help="its split (default: all frames)")
    ap.add_argument("--good", type=float, default=50.0, help="a point this close to the stalk's axis is good (mm)")
    args = ap.parse_args(argv)
    from yolobanana.errors import InputError

    try:
        located = rows(args.data, args.split)
    except InputError as exc:
        ap.error(str(exc))
    print("\n".join(table(located, args.good)))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

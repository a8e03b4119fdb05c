"""Where to put the object plane: ``python bench/plane_offset.py DATA [--split S]``.

Runs the shipped pipeline once, on the paper's plane, over a ``yolobanana synth`` folder (or any folder
of frame folders with ``truth.json``), matches the records to their truth as ``yolobanana eval`` does
(target bunches, IoU 0.5), then for each plane offset K of the grid scales every sized bunch's ``h`` and
``w`` by :func:`yolobanana.bunch.plane_scale`. That is what ``--plane-offset K`` measures (deprojection is
linear in the plane's depth, and ``z_b`` and ``P`` stay; ``tests/core/test_bunch.py`` checks the two
agree), at the cost of one pass instead of one per K. Prints h and w R² and mean bias over all sized
target bunches and over those in clear view, the best K by h R² on all and by w R² in clear view, and
last an oracle: the plane at the true bunch centre's depth. This is how
``bunch.SUGGESTED_PLANE_OFFSET`` was chosen, on ``val_q`` (``--split train``). Writes nothing.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

GRID = (0.0, 0.1, 0.2, 0.25, 0.3, 0.4, 0.5)


def sized_rows(data: Path, split: str | None) -> tuple[np.ndarray, np.ndarray]:
    """``(N, 5)`` per sized target bunch: measured h, w and z_b (mm), true h and w (mm); and ``(N, 2)``:
    the true centre's depth (mm) and whether the bunch is in clear view."""
    from tqdm import tqdm

    from yolobanana.accuracy import CLEAR_VIEW, evaluate
    from yolobanana.pipeline import Pipeline

    report = evaluate(data, Pipeline.default(), split=split,
                      progress=lambda xs: tqdm(xs, desc="frames", unit="frame", disable=None))
    sized = [r for r in report.rows if r.record.get("h_mm") is not None]
    measured = np.array([(r.record["h_mm"], r.record["w_mm"], r.record["bunch_depth_mm"], r.truth["h_mm"],
                          r.truth["w_mm"]) for r in sized], dtype=np.float64).reshape(-1, 5)
    extra = np.array([(r.truth["centre_xyz_mm"][2], r.truth["visible_fraction"] >= CLEAR_VIEW) for r in sized],
                     dtype=np.float64).reshape(-1, 2)
    return measured, extra


def _scores(m: np.ndarray, scale: np.ndarray) -> tuple[float, float, float, float]:
    from yolobanana.metrics import r2

    h, w = m[:, 0] * scale, m[:, 1] * scale
    return r2(m[:, 3], h), r2(m[:, 4], w), float(np.mean(h - m[:, 3])), float(np.mean(w - m[:, 4]))


def table(m: np.ndarray, extra: np.ndarray) -> list[str]:
    from yolobanana.bunch import plane_scale

    clear = extra[:, 1] > 0
    lines = [f"{len(m)} sized target bunches, {int(clear.sum())} in clear view", "",
             "| plane | h R², all / clear | w R², all / clear | h bias, all (mm) | w bias, all (mm) |",
             "| --- | --- | --- | ---: | ---: |"]
    h_by_k, w_clear_by_k = {}, {}
    for k in GRID:
        scale = np.array([plane_scale(z, w, k) for w, z in m[:, 1:3]])
        h_all, w_all, h_bias, w_bias = _scores(m, scale)
        h_clear, w_clear, _, _ = _scores(m[clear], scale[clear])
        h_by_k[k], w_clear_by_k[k] = h_all, w_clear
        lines.append(f"| K = {k:.2f} | {h_all:.3f} / {h_clear:.3f} | {w_all:.3f} / {w_clear:.3f} "
                     f"| {h_bias:+.1f} | {w_bias:+.1f} |")
    scale = extra[:, 0] / m[:, 2]
    h_all, w_all, h_bias, w_bias = _scores(m, scale)
    h_clear, w_clear, _, _ = _scores(m[clear], scale[clear])
    lines += [f"| true centre's depth (oracle) | {h_all:.3f} / {h_clear:.3f} | {w_all:.3f} / {w_clear:.3f} "
              f"| {h_bias:+.1f} | {w_bias:+.1f} |", "",
              f"best K by h R² on all sized bunches: {max(h_by_k, key=h_by_k.get):.2f}; "
              f"by w R² in clear view: {max(w_clear_by_k, key=w_clear_by_k.get):.2f}"]
    return lines


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("data", type=Path, help="synthetic folder with truth.json per frame")
    parser.add_argument("--split", default=None, help="only this split's frames (val_q: train)")
    args = parser.parse_args(argv)
    print("\n".join(table(*sized_rows(args.data, args.split))))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

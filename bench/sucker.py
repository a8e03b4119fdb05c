"""Sucker morphology benchmark on synthetic Kinect-V2 suckers; rewrites the ``sucker`` section.

    python bench/sucker.py [--n 30] [--seed0 1000] [--no-write]

Per sucker: height and stem diameter (with and without MLS) from the front view; leaf area from
the front view alone, from both views merged at the true pose (the seed's "manual registration")
and from both views registered automatically; the registration error against the true pose.
"""

from __future__ import annotations

import argparse
import datetime
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from bench.results_md import write_section  # noqa: E402
from yolobanana.benchmarks.common import machine  # noqa: E402
from yolobanana.metrics import summarize  # noqa: E402
from yolobanana.sucker.cylinder import CylinderFitError  # noqa: E402
from yolobanana.sucker.measure import MeasureConfig, fit_stem, measure_sucker  # noqa: E402
from yolobanana.sucker.register import rotation_angle_deg  # noqa: E402
from yolobanana.sucker.synthetic import synthetic_sucker, visible_leaf_area  # noqa: E402

OK_DEG, OK_MM = 5.0, 30.0  # registration success: within 5° and 3 cm of the true pose


def measure_one(seed: int) -> dict:
    """All benchmark quantities of one synthetic sucker (mm, mm², degrees)."""
    s = synthetic_sucker(seed, views=2)
    cfg = MeasureConfig()
    sm = measure_sucker([s.views[0].points], cfg)
    d_raw = None
    if sm.plant_mask is not None and sm.ground is not None:
        plant = sm.points[sm.plant_mask]
        try:
            d_raw = fit_stem(plant, sm.ground.height(plant), sm.ground, cfg, smooth=False).diameter
        except CylinderFitError:
            pass
    both = [v.points for v in s.views]
    manual = measure_sucker(both, cfg, pose=s.pose_2_to_1)
    auto = measure_sucker(both, cfg)
    e = auto.registration.transformation @ np.linalg.inv(s.pose_2_to_1)
    return dict(seed=seed, h=s.truth.height, d=s.truth.stem_diameter, a=s.truth.leaf_area, h_est=sm.height,
                d_raw=d_raw, d_est=sm.stem_diameter, a_one=sm.leaf_area, a_man=manual.leaf_area,
                a_man_mesh=manual.leaf_area_mesh, a_auto=auto.leaf_area, rot=rotation_angle_deg(e[:3, :3]),
                shift=float(np.linalg.norm(e[:3, 3])), fit=auto.registration.fitness,
                a_vis=visible_leaf_area(s, supersample=2))


def main(argv=None) -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--n", type=int, default=30)
    ap.add_argument("--seed0", type=int, default=1000)
    ap.add_argument("--no-write", action="store_true")
    a = ap.parse_args(argv)
    rows = []
    host = machine()  # with the load average at the start
    t0 = time.time()
    for i in range(a.n):
        rows.append(measure_one(a.seed0 + i))
        r = rows[-1]
        print(f"{i + 1}/{a.n} {time.time() - t0:.0f}s seed {r['seed']} rot {r['rot']:.2f}° shift {r['shift']:.1f} mm "
              f"area true/man/auto {r['a'] / 100:.0f}/{(r['a_man'] or 0) / 100:.0f}/{(r['a_auto'] or 0) / 100:.0f} cm²",
              file=sys.stderr)
    wall = time.time() - t0

    def col(k, rs=rows):
        return np.array([np.nan if r.get(k) is None else r[k] for r in rs], float)

    def line(name, truth, est, unit, scale=1.0):
        ok = np.isfinite(est) & np.isfinite(truth)
        s = summarize(truth[ok] / scale, est[ok] / scale)
        return (f"| {name} | {ok.sum()}/{len(est)} | {s.mape:.2f} | {s.rmse:.1f} {unit} | {s.r2:.3f} "
                f"| {s.bias:+.1f} {unit} |")

    rot, shift = col("rot"), col("shift")
    good = (rot < OK_DEG) & (shift < OK_MM)
    bad = [f"seed {r['seed']}: {r['rot']:.1f}°, {r['shift']:.0f} mm" for r, g in zip(rows, good, strict=True) if not g]
    body = [
        "## Sucker morphology (synthetic benchmark)",
        "",
        f"Command: `python bench/sucker.py --n {a.n} --seed0 {a.seed0}` · machine: {host} · "
        f"date: {datetime.date.today().isoformat()} · wall {wall:.0f} s.",
        "",
        f"{a.n} synthetic suckers (`yolobanana.sucker.synthetic`, seeds {a.seed0}–{a.seed0 + a.n - 1}: 0.5–1.6 m, "
        "stem 3–8 cm tapered, 3–8 sword leaves, undulating ground with stones/litter/weeds), ray-cast Kinect V2 "
        "(512×424, axial noise σ(z, θ), 0.5 px lateral jitter, flying pixels at depth jumps, dropout), front "
        "and back views 180° ± 10° apart, 0.9–1.8 m from the stem, 0.5–0.9 m high. Default `MeasureConfig` "
        "(voxel 4 mm, SOR k 20 α 2, stem band 40–160 mm, stem MLS 15 mm, leaf MLS 20 mm). Height and stem "
        "from the front view.",
        "",
        "| quantity | measured | MAPE % | RMSE | R² | bias |",
        "| --- | --- | --- | --- | --- | --- |",
        line("plant height (paper 4.79 %)", col("h"), col("h_est"), "mm"),
        line("stem diameter, no MLS (paper 13.39 %)", col("d"), col("d_raw"), "mm"),
        line("stem diameter, MLS (paper 9.20 %)", col("d"), col("d_est"), "mm"),
        line("leaf area, automatic vs true-pose registration (paper 16.59 %)", col("a_man"), col("a_auto"), "cm²",
             100.0),
        line("leaf area, automatic registration vs true area", col("a"), col("a_auto"), "cm²", 100.0),
        line("leaf area, two views at the true pose vs true area", col("a"), col("a_man"), "cm²", 100.0),
        line("leaf area, two views at the true pose vs the area in view of the two cameras", col("a_vis"),
             col("a_man"), "cm²", 100.0),
        line("leaf area, two views at the true pose, seed-style mesh (Eq. 2–3) vs true area", col("a"),
             col("a_man_mesh"), "cm²", 100.0),
        line("leaf area, front view only vs true area", col("a"), col("a_one"), "cm²", 100.0),
        "",
        f"Automatic two-view registration (ground + stem prior, yaw by free-space violation, ICP; "
        f"`yolobanana.sucker.twoview`): **{int(good.sum())}/{len(rows)} within {OK_DEG:.0f}° and "
        f"{OK_MM / 10:.0f} cm** of the true pose (error of the back camera's pose in the front camera frame); "
        f"median error {np.median(rot):.2f}°, {np.median(shift):.1f} mm"
        + (f"; failures: {'; '.join(bad)}." if bad else "."),
        "",
        "The seed's 16.59 % compares leaf areas from automatic and manual registration (its Fig. 9), the first "
        "leaf-area row's analogue; the rows against the true mesh area also count the leaf parts that neither "
        "view sees (edge-on leaves ~90° from the camera line, grazing returns dropped above 85°). "
        f"The two cameras see {np.nanmean(col('a_vis') / col('a')) * 100:.1f} % of the leaf area on average "
        f"(min {np.nanmin(col('a_vis') / col('a')) * 100:.1f} %; `synthetic.visible_leaf_area`, noise-free rays "
        "at 2×2 per pixel). Leaf area = Σ tangent-plane Voronoi cells of the MLS-smoothed leaf points "
        "(`leaf.cell_areas`); the seed-style row triangulates normal patches by 2.5-D Delaunay and sums Heron "
        "areas.",
    ]
    text = "\n".join(body)
    print(text)
    if not a.no_write:
        write_section("sucker", text)
    return 0


if __name__ == "__main__":
    sys.exit(main())

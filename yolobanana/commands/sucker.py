"""``yolobanana sucker``: plant height, stem diameter and leaf area from one or two point clouds."""

from __future__ import annotations

import json
import math
import sys
from pathlib import Path

from ..atomic import write_text
from ..errors import InputError

HELP = "banana sucker morphology (height, stem thickness, leaf area) from .ply/.pcd point clouds"


def add_arguments(parser) -> None:
    parser.epilog = ("Each cloud is expected in its camera's frame (origin at the camera; x right, y down, z forward): "
                     "the shadow filter and the two-view registration look along the viewing rays. For a cloud "
                     "moved to a world frame pass --no-shadow-filter.")
    parser.add_argument("cloud", nargs="?", help="front-view point cloud (.ply or .pcd)")
    parser.add_argument("cloud2", nargs="?", help="optional back-view cloud, registered onto the first")
    parser.add_argument("--units", choices=("auto", "mm", "cm", "m"), default="auto",
                        help="units of the files (auto: metres when the scene is under 50 units across, else mm; "
                             "never cm)")
    for axis in "xyz":
        parser.add_argument(f"--crop-{axis}", nargs=2, type=float, metavar=("MIN", "MAX"),
                            help=f"keep the points with MIN <= {axis} <= MAX (mm, in each cloud's own frame)")
    parser.add_argument("--json", action="store_true", help="print the result as JSON")
    parser.add_argument("--plot", metavar="DIR",
                        help="write DIR/<CLOUD's name>.sucker.png (side views with ground, stem, height; leaf mesh)")
    parser.add_argument("--no-smooth", action="store_true", help="skip MLS smoothing before the cylinder fit")
    parser.add_argument("--no-shadow-filter", action="store_true",
                        help="keep the flying-pixel (shadow) points: that filter needs the camera at the origin")
    parser.add_argument("--seed", type=int, default=0, help="seed of every random step (default 0)")
    parser.add_argument("--synthetic", metavar="OUT.ply",
                        help="write a synthetic sucker view (and OUT_back.ply) with truth JSON, then measure it "
                             "(instead of CLOUD)")


def _crop_box(args):
    """(lower, upper) (3,) mm of the --crop-x/y/z flags (sides not given are open), or (None, None)."""
    boxes = [getattr(args, f"crop_{axis}") or (-math.inf, math.inf) for axis in "xyz"]
    for axis, (lo, hi) in zip("xyz", boxes, strict=True):
        if not lo < hi:
            raise InputError(f"--crop-{axis}: MIN {lo:g} is not below MAX {hi:g}")
    if all(getattr(args, f"crop_{axis}") is None for axis in "xyz"):
        return None, None
    return tuple(b[0] for b in boxes), tuple(b[1] for b in boxes)


def run(args) -> int:
    import dataclasses

    from ..sucker.cloud import crop, read_cloud, write_cloud
    from ..sucker.measure import MeasureConfig, measure_sucker

    lower, upper = _crop_box(args)
    cfg = dataclasses.replace(MeasureConfig(), seed=args.seed, smooth=not args.no_smooth, crop_lower=lower,
                              crop_upper=upper, shadow_deg=None if args.no_shadow_filter else MeasureConfig.shadow_deg)
    truth = None
    if args.synthetic:
        if args.cloud is not None:
            raise InputError("give either CLOUD or --synthetic OUT.ply (which writes and measures its own pair)")
        from ..sucker.synthetic import synthetic_sucker

        out = Path(args.synthetic)
        if out.suffix.lower() not in (".ply", ".pcd"):
            raise InputError("synthetic output must end in .ply or .pcd", out)
        sample = synthetic_sucker(args.seed, views=2)
        back = out.with_name(out.stem + "_back" + out.suffix)
        write_cloud(out, sample.views[0].points)
        write_cloud(back, sample.views[1].points)
        t = sample.truth
        truth = {"height_mm": t.height, "stem_diameter_mm": t.stem_diameter, "leaf_area_mm2": t.leaf_area,
                 "n_leaves": t.n_leaves, "pose_back_to_front": sample.pose_2_to_1.tolist(), "seed": args.seed}
        write_text(out.with_suffix(".truth.json"), json.dumps(truth, indent=2))
        print(f"wrote {out}, {back} and {out.with_suffix('.truth.json')}", file=sys.stderr)
        paths = [out, back]
    else:
        if args.cloud is None:
            raise InputError("give a point cloud (or --synthetic OUT.ply)")
        paths = [Path(args.cloud)] + ([Path(args.cloud2)] if args.cloud2 else [])
    clouds = [read_cloud(p, args.units) for p in paths]
    for p, xyz in zip(paths, clouds, strict=True):
        if lower is not None and not crop(xyz, lower, upper).any():
            raise InputError("no point lies inside the --crop-x/y/z box (mm, after --units)", p)
    print(f"measuring {len(clouds)} view(s): {', '.join(str(p) for p in paths)}", file=sys.stderr)
    m = measure_sucker(clouds, cfg)
    result = m.as_dict()
    result["inputs"] = [str(p) for p in paths]
    if truth is not None:
        result["truth"] = {k: truth[k] for k in ("height_mm", "stem_diameter_mm", "leaf_area_mm2")}
    if args.plot:
        from ..sucker.plot import plot_measurement

        result["figure"] = str(plot_measurement(m, Path(args.plot) / f"{paths[0].stem}.sucker.png"))
    for n in m.notes:
        print(f"note: {n}", file=sys.stderr)
    code = 0 if m.found else 1
    if args.json:
        print(json.dumps(result, indent=2, default=float))
        return code

    def fmt(v, unit, scale=1.0, nd=1):
        return "n/a" if v is None else f"{v / scale:.{nd}f} {unit}"

    print(f"points after preprocessing : {m.n_points} (plant {m.n_plant})")
    print(f"plant height               : {fmt(m.height, 'mm')}")
    print(f"stem diameter              : {fmt(m.stem_diameter, 'mm')}")
    la = m.leaf_area
    print(f"leaf area                  : {fmt(la, 'mm²', 1, 0)} ({fmt(la, 'cm²', 100.0, 1)})")
    print(f"leaf area, meshed (Eq. 2-3): {fmt(m.leaf_area_mesh, 'mm²', 1, 0)}")
    if m.registration is not None:
        r = m.registration
        print(f"registration               : fitness {r.fitness:.3f}, RMSE {r.rmse:.1f} mm at {r.threshold:.0f} mm")
    if truth is not None:
        print(f"truth                      : height {truth['height_mm']:.1f} mm, stem {truth['stem_diameter_mm']:.1f} "
              f"mm, leaf area {truth['leaf_area_mm2']:.0f} mm²")
    if not m.found:
        print("result                     : no sucker found (see the notes)")
    if "figure" in result:
        print(f"figure                     : {result['figure']}")
    return code

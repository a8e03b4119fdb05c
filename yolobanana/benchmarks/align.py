"""Benchmark of :func:`yolobanana.camera.align_depth_to_color` (``yolobanana bench align``).

Two cases, medians of ``repeats`` runs each:

1. the real D435 recording (640x480 depth -> 640x480 colour), against librealsense's ``rs.align`` on
   the same frame, the two calls interleaved in one loop so they see the same machine load; needs
   pyrealsense2 (the ``dev`` extra) and the recording, and is skipped with a note otherwise;
2. a synthetic D435-like frame, 848x480 depth -> 1280x720 colour (the size a D435i streams), with
   the compiled kernel and with the numpy reference.
"""

from __future__ import annotations

import datetime as dt
import importlib.util
import sys
import time
from pathlib import Path

import numpy as np

from ..camera import Extrinsics, Intrinsics, align_depth_to_color, depth_z_to_color_z
from .common import BenchResult, machine, median_ms, timed

BAG = Path("librealsense-d435") / "single_depth_color_640x480.bag"

# A D435i at 848x480 depth / 1280x720 colour, with the depth -> colour extrinsics of the D435 in the
# real recording (its rotation is ~0.85 degrees, its baseline offset 14.3 mm).
D435_DEPTH = Intrinsics(848, 480, 426.0, 426.0, 424.6, 241.3)
D435_COLOR = Intrinsics(1280, 720, 912.4, 912.7, 639.9, 358.8)
D435_EXTRINSICS = Extrinsics(
    [[0.99986332654953, -0.010310042649507523, 0.012925871647894382],
     [0.01030866801738739, 0.9999468326568604, 0.00017303005733992904],
     [-0.01292696874588728, -3.9757887861924246e-05, 0.9999164342880249]],
    [14.311314560472965, 0.602306448854506, 0.610804243478924],
)


def synthetic_d435_depth(seed: int = 0) -> np.ndarray:
    """An 848x480 D435-like raw depth frame (mm units): a wall at 4 m, the ground, a few objects at
    0.6-2.5 m, stereo noise growing with z², a left invalid band, holes."""
    rng = np.random.default_rng(seed)
    h, w = D435_DEPTH.shape
    rays = D435_DEPTH.rays()
    x, y = rays[..., 0], rays[..., 1]
    z = np.full((h, w), 4000.0)
    ground = np.where(y > 0.02, 900.0 / np.maximum(y, 1e-6), np.inf)  # camera 0.9 m above the ground
    z = np.minimum(z, ground)
    for cx, cy, r, dist in rng.uniform([-0.7, -0.4, 0.08, 600], [0.7, 0.3, 0.25, 2500], (6, 4)):
        inside = (x - cx) ** 2 + (y - cy) ** 2 < r**2
        bulge = dist - 0.3 * dist * np.sqrt(np.clip(r**2 - (x - cx) ** 2 - (y - cy) ** 2, 0, None))
        z = np.where(inside & (bulge < z), bulge, z)
    z = z + rng.normal(0.0, 1.0, z.shape) * z**2 * 0.08 / (D435_DEPTH.fx * 50.0)
    depth = np.clip(np.rint(z), 0, 65535).astype(np.uint16)
    depth[:, :56] = 0  # the left invalid band of a D4xx
    depth[rng.random(depth.shape) < 0.05] = 0
    return depth


def _real_case(data: Path | None, repeats: int, log) -> dict:
    bag = None if data is None else Path(data) / BAG
    if importlib.util.find_spec("pyrealsense2") is None:
        return {"skipped": "pyrealsense2 not installed (pip install 'yolobanana[dev]')"}
    if bag is None or not bag.is_file():
        return {"skipped": f"recording not found: {bag}"}
    from .realsense import playback

    with playback(bag) as (rec, rs_align):
        args = (rec.depth, rec.depth_intrinsics, rec.color_intrinsics, rec.depth_to_color, rec.depth_scale)
        ours = align_depth_to_color(*args)
        rs_align()
        log(f"bench align: real recording, {repeats} interleaved runs of ours and rs.align")
        ours_wall, ours_cpu, rs_wall, rs_cpu = [], [], [], []
        for _ in range(repeats):  # interleaved: both see the same load
            wall, cpu = timed(lambda: align_depth_to_color(*args), 1)
            ours_wall += wall
            ours_cpu += cpu
            wall, cpu = timed(rs_align, 1)
            rs_wall += wall
            rs_cpu += cpu
        theirs = depth_z_to_color_z(rec.rs_aligned, rec.color_intrinsics, rec.depth_to_color, rec.depth_scale)
    shared = (ours > 0) & (theirs > 0)
    err_mm = np.abs(ours[shared].astype(float) - theirs[shared]) * rec.depth_scale * 1000.0
    return {
        "ours_ms": median_ms(ours_wall),
        "rs_align_ms": median_ms(rs_wall),
        "ratio": median_ms(ours_wall) / median_ms(rs_wall),
        "ours_cpu_ms": median_ms(ours_cpu),
        "rs_align_cpu_ms": median_ms(rs_cpu),
        "cpu_ratio": median_ms(ours_cpu) / median_ms(rs_cpu),
        "coverage_ratio": float((ours > 0).sum() / max((theirs > 0).sum(), 1)),
        "within_2mm": float((err_mm <= 2.0).mean()) if shared.any() else float("nan"),
        "size": "{}x{} -> {}x{}".format(*rec.depth.shape[::-1], *rec.rs_aligned.shape[::-1]),
    }


def run(repeats: int = 30, data: Path | None = None, log=None) -> BenchResult:
    """Run both cases; ``data`` is the real-data folder (``.../shared/data/real``)."""
    log = log or (lambda msg: print(msg, file=sys.stderr))
    repeats = max(int(repeats), 1)
    depth = synthetic_d435_depth()
    args = (depth, D435_DEPTH, D435_COLOR, D435_EXTRINSICS)
    compiled = importlib.util.find_spec("numba") is not None
    start = time.perf_counter()
    align_depth_to_color(*args)  # first call: numba import + cached kernel load (or compile)
    first_s = time.perf_counter() - start
    real = _real_case(data, repeats, log)
    log(f"bench align: synthetic 848x480 -> 1280x720, {repeats} runs")
    synth_wall, synth_cpu = timed(lambda: align_depth_to_color(*args), repeats)
    numpy_runs = max(3, repeats // 6)
    numpy_ms = median_ms(timed(lambda: align_depth_to_color(*args, backend="numpy"), numpy_runs)[1])
    backend = "numba" if compiled else "numpy"
    summary = {"backend": backend, "repeats": repeats, "first_call_s": first_s, "real": real,
               "synthetic": {"ours_ms": median_ms(synth_wall), "ours_cpu_ms": median_ms(synth_cpu),
                             "numpy_cpu_ms": numpy_ms, "numpy_runs": numpy_runs,
                             "size": "848x480 -> 1280x720"}}
    return BenchResult("align", _markdown(summary), summary)


def _markdown(s: dict) -> str:
    real, syn = s["real"], s["synthetic"]
    lines = [
        "## Depth-to-colour alignment",
        "",
        f"Command: `yolobanana bench align` (or `python bench/align.py`), {s['repeats']} runs per timing, "
        f"medians of wall-clock time and (in brackets) of the calling thread's CPU time; both kernels run "
        f"on one thread. Machine: {machine()}. Date: {dt.date.today().isoformat()}. Where other jobs "
        "share the machine, wall times include waiting for the CPU; the ratios come from one interleaved "
        "loop, and the CPU times are the cost without the waiting.",
        "",
        "| case | `align_depth_to_color` | librealsense `rs.align` | ratio | goal |",
        "| --- | --- | --- | --- | --- |",
    ]
    if "skipped" in real:
        lines.append(f"| real D435 recording | skipped: {real['skipped']} | | | ≤ 2× |")
    else:
        lines.append(f"| real D435 recording, {real['size']} | {real['ours_ms']:.2f} ms "
                     f"({real['ours_cpu_ms']:.2f} ms) | {real['rs_align_ms']:.2f} ms "
                     f"({real['rs_align_cpu_ms']:.2f} ms) | {real['ratio']:.2f}× ({real['cpu_ratio']:.2f}×) "
                     "| ≤ 2× |")
    lines.append(f"| synthetic D435-like, {syn['size']} | {syn['ours_ms']:.2f} ms ({syn['ours_cpu_ms']:.2f} ms) "
                 "| — | — | ≤ 15 ms |")
    lines += [
        "",
        f"Backend `{s['backend']}` (compiled kernel, cached on disk); the numpy reference, which gives "
        f"identical images, takes {syn['numpy_cpu_ms']:.0f} ms CPU on the synthetic frame (median of "
        f"{syn['numpy_runs']}). The first call in a process took {s['first_call_s']:.2f} s (numba import "
        "and loading the cached kernel, or compiling it once after an install).",
    ]
    if "skipped" not in real:
        lines += [
            "",
            "Agreement with `rs.align` on the real frame: covered pixels "
            f"{100 * real['coverage_ratio']:.2f} % of rs.align's; {100 * real['within_2mm']:.2f} % of the "
            "pixels both cover within 2 mm of "
            "rs.align's value converted to the colour camera's z (SPEC §4.2: ±5 %, ≥ 98 %).",
        ]
    return "\n".join(lines)

"""Synthetic scene generation throughput: ``yolobanana bench synth`` (SPEC §8: frames per second per worker).

Writes ``frames`` frames (D435i: 848x480 depth, 1280x720 colour, unless ``sensor_scale`` shrinks both
cameras; preset ``train``, seed 0) into a temporary folder, once with 1 worker and once with ``workers``,
timing the whole :func:`~yolobanana.data_synth.writer.write_dataset` call (rendering, noise, PNG/JPEG
writing, labels, COCO JSON) in wall-clock seconds and in CPU seconds of this process and its worker
processes. Also summarises the truth distributions of the rendered frames. Needs open3d (the ``synth``
extra).
"""

from __future__ import annotations

import datetime as dt
import os
import sys
import tempfile
import time
from pathlib import Path

from ..errors import InputError, require
from .common import BenchResult, machine

PRESET, SEED = "train", 0


def _cpu() -> float:
    """CPU seconds (user + system) of this process and of its children that have ended."""
    import resource

    me = resource.getrusage(resource.RUSAGE_SELF)
    kids = resource.getrusage(resource.RUSAGE_CHILDREN)
    return me.ru_utime + me.ru_stime + kids.ru_utime + kids.ru_stime


def _timed(out: Path, frames: int, workers: int, sensor_scale: float) -> tuple[float, float, dict]:
    """(wall seconds, CPU seconds of this process and its worker processes, ``dataset.json``) of one dataset."""
    from ..data_synth.writer import write_dataset

    t0, c0 = time.perf_counter(), _cpu()
    meta = write_dataset(out, frames, SEED, PRESET, workers=workers, sensor_scale=sensor_scale, progress=False)
    return time.perf_counter() - t0, _cpu() - c0, meta


def run(frames: int = 20, workers: int = 2, sensor_scale: float = 1.0, command: str | None = None,
        log=None) -> BenchResult:
    """Time ``frames`` frames with 1 worker and with ``workers`` (2 or more); ``command`` is the command
    line the section records (default: the ``yolobanana bench synth`` one with these options)."""
    log = log or (lambda msg: print(msg, file=sys.stderr))
    if frames < 1:
        raise InputError(f"--frames must be at least 1, got {frames}")
    if workers < 2:
        raise InputError(f"--workers is the count compared with one worker: 2 or more, got {workers}")
    if frames < workers:
        raise InputError(f"--frames must be at least --workers ({workers}) so that every worker renders, "
                         f"got {frames}")
    require("open3d", "synth", "synthetic scenes")
    from ..data_synth.preview import distributions

    if command is None:
        scale = f" --sensor-scale {sensor_scale:g}" if sensor_scale != 1.0 else ""
        command = f"yolobanana bench synth --frames {frames} --workers {workers}{scale}"
    with tempfile.TemporaryDirectory() as tmp:
        log(f"bench synth: {frames} frames with 1 worker")
        one, cpu1, meta = _timed(Path(tmp) / "w1", frames, 1, sensor_scale)
        log(f"bench synth: {frames} frames with {workers} workers")
        many, cpuk, _ = _timed(Path(tmp) / "wk", frames, workers, sensor_scale)
        truth = distributions(Path(tmp) / "w1", range(frames), Path(tmp) / "s.json", Path(tmp) / "s.png")
    fps1, fpsk = frames / one, frames / many
    summary = {
        "command": command, "machine": machine(load=False), "date": dt.date.today().isoformat(),
        "load_end": os.getloadavg()[0], "frames": frames, "workers": workers, "sensor_scale": sensor_scale,
        "depth_size": meta["depth_size"], "color_size": meta["color_size"], "preset": PRESET, "seed": SEED,
        "runs": [
            {"workers": 1, "wall_s": one, "cpu_s": cpu1, "frames_per_s": fps1, "frames_per_s_per_worker": fps1,
             "cpu_s_per_frame": cpu1 / frames},
            {"workers": workers, "wall_s": many, "cpu_s": cpuk, "frames_per_s": fpsk,
             "frames_per_s_per_worker": fpsk / workers, "cpu_s_per_frame": cpuk / frames},
        ],
        "idle_frames_per_s": workers * frames / cpuk,
        "goal_frames_per_s": 4.0,
        "goal_met": fpsk >= 4.0,
        "truth": truth,
    }
    return BenchResult("synth", _markdown(summary), summary)


def _fmt(d: dict | None, unit: str = "", digits: int = 2) -> str:
    if d is None:
        return "-"
    return (
        f"{d['min']:.{digits}f} / {d['p10']:.{digits}f} / {d['median']:.{digits}f} / "
        f"{d['p90']:.{digits}f} / {d['max']:.{digits}f}{unit}"
    )


def _markdown(s: dict) -> str:
    n, k, truth = s["frames"], s["workers"], s["truth"]
    (one, cpu1, fps1), (many, cpuk, fpsk) = ((r["wall_s"], r["cpu_s"], r["frames_per_s"]) for r in s["runs"])
    load = s["load_end"]
    shared = ("the machine was shared, so these are lower bounds of what a quiet machine gives"
              if load > k + 0.5 else "about the load of its own workers")
    (dw, dh), (cw, ch) = s["depth_size"], s["color_size"]
    if s["sensor_scale"] == 1.0:
        frames_are = f"Full-size D435i frames ({dw}×{dh} depth, {cw}×{ch} colour"
    else:
        frames_are = f"Frames at {s['sensor_scale']:g} × the D435i's size ({dw}×{dh} depth, {cw}×{ch} colour"
    return f"""## Synthetic scene generation

`{s["command"]}` — {s["machine"]}, {s["date"]}
(load average at the end {load:.1f}; {shared}). {frames_are},
preset `{s["preset"]}`, seed {s["seed"]}), timing the whole `write_dataset` call (render, sensor noise, \
PNG/JPEG, labels, COCO JSON).

| workers | frames | wall s | frames/s | frames/s/worker | CPU s/frame (all processes) |
| --- | --- | --- | --- | --- | --- |
| 1 | {n} | {one:.1f} | {fps1:.2f} | {fps1:.2f} | {cpu1 / n:.2f} |
| {k} | {n} | {many:.1f} | {fpsk:.2f} | {fpsk / k:.2f} | {cpuk / n:.2f} |

CPU seconds per frame do not depend on what else runs on the machine: on {k} otherwise idle
cores the generator would give about {k * n / cpuk:.2f} frames/s
({n / cpuk:.2f} frames/s/worker; the {k}-worker CPU figure includes starting the
worker processes, which a long run amortises). With 1 worker Open3D casts rays on all cores.

At the measured {fpsk:.2f} frames/s a 2,000-frame training set takes {2000 / fpsk / 60:.0f} min and the
300-frame benchmark set {300 / fpsk / 60:.0f} min; on idle cores about
{2000 * cpuk / n / k / 60:.0f} min and {300 * cpuk / n / k / 60:.0f} min.
The issue's goal (≥ 4 frames/s on 2 workers) is {"met" if s["goal_met"] else "not met"}.

Truth of the target bunch over these {truth["frames"]} frames (min / p10 / median / p90 / max; light
front {truth["light"].get("front", 0)}, back {truth["light"].get("back", 0)}):

| quantity | distribution |
| --- | --- |
| distance (m) | {_fmt(truth["distance_m"])} |
| occlusion (hidden by objects in front, of the part in the image) | {_fmt(truth["occlusion"])} |
| out of frame (1 - in-frame fraction) | {_fmt(truth["out_of_frame"])} |
| stalk occlusion | {_fmt(truth["stalk_occlusion"])} |
| stalk out of frame | {_fmt(truth["stalk_out_of_frame"])} |
| h (mm) | {_fmt(truth["h_mm"], digits=0)} |
| w (mm) | {_fmt(truth["w_mm"], digits=0)} |
| weight (kg) | {_fmt(truth["weight_kg"], digits=1)} |
| fingers | {_fmt(truth["fingers"], digits=0)} |

Labelled objects: {truth["objects"]["bunch_boxes"]} bunch boxes ({truth["objects"]["bunch_ignored"]}
flagged < 20 % visible), {truth["objects"]["stalk_boxes"]} stalk boxes
({truth["objects"]["stalk_ignored"]} flagged).
"""

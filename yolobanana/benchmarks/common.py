"""What every benchmark shares: its result type, timing helpers and a description of the machine."""

from __future__ import annotations

import os
import platform
import statistics
import tempfile
import time
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path


@dataclass
class BenchResult:
    """What a ``yolobanana bench`` target returns: its RESULTS.md section and a JSON summary."""

    section: str
    markdown: str
    summary: dict = field(default_factory=dict)


def timed(fn, repeats: int) -> tuple[list[float], list[float]]:
    """Wall-clock and calling-thread CPU seconds of ``repeats`` calls (both kernels are single-threaded,
    so the CPU time is what they cost, unlike the wall time, free of waiting for other jobs' turns)."""
    wall, cpu = [], []
    for _ in range(repeats):
        start, start_cpu = time.perf_counter(), time.thread_time()
        fn()
        wall.append(time.perf_counter() - start)
        cpu.append(time.thread_time() - start_cpu)
    return wall, cpu


def median_ms(times) -> float:
    return 1000.0 * statistics.median(times)


def machine(load: bool = True) -> str:
    """``"2-core CPU (model name, AVX-512), load average 1.4 at the start"`` (without the load when ``load`` is false).

    The widest vector extension (AVX-512, AVX2) is named because the figures depend on it beyond speed:
    numpy's, numba's and OpenBLAS's kernels round differently on each, and the stem fits of cluttered
    plants end in other minima (``docs/stem/README.md``).
    """
    info: dict[str, str] = {}
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            key, _, value = line.partition(":")
            info.setdefault(key.strip(), value.strip())  # the first processor's entries
    except OSError:
        pass
    model = info.get("model name") or platform.processor() or platform.machine()
    flags = set(info.get("flags", "").split())
    simd = "AVX-512" if "avx512f" in flags else "AVX2" if "avx2" in flags else ""
    now = ""
    if load and hasattr(os, "getloadavg"):
        now = f", load average {os.getloadavg()[0]:.1f} at the start"
    return f"{os.cpu_count()}-core CPU ({model}{', ' + simd if simd else ''}){now}"


def versions(*packages: str) -> str:
    """``"numpy 2.4.6, scipy 1.17.1"``: the installed release of each distribution (``"absent"`` if not installed)."""
    from importlib import metadata

    def one(name: str) -> str:
        try:
            return metadata.version(name)
        except metadata.PackageNotFoundError:
            return "absent"

    return ", ".join(f"{name} {one(name)}" for name in packages)


def interleaved(fns: dict, repeats: int, warmup: int = 3) -> dict[str, list[float]]:
    """Time each callable ``repeats`` times, round-robin, after ``warmup`` untimed calls each."""
    for fn in fns.values():
        for _ in range(warmup):
            fn()
    times = {k: [] for k in fns}
    for _ in range(repeats):
        for k, fn in fns.items():
            start = time.perf_counter()
            fn()
            times[k].append(time.perf_counter() - start)
    return times


@contextmanager
def exported_ap_detectors(ckpt, sides):
    """``{side: Detector}``: the checkpoint exported once (dynamic input) into a temporary folder, run by
    the runtime detector at each side with an AP run's score and NMS IoU (``coco_eval.AP_CONF / AP_IOU``).
    Needs torch (the export); the folder goes when the block ends."""
    from ..coco_eval import AP_CONF, AP_IOU
    from ..detector import Detector
    from ..export.onnx import export_checkpoint

    with tempfile.TemporaryDirectory() as tmp:
        path = export_checkpoint(ckpt, Path(tmp) / "model.onnx", dynamic=True, check=False).path
        yield {side: Detector(path, conf=AP_CONF, iou=AP_IOU, imgsz=side) for side in sides}

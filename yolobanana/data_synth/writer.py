"""Dataset folders in the layout of ``docs/DEVELOPING.md``: frame folders, YOLO labels, COCO JSON, data.yaml.

``write_dataset`` is deterministic per ``(seed, frame index)`` whatever the number of workers (each
frame draws only from :func:`~.frame.frame_rng`), and resumable: a frame whose folder is complete is
skipped. A frame is written into a temporary folder, its training image and label are put in place
(each by an atomic rename), and the frame folder is renamed into ``frames/<id>`` last — so a complete
frame folder implies its image and label exist. The per-split COCO JSON, ``data.yaml`` and
``dataset.json`` are rewritten (atomically) from the frames' ``truth.json`` at the end of each run.

Box conventions: truth boxes are in colour pixels, ``[x1, y1, x2, y2]`` covering pixel centres
``x1 <= u < x2`` (see :mod:`.frame`). The YOLO labels normalise them by the colour image size (so they
hold for the resized training copy); COCO boxes are ``[x, y, w, h]`` in the training copy's pixels.
"""

from __future__ import annotations

import json
import os
import shutil
import sys
import tempfile
from pathlib import Path

import cv2
import numpy as np

from ..atomic import write_bytes
from ..errors import InputError
from .frame import GENERATOR_VERSION, synthesize
from .presets import PRESETS, Preset
from .sensor import DEFAULT_DEPTH_RMS

FRAME_FILES = ("color.png", "depth.png", "calibration.json", "truth.json", "instances.png")
NAMES = ("bunch", "stalk")


def frame_id(index: int) -> str:
    return f"{index:06d}"


def _json_bytes(obj) -> bytes:
    return (json.dumps(obj, indent=1, sort_keys=False) + "\n").encode()


def _png(img: np.ndarray) -> bytes:
    ok, buf = cv2.imencode(".png", img, [cv2.IMWRITE_PNG_COMPRESSION, 1])
    if not ok:  # pragma: no cover - cv2 encodes any uint8/uint16 array
        raise RuntimeError("PNG encoding failed")
    return buf.tobytes()


def train_image_size(color_size: tuple[int, int], imgsz: int) -> tuple[int, int]:
    """Size (w, h) of the training copy: long side ``imgsz``, aspect kept."""
    w, h = color_size
    s = imgsz / max(w, h)
    return int(round(w * s)), int(round(h * s))


def yolo_lines(truth: dict, color_size: tuple[int, int]) -> list[str]:
    """``"cls cx cy w h"`` (normalised) per labelled, not-ignored object of ``truth``."""
    w, h = color_size
    lines = []
    for b in truth["bunches"]:
        for cls, box, ignore in ((0, b["box"], b["ignore"]), (1, b["stalk_box"], b["stalk_ignore"])):
            if box is None or ignore:
                continue
            x1, y1, x2, y2 = box
            lines.append(
                f"{cls} {(x1 + x2) / 2 / w:.6f} {(y1 + y2) / 2 / h:.6f} {(x2 - x1) / w:.6f} {(y2 - y1) / h:.6f}"
            )
    return lines


def frame_complete(out: Path, index: int, split: str) -> bool:
    fid = frame_id(index)
    folder = out / "frames" / fid
    return (
        all((folder / f).is_file() for f in FRAME_FILES)
        and (out / "images" / split / f"{fid}.jpg").is_file()
        and (out / "labels" / split / f"{fid}.txt").is_file()
    )


def write_frame(
    out: Path,
    seed: int,
    index: int,
    preset: Preset,
    imgsz: int,
    sensor_scale: float,
    noise: bool,
    nthreads: int = 0,
    depth_rms: float = DEFAULT_DEPTH_RMS,
) -> dict:
    """Render and write frame ``index``; returns its truth."""
    data = synthesize(seed, index, preset, noise=noise, sensor_scale=sensor_scale, nthreads=nthreads,
                      depth_rms=depth_rms)
    fid = frame_id(index)
    split = preset.split(index)
    frames = out / "frames"
    tmp = Path(tempfile.mkdtemp(dir=frames, prefix=f".{fid}."))
    try:
        (tmp / "color.png").write_bytes(_png(data.color[..., ::-1]))
        (tmp / "depth.png").write_bytes(_png(data.depth))
        (tmp / "instances.png").write_bytes(_png(data.instances))
        (tmp / "calibration.json").write_bytes(_json_bytes(data.calibration))
        (tmp / "truth.json").write_bytes(_json_bytes(data.truth))
        h, w = data.color.shape[:2]
        small = cv2.resize(data.color[..., ::-1], train_image_size((w, h), imgsz), interpolation=cv2.INTER_AREA)
        ok, jpg = cv2.imencode(".jpg", small, [cv2.IMWRITE_JPEG_QUALITY, 95])
        write_bytes(out / "images" / split / f"{fid}.jpg", jpg.tobytes())
        lines = yolo_lines(data.truth, (w, h))
        write_bytes(out / "labels" / split / f"{fid}.txt", ("\n".join(lines) + ("\n" if lines else "")).encode())
        final = frames / fid
        if final.exists():
            shutil.rmtree(final)
        tmp.chmod(frames.stat().st_mode & 0o777)  # mkdtemp's folder is owner-only; give it frames/'s mode
        os.rename(tmp, final)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return data.truth


def coco_split(out: Path, indices: list[int], color_size: tuple[int, int], imgsz: int) -> dict:
    """COCO instances of the frames ``indices`` (read from their truth.json)."""
    tw, th = train_image_size(color_size, imgsz)
    s = tw / color_size[0]
    images, anns = [], []
    for i in indices:
        fid = frame_id(i)
        truth = json.loads((out / "frames" / fid / "truth.json").read_text())
        images.append({"id": i, "file_name": f"{fid}.jpg", "width": tw, "height": th})
        for b in truth["bunches"]:
            for cat, box, ignore, vf in (
                (1, b["box"], b["ignore"], b["visible_fraction"]),
                (2, b["stalk_box"], b["stalk_ignore"], b["stalk_visible_fraction"]),
            ):
                if box is None:
                    continue
                x1, y1, x2, y2 = (v * s for v in box)
                anns.append(
                    {
                        "id": len(anns) + 1,
                        "image_id": i,
                        "category_id": cat,
                        "bbox": [round(x1, 3), round(y1, 3), round(x2 - x1, 3), round(y2 - y1, 3)],
                        "area": round((x2 - x1) * (y2 - y1), 3),
                        "iscrowd": int(ignore),
                        "ignore": int(ignore),
                        "visible_fraction": vf,
                    }
                )
    return {
        "info": {"description": "yolobanana synthetic orchard scenes", "version": GENERATOR_VERSION},
        "images": images,
        "annotations": anns,
        "categories": [{"id": 1, "name": "bunch"}, {"id": 2, "name": "stalk"}],
    }


def _data_yaml(out: Path, preset: Preset) -> str:
    if preset.name == "benchmark":
        splits = "train: images/test  # benchmark set: evaluation only\nval: images/test\ntest: images/test\n"
    else:
        splits = "train: images/train\nval: images/val\n"
    return (
        f"# written by yolobanana synth (preset {preset.name})\npath: {out.resolve()}\n{splits}"
        "names:\n  0: bunch\n  1: stalk\n"
    )


def _worker(job):
    out, seed, index, preset_name, imgsz, sensor_scale, noise, nthreads, depth_rms = job
    write_frame(Path(out), seed, index, PRESETS[preset_name], imgsz, sensor_scale, noise, nthreads, depth_rms)
    return index


def check_options(out: Path, n: int, seed: int, preset: Preset, imgsz: int, sensor_scale: float, noise: bool,
                  depth_rms: float = DEFAULT_DEPTH_RMS):
    """Validate options against an existing dataset in ``out``; raise :class:`InputError`."""
    if not (0.0 <= depth_rms <= 5.0):
        raise InputError(f"--depth-rms must be in [0, 5] (SPEC §4.5's RMS is 1), got {depth_rms}")
    if n < 1:
        raise InputError(f"--n must be at least 1, got {n}")
    if imgsz < 32:
        raise InputError(f"--imgsz must be at least 32, got {imgsz}")
    if not (0.05 <= sensor_scale <= 1.0):
        raise InputError(f"--sensor-scale must be in [0.05, 1], got {sensor_scale}")
    if out.exists() and not out.is_dir():
        raise InputError("output exists and is not a folder", out)
    meta = out / "dataset.json"
    if meta.exists():
        try:
            old = json.loads(meta.read_text())
        except (OSError, ValueError) as exc:
            raise InputError(f"cannot read existing dataset description: {exc}", meta) from None
        want = {
            "preset": preset.name,
            "seed": seed,
            "imgsz": imgsz,
            "sensor_scale": sensor_scale,
            "noise": noise,
            "depth_rms": depth_rms,
            "generator_version": GENERATOR_VERSION,
        }
        # sets written before depth_rms was recorded were made with the default
        have = {"depth_rms": DEFAULT_DEPTH_RMS, **old}
        for key, value in want.items():
            if have.get(key) != value:
                raise InputError(
                    f"existing dataset has {key}={have.get(key)!r}, not {value!r}; "
                    "use another --out or the same options to resume",
                    meta,
                )
    # A set only grows: frames past --n would stay in images/ and labels/, where training reads them,
    # while the annotations and dataset.json left them out.
    frames = out / "frames"
    listed = frames.iterdir() if frames.is_dir() else ()
    beyond = sorted(int(f.name) for f in listed if f.name.isdigit() and int(f.name) >= n)
    if beyond:
        raise InputError(f"holds frames up to {frame_id(beyond[-1])}, more than --n {n}: give --n {beyond[-1] + 1} "
                         "or more (a set only grows), or another --out", out)


def write_dataset(
    out,
    n: int,
    seed: int,
    preset: str = "train",
    *,
    workers: int = 1,
    imgsz: int = 640,
    sensor_scale: float = 1.0,
    noise: bool = True,
    progress: bool = True,
    depth_rms: float = DEFAULT_DEPTH_RMS,
) -> dict:
    """Write (or complete) a dataset of frames ``0 .. n-1``; returns the ``dataset.json`` content.

    ``depth_rms``: the axial depth noise as a multiple of SPEC §4.5's RMS (:class:`~.sensor.DepthNoise`)."""
    out = Path(out)
    if preset not in PRESETS:
        raise InputError(f"unknown preset {preset!r} (choose from {', '.join(PRESETS)})")
    p = PRESETS[preset]
    if workers < 1:
        raise InputError(f"--workers must be at least 1, got {workers}")
    check_options(out, n, seed, p, imgsz, sensor_scale, noise, depth_rms)
    (out / "frames").mkdir(parents=True, exist_ok=True)
    for split in p.splits:
        (out / "images" / split).mkdir(parents=True, exist_ok=True)
        (out / "labels" / split).mkdir(parents=True, exist_ok=True)
    (out / "annotations").mkdir(exist_ok=True)
    for stale in (out / "frames").glob(".*"):  # temp folders of an interrupted run
        shutil.rmtree(stale, ignore_errors=True)
    todo = [i for i in range(n) if not frame_complete(out, i, p.split(i))]
    from tqdm import tqdm

    bar = tqdm(
        total=n,
        initial=n - len(todo),
        desc="synth",
        unit="frame",
        file=sys.stderr,
        disable=not progress,
        dynamic_ncols=True,
    )
    jobs = [(str(out), seed, i, p.name, imgsz, sensor_scale, noise, 0 if workers == 1 else 1, depth_rms)
            for i in todo]
    try:
        if workers == 1 or len(jobs) <= 1:
            for job in jobs:
                _worker(job)
                bar.update(1)
        else:
            import multiprocessing as mp

            with mp.get_context("spawn").Pool(min(workers, len(jobs))) as pool:
                for _ in pool.imap_unordered(_worker, jobs, chunksize=1):
                    bar.update(1)
    finally:
        bar.close()
    color_size = (int(round(1280 * sensor_scale)), int(round(720 * sensor_scale)))
    splits = {s: [i for i in range(n) if p.split(i) == s] for s in p.splits}
    for s, idx in splits.items():
        write_bytes(out / "annotations" / f"{s}.json", _json_bytes(coco_split(out, idx, color_size, imgsz)))
    write_bytes(out / "data.yaml", _data_yaml(out, p).encode())
    meta = {
        "generator": "yolobanana.data_synth",
        "generator_version": GENERATOR_VERSION,
        "preset": p.name,
        "seed": seed,
        "n": n,
        "imgsz": imgsz,
        "sensor_scale": sensor_scale,
        "noise": noise,
        "depth_rms": depth_rms,
        "color_size": list(color_size),
        "depth_size": [int(round(848 * sensor_scale)), int(round(480 * sensor_scale))],
        "names": list(NAMES),
        "splits": {s: [frame_id(i) for i in idx] for s, idx in splits.items()},
    }
    write_bytes(out / "dataset.json", _json_bytes(meta))
    return meta

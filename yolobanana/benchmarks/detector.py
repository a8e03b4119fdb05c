"""Detector latency and end-to-end frame time: ``yolobanana bench detector`` (SPEC §8).

1. ONNX Runtime CPU latency, batch 1, 416×416, of every YOLO-Banana size against the YOLOv4 baseline
   of the same size (random weights; the trained n runs faster than its random twin), runs interleaved so
   both see the same load; medians and the pruning ratio.
2. The cost of the backbone's activation: YOLO-Banana-n with CSPDarknet53's Mish (SPEC §4.3) against
   the same network with each other activation of the family (random weights, interleaved). ONNX
   Runtime fuses ReLU and LeakyReLU into the convolution; Mish stays a chain of element-wise passes.
3. The cost of a fourth head at stride 4 (``yolo-banana-n4``, ``yolo-banana-l4``) against the
   three-scale model of the same size (random weights, interleaved).
4. End-to-end frame time with the shipped detector (or a YOLO-Banana-n export when none ships) on a
   frame folder with aligned depth (decode, detect, measure, weight) and on one with raw depth
   (the same plus alignment), against the detector alone; and per frame of a short aligned sequence,
   with and without reading the next frame ahead; and the detector with mirror test-time
   augmentation (``--tta``: the frame and its mirror in one batch of two).

Needs the ``train`` extra for part 1 (the models are built and exported here).
"""

from __future__ import annotations

import datetime as dt
import json
import shutil
import tempfile
from pathlib import Path

import cv2
import numpy as np

from ..boxes import STALK
from .common import BenchResult, interleaved, machine, median_ms

SIZES = ("n", "s", "m", "l")
IMGSZ = 416
SEQUENCE = 8  # frames in the timed `yolobanana run`-style stream
DEMO_FRAME = "00_raw_000003"  # the end-to-end frame: a raw-depth frame set whose target bunch is wholly in view


def _timed_export(model, path: Path, what: str, log):
    """Export ``model`` to ``path`` (static 416×416, no parity check) and return a call that runs it once."""
    from ..export.onnx import export_onnx

    log(f"bench detector: exporting {what}")
    export_onnx(model, path, config=model.config.to_dict(), strides=model.config.strides,
                imgsz=IMGSZ, dynamic=False, check=False)
    return _runner(path)


def _runner(path: Path):
    """A call that runs the exported model at ``path`` once on a fixed random 416×416 input."""
    from ..detector import Detector

    det = Detector(path)
    blob = np.random.default_rng(0).random((1, 3, IMGSZ, IMGSZ), dtype=np.float32)
    return lambda: det.raw(blob)


def _latency_table(repeats: int, folder: Path, log) -> list[dict]:
    from ..models import build
    from ..models.summary import count_params

    rows = []
    for size in SIZES:
        dets, params = {}, {}
        for family in ("yolo-banana", "yolov4"):
            name = f"{family}-{size}"
            model = build(name).eval()
            params[family] = count_params(model)
            dets[family] = _timed_export(model, folder / f"{name}.onnx", name, log)
        log(f"bench detector: timing yolo-banana-{size} and yolov4-{size}, {repeats} interleaved runs")
        t = interleaved(dets, repeats)
        banana, v4 = median_ms(t["yolo-banana"]), median_ms(t["yolov4"])
        rows.append({"size": size, "yolo_banana_ms": banana, "yolov4_ms": v4, "ratio": banana / v4,
                     "yolo_banana_params_m": params["yolo-banana"] / 1e6, "yolov4_params_m": params["yolov4"] / 1e6})
    return rows


def _four_scale_table(repeats: int, folder: Path, log) -> list[dict]:
    from ..models import build

    rows = []
    for size in ("n", "l"):
        names = (f"yolo-banana-{size}", f"yolo-banana-{size}4")
        # The three-scale model is already exported when the latency table ran in this folder: time that file.
        dets = {name: _runner(folder / f"{name}.onnx") if (folder / f"{name}.onnx").is_file()
                else _timed_export(build(name).eval(), folder / f"{name}.onnx", name, log) for name in names}
        log(f"bench detector: timing {' and '.join(names)}, {repeats} interleaved runs")
        ms = {name: median_ms(t) for name, t in interleaved(dets, repeats).items()}
        rows.append({"size": size, "three_ms": ms[names[0]], "four_ms": ms[names[1]],
                     "ratio": ms[names[1]] / ms[names[0]]})
    return rows


def _activation_table(repeats: int, folder: Path, log) -> list[dict]:
    from dataclasses import replace

    from ..models.config import ACTIVATIONS
    from ..models.yolo import config_for, from_config

    base = config_for("yolo-banana-n")
    dets = {}
    for act in (base.activation, *(a for a in ACTIVATIONS if a != base.activation)):
        model = from_config(replace(base, activation=act)).eval()
        dets[act] = _timed_export(model, folder / f"yolo-banana-n-{act}.onnx",
                                  f"yolo-banana-n with a {act} backbone", log)
    log(f"bench detector: timing {len(dets)} backbone activations, {repeats} interleaved runs")
    ms = {act: median_ms(v) for act, v in interleaved(dets, repeats).items()}
    return [{"activation": act, "ms": m, "ratio": m / ms[base.activation], "spec": act == base.activation}
            for act, m in ms.items()]


def _l_activation_table(repeats: int, folder: Path, log, size: str = "l") -> list[dict]:
    """YOLO-Banana-``size`` against YOLOv4-``size``, both with each of the specified and the LeakyReLU
    backbone: the four models interleaved in one run, so that every ratio between them holds. The
    specified pair, already exported when the latency table ran in this folder, is timed from its files."""
    from dataclasses import replace

    from ..models.yolo import config_for, from_config

    spec = config_for(f"yolo-banana-{size}").activation
    dets = {}
    for act in (spec, "leaky"):
        for family in ("yolo-banana", "yolov4"):
            exported = folder / f"{family}-{size}.onnx"
            if act == spec and exported.is_file():
                dets[(family, act)] = _runner(exported)
                continue
            cfg = replace(config_for(f"{family}-{size}"), activation=act)
            path = folder / f"{family}-{size}-{act}-backbone.onnx"
            dets[(family, act)] = _timed_export(from_config(cfg).eval(), path, f"{family}-{size} with a {act} backbone",
                                                log)
    log(f"bench detector: timing yolo-banana-{size} and yolov4-{size} by backbone activation, {repeats} interleaved "
        "runs")
    ms = {key: median_ms(v) for key, v in interleaved(dets, repeats).items()}
    return [{"size": size, "activation": act, "spec": act == spec, "yolo_banana_ms": ms[("yolo-banana", act)],
             "yolov4_ms": ms[("yolov4", act)], "ratio": ms[("yolo-banana", act)] / ms[("yolov4", act)],
             "ratio_to_specified_yolov4": ms[("yolo-banana", act)] / ms[("yolov4", spec)]} for act in (spec, "leaky")]


def _frame_folders(folder: Path) -> tuple[Path, Path]:
    """A raw-depth frame folder (the first demo frame: its target bunch is in view, so it is sized and its
    stalk located) and an aligned copy of it written into ``folder``."""
    from ..commands.demo import demo_dir
    from ..frames import load_frame

    raw = demo_dir() / DEMO_FRAME
    frame = load_frame(raw)
    aligned = folder / "aligned_frame"
    aligned.mkdir(parents=True, exist_ok=True)
    color = next(p for p in raw.iterdir() if p.stem == "color")
    shutil.copyfile(color, aligned / color.name)  # the same colour file, so only the depth differs
    cv2.imwrite(str(aligned / "depth.png"), frame.depth)
    calib = {"aligned": True, "depth_scale": frame.depth_scale, "color_intrinsics": frame.intrinsics.to_dict()}
    (aligned / "calibration.json").write_text(json.dumps(calib))
    return raw, aligned


def _end_to_end(model: Path, repeats: int, folder: Path, log) -> dict:
    from .. import png
    from ..camera import align_depth_to_color
    from ..frames import Calibration, load_frame, load_frames, read_color, read_depth
    from ..pipeline import Pipeline
    from ..prefetch import prefetch
    from ..stalk_box import kept_tightened

    pipe = Pipeline.default(model, stalk_conf=0.0)  # every paired stalk measured: the frame's every stage runs
    mirrored = Pipeline.default(model, tta=True).detector
    raw, aligned = _frame_folders(folder)
    frame = load_frame(aligned)
    color_png = folder / "color.png"  # the frame's colour image as a PNG, as OpenCV writes one
    cv2.imwrite(str(color_png), cv2.cvtColor(frame.color, cv2.COLOR_RGB2BGR))
    cal = Calibration.load(raw / "calibration.json")
    raw_depth = read_depth(raw / "depth.png")
    align_args = (raw_depth, cal.depth_intrinsics, cal.color_intrinsics, cal.depth_to_color, cal.depth_scale)
    sequence = folder / "sequence"
    for i in range(SEQUENCE):  # a frame set of copies of the aligned frame, as `yolobanana run` reads one
        shutil.copytree(aligned, sequence / f"{i:03d}")

    def stream(depth: int) -> None:
        for item in prefetch(load_frames(sequence), depth=depth):
            pipe.run(item)

    def with_opencv_png(job):  # the depth PNGs decoded by OpenCV, as before yolobanana.png's decoder
        def timed():
            png.ENABLED = False
            try:
                job()
            finally:
                png.ENABLED = True
        return timed

    blob, _ = pipe.detector.preprocess(frame.color)
    square = np.random.default_rng(0).random((1, 3, IMGSZ, IMGSZ), dtype=np.float32)
    stalks = kept_tightened(frame.depth_mm, [d for d in pipe.detect(frame) if d.cls == STALK], pipe.detector.iou)[0]
    refine = {} if pipe.refiner is None else {
        "refiner": lambda: pipe.refiner.refine(frame.color, frame.depth_mm, stalks, pipe.detector.iou)}
    log(f"bench detector: end-to-end with {model.name}, {repeats} interleaved runs")
    t = interleaved({
        **refine,
        "network_square": lambda: pipe.detector.raw(square),
        "network": lambda: pipe.detector.raw(blob),
        "detector": lambda: pipe.detector(frame.color),
        "detector_tta": lambda: mirrored(frame.color),
        "e2e_aligned": lambda: pipe.run(load_frame(aligned)),
        "e2e_raw": lambda: pipe.run(load_frame(raw)),
        "load_aligned": lambda: load_frame(aligned),
        "load_aligned_opencv": with_opencv_png(lambda: load_frame(aligned)),
        "color_png": lambda: read_color(color_png),
        "color_png_opencv": with_opencv_png(lambda: read_color(color_png)),
        "load_raw": lambda: load_frame(raw),
        "alignment": lambda: align_depth_to_color(*align_args),
        "sequence": lambda: stream(0),
        "sequence_read_ahead": lambda: stream(1),
        "sequence_read_ahead_opencv": with_opencv_png(lambda: stream(1)),
    }, repeats)
    out = {k: median_ms(v) for k, v in t.items()}
    out["measured"] = sum(b["status"] == "ok" for b in pipe.run(frame)["bunches"])  # sized, weighed, stalk located
    # the fastest run of each stage: its work without interference (the medians are what is reported)
    out["fastest"] = {k: 1e3 * min(v) for k, v in t.items()}
    for key in ("sequence", "sequence_read_ahead", "sequence_read_ahead_opencv"):
        out[key] /= SEQUENCE  # per frame
        out["fastest"][key] /= SEQUENCE
    out["model"] = model.name
    out["refined_stalks"] = len(stalks) if pipe.refiner is not None else None
    out["frame"] = f"{frame.color.shape[1]}x{frame.color.shape[0]} colour, raw depth 848x480"
    out["input"] = f"{blob.shape[3]}x{blob.shape[2]}"
    out["alignment_ms"] = out.pop("alignment")
    out["e2e_aligned_over_detector"] = out["e2e_aligned"] / out["detector"]
    out["sequence_read_ahead_over_detector"] = out["sequence_read_ahead"] / out["detector"]
    out["alignment_share_raw"] = out["alignment_ms"] / out["e2e_raw"]
    out["tta_over_detector"] = out["detector_tta"] / out["detector"]
    return out


def run(repeats: int = 20, data: Path | None = None, log=None) -> BenchResult:
    from ..pipeline import shipped_model_path

    log = log or (lambda msg: None)
    where = machine()
    with tempfile.TemporaryDirectory(prefix="yolobanana-bench-") as tmp:
        folder = Path(tmp)
        rows = _latency_table(repeats, folder, log)
        activations = _activation_table(repeats, folder, log)
        four = _four_scale_table(repeats, folder, log)
        l_activation = _l_activation_table(max(repeats // 2, 1), folder, log)
        shipped = shipped_model_path()
        model = shipped if shipped.is_file() else folder / "yolo-banana-n.onnx"
        e2e = _end_to_end(model, max(repeats, 20), folder, log)
    summary = {"machine": where, "date": dt.date.today().isoformat(), "repeats": repeats,
               "imgsz": IMGSZ, "latency": rows, "activations": activations, "four_scale": four,
               "l_activation": l_activation, "end_to_end": e2e, "shipped_model": shipped.is_file()}
    return BenchResult("detector", _markdown(summary), summary)


def _markdown(s: dict) -> str:
    e = s["end_to_end"]
    lines = [
        "## Detector latency and end-to-end frame time",
        "",
        f"Command: `yolobanana bench detector` (= `python bench/detector.py`). Machine: {s['machine']}. "
        f"Date: {s['date']}. ONNX Runtime CPU, batch 1, {s['imgsz']}×{s['imgsz']}, default threads, "
        f"spinning off; medians of {s['repeats']} runs, the two models of a row interleaved. Random weights "
        "(the trained, shipped n: see its network-only row below).",
        "",
        "| size | YOLO-Banana (ms) | YOLOv4 (ms) | ratio | YOLO-Banana params (M) | YOLOv4 params (M) |",
        "| --- | ---: | ---: | ---: | ---: | ---: |",
    ]
    for r in s["latency"]:
        lines.append(f"| {r['size']} | {r['yolo_banana_ms']:.1f} | {r['yolov4_ms']:.1f} | {r['ratio']:.2f} | "
                     f"{r['yolo_banana_params_m']:.2f} | {r['yolov4_params_m']:.2f} |")
    lines += _activation_lines(s)
    lines += _four_scale_lines(s)
    lines += _l_activation_lines(s)
    lines += _noise_lines(s)
    slower_png = (" (the aligned frame's 1280×720 depth PNG decodes slower than the raw 848×480 one, so the two "
                  "loads differ by less than the alignment)" if e["load_raw"] - e["load_aligned"] < e["alignment_ms"]
                  else "")
    which = "the shipped detector" if s["shipped_model"] else "an untrained YOLO-Banana-n export (no model shipped)"
    lines += [
        "",
        f"End to end on the first demo frame (`{DEMO_FRAME}`, {e['frame']}; bunches sized, weighed and with "
        f"their stalk located: {e.get('measured', '?')}) with {which} (`{e['model']}`), medians:",
        "",
        "| stage | ms |",
        "| --- | ---: |",
        f"| network only, {IMGSZ}×{IMGSZ} input (the latency goal's) | {e['network_square']:.1f} |",
        f"| network only, this frame's letterbox ({e['input'].replace('x', '×')}) | {e['network']:.1f} |",
        f"| detector alone (letterbox + network + NMS) | {e['detector']:.1f} |",
        f"| detector with mirror TTA (`--tta`: frame and mirror in one batch, fused) | {e['detector_tta']:.1f} |",
        *([f"| stalk refiner ({e['refined_stalks']} stalk box{'es' if e['refined_stalks'] != 1 else ''}: crops, "
           f"network, NMS) | {e['refiner']:.1f} |"] if e.get("refined_stalks") is not None else []),
        f"| frame load, aligned depth (PNG decode) | {e['load_aligned']:.1f} |",
        *([f"| the same, the depth PNG decoded by OpenCV (as before 2026-12-22) | {e['load_aligned_opencv']:.1f} |",
           f"| the frame's colour image written as a PNG by OpenCV, decoded / by OpenCV | "
           f"{e['color_png']:.1f} / {e['color_png_opencv']:.1f} |"] if "load_aligned_opencv" in e else []),
        f"| frame load, raw depth (PNG decode + alignment) | {e['load_raw']:.1f} |",
        f"| alignment alone (848×480 → 1280×720) | {e['alignment_ms']:.1f} |",
        f"| end to end, aligned input (load, detect, measure, weight) | {e['e2e_aligned']:.1f} |",
        f"| end to end, raw input | {e['e2e_raw']:.1f} |",
        f"| per frame of a {SEQUENCE}-frame aligned sequence, one after the other | {e['sequence']:.1f} |",
        f"| per frame of the same sequence, next frame read ahead (as `yolobanana run` does) | "
        f"{e['sequence_read_ahead']:.1f} |",
        *([f"| the same, the depth PNGs decoded by OpenCV (as before 2026-12-22) | "
           f"{e['sequence_read_ahead_opencv']:.1f} |"] if "sequence_read_ahead_opencv" in e else []),
        "",
        ("The model's input is dynamic, so a 16:9 frame runs at its letterbox, not padded to a square."
         if e["input"] != f"{IMGSZ}x{IMGSZ}" else f"The model's input is fixed at {IMGSZ}×{IMGSZ}."),
        "",
        f"End-to-end on aligned input / detector alone: **{e['e2e_aligned_over_detector']:.2f}×** for one frame, "
        f"**{e['sequence_read_ahead_over_detector']:.2f}×** per frame of a sequence read ahead. "
        f"On raw frame folders the alignment takes {e['alignment_ms']:.1f} ms, "
        f"{100 * e['alignment_share_raw']:.0f} % of the frame time{slower_png}. "
        f"Mirror TTA takes {e['tta_over_detector']:.2f}× the detector alone.",
        *([f"Decoding the depth PNG with `yolobanana.png` (libdeflate and a compiled unfilter) rather than "
           f"OpenCV takes the aligned frame's load to {e['load_aligned'] / e['load_aligned_opencv']:.2f}× and "
           f"the frame read ahead to {e['sequence_read_ahead'] / e['sequence_read_ahead_opencv']:.2f}× of "
           f"their time with OpenCV's decoder, in the same run, and a colour PNG's decode to "
           f"{e['color_png'] / e['color_png_opencv']:.2f}×."] if "load_aligned_opencv" in e else []),
    ]
    return "\n".join(lines)


def _activation_lines(s: dict) -> list[str]:
    if not s.get("activations"):
        return []
    lines = [
        "",
        f"Backbone activation of YOLO-Banana-n, same network otherwise (neck LeakyReLU), {s['imgsz']}×{s['imgsz']}, "
        "random weights, interleaved; ONNX Runtime fuses ReLU and LeakyReLU into the convolution, "
        "while Mish (SPEC §4.3, CSPDarknet53) runs as element-wise passes of its own:",
        "",
        "| backbone activation | ms | ratio to the specified one |",
        "| --- | ---: | ---: |",
    ]
    for r in s["activations"]:
        name = _activation_name(r)
        lines.append(f"| {name} | {r['ms']:.1f} | {r['ratio']:.2f} |")
    return lines


def _four_scale_lines(s: dict) -> list[str]:
    if not s.get("four_scale"):
        return []
    lines = [
        "",
        f"A fourth head at stride 4 (for small objects such as distant stalks), {s['imgsz']}×{s['imgsz']}, random "
        "weights, interleaved:",
        "",
        "| size | three scales (ms) | four scales (ms) | ratio |",
        "| --- | ---: | ---: | ---: |",
    ]
    for r in s["four_scale"]:
        lines.append(f"| {r['size']} / {r['size']}4 | {r['three_ms']:.1f} | {r['four_ms']:.1f} | {r['ratio']:.2f} |")
    return lines


def _activation_name(row: dict) -> str:
    return f"{row['activation']} (specified, shipped)" if row["spec"] else row["activation"]


def _l_activation_lines(s: dict) -> list[str]:
    rows = s.get("l_activation")
    if not rows:
        return []
    size = rows[0]["size"]
    lines = [
        "",
        f"YOLO-Banana-{size} against YOLOv4-{size} with the same backbone activation (the issue's ratio), "
        f"{s['imgsz']}×{s['imgsz']}, random weights, the four models interleaved:",
        "",
        f"| backbone activation | YOLO-Banana-{size} (ms) | YOLOv4-{size} (ms) | ratio |",
        "| --- | ---: | ---: | ---: |",
    ]
    for r in rows:
        name = _activation_name(r)
        lines.append(f"| {name} | {r['yolo_banana_ms']:.1f} | {r['yolov4_ms']:.1f} | {r['ratio']:.2f} |")
    other = next(r for r in rows if not r["spec"])
    lines += ["", f"YOLO-Banana-{size} with a {other['activation']} backbone against YOLOv4-{size} as specified: "
                  f"{other['ratio_to_specified_yolov4']:.2f}."]
    return lines


def _noise_lines(s: dict) -> list[str]:
    """The same network (YOLO-Banana-n, Mish, 416×416) timed in each table: their spread is the machine's noise."""
    seen = [r["yolo_banana_ms"] for r in s["latency"] if r["size"] == "n"]
    seen += [r["ms"] for r in s.get("activations") or [] if r["spec"]]
    seen += [r["three_ms"] for r in s.get("four_scale") or [] if r["size"] == "n"]
    if len(seen) < 2:
        return []
    return ["", f"YOLO-Banana-n, random weights, was timed in {len(seen)} of these tables: "
                f"{', '.join(f'{v:.1f}' for v in seen)} ms. The spread comes from the machine's load and from the "
                "model each is interleaved with, so compare the ratios within a table, not milliseconds across tables."]

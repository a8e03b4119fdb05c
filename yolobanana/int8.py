"""INT8 copies of an exported detector: ONNX Runtime's static quantisation, calibrated on synthetic frames.

``yolobanana quantize MODEL.onnx --calib DIR --out MODEL_INT8.onnx`` (and ``bench/quantize.py``, which
times the layouts). Per-channel INT8 weights and UINT8 activations, calibrated on the training
images of a ``yolobanana synth`` folder prepared exactly as the runtime detector feeds them to the
network. The quantised file keeps the model's metadata, so :class:`~yolobanana.detector.Detector` and
``yolobanana run --model`` load it as they load the float one.

What it gains depends on the backbone's activation (``docs/speed.md``). A convolution followed by
LeakyReLU becomes one integer kernel; Mish's element-wise passes stay in float, with a conversion on
each side. On the 2-core AVX-512 machine the shipped Mish model ran in 0.80–0.92× of its float time,
the LeakyReLU candidate in 0.59–0.69× (``bench/RESULTS.md``, section int8; the candidate's README).
The default layout leaves the three detection-head convolutions in float: quantised, the box offsets
they output moved a thin stalk box's edges enough to cost 2–3 points of stalk AP50, and in float they
cost no measurable time (``candidates/yolo-banana-n-leaky2/README.md``, "INT8 heads").

Needs ONNX Runtime and the ``onnx`` package (the ``int8`` extra, also in ``train``); not torch.
"""

from __future__ import annotations

import os
import tempfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .atomic import atomic_path
from .errors import InputError, require

LAYOUTS = {
    "QDQ, all operators": dict(quant_format="QDQ", op_types_to_quantize=None),
    "QDQ, convolutions only": dict(quant_format="QDQ", op_types_to_quantize=["Conv"]),
    "QOperator, convolutions only": dict(quant_format="QOperator", op_types_to_quantize=["Conv"]),
    # the neck's activation (and a LeakyReLU backbone's) in INT8 too, so no conversion back to float between them
    "QOperator, convolutions and LeakyReLU": dict(quant_format="QOperator", op_types_to_quantize=["Conv", "LeakyRelu"]),
    # the same with the three 1×1 detection-head convolutions left in float: their outputs are the box
    # offsets, and in INT8 those moved each edge of a stalk box by about 1.6 px at 1280×720
    "QOperator, convolutions and LeakyReLU, heads in float": dict(
        quant_format="QOperator", op_types_to_quantize=["Conv", "LeakyRelu"], float_heads=True),
}
#: The layout ``yolobanana quantize`` writes. On the LeakyReLU candidate it ran as fast as any (its
#: heads cost nothing measurable) and lost the least stalk AP50 against the float model
#: (``candidates/yolo-banana-n-leaky2/README.md``, "INT8 heads").
DEFAULT_LAYOUT = "QOperator, convolutions and LeakyReLU, heads in float"
#: Name prefix of the detection heads' convolutions in an export of :mod:`yolobanana.models`.
HEAD_PREFIX = "/head/"
#: Score a detection needs to count in :func:`drift` (the runtime's default ``conf``).
DRIFT_CONF = 0.25


def layout_spec(layout: str) -> dict:
    """The quantiser's arguments for a key of :data:`LAYOUTS` (an :class:`InputError` for another name)."""
    if layout not in LAYOUTS:
        raise InputError(f"unknown INT8 layout {layout!r}; one of: {', '.join(map(repr, LAYOUTS))}")
    return LAYOUTS[layout]


def calibration_inputs(detector, folder: str | os.PathLike, split: str, count: int) -> list[np.ndarray]:
    """The first ``count`` images of ``folder/images/<split>`` (a ``yolobanana synth`` folder) as
    ``detector`` (a runtime :class:`~yolobanana.detector.Detector`) feeds them to its network."""
    import cv2

    images = Path(folder) / "images" / split
    files = sorted(images.glob("*.jpg"))[:count] if images.is_dir() else []
    if len(files) < count:
        found = f"{len(files)} image{'' if len(files) == 1 else 's'}"
        which = "calibration images, --frames" if split == "train" else "held-out images, --held-out"
        raise InputError(f"{found} in images/{split}, {count} needed ({which}) from a folder written by "
                         "'yolobanana synth'", folder)
    out = []
    for f in files:
        image = cv2.imread(str(f))
        if image is None:
            raise InputError("not a readable image", f)
        out.append(detector.preprocess(cv2.cvtColor(image, cv2.COLOR_BGR2RGB))[0])
    return out


def prepare(model: str | os.PathLike, folder: str | os.PathLike) -> Path:
    """ONNX Runtime's pre-quantisation pass (shape inference, graph clean-up) of ``model``, into ``folder``."""
    require("onnx", "int8", "INT8 quantisation")
    from onnxruntime.quantization.shape_inference import quant_pre_process

    pre = Path(folder) / "preprocessed.onnx"
    quant_pre_process(str(model), str(pre), skip_symbolic_shape=True)
    return pre


def head_convolutions(model: str | os.PathLike) -> list[str]:
    """Names of the detection heads' convolution nodes in an exported detector (an :class:`InputError`
    when it has none: not an export of :mod:`yolobanana.models`)."""
    import onnx

    heads = [n.name for n in onnx.load(str(model), load_external_data=False).graph.node
             if n.op_type == "Conv" and n.name.startswith(HEAD_PREFIX)]
    if not heads:
        raise InputError(f"no detection-head convolutions (nodes named {HEAD_PREFIX}...) to keep in float", model)
    return heads


def quantize(prepared: str | os.PathLike, out: str | os.PathLike, calib: list[np.ndarray],
             layout: str = DEFAULT_LAYOUT) -> Path:
    """An INT8 copy of a model from :func:`prepare`, at ``out``, calibrated on ``calib`` (network inputs);
    ``layout``: a key of :data:`LAYOUTS`."""
    require("onnx", "int8", "INT8 quantisation")
    from onnxruntime.quantization import CalibrationDataReader, QuantFormat, QuantType, quantize_static

    spec = layout_spec(layout)

    class Reader(CalibrationDataReader):
        def __init__(self):
            self._it = iter(calib)

        def get_next(self):
            blob = next(self._it, None)
            return None if blob is None else {"images": blob}

    keep_float = head_convolutions(prepared) if spec.get("float_heads") else None
    quantize_static(str(prepared), str(out), Reader(), quant_format=getattr(QuantFormat, spec["quant_format"]),
                    op_types_to_quantize=spec["op_types_to_quantize"], per_channel=True,
                    activation_type=QuantType.QUInt8, weight_type=QuantType.QInt8, nodes_to_exclude=keep_float)
    return Path(out)


def drift(ref, other, held_out: list[np.ndarray], conf: float = DRIFT_CONF) -> tuple[float, float]:
    """Max |Δ score| over all predictions, and the share of float detections (score ≥ ``conf``) that the
    INT8 model also scores ≥ ``conf`` (score = objectness × class probability; NaN when the float model
    detects nothing there, so that there is nothing to keep)."""
    worst, kept, total = 0.0, 0, 0
    for blob in held_out:
        a, b = ref.raw(blob)[0], other.raw(blob)[0]
        sa = a[:, 4:5] * a[:, 5:]
        sb = b[:, 4:5] * b[:, 5:]
        worst = max(worst, float(np.abs(sa - sb).max()))
        hit = sa >= conf
        total += int(hit.sum())
        kept += int((sb[hit] >= conf).sum())
    return worst, kept / total if total else float("nan")


@dataclass(frozen=True)
class Int8Report:
    """What :func:`quantize_detector` wrote and how far its scores moved from the float model's."""

    path: Path
    layout: str
    calib_images: int
    held_out_images: int
    max_drift: float
    kept: float


def quantize_detector(model: str | os.PathLike, out: str | os.PathLike, calib_dir: str | os.PathLike, *,
                      frames: int = 32, held_out: int = 16, layout: str = DEFAULT_LAYOUT) -> Int8Report:
    """Quantise the exported detector ``model`` into ``out`` (written atomically), calibrated on the first
    ``frames`` training images of ``calib_dir``, and score its drift on ``held_out`` validation images."""
    from .detector import Detector

    require("onnx", "int8", "INT8 quantisation")
    if frames < 1 or held_out < 0:
        raise InputError(f"need at least one calibration image and no negative held-out count, got {frames} "
                         f"and {held_out}")
    layout_spec(layout)  # an unknown layout fails before any work
    ref = Detector(model)
    if ref.has_nms:
        raise InputError("this model ends in NMS (exported with --nms); quantise the export without it, whose "
                         "raw predictions the drift check reads", model)
    calib = calibration_inputs(ref, calib_dir, "train", frames)
    check = calibration_inputs(ref, calib_dir, "val", held_out) if held_out else []
    out = Path(out)
    with atomic_path(out, suffix=".onnx") as partial, tempfile.TemporaryDirectory(prefix="yolobanana-int8-") as tmp:
        quantize(prepare(model, tmp), partial, calib, layout)
        worst, kept = drift(ref, Detector(partial), check) if check else (float("nan"), float("nan"))
    return Int8Report(out, layout, len(calib), len(check), worst, kept)

"""Torch-free YOLO-Banana detector on ONNX Runtime (SPEC §4.3, runtime side).

The ONNX file is one written by ``yolobanana export``: input ``images`` float32 NCHW RGB in 0–1, output
``output0`` of shape ``(B, N, 5 + nc)`` holding ``cx, cy, w, h`` in input pixels, then the objectness
and the per-class probabilities (sigmoid already applied); or, exported with ``--nms``, an output
``detections`` of shape ``(K, 7)``: ``batch, x1, y1, x2, y2, score, class``. Its metadata props carry
``yolobanana`` (format version), ``names``, ``stride``, ``imgsz``, ``config`` and ``metrics`` as JSON.

Pre-processing letterboxes the colour image into the network input (aspect kept, grey 114 padding),
post-processing filters by score, runs class-wise NMS with OpenCV's ``cv2.dnn.NMSBoxesBatched`` and maps
the boxes back to the original image's pixels.
"""

from __future__ import annotations

import json
import os
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np

from .boxes import CLASS_NAMES, Detection, clip_boxes
from .errors import InputError, path_argument

FORMAT_VERSION = "1"
PAD_VALUE = 114


@dataclass(frozen=True)
class Detections:
    """Detections of one image.

    ``boxes``: (K, 4) float32 ``xyxy`` in original image pixels; ``scores``: (K,) float32 in 0–1;
    ``classes``: (K,) int64 (0 = bunch, 1 = stalk).
    """

    boxes: np.ndarray
    scores: np.ndarray
    classes: np.ndarray
    names: tuple[str, ...] = CLASS_NAMES

    def __len__(self) -> int:
        return int(self.boxes.shape[0])

    def as_detections(self) -> list[Detection]:
        """One :class:`~yolobanana.boxes.Detection` per box (the measurement's input), in score order."""
        return [Detection(int(c), tuple(float(v) for v in b), float(s))
                for b, s, c in zip(self.boxes, self.scores, self.classes, strict=True)]

    def as_list(self) -> list[dict]:
        """The BOXES.json layout: ``[{"cls": "bunch", "xyxy": [...], "score": s}, ...]``."""
        return [
            {"cls": self.names[int(c)], "xyxy": [float(v) for v in b], "score": float(s)}
            for b, s, c in zip(self.boxes, self.scores, self.classes, strict=True)
        ]


@dataclass(frozen=True)
class Letterbox:
    """How an image was fitted into the network input: ``input = original * ratio + (pad_x, pad_y)``."""

    ratio: float
    pad_x: float
    pad_y: float
    shape: tuple[int, int] = field(default=(0, 0))  # network input (height, width)

    def to_original(self, boxes: np.ndarray, width: int, height: int) -> np.ndarray:
        """Map (K, 4) ``xyxy`` boxes from input pixels back to the original image, clipped to it."""
        out = boxes.astype(np.float32, copy=True)
        out[:, [0, 2]] = (out[:, [0, 2]] - self.pad_x) / self.ratio
        out[:, [1, 3]] = (out[:, [1, 3]] - self.pad_y) / self.ratio
        return clip_boxes(out, width, height).astype(np.float32)


def letterbox(image: np.ndarray, size: tuple[int, int], stride: int = 32, auto: bool = False):
    """Resize ``image`` (H, W, 3) uint8 to fit ``size`` = (height, width), keeping its aspect, and pad.

    With ``auto`` the padding is only what makes each side a multiple of ``stride`` (for models with
    dynamic spatial input); otherwise the output is exactly ``size``. Returns ``(padded, Letterbox)``.

    A large reduction is done as halvings (2×2 box averages) while the target fits in half the image,
    then one area resize: for a 1280×720 frame that is the training images' path (1280×720 → 640×360
    JPEG → 416), and 2.3× faster than one area resize from 1280×720 (1.8 against 4.2 ms on the 2-core
    machine, 2026-12-18).
    """
    h0, w0 = image.shape[:2]
    ratio = min(size[0] / h0, size[1] / w0)
    new_w, new_h = max(1, round(w0 * ratio)), max(1, round(h0 * ratio))  # a sliver keeps one pixel row
    if auto:
        out_h = int(np.ceil(new_h / stride) * stride)
        out_w = int(np.ceil(new_w / stride) * stride)
    else:
        out_h, out_w = size
    resized = image
    while new_w <= resized.shape[1] // 2 and new_h <= resized.shape[0] // 2:  # exact 2x box filters first
        resized = cv2.resize(resized, (resized.shape[1] // 2, resized.shape[0] // 2), interpolation=cv2.INTER_AREA)
    if (new_w, new_h) != resized.shape[1::-1]:
        resized = cv2.resize(resized, (new_w, new_h), interpolation=cv2.INTER_AREA if ratio < 1 else cv2.INTER_LINEAR)
    pad_x, pad_y = (out_w - new_w) / 2, (out_h - new_h) / 2
    left, top = int(round(pad_x - 0.1)), int(round(pad_y - 0.1))
    padded = cv2.copyMakeBorder(
        resized, top, out_h - new_h - top, left, out_w - new_w - left, cv2.BORDER_CONSTANT,
        value=(PAD_VALUE,) * 3,
    )
    return padded, Letterbox(ratio, float(left), float(top), (out_h, out_w))


def nms(boxes: np.ndarray, scores: np.ndarray, classes: np.ndarray, conf: float, iou: float,
        max_det: int = 300) -> np.ndarray:
    """Class-wise NMS through ``cv2.dnn.NMSBoxesBatched``; returns kept indices, best score first."""
    if len(boxes) == 0:
        return np.zeros(0, dtype=np.int64)
    xywh = np.column_stack([boxes[:, :2], boxes[:, 2:] - boxes[:, :2]]).astype(np.float64)
    keep = cv2.dnn.NMSBoxesBatched(xywh.tolist(), scores.astype(float).tolist(),
                                   classes.astype(int).tolist(), conf, iou)
    keep = np.asarray(keep, dtype=np.int64).reshape(-1)
    keep = keep[np.argsort(-scores[keep], kind="stable")]
    return keep[:max_det]


#: The runtime detector's default NMS IoU threshold (``yolobanana run --iou``).
NMS_IOU = 0.45
#: Mirror test-time augmentation (``Detector(tta=True)``): boxes of the two views at least this IoU with
#: a kept box are averaged into it.
FUSE_IOU = 0.55


def mirror_boxes(boxes: np.ndarray, width: float) -> np.ndarray:
    """``xyxy`` boxes found in a horizontally mirrored image of ``width`` pixels, in the original's pixels."""
    out = np.array(boxes, dtype=np.float32, copy=True).reshape(-1, 4)
    out[:, [0, 2]] = width - out[:, [2, 0]]
    return out


def fuse_views(boxes: np.ndarray, scores: np.ndarray, classes: np.ndarray, iou: float, max_det: int = 300,
               fuse_iou: float = FUSE_IOU) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Fuse the detections of several views of one image (each view already through its own NMS; all in
    the image's pixels, concatenated).

    Class-wise NMS at ``iou`` over all of them picks the kept boxes, best score first; each kept box is
    replaced by the score-weighted mean of the same-class boxes with IoU ≥ ``fuse_iou`` to it (itself
    and, usually, its twin from the other view) and keeps its own score, so score thresholds mean what
    they mean for one view. Returns ``(boxes, scores, classes)``.
    """
    from .boxes import box_iou

    boxes = np.asarray(boxes, dtype=np.float32).reshape(-1, 4)
    scores = np.asarray(scores, dtype=np.float32).reshape(-1)
    classes = np.asarray(classes, dtype=np.int64).reshape(-1)
    keep = nms(boxes, scores, classes, 0.0, iou, max_det)
    if len(keep) == 0:
        return boxes[:0], scores[:0], classes[:0]
    near = box_iou(boxes[keep].astype(np.float64), boxes.astype(np.float64)) >= fuse_iou
    weights = (near & (classes[keep][:, None] == classes[None, :])) * scores[None, :].astype(np.float64)
    fused = (weights @ boxes.astype(np.float64)) / weights.sum(axis=1, keepdims=True)
    return fused.astype(np.float32), scores[keep], classes[keep]


def decode(raw: np.ndarray, conf: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(N, 5 + nc) raw predictions -> ``xyxy`` boxes, scores ``obj · p(cls)`` and best classes ≥ ``conf``."""
    cls_prob = raw[:, 5:]
    classes = cls_prob.argmax(axis=1)
    scores = raw[:, 4] * cls_prob[np.arange(len(raw)), classes]
    sel = scores >= conf
    cx, cy, w, h = raw[sel, 0], raw[sel, 1], raw[sel, 2], raw[sel, 3]
    boxes = np.column_stack([cx - w / 2, cy - h / 2, cx + w / 2, cy + h / 2]).astype(np.float32)
    return boxes, scores[sel].astype(np.float32), classes[sel].astype(np.int64)


def session_options(threads: int | None = None, spinning: bool = False):
    """ONNX Runtime session options as every yolobanana session uses them: ``threads`` intra-op threads
    (``None``: ONNX Runtime's default, one per core), thread spinning off unless ``spinning`` (spinning
    threads take the CPU that decoding the next frame needs: ``docs/speed.md``), warnings quiet."""
    import onnxruntime as ort

    options = ort.SessionOptions()
    spin = "1" if spinning else "0"
    options.add_session_config_entry("session.intra_op.allow_spinning", spin)
    options.add_session_config_entry("session.inter_op.allow_spinning", spin)
    if threads:
        options.intra_op_num_threads = int(threads)
    options.log_severity_level = 3
    return options


def open_session(path: Path, threads: int | None = None, spinning: bool = False):
    """An ONNX Runtime CPU session on ``path`` (:func:`session_options`); ``InputError`` when the file is
    missing or ONNX Runtime cannot read it, with the first line of its message."""
    import onnxruntime as ort

    if not path.is_file():
        raise InputError("model file not found", path)
    try:
        return ort.InferenceSession(str(path), session_options(threads, spinning), providers=["CPUExecutionProvider"])
    except Exception as exc:  # onnxruntime raises its own exception types for unreadable models
        first = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
        raise InputError(f"not a readable ONNX model ({first[:160]})", path) from None


#: The runtimes a :class:`Detector` can run its network on.
ENGINES = ("onnxruntime", "opencv")


def opencv_net(path: Path, threads: int | None = None):
    """OpenCV's DNN module on ``path`` (OpenCV 5 or newer: 4.x cannot read a graph with a dynamic input
    side); ``InputError`` for an older OpenCV or a model it cannot read. ``threads`` sets OpenCV's thread
    count, which is process-wide."""
    import cv2

    if int(cv2.__version__.split(".")[0]) < 5:
        raise InputError(f"the opencv engine needs OpenCV 5 or newer, this is OpenCV {cv2.__version__} "
                         "(pip install -U opencv-python-headless, or use --engine onnxruntime)", path)
    if threads:
        cv2.setNumThreads(int(threads))
    try:
        return cv2.dnn.readNetFromONNX(str(path))
    except cv2.error as exc:
        lines = [line for line in str(exc).splitlines() if line.strip()]
        raise InputError(f"OpenCV cannot read this model ({(lines[-1] if lines else 'cv2.error').strip()[:160]})",
                         path) from None


def _json_prop(props: dict, key: str, path: Path):
    try:
        return json.loads(props[key])
    except KeyError:
        raise InputError(f"not a yolobanana detector: metadata '{key}' missing", path) from None
    except json.JSONDecodeError:
        raise InputError(f"metadata '{key}' is not valid JSON", path) from None


class BakedNmsError(InputError):
    """A model with NMS in its graph asked for a score threshold or NMS IoU it cannot give."""


class Detector:
    """YOLO-Banana on an ONNX Runtime CPU session (or OpenCV's DNN module).

    ``threads``: intra-op threads (``None`` = ONNX Runtime's default). ``spinning``: let those threads
    busy-wait between operators instead of sleeping. It is off by default, so that the session shares
    the cores with the frame decoding that ``yolobanana run`` does meanwhile (and with torch). Turned on
    on the 2-core machine, the detector alone took 0.79–0.88× the time, but a sequence read ahead took
    1.00–1.07× (``docs/speed.md``): use it where nothing else runs beside the detector.

    ``conf`` and ``iou`` are the score and NMS-IoU thresholds. ``imgsz`` overrides the inference side
    stored in the model's metadata (a multiple of its stride; only for a model exported with a dynamic
    input): larger finds thin stalks better and costs time. ``tta``: mirror test-time augmentation, the
    image and its mirror in one batch of two, their detections fused (:func:`fuse_views`): more stalks
    found, for about 1.7× the detector's time (``bench/RESULTS.md``, section detector).

    ``engine="opencv"`` runs the network on OpenCV's DNN module (OpenCV ≥ 5) instead; the metadata and the
    inputs are still read through ONNX Runtime. OpenCV fuses Mish into the convolutions when the model
    keeps torch's form of it (``yolobanana export --native-mish``, :data:`~yolobanana.pipeline.NATIVE_MISH_MODEL_NAME`):
    then the shipped network takes about 0.6–0.7× of ONNX Runtime's time, with outputs within 2e-4
    (``bench/RESULTS.md``, section runtimes). On a model in the form ONNX Runtime runs best it is no faster.
    ``threads`` then sets OpenCV's own thread count (process-wide); ``spinning`` plays no part.
    """

    def __init__(self, path: str | os.PathLike, *, conf: float = 0.25, iou: float = NMS_IOU,
                 threads: int | None = None, max_det: int = 300, imgsz: int | None = None, tta: bool = False,
                 spinning: bool = False, engine: str = "onnxruntime"):
        self.path = path_argument(path, "Detector")
        if not self.path.is_file():
            raise InputError("model file not found", self.path)
        if not 0 <= conf <= 1:
            raise InputError(f"the score threshold (conf) must lie in [0, 1], got {conf}")
        if not 0 <= iou <= 1:
            raise InputError(f"the NMS IoU threshold (iou) must lie in [0, 1], got {iou}")
        if threads is not None and threads < 1:
            raise InputError(f"threads must be 1 or more (unset: the runtime's default), got {threads}")
        if engine not in ENGINES:
            raise InputError(f"engine must be one of {', '.join(ENGINES)}, got {engine!r}")
        self.engine = engine
        self.session = open_session(self.path, threads, spinning)
        props = self.session.get_modelmeta().custom_metadata_map
        if props.get("yolobanana") != FORMAT_VERSION:
            raise InputError("not a yolobanana detector: metadata 'yolobanana' missing or of another "
                             "version (export it with 'yolobanana export')", self.path)
        names = _json_prop(props, "names", self.path)
        self.names = tuple(names[str(i)] for i in range(len(names)))
        self.stride = int(max(_json_prop(props, "stride", self.path)))
        size = _json_prop(props, "imgsz", self.path)
        self.imgsz = (int(size[0]), int(size[1])) if isinstance(size, list) else (int(size),) * 2
        self.config = _json_prop(props, "config", self.path)
        self.metrics = json.loads(props.get("metrics", "{}"))
        self.has_nms = props.get("nms", "false") == "true"
        self.mish = props.get("mish", "exp")  # how the file writes Mish (yolobanana export --native-mish)
        inputs = self.session.get_inputs()
        if len(inputs) != 1 or inputs[0].name != "images" or len(inputs[0].shape) != 4 \
                or inputs[0].shape[1] != 3:
            raise InputError("the model's input must be 'images' of shape (B, 3, H, W)", self.path)
        self.dynamic = not all(isinstance(d, int) for d in inputs[0].shape[2:])
        if imgsz is not None:
            self.imgsz = self._checked_imgsz(imgsz)
        self.output = "detections" if self.has_nms else "output0"
        if self.output not in {o.name for o in self.session.get_outputs()}:
            raise InputError(f"the model has no output '{self.output}'", self.path)
        self.conf, self.iou, self.max_det = float(conf), float(iou), int(max_det)
        if self.has_nms:
            self._check_baked_nms(props)
        if tta and self.has_nms:
            raise InputError("mirror TTA fuses the raw detections of two views; this model was exported "
                             "with --nms (export it without)", self.path)
        self.tta = bool(tta)
        self._net = None
        if engine == "opencv":
            if self.has_nms:
                raise InputError("the opencv engine runs models exported without --nms", self.path)
            self._net = opencv_net(self.path, threads)

    def _check_baked_nms(self, props) -> None:
        """Refuse (:class:`BakedNmsError`) a ``conf`` below, or an ``iou`` other than, the ones NMS in the
        graph ran with (files from before they were recorded are not checked): they would be ignored."""
        baked = json.loads(props.get("nms_settings", "null"))
        if not isinstance(baked, dict):
            return
        if self.conf < baked["conf"] or abs(self.iou - baked["iou"]) > 1e-9:
            raise BakedNmsError(
                f"NMS is in this model's graph, exported with --conf {baked['conf']:g} --iou {baked['iou']:g}: "
                f"a conf (--conf) of {self.conf:g} with an NMS IoU (--iou) of {self.iou:g} needs a model exported "
                f"without --nms, or with --nms --conf {self.conf:g} --iou {self.iou:g} (a higher conf than the "
                "export's is fine)", self.path)

    def _checked_imgsz(self, imgsz) -> tuple[int, int]:
        if isinstance(imgsz, bool) or not isinstance(imgsz, (int, np.integer)) or imgsz <= 0 \
                or imgsz % self.stride:
            raise InputError(f"imgsz must be a positive multiple of the model's stride {self.stride}, "
                             f"got {imgsz!r}", self.path)
        if not self.dynamic and (int(imgsz),) * 2 != self.imgsz:
            raise InputError(f"this model was exported for a fixed {self.imgsz[0]}x{self.imgsz[1]} input; "
                             "export it with --dynamic to run at another size", self.path)
        return int(imgsz), int(imgsz)

    def preprocess(self, image: np.ndarray) -> tuple[np.ndarray, Letterbox]:
        """(H, W, 3) uint8 RGB -> (1, 3, h, w) float32 0–1 network input and its letterbox."""
        if image.ndim != 3 or image.shape[2] != 3 or image.dtype != np.uint8:
            raise ValueError(f"expected an (H, W, 3) uint8 RGB image, got {image.shape} {image.dtype}")
        padded, lb = letterbox(image, self.imgsz, self.stride, auto=self.dynamic)
        blob = np.ascontiguousarray(padded.transpose(2, 0, 1)[None], dtype=np.float32)
        blob *= 1.0 / 255.0
        return blob, lb

    def raw(self, blob: np.ndarray) -> np.ndarray:
        """Run the network on a prepared ``(B, 3, h, w)`` float32 blob; returns its main output."""
        if self._net is not None:
            self._net.setInput(blob)
            return self._net.forward(self.output)
        return self.session.run([self.output], {"images": blob})[0]

    def __call__(self, image: np.ndarray) -> Detections:
        """Detect bunches and stalks in one (H, W, 3) uint8 RGB image."""
        blob, lb = self.preprocess(image)
        if self.tta:
            return self._mirrored(image, blob, lb)
        out = self.raw(blob)
        if self.has_nms:
            out = out[(out[:, 0] == 0) & (out[:, 5] >= self.conf)]
            boxes, scores, classes = out[:, 1:5], out[:, 5], out[:, 6].astype(np.int64)
            order = np.argsort(-scores, kind="stable")[: self.max_det]
            boxes, scores, classes = boxes[order], scores[order], classes[order]
        else:
            boxes, scores, classes = self._view(out[0])
        return self._detections(image, lb, boxes, scores, classes)

    def _view(self, raw: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """One image's raw predictions decoded and through class-wise NMS (network input pixels)."""
        boxes, scores, classes = decode(raw, self.conf)
        keep = nms(boxes, scores, classes, self.conf, self.iou, self.max_det)
        return boxes[keep], scores[keep], classes[keep]

    def _detections(self, image: np.ndarray, lb: Letterbox, boxes, scores, classes) -> Detections:
        h, w = image.shape[:2]
        return Detections(lb.to_original(boxes, w, h), scores.astype(np.float32), classes, self.names)

    def _mirrored(self, image: np.ndarray, blob: np.ndarray, lb: Letterbox) -> Detections:
        """The image and its mirror in one batch, each view through NMS, the views fused."""
        out = self.raw(np.concatenate([blob, blob[..., ::-1]]))
        (b0, s0, c0), (b1, s1, c1) = self._view(out[0]), self._view(out[1])
        fused = fuse_views(np.concatenate([b0, mirror_boxes(b1, blob.shape[3])]), np.concatenate([s0, s1]),
                           np.concatenate([c0, c1]), self.iou, self.max_det)
        return self._detections(image, lb, *fused)

"""A second look at each stalk box: a small network that redraws it from a crop of colour and depth.

*An addition to seed 002's pipeline.* A stalk box is 5–15 px wide at the detector's 416 px input, so an
edge off by a pixel or two fails the IoU 0.5 that AP50 asks for; the depth-fitted sides of
:mod:`yolobanana.stalk_box` win back some of that, not most. The refiner sees the stalk at the frame's
full resolution instead: a window around the box (:func:`crop_window`, 2.5× its width and 1.5× its
height, plus a margin), resampled to a fixed 48 × 96 crop of five channels (RGB, the depth relative to
the stalk's depth, and where depth is valid: :func:`stalk_crop`). From it, the network (trained on
synthetic frames by ``yolobanana train-refiner``, :mod:`yolobanana.train.refiner`) outputs how far each
edge should move, in units of the window, and how well the redrawn box will match the stalk (its IoU
with the truth, predicted). The pipeline moves the edges and scores each stalk by
``sqrt(detector score × predicted IoU)``, then runs the detector's NMS again, and does it all a second
time from the redrawn boxes (:data:`PASSES`, :meth:`StalkRefiner.refine`).

The ONNX file is one ``yolobanana train-refiner`` exported: input ``crops`` (N, 5, H, W) float32, output
``refined`` (N, 5): the four edge moves, then the predicted IoU (0–1). Its metadata prop
``yolobanana_refiner`` holds the format version and the crop's geometry as JSON. This module is
torch-free.
"""

from __future__ import annotations

import json
import os
from dataclasses import asdict, dataclass
from pathlib import Path

import cv2
import numpy as np

from .boxes import STALK, Detection, clip_boxes
from .detector import NMS_IOU, open_session
from .errors import InputError, path_argument
from .stalk import stalk_depth
from .stalk_box import kept_tightened, nms_kept

FORMAT_VERSION = "1"
METADATA_KEY = "yolobanana_refiner"
#: The pipeline's stalk score: the detector's score and the predicted IoU, each to this power.
SCORE_BLEND = 0.5
#: How often the pipeline redraws a stalk box, each pass from the last one's box. Chosen on a selection
#: set that is not the benchmark (``val_q``: 180 frames, generator seed 7; 2026-12-20): stalk AP50 with
#: the pipeline's boxes 77.2 % after one pass, 81.2 % after two, 82.8 % after three, 81.7 % after four.
#: Two take most of the gain; each pass costs about 1 ms per stalk box on the 2-core CPU.
PASSES = 2
CHANNELS = 5


@dataclass(frozen=True)
class CropGeometry:
    """Where the crop around a box lies and how it is sampled (stored in the refiner's metadata).

    The window is centred on the box, ``width_scale × w + pad_px`` wide and ``height_scale × h + pad_px``
    tall (colour pixels), resampled to ``out_w × out_h``. Depth enters as ``(d − z_s) / max(depth_unit_mm,
    depth_unit_rel × z_s)``, clipped to ``±depth_clip``, 0 where depth is missing."""

    width_scale: float = 2.5
    height_scale: float = 1.5
    pad_px: float = 16.0
    out_w: int = 48
    out_h: int = 96
    depth_unit_mm: float = 100.0
    depth_unit_rel: float = 0.05
    depth_clip: float = 3.0


#: The geometry every refiner so far was trained with.
DEFAULT_GEOMETRY = CropGeometry()

def crop_window(box, geometry: CropGeometry = DEFAULT_GEOMETRY) -> tuple[float, float, float, float]:
    """``(x0, y0, width, height)`` of the window around ``box`` (xyxy, colour pixels)."""
    x1, y1, x2, y2 = (float(v) for v in box)
    w = geometry.width_scale * (x2 - x1) + geometry.pad_px
    h = geometry.height_scale * (y2 - y1) + geometry.pad_px
    return 0.5 * (x1 + x2) - 0.5 * w, 0.5 * (y1 + y2) - 0.5 * h, w, h


def to_window(box, ref, geometry: CropGeometry = DEFAULT_GEOMETRY) -> np.ndarray:
    """``box`` (xyxy, colour pixels) in the coordinates of ``ref``'s window, each axis 0–1 across it."""
    x0, y0, w, h = crop_window(ref, geometry)
    x1, y1, x2, y2 = (float(v) for v in box)
    return np.array([(x1 - x0) / w, (y1 - y0) / h, (x2 - x0) / w, (y2 - y0) / h], dtype=np.float32)


def from_window(t, ref, geometry: CropGeometry = DEFAULT_GEOMETRY) -> tuple[float, float, float, float]:
    """The inverse of :func:`to_window`: window coordinates ``t`` of ``ref``'s window in colour pixels."""
    x0, y0, w, h = crop_window(ref, geometry)
    return (float(x0 + t[0] * w), float(y0 + t[1] * h), float(x0 + t[2] * w), float(y0 + t[3] * h))


def crop_depth_mm(depth_mm: np.ndarray, box) -> float:
    """The stalk depth the crop is read relative to: :func:`~yolobanana.stalk.stalk_depth`, or the
    median valid depth in the box when that finds none; NaN when the box has no depth at all."""
    z = stalk_depth(depth_mm, tuple(float(v) for v in box))
    if not isinstance(z, str):
        return float(z.z_mm)
    height, width = depth_mm.shape
    x1, y1, x2, y2 = box
    cols = slice(int(np.clip(np.floor(x1), 0, width - 1)), int(np.clip(np.ceil(x2), 1, width)))
    rows = slice(int(np.clip(np.floor(y1), 0, height - 1)), int(np.clip(np.ceil(y2), 1, height)))
    patch = depth_mm[rows, cols]
    valid = patch[patch > 0]
    return float(np.median(valid)) if valid.size else float("nan")


def stalk_crop(color: np.ndarray, depth_mm: np.ndarray, box, z_mm: float | None = None,
               geometry: CropGeometry = DEFAULT_GEOMETRY) -> np.ndarray:
    """The refiner's input for one box: (5, out_h, out_w) float32 — RGB in −0.5…0.5, depth relative to
    ``z_mm`` (:func:`crop_depth_mm` when not given; zeros when NaN), and 1 where depth is valid. Parts of
    the window outside the image read as black with no depth. ``color`` is RGB uint8, ``depth_mm`` is
    aligned to it."""
    z = crop_depth_mm(depth_mm, box) if z_mm is None else float(z_mm)
    x0, y0, w, h = crop_window(box, geometry)
    sx, sy = geometry.out_w / w, geometry.out_h / h
    affine = np.array([[sx, 0.0, -x0 * sx], [0.0, sy, -y0 * sy]], dtype=np.float32)
    size = (geometry.out_w, geometry.out_h)
    rgb = cv2.warpAffine(color, affine, size, flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT,
                         borderValue=(0, 0, 0))
    depth = cv2.warpAffine(np.ascontiguousarray(depth_mm, dtype=np.float32), affine, size,
                           flags=cv2.INTER_NEAREST, borderMode=cv2.BORDER_CONSTANT, borderValue=0)
    valid = depth > 0
    out = np.empty((CHANNELS, geometry.out_h, geometry.out_w), dtype=np.float32)
    out[:3] = rgb.transpose(2, 0, 1) / np.float32(255.0) - np.float32(0.5)
    if np.isfinite(z):
        unit = max(geometry.depth_unit_mm, geometry.depth_unit_rel * z)
        out[3] = np.clip((depth - z) / unit, -geometry.depth_clip, geometry.depth_clip)
        out[3][~valid] = 0.0
    else:
        out[3] = 0.0
    out[4] = valid
    return out


def apply_moves(boxes, moves: np.ndarray, geometry: CropGeometry = DEFAULT_GEOMETRY) -> list[tuple]:
    """Each box (xyxy) with its edges moved by ``moves`` (N, 4), in units of its window."""
    return [from_window(to_window(b, b, geometry) + m, b, geometry) for b, m in zip(boxes, moves, strict=True)]


def blended_score(score: float, quality: float) -> float:
    """The pipeline's stalk score from the detector's score and the refiner's predicted IoU."""
    return float((max(score, 0.0) * max(quality, 0.0)) ** SCORE_BLEND)


class StalkRefiner:
    """The refiner network on an ONNX Runtime CPU session (``threads``, spinning as the detector's)."""

    def __init__(self, path: str | os.PathLike, *, threads: int | None = None, spinning: bool = False,
                 passes: int = PASSES):
        if isinstance(passes, bool) or not isinstance(passes, int) or passes < 1:
            raise InputError(f"the stalk refiner's passes must be a whole number of 1 or more, got {passes!r}")
        self.passes = passes
        self.path = path_argument(path, "StalkRefiner")
        if not self.path.is_file():
            raise InputError("stalk refiner file not found", self.path)
        self.session = open_session(self.path, threads, spinning)
        props = self.session.get_modelmeta().custom_metadata_map
        try:
            meta = json.loads(props[METADATA_KEY])
        except (KeyError, json.JSONDecodeError):
            raise InputError(f"not a yolobanana stalk refiner: metadata '{METADATA_KEY}' missing or not JSON "
                             "(make one with 'yolobanana train-refiner')", self.path) from None
        if meta.get("version") != FORMAT_VERSION:
            raise InputError(f"stalk refiner format {meta.get('version')!r}, this yolobanana reads "
                             f"{FORMAT_VERSION!r}", self.path)
        try:
            self.geometry = CropGeometry(**meta["geometry"])
        except (KeyError, TypeError) as exc:
            raise InputError(f"the refiner's crop geometry is unreadable ({exc})", self.path) from None
        inputs = self.session.get_inputs()
        if len(inputs) != 1 or inputs[0].name != "crops" or list(inputs[0].shape[1:]) != \
                [CHANNELS, self.geometry.out_h, self.geometry.out_w]:
            raise InputError(f"the refiner's input must be 'crops' of shape (N, {CHANNELS}, "
                             f"{self.geometry.out_h}, {self.geometry.out_w})", self.path)
        self.metrics = meta.get("metrics", {})
        #: For a refiner of ``yolobanana merge-refiners``: its two parts (file, SHA-256, metrics); else None.
        self.parts = meta.get("parts")

    def predict(self, crops: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``(moves (N, 4), predicted IoU (N,))`` for a batch of :func:`stalk_crop` s."""
        if len(crops) == 0:
            return np.zeros((0, 4), np.float32), np.zeros(0, np.float32)
        out = self.session.run(["refined"], {"crops": np.ascontiguousarray(crops, dtype=np.float32)})[0]
        return out[:, :4], out[:, 4]

    def refine(self, color: np.ndarray, depth_mm: np.ndarray, stalks, iou: float = NMS_IOU
               ) -> tuple[list[Detection], list[int]]:
        """Redraw each stalk detection (``xyxy`` and ``score``; colour pixels) and rescore it
        (:func:`blended_score`), then NMS at ``iou``; :attr:`passes` times, each pass starting from the
        last one's boxes and scores. Returns the kept :class:`~yolobanana.boxes.Detection` s and their
        indices in ``stalks``, in input order."""
        kept, index = list(stalks), list(range(len(stalks)))
        for _ in range(self.passes):
            kept, step = self._refine_once(color, depth_mm, kept, iou)
            index = [index[k] for k in step]
        return kept, index

    def _refine_once(self, color, depth_mm, stalks, iou) -> tuple[list[Detection], list[int]]:
        if not stalks:
            return [], []
        boxes = [tuple(float(v) for v in d.xyxy) for d in stalks]
        crops = np.stack([stalk_crop(color, depth_mm, b, geometry=self.geometry) for b in boxes])
        moves, quality = self.predict(crops)
        height, width = depth_mm.shape
        redrawn = []
        for d, box, q in zip(stalks, apply_moves(boxes, moves, self.geometry), quality, strict=True):
            # clipped to the image, as the detector clips its boxes: an edge moved past the border frames nothing
            box = tuple(float(v) for v in clip_boxes(box, width, height))
            x1, y1, x2, y2 = box
            if not (x2 > x1 and y2 > y1):  # a collapsed box keeps the one it came from
                box = tuple(float(v) for v in d.xyxy)
            redrawn.append(Detection(STALK, box, blended_score(float(d.score), float(q))))
        return nms_kept(redrawn, iou)


def geometry_json(geometry: CropGeometry = DEFAULT_GEOMETRY, **extra) -> str:
    """The metadata prop :class:`StalkRefiner` reads, for the exporter."""
    return json.dumps({"version": FORMAT_VERSION, "geometry": asdict(geometry), **extra})


def shipped_refiner_path() -> Path:
    """Where the package keeps its trained stalk refiner."""
    return Path(__file__).parent / "assets" / "models" / "stalk-refiner.onnx"


def load_stalk_refiner(path: str | os.PathLike | None = None, *, threads: int | None = None,
                       passes: int | None = None) -> StalkRefiner:
    """The refiner at ``path``, or the shipped one (an ``InputError`` that names ``--refiner`` and
    ``--no-refiner`` when the installation lacks it), run ``passes`` times (``None``: :data:`PASSES`)."""
    resolved = shipped_refiner_path() if path is None else path_argument(path, "the stalk refiner")
    if path is None and not resolved.is_file():
        raise InputError("the shipped stalk refiner is missing from this installation; pass --refiner or "
                         "--no-refiner", resolved)
    return StalkRefiner(resolved, threads=threads, passes=PASSES if passes is None else passes)


def pipeline_stalk_boxes(color: np.ndarray | None, depth_mm: np.ndarray, stalks, iou: float = NMS_IOU,
                         refiner: StalkRefiner | None = None, depths=None) -> tuple[list[Detection], list[int]]:
    """The pipeline's stalk boxes from the detector's: sides fitted to depth with NMS at ``iou``
    (:func:`~yolobanana.stalk_box.kept_tightened`), then, with a ``refiner``, redrawn, rescored and NMS
    again (:meth:`StalkRefiner.refine`; it needs ``color``). Returns the kept boxes and their indices in
    ``stalks``."""
    tight, index = kept_tightened(depth_mm, stalks, iou, depths)
    if refiner is None:
        return tight, index
    if color is None:
        raise ValueError("the stalk refiner needs the colour image")
    refined, kept = refiner.refine(color, depth_mm, tight, iou)
    return refined, [index[k] for k in kept]

"""Detection boxes: the ``BOXES.json`` format, clipping, IoU, pixel ranges and central-third crops.

Conventions (SPEC §3): boxes are ``xyxy`` in pixels of the colour image, ``x1 < x2``, ``y1 < y2``,
in image coordinates: the image spans ``[0, W] x [0, H]`` and pixel ``(u, v)`` covers ``[u, u + 1) x
[v, v + 1)``, as in YOLO's and COCO's labels, the synthetic truth (``[u_min, v_min, u_max + 1,
v_max + 1]``) and the detector's output. A box covers the pixels whose centres lie in it. Points are
deprojected in pixel coordinates, where pixel ``(u, v)``'s centre is ``(u, v)`` (librealsense's
convention, SPEC §3): image point ``x`` is pixel coordinate ``x - 0.5`` (:func:`to_pixel`). Classes
are ``0 = bunch`` and ``1 = stalk``.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from os import PathLike
from pathlib import Path

import numpy as np

from .errors import InputError

CLASS_NAMES = ("bunch", "stalk")
BUNCH, STALK = 0, 1


@dataclass(frozen=True)
class Detection:
    """One box: ``cls`` 0 (bunch) or 1 (stalk), ``xyxy`` colour pixels (float), ``score`` in [0, 1]."""

    cls: int
    xyxy: tuple[float, float, float, float]
    score: float = 1.0

    def __post_init__(self):
        if self.cls not in (BUNCH, STALK):
            raise InputError(f"a detection's class must be {BUNCH} (bunch) or {STALK} (stalk), got {self.cls!r}")
        if len(self.xyxy) != 4 or not all(math.isfinite(v) for v in self.xyxy):
            raise InputError(f"a {CLASS_NAMES[self.cls]} box must be four finite pixel coordinates, got {self.xyxy!r}")

    @property
    def name(self) -> str:
        return CLASS_NAMES[self.cls]

    def as_dict(self) -> dict:
        return {"cls": self.name, "xyxy": [float(v) for v in self.xyxy], "score": float(self.score)}


def _parse_class(value, where: str, path) -> int:
    if isinstance(value, str) and value.lower() in CLASS_NAMES:
        return CLASS_NAMES.index(value.lower())
    if isinstance(value, int) and not isinstance(value, bool) and value in (BUNCH, STALK):
        return int(value)
    raise InputError(f"{where}: 'cls' must be 'bunch', 'stalk', 0 or 1, got {value!r}", path)


def _is_number(value) -> bool:
    return isinstance(value, (int, float)) and not isinstance(value, bool)


def parse_boxes(data, image_size: tuple[int, int] | None = None, path=None) -> list[Detection]:
    """Validate decoded ``BOXES.json`` content and return its detections.

    ``data`` is a list of ``{"cls": "bunch"|"stalk"|0|1, "xyxy": [x1, y1, x2, y2], "score": s}``
    (``score`` optional, default 1), or ``{"boxes": [...]}``. With ``image_size = (width, height)``
    a box must overlap the image; the part outside is clipped away. Raises :class:`InputError`
    naming ``path`` and the offending entry.
    """
    if isinstance(data, dict) and "boxes" in data:
        data = data["boxes"]
    if not isinstance(data, list):
        raise InputError("expected a JSON list of {\"cls\", \"xyxy\", \"score\"} objects", path)
    out = []
    for i, item in enumerate(data):
        where = f"box {i}"
        if not isinstance(item, dict):
            raise InputError(f"{where}: expected an object, got {type(item).__name__}", path)
        for key in ("cls", "xyxy"):
            if key not in item:
                raise InputError(f"{where}: missing key '{key}'", path)
        cls = _parse_class(item["cls"], where, path)
        xyxy = item["xyxy"]
        if not isinstance(xyxy, list) or len(xyxy) != 4 or not all(_is_number(v) for v in xyxy):
            raise InputError(f"{where}: 'xyxy' must be a list of 4 numbers, got {xyxy!r}", path)
        if not all(math.isfinite(v) for v in xyxy):
            raise InputError(f"{where}: 'xyxy' has a non-finite number", path)
        x1, y1, x2, y2 = (float(v) for v in xyxy)
        if not (x2 > x1 and y2 > y1):
            raise InputError(f"{where}: box {xyxy} is empty or inverted (need x1 < x2 and y1 < y2)", path)
        score = item.get("score", 1.0)
        if not _is_number(score) or not (0.0 <= score <= 1.0):
            raise InputError(f"{where}: 'score' must be a number in [0, 1], got {score!r}", path)
        if image_size is not None:
            width, height = image_size
            if x2 <= 0 or y2 <= 0 or x1 >= width or y1 >= height:
                raise InputError(f"{where}: box {xyxy} lies outside the {width}x{height} image", path)
            x1, y1, x2, y2 = clip_boxes(np.array([x1, y1, x2, y2]), width, height).tolist()
        out.append(Detection(cls, (x1, y1, x2, y2), float(score)))
    return out


def load_boxes(path: str | PathLike, image_size: tuple[int, int] | None = None) -> list[Detection]:
    """Read and validate a ``BOXES.json`` file (see :func:`parse_boxes`)."""
    path = Path(path)
    if not path.is_file():
        raise InputError("boxes file not found", path)
    try:
        data = json.loads(path.read_text())
    except UnicodeDecodeError:
        raise InputError("boxes file is not UTF-8 text", path) from None
    except json.JSONDecodeError as exc:
        where = f"line {exc.lineno} column {exc.colno}"
        raise InputError(f"malformed JSON ({exc.msg} at {where})", path) from None
    return parse_boxes(data, image_size, path)


def clip_boxes(xyxy, width: int, height: int) -> np.ndarray:
    """Clip boxes ``(..., 4)`` to the image ``[0, W] x [0, H]``."""
    b = np.array(xyxy, dtype=np.float64, copy=True)
    b[..., 0::2] = np.clip(b[..., 0::2], 0.0, width)
    b[..., 1::2] = np.clip(b[..., 1::2], 0.0, height)
    return b


def box_iou(a, b) -> np.ndarray:
    """Pairwise IoU of boxes ``a`` (N, 4) and ``b`` (M, 4), xyxy; returns (N, M) float64."""
    a = np.asarray(a, dtype=np.float64).reshape(-1, 4)
    b = np.asarray(b, dtype=np.float64).reshape(-1, 4)
    lt = np.maximum(a[:, None, :2], b[None, :, :2])
    rb = np.minimum(a[:, None, 2:], b[None, :, 2:])
    inter = np.prod(np.clip(rb - lt, 0.0, None), axis=-1)
    area_a = np.prod(np.clip(a[:, 2:] - a[:, :2], 0.0, None), axis=-1)
    area_b = np.prod(np.clip(b[:, 2:] - b[:, :2], 0.0, None), axis=-1)
    union = area_a[:, None] + area_b[None, :] - inter
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(union > 0, inter / union, 0.0)


def central_third(xyxy) -> np.ndarray:
    """The middle third of a box in each direction (same centre, a third of its width and height)."""
    x1, y1, x2, y2 = (float(v) for v in xyxy)
    w, h = x2 - x1, y2 - y1
    return np.array([x1 + w / 3.0, y1 + h / 3.0, x2 - w / 3.0, y2 - h / 3.0])


def covered_pixels(xyxy) -> tuple[int, int, int, int]:
    """``(u0, v0, u1, v1)``: the pixels whose centres lie in the box are columns ``u0 .. u1 - 1`` and rows
    ``v0 .. v1 - 1``, not clipped to any image (``u1 <= u0`` for a box thinner than a pixel).

    Pixel ``u``'s centre ``u + 0.5`` lies in ``[x1, x2)`` when ``ceil(x1 - 0.5) <= u <= ceil(x2 - 0.5) - 1``
    (a box of whole pixels, ``[u_min, u_max + 1]``, gives ``u_min .. u_max``).
    """
    x1, y1, x2, y2 = (math.ceil(float(v) - 0.5) for v in xyxy)
    return x1, y1, x2, y2


def pixel_slices(xyxy, width: int, height: int) -> tuple[slice, slice]:
    """``(rows, cols)`` slices of the pixels whose centres lie in the box (:func:`covered_pixels`), within
    the image. Either slice may be empty (a box thinner than a pixel); callers check
    ``rows.stop > rows.start``.
    """
    u0, v0, u1, v1 = covered_pixels(xyxy)
    u0, u1 = min(max(u0, 0), width), min(max(u1, 0), width)
    v0, v1 = min(max(v0, 0), height), min(max(v1, 0), height)
    return slice(v0, max(v0, v1)), slice(u0, max(u0, u1))


def to_pixel(points) -> np.ndarray:
    """Image points ``(..., 2)`` (box coordinates) in pixel coordinates, where pixel ``(u, v)``'s centre
    is ``(u, v)``: what :meth:`~yolobanana.camera.Intrinsics.deproject` takes."""
    return np.asarray(points, dtype=np.float64) - 0.5


def box_center(xyxy) -> tuple[float, float]:
    """Centre ``(u, v)`` of a box in pixel coordinates (:func:`to_pixel`): for a box of whole pixels,
    ``[u_min, u_max + 1]``, the middle ``(u_min + u_max) / 2`` of the pixels it covers."""
    x1, y1, x2, y2 = (float(v) for v in xyxy)
    return 0.5 * (x1 + x2) - 0.5, 0.5 * (y1 + y2) - 0.5

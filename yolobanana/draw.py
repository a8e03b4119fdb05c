"""Annotated images for ``yolobanana run --vis``: boxes, the stalk points and the weight."""

from __future__ import annotations

import os
import re
from pathlib import Path

import cv2
import numpy as np

from .boxes import box_center, covered_pixels

BUNCH_COLOR = (255, 200, 0)   # RGB
STALK_COLOR = (255, 60, 200)
POINT_COLOR = (255, 0, 0)
AXIS_COLOR = (0, 255, 255)


def _label(img: np.ndarray, text: str, x: int, y: int, color) -> None:
    scale = max(img.shape[1] / 1600, 0.45)
    (tw, th), base = cv2.getTextSize(text, cv2.FONT_HERSHEY_SIMPLEX, scale, 1)
    y = min(max(y, th + base + 2), img.shape[0] - 1)  # inside the image, also under a box cut by its bottom
    x = min(max(x, 0), max(img.shape[1] - tw - 5, 0))
    cv2.rectangle(img, (x, y - th - base - 2), (x + tw + 4, y), color, -1)
    cv2.putText(img, text, (x + 2, y - base), cv2.FONT_HERSHEY_SIMPLEX, scale, (0, 0, 0), 1, cv2.LINE_AA)


def outline(xyxy) -> tuple[tuple[int, int], tuple[int, int]]:
    """The first and last pixel ``(u, v)`` a box covers (:func:`~yolobanana.boxes.covered_pixels`): the
    corners ``cv2.rectangle`` draws through, so that a box of whole pixels, ``[u_min, v_min, u_max + 1,
    v_max + 1]``, is outlined on ``u_min .. u_max`` and ``v_min .. v_max`` (a box thinner than a pixel, on
    its one nearest pixel)."""
    u0, v0, u1, v1 = covered_pixels(xyxy)
    return (u0, v0), (max(u0, u1 - 1), max(v0, v1 - 1))


def axis_pixel(frame, xyz_mm) -> tuple[int, int] | None:
    """The colour pixel of a record's point (depth-camera frame, mm) on ``frame``; ``None`` without one."""
    if frame is None or xyz_mm is None:
        return None
    xyz = np.asarray(xyz_mm, dtype=np.float64).reshape(1, 3)
    if frame.depth_to_color is not None:
        xyz = frame.depth_to_color.apply(xyz)
    u, v = frame.intrinsics.project(xyz)[0]
    return (int(round(u)), int(round(v))) if np.isfinite(u) and np.isfinite(v) else None


def annotate(color: np.ndarray, record: dict, frame=None) -> np.ndarray:
    """A copy of the (H, W, 3) RGB ``color`` with each bunch's box, weight and size, its stalk box and
    stalk centre point (the paper's, a cross), and the stalk XYZ (saying so when that point lies on what
    hides the stalk, ``stalk_hidden``; a stalk box without a point is labelled so, with its score when
    the refiner scored it too low); with the record's ``frame``
    (:class:`~yolobanana.frames.Frame`), also the stalk's axis point (a diamond), the cutter's point."""
    img = np.ascontiguousarray(color.copy())
    thick = max(2, img.shape[1] // 640)
    for i, b in enumerate(record.get("bunches", [])):
        (x1, y1), (x2, y2) = outline(b["bunch_box"])
        cv2.rectangle(img, (x1, y1), (x2, y2), BUNCH_COLOR, thick)
        kg = f"{b['weight_kg']:.1f} kg" if b["weight_kg"] is not None else (
            "cut by the frame" if b["status"] == "cut_by_frame" else "? kg")
        size = "" if b["h_mm"] is None else f"  h {b['h_mm']:.0f} w {b['w_mm']:.0f} mm"
        _label(img, f"bunch {i} {kg}{size}", x1, y2 + 23, BUNCH_COLOR)
        if b["stalk_box"] is not None:
            (sx1, sy1), corner = outline(b["stalk_box"])
            cv2.rectangle(img, (sx1, sy1), corner, STALK_COLOR, thick)
            axis = axis_pixel(frame, b.get("stalk_axis_xyz_mm"))
            if axis is not None:
                cv2.drawMarker(img, axis, AXIS_COLOR, cv2.MARKER_DIAMOND, 5 * thick, thick)
            if b["stalk_xyz_mm"] is not None:
                centre = tuple(int(round(c)) for c in box_center(b["stalk_box"]))
                cv2.drawMarker(img, centre, POINT_COLOR, cv2.MARKER_CROSS, 6 * thick, thick)
                xyz = ", ".join(f"{v:.0f}" for v in b["stalk_xyz_mm"])
                hidden = ", hidden: on what hides it" if b.get("stalk_hidden") else ""
                _label(img, f"stalk ({xyz}) mm{hidden}", sx1, sy1 - 4, STALK_COLOR)
            else:  # the box without a point: say why (a low refined score, no depth, ...)
                why = (f"score {b['stalk_score']:.2f}, no point" if b["status"] == "stalk_low_score"
                       else "no point")
                _label(img, f"stalk? {why}", sx1, sy1 - 4, STALK_COLOR)
    return img


VIS_PATH_PARTS = 3  # a source outside the current folder is named by its last parts


def vis_name(source: str, index) -> str:
    """A file name for a frame's annotated image: the source's path relative to the current folder (its
    last :data:`VIS_PATH_PARTS` parts when it lies elsewhere), without a bag frame's ``#N`` or an image's
    suffix (the index follows), made filesystem-safe and not hidden (``../data/x.bag`` must not give a
    name that starts with a dot)."""
    path = re.sub(r"#\d+$", "", str(source))
    path = re.sub(r"\.(jpe?g|png)$", "", path, flags=re.IGNORECASE)
    relative = os.path.relpath(path) if os.path.isabs(path) else path
    if relative.startswith(".."):
        relative = "/".join(Path(path).parts[-VIS_PATH_PARTS:])
    stem = re.sub(r"[^A-Za-z0-9._-]+", "_", relative.strip("/"))[-120:].lstrip("._-") or "frame"
    return f"{stem}.jpg" if index is None else f"{stem}_{index:05d}.jpg"


def write_vis(folder: str | Path, record: dict, frame) -> Path:
    """Write ``frame``'s colour image annotated with its ``record`` (:func:`annotate`) as JPEG into
    ``folder``; returns its path."""
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    out = folder / vis_name(record["frame"], record.get("index"))
    cv2.imwrite(str(out), cv2.cvtColor(annotate(frame.color, record, frame), cv2.COLOR_RGB2BGR),
                [cv2.IMWRITE_JPEG_QUALITY, 90])
    return out

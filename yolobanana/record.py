"""The per-frame result record (SPEC §4.7) shared by ``yolobanana measure`` and ``yolobanana run``.

One JSON object per frame::

    {"frame": str, "index": int, "status": "ok" | "no_bunches" | "error", "camera_frame":
     "depth_camera" | "color_camera", "bunches": [{"bunch_box", "score", "stalk_box", "stalk_score",
     "stalk_xyz_mm", "stalk_axis_xyz_mm", "stalk_hidden", "h_mm", "w_mm", "P", "S_mm2", "V_mm3", "Sc_mm2",
     "Vc_mm3", "Sp_mm2", "Vp_mm3", "bunch_depth_mm", "weight_kg", "status"}]}

(an ``"error"`` record has an ``"error"`` message and no bunches). Points are in millimetres in the
depth camera's frame (SPEC §3) when the frame knows its depth-to-colour transform, else in the
colour camera's (``camera_frame`` says which). Values that cannot be had are ``null`` and the
bunch's ``status`` says why (:data:`yolobanana.bunch.STATUSES`). ``stalk_hidden`` is true when something
in front (the bunch's top hand, a leaf) hid the stalk at its box centre: ``stalk_xyz_mm``, the paper's
point, then lies on that occluder, and ``stalk_axis_xyz_mm`` comes from the rows where the stalk shows
(:func:`yolobanana.stalk.stalk_depth`); null without a located stalk.
"""

from __future__ import annotations

import json
import math
from collections.abc import Sequence

import numpy as np

from .boxes import BUNCH, STALK, Detection
from .bunch import STATUSES, BunchMeasurement, measure_bunches
from .detector import NMS_IOU

#: How the records' coordinates are made; a results file keeps it in its settings, so that ``--resume``
#: does not append records of another kind. 2 (2026-12-22): a ``.bag``'s points are in the depth camera's
#: frame, from the colour camera's z (``yolobanana.frames``); before, in the colour camera's frame with
#: the depth camera's z.
RECORD_VERSION = 2

BUNCH_KEYS = (
    "bunch_box", "score", "stalk_box", "stalk_score", "stalk_xyz_mm", "stalk_axis_xyz_mm", "stalk_hidden",
    "h_mm", "w_mm", "P", "S_mm2", "V_mm3", "Sc_mm2", "Vc_mm3", "Sp_mm2", "Vp_mm3",
    "bunch_depth_mm", "weight_kg", "status",
)

# Decimal places kept in the record: 0.01 mm, 1e-4 for P and kg, whole mm² and mm³.
_DIGITS = {"h_mm": 2, "w_mm": 2, "P": 4, "S_mm2": 0, "V_mm3": 0, "Sc_mm2": 0, "Vc_mm3": 0, "Sp_mm2": 0,
           "Vp_mm3": 0, "bunch_depth_mm": 2, "weight_kg": 4}


def _num(value, digits: int):
    if value is None or not math.isfinite(float(value)):
        return None
    out = round(float(value), digits)
    return int(out) if digits == 0 else out


def _point(xyz) -> list[float] | None:
    return None if xyz is None else [round(float(v), 2) for v in np.asarray(xyz).ravel()]


def _box(xyxy) -> list[float] | None:
    return None if xyxy is None else [round(float(v), 2) for v in xyxy]


#: Statuses a weight out of range takes the place of: "ok" and those ranked after it in ``bunch.STATUSES``.
_WEIGHT_OUTRANKS = {"ok", *list(STATUSES)[list(STATUSES).index("weight_out_of_range") + 1:]}


def bunch_record(m: BunchMeasurement, weight_model=None, to_output_frame=None) -> dict:
    """One bunch's record dict (keys :data:`BUNCH_KEYS`, in order).

    ``to_output_frame``: maps (N, 3) colour-camera points to the output frame (e.g.
    :meth:`yolobanana.frames.Frame.to_depth_camera`); identity when None. ``weight_model``: anything
    with ``predict(mapping) -> kg``; None leaves ``weight_kg`` null. A weight of zero or less (a linear model
    below the sizes it was fitted on: the paper's ``h+Vp`` for ``h`` under ~99 mm) is null too, with status
    ``weight_out_of_range``.
    """
    move = to_output_frame or (lambda p: np.asarray(p, dtype=np.float64))
    rec, out_of_range = dict.fromkeys(BUNCH_KEYS), False
    rec["bunch_box"] = _box(m.bunch_box)
    rec["score"] = round(m.score, 4)
    rec["stalk_box"] = _box(m.stalk_box)
    rec["stalk_score"] = None if m.stalk_score is None else round(m.stalk_score, 4)
    if m.stalk is not None:
        moved = move(np.stack([m.stalk.surface_xyz_mm, m.stalk.axis_xyz_mm]))
        rec["stalk_xyz_mm"], rec["stalk_axis_xyz_mm"] = _point(moved[0]), _point(moved[1])
        rec["stalk_hidden"] = bool(m.stalk.occluded)
    if m.depth_mm is not None:
        rec["bunch_depth_mm"] = _num(m.depth_mm, _DIGITS["bunch_depth_mm"])
    if m.size is not None:
        size = m.size
        for key in _DIGITS:
            if key not in ("bunch_depth_mm", "weight_kg"):
                rec[key] = _num(getattr(size, key), _DIGITS[key])
        if weight_model is not None:
            raw = {k: getattr(size, k) for k in ("h_mm", "w_mm", "P", "S_mm2", "V_mm3", "Sc_mm2", "Vc_mm3",
                                                  "Sp_mm2", "Vp_mm3")}
            kg = weight_model.predict(raw)
            if np.isfinite(kg) and kg > 0:
                rec["weight_kg"] = _num(kg, _DIGITS["weight_kg"])
            elif np.isfinite(kg):
                out_of_range = True
    rec["status"] = "weight_out_of_range" if out_of_range and m.status in _WEIGHT_OUTRANKS else m.status
    return rec


def too_small(bunch: dict, min_bunch_mm: float) -> bool:
    """Whether a measured bunch record's larger side (``max(h_mm, w_mm)``) is below ``min_bunch_mm``.

    A bunch without a size (no depth, degenerate box, cut by the frame) is never too small: there is nothing
    to judge by (a cut box's size is only a lower bound).
    """
    h, w = bunch["h_mm"], bunch["w_mm"]
    return h is not None and w is not None and max(h, w) < min_bunch_mm


def measure_frame(frame, detections: Sequence[Detection], weight_model=None, min_bunch_mm: float = 0.0,
                  tighten_stalks: bool = False, stalk_iou: float = NMS_IOU, refiner=None,
                  stalk_conf: float = 0.0, plane_offset: float = 0.0) -> dict:
    """Measure ``detections`` (bunch and stalk boxes in colour pixels) on a :class:`~yolobanana.frames.Frame`
    and return its record.

    Bunches whose larger side on the object plane measures under ``min_bunch_mm`` go to the record's
    ``rejected`` list with status ``too_small`` (0, the default, rejects nothing: the boxes are the user's).
    ``tighten_stalks``: fit the stalk boxes' sides to the stalk's depth first, then drop those that
    overlap a better one by more than ``stalk_iou`` (off by default, for the same reason;
    :func:`~yolobanana.bunch.measure_bunches`). ``refiner``: with ``tighten_stalks``, a
    :class:`~yolobanana.stalk_refine.StalkRefiner` that redraws the tightened stalk boxes.
    ``plane_offset``: the object plane's place behind the paper's (:func:`~yolobanana.bunch.bunch_size`).
    """
    bunches = [d for d in detections if d.cls == BUNCH]
    stalks = [d for d in detections if d.cls == STALK]
    measured = measure_bunches(frame.depth_mm, frame.intrinsics, bunches, stalks, tighten_stalks=tighten_stalks,
                               stalk_iou=stalk_iou, color=frame.color, refiner=refiner, stalk_conf=stalk_conf,
                               plane_offset=plane_offset)
    records = [bunch_record(m, weight_model, frame.to_depth_camera) for m in measured]
    kept, rejected = [], []
    for r in records:
        if too_small(r, min_bunch_mm):
            r["status"] = "too_small"
            rejected.append(r)
        else:
            kept.append(r)
    return {
        "frame": frame.source,
        "index": frame.index,
        "status": "ok" if kept else "no_bunches",
        "camera_frame": frame.camera_frame,
        "bunches": kept,
        "rejected": rejected,
    }


def error_record(source: str, message: str, index: int | None = None) -> dict:
    """The record of a frame that could not be processed."""
    return {"frame": str(source), "index": index, "status": "error", "error": str(message), "bunches": [],
            "rejected": []}


def to_json_line(record: dict) -> str:
    """One line of JSON (no NaN: missing values are already ``null``)."""
    return json.dumps(record, allow_nan=False, ensure_ascii=False)


def _fmt_xyz(p) -> str:
    return "-" if p is None else "({:.1f}, {:.1f}, {:.1f})".format(*p)


def _fmt(value, spec: str) -> str:
    return "-" if value is None else format(value, spec)


def format_table(record: dict) -> str:
    """A readable table of one frame record: per bunch stalk XYZ, axis XYZ, h, w, P, weight, status."""
    where = "depth camera" if record.get("camera_frame") == "depth_camera" else "colour camera"
    lines = [f"frame {record['frame']}: {record['status']}"]
    if record.get("error"):
        lines[0] += f" ({record['error']})"
    for b in record.get("rejected", []):
        lines.append(f"  not a bunch: detection at score {b['score']:.2f} measures only "
                     f"{b['h_mm']:.0f} x {b['w_mm']:.0f} mm")
    if not record["bunches"]:
        return "\n".join(lines)
    lines[0] += f" (points in mm, {where} frame)"
    rows = [("#", "stalk XYZ (mm)", "stalk axis XYZ (mm)", "h (mm)", "w (mm)", "P", "weight (kg)", "status")]
    for i, b in enumerate(record["bunches"]):
        rows.append((
            str(i), _fmt_xyz(b["stalk_xyz_mm"]), _fmt_xyz(b["stalk_axis_xyz_mm"]), _fmt(b["h_mm"], ".1f"),
            _fmt(b["w_mm"], ".1f"), _fmt(b["P"], ".3f"), _fmt(b["weight_kg"], ".2f"), b["status"],
        ))
    widths = [max(len(r[c]) for r in rows) for c in range(len(rows[0]))]
    for r in rows:
        cells = [r[0].rjust(widths[0])] + [r[c].rjust(widths[c]) for c in range(1, 7)] + [r[7]]
        lines.append("  ".join(cells))
    hidden = [str(i) for i, b in enumerate(record["bunches"]) if b.get("stalk_hidden")]
    if hidden:
        lines.append(f"  stalk of #{', #'.join(hidden)} hidden at its box centre: its stalk XYZ lies on what hides "
                     "it; the axis XYZ comes from the rows where the stalk shows")
    return "\n".join(lines)

"""Measurement accuracy on a synthetic set against its physical truth (SPEC §4.4–4.5, §8).

For every frame of a ``yolobanana synth`` folder the boxes come either from a detector
(:class:`~yolobanana.pipeline.Pipeline`) or from the truth itself (``boxes="truth"``: isolates the
measurement from the detection). Each measured bunch is matched to the truth bunch whose box it
overlaps most (IoU ≥ ``match_iou``); then:

- stalk localization error (mm, 3-D distance) against the true stalk **surface** point and the true
  **axis** point, both in the depth camera's frame, as mean and 95th percentile;
- bunch height and width R² and RMSE against the true physical extents;
- weight R² and RMSE of the paper's ``h+Vp`` coefficients, and of models fitted on a training part
  of the matched bunches and scored on the held-out rest (as seed 002 did with 45 + 11 bunches); with
  ``fit_data``, also of models fitted on the bunches of another set (the training frames: hundreds of
  bunches) and scored on every bunch of this one.

Truth objects flagged ``ignore`` (less than 20 % visible) are left out of every figure. Stalk, size
and weight figures are also given for the **clear view** subset: the truth object at least
:data:`CLEAR_VIEW` visible (``stalk_visible_fraction`` for the stalk, ``visible_fraction`` for the
bunch; a truth without the key counts as fully visible). The paper measured bunches facing the
camera in the open; the benchmark set hides up to 60 % of them, and a box can only measure what it
sees (a hidden stalk centre has a leaf's depth, a half-hidden bunch a half box). By default only
each frame's **target** bunch counts (truth ``"target": true``; the plant the camera was aimed at,
as in the paper's field protocol); ``bunches="all"`` scores the neighbours too (far, often half
hidden).
"""

from __future__ import annotations

import json
import math
import os
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from . import metrics
from .boxes import BUNCH, STALK, Detection, box_iou
from .errors import InputError
from .frames import read_frame_folder
from .record import measure_frame
from .weight import WeightModel, fit

FIT_MODELS = ("h+Vp", "h+w+P", "Vp", "h")
TRUE_SIZE_FIT = "fit h+V on the true h and w"
CLEAR_VIEW = 0.9


@dataclass
class MatchedBunch:
    """One measured bunch next to its truth (record keys from :mod:`yolobanana.record`)."""

    frame: str
    record: dict
    truth: dict
    iou: float


@dataclass
class AccuracyReport:
    """Everything :func:`evaluate` measured; ``as_dict()`` is JSON-able."""

    boxes: str
    bunches: str
    frames: int
    truth_bunches: int
    matched: int
    stalk: dict = field(default_factory=dict)
    size: dict = field(default_factory=dict)
    weight: dict = field(default_factory=dict)
    clear: dict = field(default_factory=dict)  # {"stalk": ..., "size": ...} of the clear-view subset
    statuses: dict = field(default_factory=dict)  # matched bunches per record status
    rows: list[MatchedBunch] = field(default_factory=list, repr=False)
    by_occlusion: dict = field(default_factory=dict)  # :func:`occlusion_table`

    @classmethod
    def from_dict(cls, d: dict) -> AccuracyReport:
        """The inverse of :meth:`as_dict` (without the per-bunch rows)."""
        return cls(d["boxes"], d["bunches"], d["frames"], d["truth_bunches"], d["matched"], d["stalk"], d["size"],
                   d["weight"], d.get("clear", {}), d.get("statuses", {}), by_occlusion=d.get("by_occlusion", {}))

    def as_dict(self) -> dict:
        return {"boxes": self.boxes, "bunches": self.bunches, "frames": self.frames,
                "truth_bunches": self.truth_bunches, "matched": self.matched, "stalk": self.stalk,
                "size": self.size, "weight": self.weight, "clear": self.clear, "statuses": self.statuses,
                "by_occlusion": self.by_occlusion}


def _frames(data: Path, split: str | None = None) -> list[Path]:
    """Frame folders with truth; with ``split``, only those whose id has an image in ``images/<split>``."""
    root = data / "frames" if (data / "frames").is_dir() else data
    folders = sorted(p for p in root.iterdir() if (p / "truth.json").is_file()) if root.is_dir() else []
    if split is not None:
        ids = {p.stem for p in (data / "images" / split).glob("*")}
        folders = [f for f in folders if f.name in ids]
    if not folders:
        where = f" in split '{split}'" if split else ""
        raise InputError(f"no synthetic frames with truth.json{where} (expected DIR/frames/<id>/truth.json)", data)
    return folders


def truth_detections(truth: dict) -> list[Detection]:
    """The truth's visible boxes as detections (score 1), flagged objects left out."""
    dets = []
    for b in truth.get("bunches", []):
        if not b.get("ignore", False):
            dets.append(Detection(BUNCH, tuple(map(float, b["box"])), 1.0))
        if b.get("stalk_box") is not None and not b.get("stalk_ignore", False):
            dets.append(Detection(STALK, tuple(map(float, b["stalk_box"])), 1.0))
    return dets


def match_bunches(records: list[dict], truths: list[dict], min_iou: float) -> list[tuple[dict, dict, float]]:
    """Greedy one-to-one matching of measured bunches to truth bunches by box IoU."""
    if not records or not truths:
        return []
    iou = box_iou(np.array([r["bunch_box"] for r in records], dtype=np.float64),
                  np.array([t["box"] for t in truths], dtype=np.float64))
    pairs, used_r, used_t = [], set(), set()
    for flat in np.argsort(-iou, axis=None, kind="stable"):
        i, j = divmod(int(flat), iou.shape[1])
        if iou[i, j] < min_iou:
            break
        if i not in used_r and j not in used_t:
            used_r.add(i)
            used_t.add(j)
            pairs.append((records[i], truths[j], float(iou[i, j])))
    return pairs


def distance_to_polyline(point, line) -> float:
    """Euclidean distance from ``point`` (3,) to the polyline ``line`` (S, 3), S ≥ 1 (segments and ends)."""
    p = np.asarray(point, dtype=np.float64)
    q = np.asarray(line, dtype=np.float64).reshape(-1, 3)
    if len(q) == 1:
        return float(np.linalg.norm(p - q[0]))
    a, d = q[:-1], np.diff(q, axis=0)
    length2 = np.einsum("ij,ij->i", d, d)
    t = np.clip(np.einsum("ij,ij->i", p - a, d) / np.where(length2 > 0, length2, 1.0), 0.0, 1.0)
    return float(np.min(np.linalg.norm(a + t[:, None] * d - p, axis=1)))


def _off_axis(rows: list[MatchedBunch]) -> dict:
    """The axis point's distance to the true stalk centreline (``stalk_centreline_xyz_mm``): how far off the
    stalk's axis it lies, whatever its place along the stalk; and the share inside the stalk (within its
    radius of the centreline); split by the record's ``stalk_hidden`` where the records carry it. Empty when
    the truth has no centreline (sets made before 2026-12-18)."""
    rows = [r for r in rows
            if r.record.get("stalk_axis_xyz_mm") is not None and r.truth.get("stalk_centreline_xyz_mm")]
    if not rows:
        return {}
    d = np.array([distance_to_polyline(r.record["stalk_axis_xyz_mm"], r.truth["stalk_centreline_xyz_mm"])
                  for r in rows])
    radius = np.array([r.truth.get("stalk_radius_mm") or math.nan for r in rows])
    out = _error_stats(d)
    if np.isfinite(radius).any():
        out["inside_stalk"] = float(np.mean(d[np.isfinite(radius)] <= radius[np.isfinite(radius)]))
    hidden = np.array([r.record.get("stalk_hidden") is True for r in rows])
    if any("stalk_hidden" in r.record for r in rows):  # records of this version: split by it
        out["hidden"], out["shown"] = _error_stats(d[hidden]), _error_stats(d[~hidden])
    return out


def _distances(rows: list[MatchedBunch], key: str, truth_key: str) -> np.ndarray:
    out = [np.linalg.norm(np.subtract(r.record[key], r.truth[truth_key])) for r in rows
           if r.record.get(key) is not None and r.truth.get(truth_key) is not None]
    return np.asarray(out, dtype=np.float64)


def _error_stats(d: np.ndarray) -> dict:
    if d.size == 0:
        return {"n": 0}
    return {"n": int(d.size), "mean_mm": float(d.mean()), "median_mm": float(np.median(d)),
            "p95_mm": float(np.percentile(d, 95))}


def _summary(truth, est) -> dict:
    s = metrics.summarize(truth, est)
    return {"n": s.n, "r2": s.r2, "rmse": s.rmse, "mae": s.mae, "mape": s.mape, "bias": s.bias}


def _stalk_stats(rows: list[MatchedBunch]) -> dict:
    stats = {"surface": _error_stats(_distances(rows, "stalk_xyz_mm", "stalk_surface_xyz_mm")),
             "axis": _error_stats(_distances(rows, "stalk_axis_xyz_mm", "stalk_axis_xyz_mm"))}
    off = _off_axis(rows)
    return {**stats, "off_axis": off} if off else stats


def _size_stats(rows: list[MatchedBunch]) -> dict:
    sized = [r for r in rows if r.record["h_mm"] is not None]
    if len(sized) < 2:
        return {}
    return {k: _summary([r.truth[k] for r in sized], [r.record[k] for r in sized]) for k in ("h_mm", "w_mm")}


#: Bins of :func:`occlusion_table`: ``[lo, hi)`` of the occluded share (the last bin includes 1).
OCCLUSION_BINS = ((0.0, 0.1), (0.1, 0.3), (0.3, 0.5), (0.5, 1.0))


def occluded_share(truth: dict, prefix: str = "") -> tuple[float | None, str]:
    """The object's occluded share and its source: ``occlusion_fraction`` (objects in front only, sets
    since 2026-12-22), else ``1 − visible_fraction`` (the border cut counted as hidden); None if unknown."""
    if f"{prefix}occlusion_fraction" in truth:
        return truth[f"{prefix}occlusion_fraction"], "occlusion_fraction"
    vf = truth.get(f"{prefix}visible_fraction")
    return (None if vf is None else 1.0 - vf), "1 - visible_fraction"


def occlusion_table(rows: list[MatchedBunch]) -> dict:
    """Accuracy by how much of the object objects in front hide (:data:`OCCLUSION_BINS`): per bin, the
    sized bunches' h and w MAPE (binned by the bunch's occlusion) and the stalk axis point's error and
    distance off the axis (binned by the stalk's). ``{"source": ..., "bins": [...]}``; empty when the truth
    has neither key."""
    occ = {pre: [occluded_share(r.truth, pre) for r in rows] for pre in ("", "stalk_")}
    sources = {src for pre in occ for share, src in occ[pre] if share is not None}
    bins = []
    for lo, hi in OCCLUSION_BINS:
        top = hi if hi < 1.0 else np.inf  # the last bin includes 1

        def within(pre: str, lo=lo, top=top) -> list[MatchedBunch]:
            return [r for r, (share, _) in zip(rows, occ[pre], strict=True) if share is not None and lo <= share < top]

        sized = [r for r in within("") if r.record["h_mm"] is not None]
        stalks = within("stalk_")
        row = {"lo": lo, "hi": hi, "bunches": len(sized)}
        for k in ("h_mm", "w_mm"):
            if sized:
                row[f"{k}_mape"] = _summary([r.truth[k] for r in sized], [r.record[k] for r in sized])["mape"]
        axis = _error_stats(_distances(stalks, "stalk_axis_xyz_mm", "stalk_axis_xyz_mm"))
        row["stalks"] = axis["n"]
        if axis["n"]:
            row["axis_mean_mm"], row["axis_median_mm"] = axis["mean_mm"], axis["median_mm"]
            off = _off_axis(stalks)
            if off.get("n"):
                row["off_axis_mean_mm"] = off["mean_mm"]
        bins.append(row)
    if not sources:
        return {}
    return {"source": " / ".join(sorted(sources)), "bins": bins}


def _scored(truth: dict, bunches: str) -> list[dict]:
    """The truth bunches that count: visible enough, and the target unless ``bunches == "all"``."""
    wanted = [t for t in truth.get("bunches", []) if not t.get("ignore", False)]
    if bunches == "target" and any("target" in t for t in wanted):
        wanted = [t for t in wanted if t.get("target")]
    return wanted


def _measured_rows(data: Path, pipeline, boxes: str, bunches: str, split: str | None, match_iou: float,
                   limit: int | None, progress, plane_offset: float = 0.0) -> tuple[list[MatchedBunch], int, int]:
    """Measure the frames of ``data`` (``split``) and match the records to their truth: ``(rows, truth
    bunches scored, frames)``. ``plane_offset``: the true boxes' object plane (the pipeline has its own)."""
    folders = _frames(data, split)[:limit]
    paper = WeightModel.paper()
    rows: list[MatchedBunch] = []
    n_truth = 0
    for folder in (progress(folders) if progress else folders):
        truth = json.loads((folder / "truth.json").read_text())
        frame = read_frame_folder(folder)
        if boxes == "truth":
            record = measure_frame(frame, truth_detections(truth), paper, plane_offset=plane_offset)
        else:
            record = pipeline.run(frame)
        wanted = _scored(truth, bunches)
        n_truth += len(wanted)
        for rec, t, iou in match_bunches(record["bunches"], wanted, match_iou):
            rows.append(MatchedBunch(folder.name, rec, t, iou))
    return rows, n_truth, len(folders)


def evaluate(data: str | os.PathLike, pipeline=None, *, boxes: str = "detector", bunches: str = "target",
             split: str | None = None, match_iou: float = 0.5, fit_test_size: float = 0.3, seed: int = 0,
             limit: int | None = None, progress=None, fit_data: str | os.PathLike | None = None,
             fit_split: str | None = "train", fit_limit: int | None = None,
             plane_offset: float = 0.0) -> AccuracyReport:
    """Measure every frame of the synthetic folder ``data`` and compare with its truth.

    ``boxes``: ``"detector"`` (needs ``pipeline``) or ``"truth"``. ``bunches``: ``"target"`` or
    ``"all"`` (which truth bunches are scored; all are measured). ``split``: only that split's frames.
    ``fit_test_size``: held-out fraction
    for the fitted weight models. ``progress``: an optional callable wrapping the frame list (tqdm).
    ``fit_data``: another synthetic folder (a training set; ``fit_split`` of it, at most ``fit_limit``
    frames) measured the same way; the weight models are then also fitted on all of its weighed bunches
    and scored on every weighed bunch of ``data`` (:func:`weight_transfer_stats`). ``plane_offset``:
    where the true boxes' sizes are measured (:func:`~yolobanana.bunch.bunch_size`; the pipeline's
    boxes are measured on the pipeline's own plane).
    """
    if boxes not in ("detector", "truth"):
        raise ValueError(f"boxes must be 'detector' or 'truth', got {boxes!r}")
    if boxes == "detector" and pipeline is None:
        raise ValueError("boxes='detector' needs a pipeline")
    if bunches not in ("target", "all"):
        raise ValueError(f"bunches must be 'target' or 'all', got {bunches!r}")
    rows, n_truth, n_frames = _measured_rows(Path(data), pipeline, boxes, bunches, split, match_iou, limit, progress,
                                             plane_offset)
    report = AccuracyReport(boxes, bunches, n_frames, n_truth, len(rows), rows=rows,
                            statuses=dict(Counter(r.record["status"] for r in rows)))
    report.stalk = _stalk_stats(rows)
    report.size = _size_stats(rows)
    clear_rows = [r for r in rows if r.truth.get("visible_fraction", 1.0) >= CLEAR_VIEW]
    report.clear = {
        "min_visible": CLEAR_VIEW,
        "stalk": _stalk_stats([r for r in rows if r.truth.get("stalk_visible_fraction", 1.0) >= CLEAR_VIEW]),
        "size": _size_stats(clear_rows),
    }
    report.by_occlusion = occlusion_table(rows)
    report.weight = _weight_stats(rows, fit_test_size, seed)
    report.clear["weight"] = _weight_stats(clear_rows, fit_test_size, seed)
    if fit_data is not None:
        fit_rows, _, fit_frames = _measured_rows(Path(fit_data), pipeline, boxes, bunches, fit_split, match_iou,
                                                 fit_limit, progress, plane_offset)
        source = f"{fit_frames} frames of {Path(fit_data).name}" + (f"/{fit_split}" if fit_split else "")
        report.weight.update(weight_transfer_stats(fit_rows, rows, source))
        report.clear["weight"].update(weight_transfer_stats(fit_rows, clear_rows, source))
    return report


def _weighed(rows: list[MatchedBunch]) -> list[MatchedBunch]:
    return [r for r in rows if r.record["h_mm"] is not None and r.record["weight_kg"] is not None]


def _has_true_size(rows: list[MatchedBunch]) -> bool:
    return all("h_mm" in r.truth and "w_mm" in r.truth for r in rows)


def _true_size(r: MatchedBunch) -> dict:
    """The truth's own ``h`` and ``w``, as a measurement row (the ceiling fit's features)."""
    return {"h_mm": r.truth["h_mm"], "w_mm": r.truth["w_mm"]}


def weight_transfer_stats(fit_rows: list[MatchedBunch], test_rows: list[MatchedBunch], source: str) -> dict:
    """Each of :data:`FIT_MODELS` fitted on every weighed bunch of ``fit_rows`` (another set: the
    training frames, measured as the test set was) and scored on every weighed bunch of ``test_rows``,
    keyed ``"fit <model>, other set"``; ``source`` names the fitting set in each entry (``fit_on``). When
    the truths carry ``h_mm`` and ``w_mm``, also ``h+V`` fitted on the true sizes (the ceiling, as in
    :func:`_weight_stats`)."""
    train, test = _weighed(fit_rows), _weighed(test_rows)
    fits = [(f"fit {name}", name, lambda r: r.record) for name in FIT_MODELS]
    if _has_true_size(train + test):
        fits.append((TRUE_SIZE_FIT, "h+V", _true_size))
    out = {}
    for label, name, features in fits:
        key = f"{label}, other set"
        try:
            result = fit([features(r) for r in train], [r.truth["weight_kg"] for r in train], model=name,
                         test_size=0.0)
        except ValueError as exc:
            out[key] = {"error": str(exc)}
            continue
        if len(test) < 2:
            out[key] = {"error": f"{len(test)} weighed bunches to score"}
            continue
        model = result.model
        pred = model.predict([features(r) for r in test])
        out[key] = {**_summary([r.truth["weight_kg"] for r in test], pred), "n_fit": int(len(result.train_idx)),
                    "fit_on": source, "model": str(model), "coef": list(model.coef), "intercept": model.intercept}
    return out


def pipeline_coco_detections(data: str | os.PathLike, gt: dict, detector, progress=None, refiner=None
                             ) -> list[dict]:
    """COCO result dicts of the boxes the pipeline measures, for AP: ``detector`` (a runtime
    :class:`~yolobanana.detector.Detector`) on the full-resolution colour image of each frame
    (``frames/<id>``) of ``gt``'s images, each stalk box's sides fitted to the stalk's depth and NMS
    at the detector's ``iou`` among them (:func:`~yolobanana.stalk_box.tighten_stalk_boxes`), in the
    pixels of ``gt``'s images (the smaller ``images/<split>`` copies the COCO truth is drawn in), then
    redrawn by ``refiner`` when one is given (:func:`~yolobanana.stalk_refine.pipeline_stalk_boxes`).
    ``progress``: wraps the image list (tqdm)."""
    _, tightened, refined = frame_coco_detections(data, gt, detector, progress, [] if refiner is None else [refiner])
    return refined[0] if refined else tightened


def frame_coco_detections(data: str | os.PathLike, gt: dict, detector, progress=None, refiners=()
                          ) -> tuple[list[dict], list[dict], list[list[dict]]]:
    """``(the detector's own boxes, the stalk boxes tightened to depth, [those redrawn by each of
    refiners])`` on the full-resolution frames, as COCO result dicts in the pixels of ``gt``'s images
    (:func:`pipeline_coco_detections`). The first tells what the network does on the frames the runtime
    reads, apart from the ``images/<split>`` JPEG copies it was trained and scored on. The detector runs
    once a frame, whatever the number of refiners: each redraws the same tightened boxes."""
    from .stalk_box import tighten_stalk_boxes

    data = Path(data)
    cat_ids = sorted(c["id"] for c in gt["categories"])
    own, piped, refined = [], [], [[] for _ in refiners]

    def add(out: list, im: dict, found, sx: float, sy: float) -> None:
        for f in found:
            x1, y1, x2, y2 = f.xyxy
            out.append({"image_id": im["id"], "category_id": cat_ids[f.cls], "score": f.score,
                        "bbox": [x1 * sx, y1 * sy, (x2 - x1) * sx, (y2 - y1) * sy]})

    for im in (progress(gt["images"]) if progress else gt["images"]):
        folder = data / "frames" / Path(im["file_name"]).stem
        if not folder.is_dir():
            raise InputError(f"no frame folder for image {im['file_name']}", folder)
        frame = read_frame_folder(folder)
        found = detector(frame.color).as_detections()
        stalks = tighten_stalk_boxes(frame.depth_mm, [f for f in found if f.cls == STALK], detector.iou)
        sx, sy = im["width"] / frame.color.shape[1], im["height"] / frame.color.shape[0]
        bunches = [f for f in found if f.cls != STALK]
        add(own, im, found, sx, sy)
        add(piped, im, bunches + stalks, sx, sy)
        for refiner, out in zip(refiners, refined, strict=True):
            redrawn, _ = refiner.refine(frame.color, frame.depth_mm, stalks, detector.iou)
            add(out, im, bunches + redrawn, sx, sy)
    return own, piped, refined


def _weight_stats(rows: list[MatchedBunch], fit_test_size: float, seed: int) -> dict:
    """The paper's ``h+Vp`` on every weighed bunch, and each of :data:`FIT_MODELS` fitted on a random
    ``1 - fit_test_size`` of them and scored on the rest. Last, the same split fitted with ``h+V`` on the
    truth's own ``h`` and ``w``: what a perfect size measurement would reach (the weight that the
    bunch's envelope does not tell)."""
    weighed = _weighed(rows)
    if len(weighed) < 2:
        return {}
    true_kg = [r.truth["weight_kg"] for r in weighed]
    out = {"paper h+Vp": _summary(true_kg, [r.record["weight_kg"] for r in weighed])}
    for name in FIT_MODELS:
        try:
            result = fit([r.record for r in weighed], true_kg, model=name, test_size=fit_test_size, seed=seed)
        except ValueError as exc:
            out[f"fit {name}"] = {"error": str(exc)}
            continue
        out[f"fit {name}"] = _held_out(result)
    if _has_true_size(weighed):
        true_size = [_true_size(r) for r in weighed]
        try:
            out[TRUE_SIZE_FIT] = _held_out(fit(true_size, true_kg, model="h+V", test_size=fit_test_size, seed=seed))
        except ValueError as exc:
            out[TRUE_SIZE_FIT] = {"error": str(exc)}
    return out


def _held_out(result) -> dict:
    test = result.test_idx
    return {**_summary(result.y[test], result.pred[test]), "n_fit": int(len(result.train_idx)),
            "model": str(result.model), "coef": list(result.model.coef), "intercept": result.model.intercept}


def ap_table(detection: dict) -> list[str]:
    """Markdown rows of the AP table of a ``yolobanana eval`` report's ``detection`` section: per class
    and for all, AP50, AP50:95 and (per class, where the report has it) AP at IoU 0.3."""
    def pct(v) -> str:
        return "-" if v is None or (isinstance(v, float) and math.isnan(v)) else f"{100 * v:.1f} %"

    lines = ["| class | AP50 | AP50:95 | AP30 |", "| --- | ---: | ---: | ---: |"]
    for name, pc in detection.get("per_class", {}).items():
        lines.append(f"| {name} | {pct(pc.get('AP50'))} | {pct(pc.get('AP50_95'))} | {pct(pc.get('AP30'))} |")
    if detection:
        lines.append(f"| all | {pct(detection.get('mAP50'))} | {pct(detection.get('mAP50_95'))} | |")
    return lines


def pipeline_ap_lines(report: dict) -> list[str]:
    """Markdown lines (a sentence, then :func:`ap_table`) of a ``yolobanana eval`` report's
    ``detection_pipeline`` section; empty without one."""
    piped = report.get("detection_pipeline")
    if not piped:
        return []
    how = "each stalk box's left and right edges fitted to the stalk's depth (`yolobanana.stalk_box`)"
    if "tightened_boxes" in piped:
        passes = piped.get("refiner_passes", 1)
        how += (", then redrawn and rescored by the stalk refiner (`yolobanana.stalk_refine`), "
                f"{passes} pass{'es' if passes > 1 else ''}")
    lines = [f"Detection with the boxes the pipeline measures ({piped['images']} frames at full resolution, "
             f"{piped['imgsz']} px): the same detector, {how}.", "", *ap_table(piped)]
    if "tightened_boxes" in piped:
        lines += ["", "The same with the stalk boxes fitted to depth only, before the refiner "
                  "(`--no-refiner`):", "", *ap_table(piped["tightened_boxes"])]
    if "detector_boxes" in piped:
        lines += ["", "The detector's own boxes on the same full-resolution frames (what the runtime reads; the "
                  "first table scores the smaller JPEG copies of `images/<split>`):", "",
                  *ap_table(piped["detector_boxes"])]
    return lines


def _fmt(v, spec=".3f") -> str:
    return "-" if v is None or (isinstance(v, float) and math.isnan(v)) else format(v, spec)


def _status_line(report: AccuracyReport) -> list[str]:
    if not report.statuses:
        return []
    counts = ", ".join(f"{k} {v}" for k, v in sorted(report.statuses.items(), key=lambda kv: -kv[1]))
    sized = report.size.get("h_mm", {}).get("n", 0)
    return [f"Statuses of the matched bunches: {counts}. Size and weight are scored on the {sized} the "
            "pipeline sized (a bunch that runs out of the frame, `cut_by_frame`, gets no size)."]


def format_report(report: AccuracyReport) -> str:
    """Markdown tables of a report (stalk error, size, weight)."""
    which = "target bunches" if report.bunches == "target" else "bunches"
    lines = [f"Boxes from the {report.boxes}; {report.frames} frames, {report.matched} of "
             f"{report.truth_bunches} visible truth {which} matched (box IoU ≥ 0.5).", *_status_line(report), "",
             "| stalk point vs truth | n | mean (mm) | median (mm) | 95th pct (mm) |",
             "| --- | ---: | ---: | ---: | ---: |"]
    clear = report.clear or {}
    view = f", clear view (≥ {100 * clear.get('min_visible', CLEAR_VIEW):.0f} % visible)"
    inside, split = [], ""
    for stats, suffix in ((report.stalk, ""), (clear.get("stalk", {}), view)):
        for key, label in (("surface", "surface point"), ("axis", "axis point"),
                           ("off_axis", "axis point, off the stalk's axis")):
            s = stats.get(key)
            if s is None:
                continue
            lines.append(f"| {label}{suffix} | {s.get('n', 0)} | {_fmt(s.get('mean_mm'), '.1f')} | "
                         f"{_fmt(s.get('median_mm'), '.1f')} | {_fmt(s.get('p95_mm'), '.1f')} |")
            if "inside_stalk" in s:
                inside.append(f"{100 * s['inside_stalk']:.0f} % of {s['n']}{suffix.replace(', ', ' in ')}")
            if s.get("hidden", {}).get("n") and not suffix:
                h, v = s["hidden"], s["shown"]
                split = (f" Found hidden at the box centre (`stalk_hidden`): {h['n']} of {s['n']}, off the axis by "
                         f"{h['mean_mm']:.1f} mm on average (median {h['median_mm']:.1f}); the others "
                         f"{_fmt(v.get('mean_mm'), '.1f')} mm (median {_fmt(v.get('median_mm'), '.1f')}).")
    if inside:
        lines += ["", "*Off the stalk's axis* = the axis point's distance to the true centreline of the labelled "
                  "stalk, wherever along it the point lies (the point against the truth's axis point also "
                  "counts how far along the stalk it sits, which the box's vertical placement decides). "
                  "Axis points inside the stalk (within its radius of the centreline): " + "; ".join(inside) + "."
                  + split]
    lines += ["", "| quantity | n | R² | RMSE | MAPE (%) | bias |", "| --- | ---: | ---: | ---: | ---: | ---: |"]
    for stats, suffix in ((report.size, ""), (clear.get("size", {}), view)):
        for key, label in (("h_mm", "bunch height h (mm)"), ("w_mm", "bunch width w (mm)")):
            s = stats.get(key)
            if s:
                lines.append(f"| {label}{suffix} | {s['n']} | {_fmt(s['r2'])} | {_fmt(s['rmse'], '.1f')} | "
                             f"{_fmt(s['mape'], '.1f')} | {_fmt(s['bias'], '.1f')} |")
    for weights, suffix in ((report.weight, ""), (clear.get("weight", {}), view)):
        for key, s in weights.items():
            if "error" in s:
                lines.append(f"| weight, {key}{suffix} | - | - | - | - | {s['error']} |")
                continue
            if "fit_on" in s:
                name = key.removesuffix(", other set")
                label = f"weight (kg), {name} (fit on {s['n_fit']} bunches of {s['fit_on']}; all)"
            else:
                label = f"weight (kg), {key}" + (f" (fit on {s['n_fit']}, held-out)" if "n_fit" in s else " (all)")
            lines.append(f"| {label}{suffix} | {s['n']} | {_fmt(s['r2'])} | {_fmt(s['rmse'])} | "
                         f"{_fmt(s['mape'], '.1f')} | {_fmt(s['bias'])} |")
    return "\n".join(lines + _occlusion_lines(report.by_occlusion))


def _occlusion_lines(table: dict) -> list[str]:
    if not table:
        return []
    lines = ["", f"By occlusion (the share of the object that objects in front hide, from the truth's "
             f"{table['source']}; bunches binned by their own, stalks by theirs):", "",
             "| occluded | bunches sized | h MAPE (%) | w MAPE (%) | stalks | axis point mean / median (mm) "
             "| off the axis, mean (mm) |", "| --- | ---: | ---: | ---: | ---: | ---: | ---: |"]
    for b in table["bins"]:
        shut = "]" if b["hi"] >= 1.0 else ")"
        lines.append(f"| [{100 * b['lo']:.0f}, {100 * b['hi']:.0f}{shut} % | {b['bunches']} | "
                     f"{_fmt(b.get('h_mm_mape'), '.1f')} | {_fmt(b.get('w_mm_mape'), '.1f')} | {b['stalks']} | "
                     f"{_fmt(b.get('axis_mean_mm'), '.1f')} / {_fmt(b.get('axis_median_mm'), '.1f')} | "
                     f"{_fmt(b.get('off_axis_mean_mm'), '.1f')} |")
    return lines


def plot_report(report: AccuracyReport, folder: str | os.PathLike) -> list[Path]:
    """Scatter plots (truth vs measured) of h, w and weight, and the stalk error histogram, as PNGs."""
    import matplotlib

    matplotlib.use("Agg", force=False)
    import matplotlib.pyplot as plt

    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    rows = [r for r in report.rows if r.record["h_mm"] is not None]
    written = []
    fig, axes = plt.subplots(1, 3, figsize=(14, 4.5), dpi=110)
    for ax, key, unit in zip(axes, ("h_mm", "w_mm", "weight_kg"), ("mm", "mm", "kg"), strict=True):
        pts = [(r.truth[key], r.record[key]) for r in rows if r.record[key] is not None]
        if len(pts) >= 2:
            t, e = np.array(pts).T
            ax.scatter(t, e, s=12, alpha=0.7)
            lo, hi = min(t.min(), e.min()), max(t.max(), e.max())
            ax.plot([lo, hi], [lo, hi], "k--", lw=1)
            ax.set_title(f"{key}: R²={metrics.r2(t, e):.3f}, RMSE={metrics.rmse(t, e):.2f} {unit}", fontsize=9)
        ax.set_xlabel(f"true {key.split('_')[0]} ({unit})")
        ax.set_ylabel(f"measured {key.split('_')[0]} ({unit})" + (" — paper h+Vp" if key == "weight_kg" else ""))
        ax.grid(alpha=0.3)
    fig.tight_layout()
    written.append(folder / "size_weight_scatter.png")
    fig.savefig(written[-1])
    plt.close(fig)
    fig, ax = plt.subplots(figsize=(6, 4), dpi=110)
    for key, truth_key in (("stalk_xyz_mm", "stalk_surface_xyz_mm"), ("stalk_axis_xyz_mm", "stalk_axis_xyz_mm")):
        d = _distances(report.rows, key, truth_key)
        if d.size:
            ax.hist(np.clip(d, 0, 100), bins=40, range=(0, 100), alpha=0.6,
                    label=f"{truth_key} (mean {d.mean():.1f} mm)")
    ax.set_xlabel("stalk localization error (mm, clipped at 100)")
    ax.set_ylabel("bunches")
    if ax.get_legend_handles_labels()[0]:  # no located stalk: nothing to label
        ax.legend(fontsize=8)
    fig.tight_layout()
    written.append(folder / "stalk_error_hist.png")
    fig.savefig(written[-1])
    plt.close(fig)
    if report.by_occlusion:
        written.append(_plot_occlusion(report, folder / "error_by_occlusion.png", plt))
    return written


def _plot_occlusion(report: AccuracyReport, path: Path, plt) -> Path:
    """Each stalk's axis point error and each sized bunch's h and w error against the object's own
    occluded share (the points behind :func:`occlusion_table`), with the bins' means."""
    fig, (ax_s, ax_b) = plt.subplots(1, 2, figsize=(12, 4.5), dpi=110)
    edges = [lo for lo, _ in OCCLUSION_BINS] + [1.0]
    stalks = [(share, np.linalg.norm(np.subtract(r.record["stalk_axis_xyz_mm"], r.truth["stalk_axis_xyz_mm"])),
               distance_to_polyline(r.record["stalk_axis_xyz_mm"], r.truth["stalk_centreline_xyz_mm"])
               if r.truth.get("stalk_centreline_xyz_mm") else math.nan)
              for r in report.rows for share in [occluded_share(r.truth, "stalk_")[0]]
              if share is not None and r.record.get("stalk_axis_xyz_mm") is not None
              and r.truth.get("stalk_axis_xyz_mm") is not None]
    if stalks:
        s, d, off = np.array(stalks).T
        ax_s.scatter(s, np.clip(d, 0, 200), s=10, alpha=0.6, label="to the truth's axis point")
        if np.isfinite(off).any():
            ax_s.scatter(s, np.clip(off, 0, 200), s=10, alpha=0.6, marker="x", label="off the stalk's axis")
        means = [b.get("axis_mean_mm", math.nan) for b in report.by_occlusion["bins"]]
        ax_s.stairs(np.clip(means, 0, 200), edges, baseline=None, color="k", lw=1.5,
                    label="bin mean (to the axis point)")
        ax_s.legend(fontsize=8)
    ax_s.set_xlabel("stalk occluded by objects in front (share)")
    ax_s.set_ylabel("stalk axis point error (mm, clipped at 200)")
    bunches = [(share, 100 * (r.record[k] - r.truth[k]) / r.truth[k], k)
               for r in report.rows if r.record["h_mm"] is not None
               for share in [occluded_share(r.truth, "")[0]] if share is not None for k in ("h_mm", "w_mm")]
    for key, marker in (("h_mm", "o"), ("w_mm", "x")):
        pts = np.array([(s, e) for s, e, k in bunches if k == key])
        if len(pts):
            ax_b.scatter(pts[:, 0], pts[:, 1], s=10, alpha=0.6, marker=marker, label=key.split("_")[0])
    if bunches:
        ax_b.axhline(0, color="k", lw=1)
        ax_b.legend(fontsize=8)
    ax_b.set_xlabel("bunch occluded by objects in front (share)")
    ax_b.set_ylabel("size error (% of the true size)")
    for ax in (ax_s, ax_b):
        ax.set_xlim(0, 1)
        ax.grid(alpha=0.3)
    fig.suptitle(f"{report.boxes} boxes; occlusion from the truth's {report.by_occlusion['source']}", fontsize=9)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)
    return path

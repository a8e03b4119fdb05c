"""COCO-style detection accuracy, torch-free: AP50, AP50:95 and AP30 per class with pycocotools' COCOeval,
and PR curves. Used by training's validation (:mod:`yolobanana.train.evaluate`) and by ``yolobanana eval``,
also on an ONNX model without PyTorch.

Ground truth is the dataset's COCO file ``annotations/<split>.json`` (``category_id`` 1 = bunch,
2 = stalk; ``iscrowd: 1`` objects are ignored by COCOeval). Without that file the YOLO labels are
converted (no ignored objects). Detections are in pixels of the ``images/<split>`` files.
"""

from __future__ import annotations

import contextlib
import io
import json
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .errors import InputError

#: Score threshold and NMS IoU of an AP run (training's validation and ``yolobanana eval``): a threshold
#: this low lets the precision-recall curve reach the detector's full recall.
AP_CONF, AP_IOU = 0.001, 0.6


@dataclass
class APResult:
    """COCOeval summary. ``per_class[name] = {"AP50": f, "AP50_95": f, "AP30": f}`` (AP30: at IoU 0.3,
    a looser match that tells a box in the right place from a missed object, telling for thin stalk
    boxes a few pixels wide); ``precision`` is COCOeval's ``(T=10 IoUs 0.5:0.95, R=101 recalls,
    K classes)`` array for all areas at 100 detections (-1 = no GT)."""

    names: tuple[str, ...]
    per_class: dict = field(default_factory=dict)
    map50: float = 0.0
    map: float = 0.0
    precision: np.ndarray | None = None

    def as_dict(self) -> dict:
        return {"per_class": self.per_class, "mAP50": self.map50, "mAP50_95": self.map}

    def table(self) -> str:
        """Human table: class, AP50, AP50:95, AP30 (percent)."""
        lines = [f"{'class':<10} {'AP50':>7} {'AP50:95':>8} {'AP30':>7}"]
        for n in self.names:
            pc = self.per_class.get(n, {})
            ap50, ap, ap30 = (100 * pc.get(k, float("nan")) for k in ("AP50", "AP50_95", "AP30"))
            lines.append(f"{n:<10} {ap50:>6.2f}% {ap:>7.2f}% {ap30:>6.2f}%")
        lines.append(f"{'all':<10} {100 * self.map50:>6.2f}% {100 * self.map:>7.2f}%")
        return "\n".join(lines)


def load_coco_gt(root, split: str, dataset=None) -> dict:
    """The COCO ground-truth dict of a split: ``annotations/<split>.json`` or, if absent, from labels."""
    path = Path(root) / "annotations" / f"{split}.json"
    if path.exists():
        try:
            gt = json.loads(path.read_text())
        except json.JSONDecodeError as exc:
            raise InputError(f"invalid COCO JSON ({exc.msg} at line {exc.lineno})", path) from None
        for key in ("images", "annotations", "categories"):
            if key not in gt:
                raise InputError(f"COCO file lacks '{key}'", path)
        return gt
    if dataset is None:
        raise InputError(f"no annotations/{split}.json and no labels given", root)
    return coco_from_labels(dataset)


def coco_from_labels(dataset) -> dict:
    """COCO dict from a :class:`DetectionDataset`'s YOLO labels (classes k -> category_id k + 1)."""
    images, anns = [], []
    for i, f in enumerate(dataset.files):
        h0, w0 = dataset.orig_hw[i]
        images.append({"id": i + 1, "file_name": f.name, "width": w0, "height": h0})
        for c, cx, cy, w, h in dataset.labels[i].tolist():
            bw, bh = w * w0, h * h0
            anns.append({"id": len(anns) + 1, "image_id": i + 1, "category_id": int(c) + 1,
                         "bbox": [cx * w0 - bw / 2, cy * h0 - bh / 2, bw, bh], "area": bw * bh, "iscrowd": 0})
    cats = [{"id": k + 1, "name": f"class{k}"} for k in range(int(max([1, *[a["category_id"] for a in anns]])))]
    return {"images": images, "annotations": anns, "categories": cats}


def coco_ap(gt: dict, detections: list[dict], names) -> APResult:
    """Run COCOeval (bbox) on ``gt`` and ``detections`` (``{"image_id", "category_id", "bbox": [x, y, w, h],
    "score"}``). Class ``k`` of ``names`` is the ``k``-th category in ascending ``id``."""
    from pycocotools.coco import COCO
    from pycocotools.cocoeval import COCOeval

    names = tuple(names)
    result = APResult(names=names, per_class={n: {"AP50": 0.0, "AP50_95": 0.0, "AP30": 0.0} for n in names})
    gt = dict(gt)
    gt.setdefault("info", {})
    gt["annotations"] = [dict(a, area=a.get("area", a["bbox"][2] * a["bbox"][3]), iscrowd=a.get("iscrowd", 0))
                         for a in gt["annotations"]]
    cat_ids = sorted(c["id"] for c in gt["categories"])[: len(names)]
    if not detections or not gt["annotations"]:
        return result
    with contextlib.redirect_stdout(io.StringIO()):
        coco_gt = COCO()
        coco_gt.dataset = gt
        coco_gt.createIndex()
        coco_dt = coco_gt.loadRes([dict(d) for d in detections])
        ev = COCOeval(coco_gt, coco_dt, "bbox")
        ev.params.catIds = cat_ids
        ev.params.iouThrs = np.concatenate([[0.3], ev.params.iouThrs])  # 0.3, then COCO's 0.50:0.95
        ev.evaluate()
        ev.accumulate()
    prec = ev.eval["precision"][1:, :, :, 0, -1]  # (T, R, K), area all, maxDets 100
    loose = ev.eval["precision"][0, :, :, 0, -1]  # (R, K) at IoU 0.3
    result.precision = prec
    aps50, aps = [], []
    for k, n in enumerate(names[: len(cat_ids)]):
        p = prec[:, :, k]
        if (p > -1).any():
            ap50, ap30 = (float(np.mean(q[q > -1])) if (q > -1).any() else 0.0 for q in (p[0], loose[:, k]))
            ap = float(np.mean(p[p > -1]))
            result.per_class[n] = {"AP50": ap50, "AP50_95": ap, "AP30": ap30}
            aps50.append(ap50)
            aps.append(ap)
        else:  # no ground truth of this class
            result.per_class[n] = {"AP50": float("nan"), "AP50_95": float("nan"), "AP30": float("nan")}
    result.map50 = float(np.mean(aps50)) if aps50 else 0.0
    result.map = float(np.mean(aps)) if aps else 0.0
    return result


def to_coco_detections(dets: list[np.ndarray], files, gt: dict) -> list[dict]:
    """Detections per dataset file -> COCO result dicts, matched to ``gt`` images by file name."""
    by_name = {Path(im["file_name"]).name: im["id"] for im in gt["images"]}
    cat_ids = sorted(c["id"] for c in gt["categories"])
    out = []
    for det, f in zip(dets, files, strict=True):
        if f.name not in by_name:
            raise InputError("image not listed in the COCO annotations", f)
        image_id = by_name[f.name]
        for x1, y1, x2, y2, s, c in det.tolist():
            out.append({"image_id": image_id, "category_id": cat_ids[int(c)], "bbox": [x1, y1, x2 - x1, y2 - y1],
                        "score": s})
    return out


def plot_pr_curves(result: APResult, path) -> Path | None:
    """Precision–recall curves per class at IoU 0.5 and 0.75 (PNG); ``None`` when nothing was evaluated."""
    if result.precision is None:
        return None
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    recall = np.linspace(0, 1, 101)
    fig, ax = plt.subplots(figsize=(6, 5))
    for k, n in enumerate(result.names[: result.precision.shape[2]]):
        for t, style in ((0, "-"), (5, "--")):
            p = result.precision[t, :, k]
            if (p > -1).any():
                ap = np.mean(p)
                ax.plot(recall, np.where(p < 0, np.nan, p), style, label=f"{n} IoU {0.5 + 0.05 * t:.2f} (AP {ap:.3f})")
    ax.set(xlabel="recall", ylabel="precision", xlim=(0, 1), ylim=(0, 1.02), title="Precision-recall (COCOeval)")
    ax.grid(alpha=0.3)
    ax.legend(loc="lower left", fontsize=8)
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path

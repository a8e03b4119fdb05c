"""Training the stalk refiner (:mod:`yolobanana.stalk_refine`) on synthetic frames.

Samples (:func:`collect_samples`): the runtime detector runs on each frame of a ``yolobanana synth``
folder at the AP's score threshold; its stalk boxes get the pipeline's depth-fitted sides
(:func:`~yolobanana.stalk_box.kept_tightened`); each one that overlaps a labelled stalk at IoU ≥
:data:`MATCH_IOU` becomes a sample whose target is that label. So that the network also sees the boxes a
different detector would draw, every labelled stalk adds :data:`JITTERS` copies of its own box with
each edge moved at random (σ = 12 % of the side) and the sides pushed out by a random 0–30 % of the
width. Flagged labels (``ignore``) make no samples. With ``negatives``, up to :data:`NEGATIVES` of the
frame's other detector boxes (the highest-scoring that match no label, nor overlap a flagged one) become
samples too, marked not ``positive``: they teach only the IoU output, whose target is the IoU the moved
box reaches with the nearest label (0 where none overlaps), so that the rescoring learns to push down
boxes on something other than a stalk.

The network (:class:`RefinerNet`): seven 3×3 convolutions with BatchNorm and ReLU (three of stride 2),
a 128-unit layer, five outputs. The loss: 1 − IoU of the moved box with the target plus the L1 distance
of their edges (window units), and a binary cross-entropy that teaches the fifth output the IoU the
moved box reaches (for the negatives, the cross-entropy alone). Horizontal mirroring and a small colour
shift augment. AdamW, one-cycle schedule.
"""

from __future__ import annotations

import math
import time
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
import torch
from torch import nn

from ..atomic import write_rows_csv
from ..boxes import STALK, Detection, box_iou
from ..coco_eval import AP_CONF, AP_IOU, load_coco_gt
from ..errors import InputError
from ..frames import read_frame_folder
from ..stalk_box import kept_tightened
from ..stalk_refine import CHANNELS, DEFAULT_GEOMETRY, CropGeometry, apply_moves, stalk_crop, to_window
from .checkpoint import load_checkpoint, save_checkpoint, versions

#: A detector box that overlaps a labelled stalk this much becomes a sample with that label as target.
MATCH_IOU = 0.25
#: Jittered copies of each labelled stalk's own box.
JITTERS = 3
#: The detector's score and NMS thresholds while collecting: the AP's (low-scoring boxes are scored too,
#: and a looser NMS leaves more than one box on some stalks, each a sample).
COLLECT_CONF, COLLECT_IOU = AP_CONF, AP_IOU
#: Negatives a frame gives at most (its highest-scoring unmatched boxes).
NEGATIVES = 8


@dataclass
class Samples:
    """``crops`` (N, 5, H, W) float16, ``targets`` and ``inputs`` (N, 4): the label and the input box in
    the input box's window coordinates; ``jittered`` (N,) bool; ``positive`` (N,) bool, False for a
    negative (its target is the nearest label, or a box out of reach where none overlaps; default all
    True)."""

    crops: np.ndarray
    targets: np.ndarray
    inputs: np.ndarray
    jittered: np.ndarray
    positive: np.ndarray | None = None

    FIELDS = ("crops", "targets", "inputs", "jittered", "positive")

    def __post_init__(self):
        if self.positive is None:
            self.positive = np.ones(len(self.crops), bool)

    def __len__(self) -> int:
        return len(self.crops)

    @staticmethod
    def concat(parts) -> Samples:
        parts = list(parts)
        return Samples(*(np.concatenate([getattr(p, k) for p in parts]) for k in Samples.FIELDS))


def _stalk_labels(gt: dict, image: dict, scale: float) -> list[tuple[tuple, bool]]:
    stalk_id = next(c["id"] for c in gt["categories"] if c["name"] == "stalk")
    out = []
    for a in gt["annotations"]:
        if a["image_id"] == image["id"] and a["category_id"] == stalk_id:
            x, y, w, h = (float(v) * scale for v in a["bbox"])
            out.append(((x, y, x + w, y + h), bool(a.get("ignore", 0) or a.get("iscrowd", 0))))
    return out


def collect_samples(data, split: str, detector, *, seed: int = 0, jitters: int = JITTERS,
                    geometry: CropGeometry = DEFAULT_GEOMETRY, progress=None, refiner=None,
                    negatives: bool = False) -> Samples:
    """The samples of one split of a ``yolobanana synth`` folder (module docstring). ``detector``: a
    :class:`~yolobanana.detector.Detector` (its ``conf`` and ``iou`` set to :data:`COLLECT_CONF` and
    :data:`COLLECT_IOU` meanwhile). ``refiner``: a :class:`~yolobanana.stalk_refine.StalkRefiner` whose
    first pass redraws each matched detector box, the redrawn box becoming one more sample with the same
    label (what a later pass sees; it counts as not jittered). ``negatives``: add the unmatched boxes
    (module docstring)."""
    data = Path(data)
    gt = load_coco_gt(data, split)
    rng = np.random.default_rng(seed)
    crops, targets, inputs, jittered, positive = [], [], [], [], []
    thresholds = detector.conf, detector.iou
    detector.conf, detector.iou = COLLECT_CONF, COLLECT_IOU
    try:
        for image in (progress(gt["images"]) if progress else gt["images"]):
            folder = data / "frames" / Path(image["file_name"]).stem
            if not folder.is_dir():
                raise InputError(f"no frame folder for image {image['file_name']}", folder)
            frame = read_frame_folder(folder)
            labels = _stalk_labels(gt, image, frame.color.shape[1] / image["width"])
            found = [d for d in detector(frame.color).as_detections() if d.cls == STALK]
            tight, _ = kept_tightened(frame.depth_mm, found, detector.iou)
            pairs, unmatched = [], []
            overlap = np.zeros((len(tight), len(labels)))
            if tight and labels:
                overlap = box_iou(np.array([d.xyxy for d in tight], dtype=np.float64),
                                  np.array([box for box, _ in labels], dtype=np.float64))
            for d, row in zip(tight, overlap, strict=True):
                k = int(np.argmax(row)) if len(row) else None  # the first best label, as max() took it
                best = row[k] if k is not None else 0.0
                if best >= MATCH_IOU:
                    box, ignore = labels[k]
                    if not ignore:
                        pairs.append((tuple(d.xyxy), box, False))
                elif not any(ig and iou > 0 for (_, ig), iou in zip(labels, row, strict=True)):
                    unmatched.append((d, labels[k][0] if best > 0 else None))
            if refiner is not None and pairs:
                matched = [Detection(STALK, ref, 1.0) for ref, _, _ in pairs]
                moves, _ = refiner.predict(np.stack([stalk_crop(frame.color, frame.depth_mm, d.xyxy,
                                                                geometry=refiner.geometry) for d in matched]))
                for (_, box, _), moved in zip(list(pairs), apply_moves([d.xyxy for d in matched], moves,
                                                                       refiner.geometry), strict=True):
                    if moved[2] > moved[0] and moved[3] > moved[1]:
                        pairs.append((moved, box, False))
            for box, ignore in labels:
                if ignore:
                    continue
                w, h = box[2] - box[0], box[3] - box[1]
                for _ in range(jitters):
                    move = rng.normal(0.0, 0.12, 4) * (w, h, w, h)
                    grow = abs(rng.normal(0.0, 0.15)) * w
                    b = (box[0] + move[0] - grow, box[1] + move[1], box[2] + move[2] + grow, box[3] + move[3])
                    if b[2] - b[0] > 2 and b[3] - b[1] > 4:
                        pairs.append((b, box, True))
            samples = [(ref, box, jit, True) for ref, box, jit in pairs]
            if negatives:
                unmatched.sort(key=lambda u: -u[0].score)
                samples += [(tuple(d.xyxy), box, False, False) for d, box in unmatched[:NEGATIVES]]
            for ref, box, jit, pos in samples:
                crops.append(stalk_crop(frame.color, frame.depth_mm, ref, geometry=geometry).astype(np.float16))
                inputs.append(to_window(ref, ref, geometry))
                # no label near: a target two windows away, which no moved box reaches (IoU 0)
                targets.append(to_window(box, ref, geometry) if box is not None else inputs[-1] + 2.0)
                jittered.append(jit)
                positive.append(pos)
    finally:
        detector.conf, detector.iou = thresholds
    shape = (0, CHANNELS, geometry.out_h, geometry.out_w)
    return Samples(np.stack(crops) if crops else np.zeros(shape, np.float16),
                   np.array(targets, np.float32).reshape(-1, 4), np.array(inputs, np.float32).reshape(-1, 4),
                   np.array(jittered, bool), np.array(positive, bool))


def _conv(cin: int, cout: int, stride: int = 1) -> nn.Sequential:
    return nn.Sequential(nn.Conv2d(cin, cout, 3, stride, 1, bias=False), nn.BatchNorm2d(cout), nn.ReLU(inplace=True))


class RefinerNet(nn.Module):
    """Crops (N, 5, H, W) → (N, 5): four edge moves in window units, then the predicted IoU's logit.
    The last layer starts at zero, so an untrained refiner leaves every box as it is."""

    def __init__(self, width: int = 16, geometry: CropGeometry = DEFAULT_GEOMETRY):
        super().__init__()
        w = width
        self.features = nn.Sequential(_conv(CHANNELS, w), _conv(w, 2 * w, 2), _conv(2 * w, 2 * w),
                                      _conv(2 * w, 4 * w, 2), _conv(4 * w, 4 * w), _conv(4 * w, 8 * w, 2),
                                      _conv(8 * w, 8 * w))
        cells = math.ceil(geometry.out_h / 8) * math.ceil(geometry.out_w / 8)
        self.head = nn.Sequential(nn.Flatten(), nn.Linear(8 * w * cells, 128), nn.ReLU(inplace=True),
                                  nn.Linear(128, 5))
        nn.init.zeros_(self.head[-1].weight)
        nn.init.zeros_(self.head[-1].bias)

    def forward(self, crops: torch.Tensor) -> torch.Tensor:
        return self.head(self.features(crops))


def rowwise_iou(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """Row-wise IoU of two (N, 4) xyxy tensors (the same in window units as in pixels: the window's
    two axes scale each box alike)."""
    ix = (torch.minimum(a[:, 2], b[:, 2]) - torch.maximum(a[:, 0], b[:, 0])).clamp(min=0)
    iy = (torch.minimum(a[:, 3], b[:, 3]) - torch.maximum(a[:, 1], b[:, 1])).clamp(min=0)
    inter = ix * iy

    def area(t):
        return (t[:, 2] - t[:, 0]).clamp(min=0) * (t[:, 3] - t[:, 1]).clamp(min=0)

    return inter / (area(a) + area(b) - inter + 1e-9)


def refiner_loss(out: torch.Tensor, inputs: torch.Tensor, targets: torch.Tensor,
                 positive: torch.Tensor | None = None) -> tuple[torch.Tensor, torch.Tensor]:
    """``(loss, IoU of the moved boxes)`` for a batch (module docstring); the box terms are averaged
    over the ``positive`` rows (default all), the IoU output's cross-entropy over every row."""
    moved = inputs + out[:, :4]
    iou = rowwise_iou(moved, targets)
    bce = nn.functional.binary_cross_entropy_with_logits(out[:, 4], iou.detach())
    weight = torch.ones_like(iou) if positive is None else positive.to(out.dtype)
    n = weight.sum().clamp(min=1)
    box = ((1 - iou) * weight).sum() / n + ((moved - targets).abs().mean(1) * weight).sum() / n
    return box + bce, iou


def _mirror(t: torch.Tensor) -> torch.Tensor:
    return torch.stack([1 - t[:, 2], t[:, 1], 1 - t[:, 0], t[:, 3]], 1)


@dataclass(frozen=True)
class RefinerOptions:
    epochs: int = 10
    batch: int = 128
    lr: float = 2e-3
    weight_decay: float = 1e-4
    width: int = 16
    seed: int = 0
    held_out: float = 0.1


def train_refiner(samples: Samples, options: RefinerOptions = RefinerOptions(), out_dir=None,
                  geometry: CropGeometry = DEFAULT_GEOMETRY, progress: bool = True, log=print) -> dict:
    """Train a :class:`RefinerNet` on ``samples`` (a random ``held_out`` share of them kept for
    validation) and return its checkpoint dict; with ``out_dir``, write ``refiner.pt`` there after every
    epoch and ``metrics.csv``. A validation row reports the mean IoU of the input boxes with their
    labels and of the moved boxes, and the share of each at IoU ≥ 0.5."""
    if len(samples) < 2:
        raise InputError(f"too few refiner samples ({len(samples)}); give a larger 'yolobanana synth' folder")
    torch.manual_seed(options.seed)
    rng = np.random.default_rng(options.seed)
    order = rng.permutation(len(samples))
    n_val = max(1, int(round(options.held_out * len(samples)))) if options.held_out > 0 else 0
    val, train = order[:n_val], order[n_val:]
    model = RefinerNet(options.width, geometry)
    opt = torch.optim.AdamW(model.parameters(), lr=options.lr, weight_decay=options.weight_decay)
    per_epoch = max(1, len(train) // options.batch)
    sched = torch.optim.lr_scheduler.OneCycleLR(opt, max_lr=options.lr, total_steps=options.epochs * per_epoch,
                                                pct_start=0.1)
    rows = []
    out_dir = Path(out_dir) if out_dir is not None else None
    ckpt = {}
    for epoch in range(options.epochs):
        t0 = time.perf_counter()
        model.train()
        perm = rng.permutation(train)
        batches = range(per_epoch)
        if progress:
            from tqdm import tqdm

            batches = tqdm(batches, desc=f"epoch {epoch + 1}/{options.epochs}", unit="batch", leave=False)
        total = 0.0
        for k in batches:
            idx = np.sort(perm[k * options.batch:(k + 1) * options.batch])
            x = torch.from_numpy(samples.crops[idx].astype(np.float32))
            t = torch.from_numpy(samples.targets[idx])
            r = torch.from_numpy(samples.inputs[idx])
            flip = torch.rand(len(idx)) < 0.5
            x[flip] = x[flip].flip(-1)
            t[flip], r[flip] = _mirror(t[flip]), _mirror(r[flip])
            x[:, :3] += (torch.rand(len(idx), 3, 1, 1) - 0.5) * 0.1
            loss, _ = refiner_loss(model(x), r, t, torch.from_numpy(samples.positive[idx]))
            opt.zero_grad()
            loss.backward()
            opt.step()
            sched.step()
            total += float(loss.detach())
        row = {"epoch": epoch + 1, "loss": total / per_epoch, "train_s": round(time.perf_counter() - t0, 1),
               **validate(model, samples, val)}
        rows.append(row)
        log(f"epoch {epoch + 1}/{options.epochs}: loss {row['loss']:.4f}, held-out IoU {row['iou_in']:.3f} -> "
            f"{row['iou_out']:.3f}, at IoU >= 0.5 {100 * row['hit_in']:.1f} -> {100 * row['hit_out']:.1f} % "
            f"({row['train_s']:.0f} s)")
        ckpt = {"config": {"width": options.width, "geometry": asdict(geometry)}, "state_dict": model.state_dict(),
                "optimizer": opt.state_dict(), "epoch": epoch + 1, "metrics": row, "history": rows,
                "options": asdict(options), "n_samples": len(samples), "versions": versions()}
        if out_dir is not None:
            save_checkpoint(ckpt, out_dir / "refiner.pt")
            write_rows_csv(out_dir / "metrics.csv", rows)
    return ckpt


@torch.no_grad()
def validate(model: RefinerNet, samples: Samples, index) -> dict:
    """Over the positive samples: the mean IoU with the labels, and the share at IoU ≥ 0.5, before and
    after the moves. Over all: the IoU output's mean absolute error (``q_err``)."""
    if len(index) == 0:
        return {"iou_in": math.nan, "iou_out": math.nan, "hit_in": math.nan, "hit_out": math.nan,
                "q_err": math.nan, "n_val": 0}
    model.eval()
    index = np.sort(np.asarray(index))
    before, after, predicted = [], [], []
    for k in range(0, len(index), 512):
        idx = index[k:k + 512]
        r, t = torch.from_numpy(samples.inputs[idx]), torch.from_numpy(samples.targets[idx])
        out = model(torch.from_numpy(samples.crops[idx].astype(np.float32)))
        before.append(rowwise_iou(r, t))
        after.append(rowwise_iou(r + out[:, :4], t))
        predicted.append(torch.sigmoid(out[:, 4]))
    b, a, q = torch.cat(before), torch.cat(after), torch.cat(predicted)
    pos = torch.from_numpy(samples.positive[index])
    bp, ap = b[pos], a[pos]
    return {"iou_in": float(bp.mean()), "iou_out": float(ap.mean()), "hit_in": float((bp >= 0.5).float().mean()),
            "hit_out": float((ap >= 0.5).float().mean()), "q_err": float((q - a).abs().mean()),
            "n_val": int(len(index))}


def load_refiner(path) -> tuple[RefinerNet, dict]:
    """The network of a ``refiner.pt`` (eval mode) and its checkpoint."""
    ckpt = load_checkpoint(path)
    try:
        model = RefinerNet(ckpt["config"]["width"], CropGeometry(**ckpt["config"]["geometry"]))
        model.load_state_dict(ckpt["state_dict"])
    except (KeyError, TypeError, RuntimeError) as exc:  # a detector's checkpoint, or another network's
        raise InputError(f"not a yolobanana refiner checkpoint ({type(exc).__name__}: "
                         f"{str(exc).splitlines()[0] if str(exc) else ''})", path) from None
    return model.eval(), ckpt

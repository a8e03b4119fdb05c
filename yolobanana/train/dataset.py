"""Detection dataset over a ``yolobanana synth`` folder (docs/DEVELOPING.md, "Synthetic dataset layout").

Reads ``images/<split>/*.jpg|png`` and ``labels/<split>/<stem>.txt`` (YOLO ``cls cx cy w h``,
normalised; flagged objects are already left out by the writer). Images are decoded once, resized so
the long side is ``imgsz`` and cached in RAM as uint8 RGB.

Training samples are addressed by ``(index, epoch, size)`` tuples (see :class:`EpochBatches`), so a
sample depends only on (seed, epoch, index): the data order and augmentation are the same with any
number of loader workers, and a resumed run sees exactly the batches an uninterrupted one would.
"""

from __future__ import annotations

import math
from pathlib import Path

import cv2
import numpy as np

from ..errors import InputError
from .augment import AugmentConfig, flip, hsv_jitter, letterbox, mosaic_canvas, random_affine

IMAGE_SUFFIXES = (".jpg", ".jpeg", ".png")


def read_labels(path: Path, num_classes: int) -> np.ndarray:
    """``(N, 5)`` float32 ``cls, cx, cy, w, h`` (normalised) from a YOLO label file (an empty file: no
    objects). A missing file is an error: ``yolobanana synth`` writes one for every image, so a folder
    without one is damaged, and reading it as background would train the frame's objects away."""
    if not path.is_file():
        raise InputError("no label file for its image (a 'yolobanana synth' folder has one per image, empty "
                         "when the image holds no object; rerun the synth command to rebuild the frame)", path)
    rows = []
    for lineno, line in enumerate(path.read_text().splitlines(), 1):
        parts = line.split()
        if not parts:
            continue
        if len(parts) != 5:
            raise InputError(f"line {lineno}: expected 'cls cx cy w h', got {line.strip()!r}", path)
        try:
            vals = [float(p) for p in parts]
        except ValueError:
            raise InputError(f"line {lineno}: non-numeric value in {line.strip()!r}", path) from None
        cls = vals[0]
        if cls != int(cls) or not 0 <= cls < num_classes:
            raise InputError(f"line {lineno}: class {parts[0]} outside 0..{num_classes - 1}", path)
        if not all(math.isfinite(v) for v in vals[1:]) or min(vals[1:]) < 0 or max(vals[1:]) > 1.0001:
            raise InputError(f"line {lineno}: box values must be normalised to [0, 1]", path)
        rows.append(vals)
    return np.array(rows, np.float32).reshape(-1, 5)


def list_images(root: Path, split: str) -> list[Path]:
    folder = Path(root) / "images" / split
    if not folder.is_dir():
        raise InputError(f"no images/{split} folder (expected a 'yolobanana synth' dataset)", root)
    files = sorted(p for p in folder.iterdir() if p.suffix.lower() in IMAGE_SUFFIXES)
    if not files:
        raise InputError(f"images/{split} holds no .jpg/.png images", folder)
    return files


class DetectionDataset:
    """Images and labels of one split, cached in RAM.

    Args:
        root: dataset folder.
        split: ``train``, ``val`` or ``test``.
        imgsz: cache size: long side in pixels (training outputs are ``size × size`` squares with
            ``size <= imgsz``; validation images are letterboxed to multiples of ``stride``).
        num_classes: label classes allowed.
        augment: an :class:`AugmentConfig` for training, ``None`` for evaluation.
        seed: base seed of the augmentation.
        stride: validation letterbox granularity.
    """

    def __init__(self, root, split: str, imgsz: int, num_classes: int = 2, augment: AugmentConfig | None = None,
                 seed: int = 0, stride: int = 32):
        self.root = Path(root)
        self.split = split
        self.imgsz = int(imgsz)
        self.augment = augment
        self.seed = int(seed)
        self.stride = int(stride)
        self.files = list_images(self.root, split)
        label_dir = self.root / "labels" / split
        self.labels = [read_labels(label_dir / (f.stem + ".txt"), num_classes) for f in self.files]
        self.images: list[np.ndarray] = []
        self.orig_hw: list[tuple[int, int]] = []
        for f in self.files:
            img = cv2.imread(str(f), cv2.IMREAD_COLOR)
            if img is None:
                raise InputError("cannot decode image", f)
            h0, w0 = img.shape[:2]
            r = self.imgsz / max(h0, w0)
            if r != 1:
                img = cv2.resize(img, (round(w0 * r), round(h0 * r)),
                                 interpolation=cv2.INTER_AREA if r < 1 else cv2.INTER_LINEAR)
            self.images.append(cv2.cvtColor(img, cv2.COLOR_BGR2RGB))
            self.orig_hw.append((h0, w0))

    def __len__(self) -> int:
        return len(self.files)

    def boxes_px(self, i: int) -> np.ndarray:
        """``(N, 5)`` ``cls, x1, y1, x2, y2`` in pixels of the cached image ``i``."""
        lab = self.labels[i]
        h, w = self.images[i].shape[:2]
        out = np.empty_like(lab)
        out[:, 0] = lab[:, 0]
        out[:, 1] = (lab[:, 1] - lab[:, 3] / 2) * w
        out[:, 2] = (lab[:, 2] - lab[:, 4] / 2) * h
        out[:, 3] = (lab[:, 1] + lab[:, 3] / 2) * w
        out[:, 4] = (lab[:, 2] + lab[:, 4] / 2) * h
        return out

    def __getitem__(self, key):
        """Training: ``key = (index, epoch, size)`` -> ``(img (3, size, size) uint8, labels (N, 5))``
        with labels ``cls, cx, cy, w, h`` normalised to the output. Evaluation: ``key = index`` ->
        ``(img (3, H, W) uint8, index)`` letterboxed to multiples of ``stride``."""
        if self.augment is None:
            i = int(key)
            img = self.images[i]
            h, w = img.shape[:2]
            hw = (math.ceil(h / self.stride) * self.stride, math.ceil(w / self.stride) * self.stride)
            out, _, _ = letterbox(img, hw)
            return np.ascontiguousarray(out.transpose(2, 0, 1)), i
        i, epoch, size = (int(k) for k in key)
        return self._train_sample(i, epoch, size)

    def letterbox_params(self, i: int) -> tuple[float, tuple[int, int]]:
        """Scale and pad mapping pixels of ``images/<split>`` file ``i`` to its evaluation input."""
        h0, w0 = self.orig_hw[i]
        h, w = self.images[i].shape[:2]
        hw = (math.ceil(h / self.stride) * self.stride, math.ceil(w / self.stride) * self.stride)
        r = min(hw[0] / h, hw[1] / w)
        rh, rw = round(h * r), round(w * r)
        return r * h / h0, ((hw[1] - rw) // 2, (hw[0] - rh) // 2)

    def _train_sample(self, i: int, epoch: int, size: int):
        aug = self.augment
        rng = np.random.default_rng([self.seed, epoch, i])
        if rng.random() < aug.mosaic:
            others = rng.integers(0, len(self), size=3)
            idx = [i, *others.tolist()]
            canvas, boxes = mosaic_canvas([self.images[k] for k in idx], [self.boxes_px(k) for k in idx], rng,
                                          self.imgsz)
            base = size / self.imgsz
        else:
            canvas, r, (px, py) = letterbox(self.images[i], (self.imgsz, self.imgsz))
            boxes = self.boxes_px(i)
            boxes[:, 1:] = boxes[:, 1:] * r + np.array([px, py, px, py], np.float32)
            base = size / self.imgsz
        img, boxes = random_affine(canvas, boxes, rng, size, aug.scale, aug.translate, base_scale=base)
        img = hsv_jitter(img, rng, aug.hsv_h, aug.hsv_s, aug.hsv_v)
        img, boxes = flip(img, boxes, rng, aug.fliplr, aug.flipud)
        labels = np.zeros((len(boxes), 5), np.float32)
        if len(boxes):
            labels[:, 0] = boxes[:, 0]
            labels[:, 1] = (boxes[:, 1] + boxes[:, 3]) / 2 / size
            labels[:, 2] = (boxes[:, 2] + boxes[:, 4]) / 2 / size
            labels[:, 3] = (boxes[:, 3] - boxes[:, 1]) / size
            labels[:, 4] = (boxes[:, 4] - boxes[:, 2]) / size
        return np.ascontiguousarray(img.transpose(2, 0, 1)), labels


class EpochBatches:
    """Batch sampler yielding ``[(index, epoch, size), ...]`` in a seeded order per epoch.

    The order of epoch ``e`` is ``default_rng([seed, e]).permutation(n)``; under DDP with
    ``world`` ranks, rank ``r`` takes every ``world``-th index (the permutation is cut to a multiple
    of ``world`` so every rank runs the same number of steps). ``start`` skips batches already done
    (resume inside an epoch).
    """

    def __init__(self, n: int, batch: int, epoch: int, size: int, seed: int, rank: int = 0, world: int = 1,
                 start: int = 0):
        perm = np.random.default_rng([seed, epoch]).permutation(n)
        perm = perm[: len(perm) - len(perm) % world] if world > 1 else perm
        mine = perm[rank::world]
        self.batches = [mine[k : k + batch].tolist() for k in range(0, len(mine), batch)]
        self.batches = self.batches[start:]
        self.epoch, self.size = epoch, size

    def __len__(self) -> int:
        return len(self.batches)

    def __iter__(self):
        for b in self.batches:
            yield [(i, self.epoch, self.size) for i in b]


def steps_per_epoch(n: int, batch: int, world: int = 1) -> int:
    per_rank = (n - n % world) // world if world > 1 else n
    return math.ceil(per_rank / batch)


def collate_train(samples):
    """Stack ``(img, labels)`` samples -> ``(images uint8 (B, 3, S, S), targets (M, 6))``.

    ``targets`` rows: ``batch_index, cls, cx, cy, w, h`` (normalised).
    """
    import torch

    imgs = torch.from_numpy(np.stack([s[0] for s in samples]))
    rows = [np.concatenate((np.full((len(lab), 1), k, np.float32), lab), 1) for k, (_, lab) in enumerate(samples)]
    targets = torch.from_numpy(np.concatenate(rows, 0) if rows else np.zeros((0, 6), np.float32))
    return imgs, targets


def collate_eval(samples):
    """Pad letterboxed ``(img, index)`` samples to the largest in the batch (gray, bottom/right)."""
    import torch

    h = max(s[0].shape[1] for s in samples)
    w = max(s[0].shape[2] for s in samples)
    batch = np.full((len(samples), 3, h, w), 114, np.uint8)
    for k, (img, _) in enumerate(samples):
        batch[k, :, : img.shape[1], : img.shape[2]] = img
    return torch.from_numpy(batch), [s[1] for s in samples]

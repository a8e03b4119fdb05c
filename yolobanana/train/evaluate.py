"""Detection accuracy of a torch model: its predictions on an evaluation dataset, scored by
:mod:`yolobanana.coco_eval` (COCOeval AP50, AP50:95, AP30 per class)."""

from __future__ import annotations

import numpy as np
import torch
from torchvision.ops import batched_nms

from ..coco_eval import AP_CONF, AP_IOU, APResult, coco_ap, to_coco_detections


def postprocess(pred: torch.Tensor, conf: float = AP_CONF, iou: float = AP_IOU,
                max_det: int = 300) -> list[torch.Tensor]:
    """Decoded ``(B, N, 5 + nc)`` -> per image ``(n, 6)``: ``x1, y1, x2, y2, score, cls`` (input pixels).

    Score = objectness × class probability; every (box, class) above ``conf`` is a candidate
    (multi-label), then class-wise NMS (torchvision ``batched_nms``) at ``iou``.
    """
    out = []
    for p in pred:
        xy, wh = p[:, :2], p[:, 2:4]
        boxes = torch.cat((xy - wh / 2, xy + wh / 2), 1)
        scores = p[:, 4:5] * p[:, 5:]
        i, c = (scores > conf).nonzero(as_tuple=True)
        b, s = boxes[i], scores[i, c]
        if len(s) > 30000:
            top = s.topk(30000).indices
            b, s, c = b[top], s[top], c[top]
        keep = batched_nms(b, s, c, iou)[:max_det]
        out.append(torch.cat((b[keep], s[keep, None], c[keep, None].to(b.dtype)), 1))
    return out


@torch.no_grad()
def predict(model, dataset, batch: int = 8, device="cpu", conf: float = AP_CONF, iou: float = AP_IOU,
            progress: bool = False, tta: bool = False) -> list[np.ndarray]:
    """Detections per image of an evaluation :class:`DetectionDataset`, in ``images/<split>`` pixels.

    Returns a list of ``(n, 6)`` float arrays ``x1, y1, x2, y2, score, cls``. ``tta``: also on the
    mirrored batch, each image's two views fused as the runtime detector fuses them
    (:func:`yolobanana.detector.fuse_views`, at its NMS IoU :data:`~yolobanana.detector.NMS_IOU`: at
    this function's looser ``iou`` a thin stalk's two twins, a pixel or two apart, would both stay).
    """
    from .dataset import collate_eval

    was = model.training
    model.eval()
    results: list[np.ndarray] = [np.zeros((0, 6), np.float32)] * len(dataset)
    chunks = range(0, len(dataset), batch)
    if progress:
        from tqdm import tqdm

        chunks = tqdm(chunks, desc="eval", unit="batch", leave=False, disable=None)  # None: only on a terminal
    for start in chunks:
        imgs, idx = collate_eval([dataset[k] for k in range(start, min(start + batch, len(dataset)))])
        x = imgs.to(device).float() / 255
        dets = postprocess(model(x), conf, iou)
        if tta:
            dets = [_fused(a, b, x.shape[3]) for a, b in zip(dets, postprocess(model(x.flip(3)), conf, iou),
                                                              strict=True)]
        for det, i in zip(dets, idx, strict=True):
            det = det.cpu().numpy()
            r, (px, py) = dataset.letterbox_params(i)
            det[:, [0, 2]] = (det[:, [0, 2]] - px) / r
            det[:, [1, 3]] = (det[:, [1, 3]] - py) / r
            h0, w0 = dataset.orig_hw[i]
            det[:, [0, 2]] = det[:, [0, 2]].clip(0, w0)
            det[:, [1, 3]] = det[:, [1, 3]].clip(0, h0)
            results[i] = det
    model.train(was)
    return results


def _fused(det: torch.Tensor, mirrored: torch.Tensor, width: int) -> torch.Tensor:
    """One image's detections and those of its mirror (input pixels), fused into ``(n, 6)``."""
    from ..detector import NMS_IOU, fuse_views, mirror_boxes

    a, b = det.cpu().numpy(), mirrored.cpu().numpy()
    boxes = np.concatenate([a[:, :4], mirror_boxes(b[:, :4], width)])
    boxes, scores, classes = fuse_views(boxes, np.concatenate([a[:, 4], b[:, 4]]),
                                        np.concatenate([a[:, 5], b[:, 5]]).astype(np.int64), NMS_IOU)
    return torch.from_numpy(np.column_stack([boxes, scores, classes.astype(np.float32)]).astype(np.float32))


def evaluate_dataset(model, dataset, gt: dict, names, batch: int = 8, device="cpu", progress: bool = False,
                     tta: bool = False) -> APResult:
    """AP of ``model`` on an evaluation dataset against COCO ground truth ``gt`` (``tta``: see :func:`predict`)."""
    dets = predict(model, dataset, batch=batch, device=device, progress=progress, tta=tta)
    return coco_ap(gt, to_coco_detections(dets, dataset.files, gt), names)

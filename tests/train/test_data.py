"""Dataset reading, augmentation geometry, deterministic batches."""

from __future__ import annotations

import numpy as np
import pytest

from yolobanana.errors import InputError
from yolobanana.train.augment import AugmentConfig, flip, hsv_jitter, letterbox, mosaic_canvas, random_affine
from yolobanana.train.dataset import DetectionDataset, EpochBatches, read_labels


def white_box_image(h, w, box):
    img = np.zeros((h, w, 3), np.uint8)
    x1, y1, x2, y2 = box
    img[y1:y2, x1:x2] = 255
    return img


def bright_extent(img):
    """Bounding box of the bright pixels (the image content is the oracle for the box maths)."""
    ys, xs = np.nonzero(img[..., 0] > 200)
    return np.array([xs.min(), ys.min(), xs.max() + 1, ys.max() + 1], float)


def test_letterbox_maps_points_as_documented():
    img = white_box_image(90, 160, (40, 20, 80, 60))
    out, r, (px, py) = letterbox(img, (128, 128))
    assert out.shape == (128, 128, 3) and out[0, 0, 0] == 114  # gray padding on top
    np.testing.assert_allclose(bright_extent(out), np.array([40, 20, 80, 60]) * r + [px, py, px, py], atol=1)


@pytest.mark.parametrize("seed", range(5))
def test_affine_and_flip_move_boxes_with_the_pixels(seed):
    rng = np.random.default_rng(seed)
    img = white_box_image(200, 200, (60, 70, 120, 150))
    boxes = np.array([[1, 60, 70, 120, 150]], np.float32)
    out, b = random_affine(img, boxes, rng, 160, scale=0.3, translate=0.1, base_scale=0.8)
    out, b = flip(out, b, rng, 1.0, 1.0)
    assert b.shape == (1, 5) and b[0, 0] == 1
    np.testing.assert_allclose(b[0, 1:], bright_extent(out), atol=1.5)


def test_mosaic_places_four_images_with_their_boxes():
    rng = np.random.default_rng(0)
    imgs = [white_box_image(100, 120, (30, 20, 70, 60)) for _ in range(4)]
    boxes = [np.array([[k, 30, 20, 70, 60]], np.float32) for k in range(4)]
    canvas, b = mosaic_canvas(imgs, boxes, rng, 128)
    assert canvas.shape == (256, 256, 3) and len(b) == 4
    for row in b:
        x1, y1, x2, y2 = (int(round(v)) for v in row[1:])
        x1c, y1c, x2c, y2c = max(x1, 0), max(y1, 0), min(x2, 256), min(y2, 256)
        if x2c > x1c and y2c > y1c:
            assert canvas[y1c:y2c, x1c:x2c, 0].mean() > 250  # every box sits on its white patch


def test_hsv_jitter_is_seeded_and_keeps_gray():
    img = np.full((8, 8, 3), 128, np.uint8)
    img[:4] = (200, 180, 40)
    a = hsv_jitter(img, np.random.default_rng(1), 0.015, 0.7, 0.4)
    assert np.array_equal(a, hsv_jitter(img, np.random.default_rng(1), 0.015, 0.7, 0.4))
    assert not np.array_equal(a, img)
    assert np.ptp(a[4:].astype(int), axis=-1).max() <= 1  # gray stays gray (saturation 0)


def test_read_labels_errors_name_file_and_line(tmp_path):
    p = tmp_path / "x.txt"
    p.write_text("0 0.5 0.5 0.2 0.2\n1 0.5 0.5 0.2\n")
    with pytest.raises(InputError, match=r"x\.txt: line 2: expected 'cls cx cy w h'"):
        read_labels(p, 2)
    p.write_text("2 0.5 0.5 0.2 0.2\n")
    with pytest.raises(InputError, match="line 1: class 2 outside 0..1"):
        read_labels(p, 2)
    p.write_text("0 0.5 1.5 0.2 0.2\n")
    with pytest.raises(InputError, match="normalised"):
        read_labels(p, 2)
    p.write_text("")
    assert read_labels(p, 2).shape == (0, 5)  # an image without objects
    with pytest.raises(InputError, match=r"missing\.txt: no label file for its image .*rerun the synth command"):
        read_labels(tmp_path / "missing.txt", 2)


def test_dataset_errors(tmp_path):
    with pytest.raises(InputError, match="no images/train folder"):
        DetectionDataset(tmp_path, "train", 128)
    (tmp_path / "images" / "train").mkdir(parents=True)
    (tmp_path / "images" / "train" / "bad.jpg").write_bytes(b"not a jpeg")
    with pytest.raises(InputError, match="bad.txt: no label file for its image"):
        DetectionDataset(tmp_path, "train", 128)
    (tmp_path / "labels" / "train").mkdir(parents=True)
    (tmp_path / "labels" / "train" / "bad.txt").write_text("")
    with pytest.raises(InputError, match="bad.jpg: cannot decode image"):
        DetectionDataset(tmp_path, "train", 128)


def test_training_samples_are_deterministic_and_labels_normalised(tiny_dataset):
    ds = DetectionDataset(tiny_dataset, "train", 160, augment=AugmentConfig(), seed=7)
    assert len(ds) == 8 and ds.images[0].shape == (90, 160, 3)
    img, lab = ds[(3, 2, 128)]
    img2, lab2 = ds[(3, 2, 128)]
    assert img.shape == (3, 128, 128) and np.array_equal(img, img2) and np.array_equal(lab, lab2)
    assert not np.array_equal(img, ds[(3, 3, 128)][0])  # another epoch, another sample
    assert len(lab) and ((lab[:, 1:] >= 0) & (lab[:, 1:] <= 1)).all()
    ev = DetectionDataset(tiny_dataset, "val", 160)
    x, i = ev[1]
    assert x.shape == (3, 96, 160) and i == 1
    r, (px, py) = ev.letterbox_params(1)
    assert r == pytest.approx(0.5) and (px, py) == (0, 3)


def test_epoch_batches_are_seeded_and_split_across_ranks():
    a = EpochBatches(10, 3, epoch=1, size=64, seed=0)
    assert list(a) == list(EpochBatches(10, 3, epoch=1, size=64, seed=0))
    assert [len(b) for b in a] == [3, 3, 3, 1] and all(k[1:] == (1, 64) for b in a for k in b)
    r0 = [k[0] for b in EpochBatches(11, 2, 0, 64, 0, rank=0, world=2) for k in b]
    r1 = [k[0] for b in EpochBatches(11, 2, 0, 64, 0, rank=1, world=2) for k in b]
    assert len(r0) == len(r1) == 5 and not set(r0) & set(r1)
    resumed = EpochBatches(10, 3, epoch=1, size=64, seed=0, start=2)
    assert list(resumed) == list(a)[2:]

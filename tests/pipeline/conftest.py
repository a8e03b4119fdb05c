"""An ONNX detector that 'detects' exactly the packaged sample frame's boxes, for pipeline tests."""

from __future__ import annotations

import json
import shutil

import pytest

from yolobanana.commands.measure import sample_dir

torch = pytest.importorskip("torch")


@pytest.fixture(scope="session")
def sample_boxes():
    return json.loads((sample_dir() / "boxes.json").read_text())


def export_fixed_detector(boxes, path, **kwargs):
    """An ONNX detector that 'detects' ``boxes`` (dicts with ``xyxy``, ``cls``, ``score``, in the pixels of
    a 1280×720 image) on any input, through the 416 letterbox; returns ``path``. ``kwargs`` go to
    ``export_onnx`` (``nms=True``)."""
    from tests.export.conftest import FixedPredictions
    from yolobanana.export.onnx import export_onnx

    r, pad_y = 416 / 1280, 91.0
    rows = []
    for b in boxes:
        x1, y1, x2, y2 = b["xyxy"]
        cls = [1.0, 0.0] if b["cls"] == "bunch" else [0.0, 1.0]
        rows.append([(x1 + x2) / 2 * r, (y1 + y2) / 2 * r + pad_y, (x2 - x1) * r, (y2 - y1) * r,
                     b["score"], *cls])
    export_onnx(FixedPredictions(rows), path, config={"name": "fixed-sample"}, strides=(8, 16, 32),
                imgsz=416, dynamic=False, check=False, **kwargs)
    return path


def export_refiner_net(path, *, seed=0, geometry=None, random_head=False):
    """An untrained refiner network exported to ``path`` (ONNX): as initialised (it moves nothing and
    predicts IoU 0.5), or with its last layer drawn at random (``random_head``), so that two seeds give two
    refiners whose outputs differ. Returns ``path``."""
    from dataclasses import asdict

    from yolobanana.export.refiner import export_refiner
    from yolobanana.stalk_refine import CropGeometry
    from yolobanana.train.refiner import RefinerNet

    geometry = geometry or CropGeometry()
    torch.manual_seed(seed)
    net = RefinerNet(geometry=geometry)
    if random_head:
        torch.nn.init.normal_(net.head[-1].weight, std=0.05)
        torch.nn.init.normal_(net.head[-1].bias, std=0.5)
    checkpoint = path.with_suffix(".pt")
    torch.save({"config": {"width": 16, "geometry": asdict(geometry)}, "state_dict": net.state_dict(),
                "epoch": 0, "metrics": {"seed": seed}, "versions": {}}, checkpoint)
    assert export_refiner(checkpoint, path).parity_ok
    return path


def write_sample_frame_set(root, split, annotations):
    """The packaged sample frame as a one-frame 'yolobanana synth' folder at ``root``: its frame folder and
    the COCO truth of ``split`` (``annotations``: COCO dicts in the 640×360 image's pixels); returns ``root``."""
    shutil.copytree(sample_dir(), root / "frames" / "000000")
    coco = {"images": [{"id": 0, "file_name": "000000.jpg", "width": 640, "height": 360}],
            "categories": [{"id": 1, "name": "bunch"}, {"id": 2, "name": "stalk"}], "annotations": annotations}
    (root / "annotations").mkdir()
    (root / "annotations" / f"{split}.json").write_text(json.dumps(coco))
    return root


@pytest.fixture(scope="session")
def sample_onnx(tmp_path_factory, sample_boxes):
    """Fixed predictions equal to the sample's boxes."""
    return export_fixed_detector(sample_boxes, tmp_path_factory.mktemp("onnx") / "sample.onnx")


@pytest.fixture
def frame_set(tmp_path):
    """A folder of three copies of the sample frame folder."""
    root = tmp_path / "frames"
    for i in range(3):
        shutil.copytree(sample_dir(), root / f"{i:06d}")
    return root

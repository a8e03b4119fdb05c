import json

import numpy as np
import pytest

from yolobanana.detector import Detector, decode, letterbox, nms, session_options
from yolobanana.errors import InputError

torch = pytest.importorskip("torch")
export = pytest.importorskip("yolobanana.export.onnx")


def test_letterbox_geometry_and_inverse():
    img = np.zeros((720, 1280, 3), np.uint8)
    padded, lb = letterbox(img, (416, 416))
    assert padded.shape == (416, 416, 3)
    assert lb.ratio == pytest.approx(416 / 1280)
    assert lb.pad_x == 0 and lb.pad_y == 91  # (416 - 234) / 2
    assert np.all(padded[:91] == 114) and np.all(padded[-91:] == 114)
    box = np.array([[100.0, 200.0, 640.0, 700.0]])
    into = box * lb.ratio + [lb.pad_x, lb.pad_y, lb.pad_x, lb.pad_y]
    np.testing.assert_allclose(lb.to_original(into, 1280, 720), box, atol=1e-3)
    rect, lb2 = letterbox(img, (416, 416), auto=True)
    assert rect.shape == (256, 416, 3) and lb2.pad_y == 11


@pytest.mark.parametrize("shape", [(1, 3000, 3), (3000, 2, 3)])
def test_letterbox_keeps_a_sliver_of_an_image_one_pixel_thick(shape):
    """Scaled to 416 px on its long side, a 1×3000 image would round to no rows at all."""
    for auto, out in ((False, (416, 416)), (True, (32, 416) if shape[0] == 1 else (416, 32))):
        padded, lb = letterbox(np.full(shape, 7, np.uint8), (416, 416), auto=auto)
        assert padded.shape[:2] == out
        assert (padded == 7).any(axis=2).sum() == 416  # one row (or column) of image pixels
        painted = np.flatnonzero((padded == 7).any(axis=2).any(axis=1 if shape[0] == 1 else 0))
        assert list(painted) == [int(lb.pad_y if shape[0] == 1 else lb.pad_x)]  # where the letterbox says


def test_letterbox_reduces_a_large_frame_the_way_the_training_images_were_made():
    """1280×720 → 416: one 2× area halving (as the 640×360 training JPEGs were written), then an area
    resize."""
    import cv2

    rng = np.random.default_rng(0)
    img = cv2.resize(rng.integers(0, 255, (90, 160, 3), dtype=np.uint8), (1280, 720), interpolation=cv2.INTER_CUBIC)
    padded, lb = letterbox(img, (416, 416), auto=True)
    inner = padded[int(lb.pad_y): int(lb.pad_y) + 234]
    half = cv2.resize(img, (640, 360), interpolation=cv2.INTER_AREA)
    np.testing.assert_array_equal(inner, cv2.resize(half, (416, 234), interpolation=cv2.INTER_AREA))


def test_decode_and_classwise_nms():
    raw = np.array([[50, 50, 20, 20, 0.9, 0.9, 0.1], [52, 50, 20, 20, 0.8, 0.9, 0.1],
                    [50, 50, 20, 20, 0.9, 0.1, 0.9], [10, 10, 4, 4, 0.1, 0.5, 0.5]], np.float32)
    boxes, scores, classes = decode(raw, 0.25)
    assert len(boxes) == 3
    np.testing.assert_allclose(boxes[0], [40, 40, 60, 60])
    keep = nms(boxes, scores, classes, 0.25, 0.45)
    assert sorted(classes[keep].tolist()) == [0, 1]
    assert nms(np.zeros((0, 4)), np.zeros(0), np.zeros(0), 0.25, 0.45).size == 0


def _export(model, tmp_path, name="m.onnx", **kw):
    return export.export_onnx(model, tmp_path / name, config={"name": "fixed"}, strides=(8, 16, 32),
                              imgsz=416, metrics={"AP50": {"bunch": 0.5}}, **kw)


def test_session_options_keep_threads_from_spinning_unless_asked():
    quiet, busy = session_options(), session_options(threads=1, spinning=True)
    for key in ("session.intra_op.allow_spinning", "session.inter_op.allow_spinning"):
        assert quiet.get_session_config_entry(key) == "0" and busy.get_session_config_entry(key) == "1"
    assert quiet.intra_op_num_threads == 0 and busy.intra_op_num_threads == 1  # 0: ONNX Runtime's default


def test_detector_maps_boxes_back_and_reads_metadata(fixed_model, tmp_path):
    _export(fixed_model, tmp_path, dynamic=False, check=False)
    det = Detector(tmp_path / "m.onnx", conf=0.25, iou=0.45)
    assert det.names == ("bunch", "stalk") and det.stride == 32 and det.imgsz == (416, 416)
    assert det.config == {"name": "fixed"} and det.metrics == {"AP50": {"bunch": 0.5}}
    out = det(np.zeros((720, 1280, 3), np.uint8))
    assert len(out) == 2 and out.classes.tolist() == [0, 1]
    r, pad_y = 416 / 1280, 91
    want_bunch = [(208 - 50) / r, (200 - 60 - pad_y) / r, (208 + 50) / r, (200 + 60 - pad_y) / r]
    np.testing.assert_allclose(out.boxes[0], want_bunch, rtol=1e-5)
    assert out.as_list()[1]["cls"] == "stalk"


def test_imgsz_overrides_the_metadata_size_of_a_dynamic_model(fixed_model, tmp_path):
    _export(fixed_model, tmp_path, dynamic=True, check=False)
    det = Detector(tmp_path / "m.onnx", imgsz=512)
    assert det.imgsz == (512, 512)
    blob, lb = det.preprocess(np.zeros((720, 1280, 3), np.uint8))
    assert blob.shape == (1, 3, 288, 512) and lb.ratio == pytest.approx(512 / 1280)
    out = det(np.zeros((720, 1280, 3), np.uint8))
    r, pad_y = 512 / 1280, (288 - 288) / 2  # 1280x720 -> 512x288, a multiple of 32: no padding
    want_bunch = [(208 - 50) / r, (200 - 60 - pad_y) / r, (208 + 50) / r, (200 + 60 - pad_y) / r]
    np.testing.assert_allclose(out.boxes[0], want_bunch, rtol=1e-5)
    for bad in (500, 0, -32, 512.0, True):
        with pytest.raises(InputError, match="positive multiple of the model's stride 32"):
            Detector(tmp_path / "m.onnx", imgsz=bad)


def test_imgsz_other_than_a_fixed_models_size_is_refused(fixed_model, tmp_path):
    _export(fixed_model, tmp_path, dynamic=False, check=False)
    assert Detector(tmp_path / "m.onnx", imgsz=416).imgsz == (416, 416)
    with pytest.raises(InputError, match="exported for a fixed 416x416 input; export it with --dynamic"):
        Detector(tmp_path / "m.onnx", imgsz=480)


def test_mirror_tta_adds_the_mirror_views_boxes_and_fuses_twins(tmp_path):
    """The fixed model predicts the same rows for the image and for its mirror: a box centred on the
    input's vertical midline is its own mirror twin (fused into itself), an off-centre one comes back
    mirrored as a second detection."""
    from tests.export.conftest import FixedPredictions

    rows = [[208, 200, 100, 120, 0.9, 0.95, 0.05],  # bunch on the midline of the 416-wide input
            [100, 120, 12, 40, 0.8, 0.10, 0.90]]  # stalk left of it
    _export(FixedPredictions(rows), tmp_path, dynamic=False, check=False)
    img = np.zeros((720, 1280, 3), np.uint8)
    plain = Detector(tmp_path / "m.onnx")(img)
    tta = Detector(tmp_path / "m.onnx", tta=True)(img)
    assert len(plain) == 2 and len(tta) == 3
    np.testing.assert_allclose(tta.boxes[tta.classes == 0], plain.boxes[plain.classes == 0], rtol=1e-6)
    stalks = tta.boxes[tta.classes == 1]
    r = 416 / 1280
    np.testing.assert_allclose(sorted(0.5 * (stalks[:, 0] + stalks[:, 2])), [100 / r, 316 / r], rtol=1e-5)
    np.testing.assert_allclose(tta.scores[tta.classes == 1], plain.scores[plain.classes == 1].repeat(2), rtol=1e-6)


def test_mirror_tta_refuses_a_model_with_nms_inside(fixed_model, tmp_path):
    _export(fixed_model, tmp_path, "nms.onnx", dynamic=False, nms=True, check=False)
    with pytest.raises(InputError, match="exported with --nms"):
        Detector(tmp_path / "nms.onnx", tta=True)


def test_in_graph_nms_agrees_with_runtime_nms(fixed_model, tmp_path):
    _export(fixed_model, tmp_path, "plain.onnx", dynamic=False, check=False)
    _export(fixed_model, tmp_path, "nms.onnx", dynamic=False, nms=True, check=False)
    img = np.zeros((480, 640, 3), np.uint8)
    a = Detector(tmp_path / "plain.onnx")(img)
    b = Detector(tmp_path / "nms.onnx")(img)
    np.testing.assert_allclose(a.boxes, b.boxes, atol=1e-4)
    np.testing.assert_allclose(a.scores, b.scores, atol=1e-6)
    assert a.classes.tolist() == b.classes.tolist()


def test_parity_on_a_second_input_size(tmp_path):
    from tests.export.conftest import TinyGridDetector

    report = export.export_onnx(TinyGridDetector().eval(), tmp_path / "g.onnx", config={}, strides=(8,),
                                imgsz=416, dynamic=True)
    assert report.check_shape == (2, 3, 352, 448) and report.input_shape == (1, 3, 416, 416)
    assert report.parity_ok and report.max_abs_diff < 1e-3


@pytest.mark.filterwarnings("ignore::DeprecationWarning")  # the legacy exporter, as export/onnx.py uses it
def test_refuses_foreign_onnx(tmp_path, fixed_model):
    path = tmp_path / "foreign.onnx"
    torch.onnx.export(fixed_model, (torch.zeros(1, 3, 64, 64),), str(path), input_names=["images"],
                      output_names=["output0"], opset_version=17, dynamo=False)
    with pytest.raises(InputError, match="not a yolobanana detector"):
        Detector(path)
    (tmp_path / "junk.onnx").write_bytes(b"not a model")
    with pytest.raises(InputError, match="not a readable ONNX model"):
        Detector(tmp_path / "junk.onnx")
    with pytest.raises(InputError, match="not found"):
        Detector(tmp_path / "missing.onnx")


def test_refuses_wrong_input_name(tmp_path, fixed_model):
    import onnx

    _export(fixed_model, tmp_path, dynamic=False, check=False)
    proto = onnx.load(tmp_path / "m.onnx")
    proto.graph.input[0].name = "pixels"
    for node in proto.graph.node:
        node.input[:] = ["pixels" if i == "images" else i for i in node.input]
    onnx.save(proto, tmp_path / "renamed.onnx")
    with pytest.raises(InputError, match="input must be 'images'"):
        Detector(tmp_path / "renamed.onnx")


def test_detector_runs_with_torch_blocked(fixed_model, tmp_path):
    from tests.helpers.blocked import run_blocked

    _export(fixed_model, tmp_path, dynamic=False, check=False)
    proc = run_blocked(f"""
        import json, sys, numpy as np
        from yolobanana.detector import Detector
        det = Detector({str(tmp_path / 'm.onnx')!r})
        out = det(np.zeros((720, 1280, 3), np.uint8))
        assert 'torch' not in sys.modules
        print(json.dumps(out.as_list()))
    """)
    assert proc.returncode == 0, proc.stderr
    assert [d["cls"] for d in json.loads(proc.stdout)] == ["bunch", "stalk"]


@pytest.mark.skipif(int(__import__("cv2").__version__.split(".")[0]) < 5,
                    reason="the opencv engine needs OpenCV 5 or newer (its refusal of 4.x is tested below)")
def test_opencv_engine_agrees_with_onnx_runtime_and_refuses_what_it_cannot_run(fixed_model, tmp_path, monkeypatch):
    import cv2

    _export(fixed_model, tmp_path, "plain.onnx", dynamic=True, check=False)
    img = np.zeros((480, 640, 3), np.uint8)
    ort_boxes = Detector(tmp_path / "plain.onnx")(img)
    ort_tta = Detector(tmp_path / "plain.onnx", tta=True)(img)
    for tta, want in ((False, ort_boxes), (True, ort_tta)):  # mirror TTA runs a batch of two
        det = Detector(tmp_path / "plain.onnx", engine="opencv", tta=tta)
        assert det.engine == "opencv" and det.mish == "exp"  # the metadata's form when a file does not say
        det.session = None  # the network runs without ONNX Runtime
        got = det(img)
        assert len(got) == len(want) > 0
        np.testing.assert_allclose(got.boxes, want.boxes, atol=1e-3)
        np.testing.assert_allclose(got.scores, want.scores, atol=1e-5)
    with pytest.raises(InputError, match="engine must be one of onnxruntime, opencv, got 'tensorrt'"):
        Detector(tmp_path / "plain.onnx", engine="tensorrt")
    _export(fixed_model, tmp_path, "nms.onnx", dynamic=False, nms=True, check=False)
    with pytest.raises(InputError, match="the opencv engine runs models exported without --nms"):
        Detector(tmp_path / "nms.onnx", engine="opencv")

    def unreadable(path):
        raise cv2.error("OpenCV(5.1.0) onnx_importer.cpp:1: error: (-2) in function 'parse'\n> Unsupported op 'Foo'")

    monkeypatch.setattr(cv2.dnn, "readNetFromONNX", unreadable)
    with pytest.raises(InputError, match=r"OpenCV cannot read this model \(> Unsupported op 'Foo'\)"):
        Detector(tmp_path / "plain.onnx", engine="opencv")


def test_opencv_engine_refuses_opencv_4_with_a_one_line_reason(tmp_path, monkeypatch):
    import cv2

    from yolobanana import detector as detector_module

    monkeypatch.setattr(cv2, "__version__", "4.10.0")
    with pytest.raises(InputError, match="the opencv engine needs OpenCV 5 or newer, this is OpenCV 4.10.0"):
        detector_module.opencv_net(tmp_path / "any.onnx")

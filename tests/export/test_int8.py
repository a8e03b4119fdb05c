"""yolobanana.int8 and `yolobanana quantize`: INT8 copies of a detector that the runtime loads, their drift."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

onnx = pytest.importorskip("onnx")
pytest.importorskip("onnxruntime.quantization")

from yolobanana import int8  # noqa: E402
from yolobanana.cli import main  # noqa: E402
from yolobanana.detector import Detector  # noqa: E402
from yolobanana.errors import InputError  # noqa: E402
from yolobanana.pipeline import shipped_model_path  # noqa: E402


class _Fixed:
    """Stands in for a Detector: ``raw`` returns the same predictions whatever the input."""

    def __init__(self, rows):
        self.rows = np.asarray(rows, np.float32)[None]

    def raw(self, blob):
        return self.rows


def _calib_folder(root, train=3, val=2):
    """A folder laid out as `yolobanana synth` writes its images (smooth random colour fields)."""
    rng = np.random.default_rng(0)
    for split, n in (("train", train), ("val", val)):
        (root / "images" / split).mkdir(parents=True)
        for i in range(n):
            small = rng.integers(0, 255, (9, 16, 3), dtype=np.uint8)
            cv2.imwrite(str(root / "images" / split / f"{i:06d}.jpg"), cv2.resize(small, (640, 360)))
    return root


def test_drift_is_the_largest_score_change_and_the_share_of_float_detections_kept():
    # cx, cy, w, h, obj, p(bunch), p(stalk): scores obj * p
    ref = _Fixed([[0, 0, 1, 1, 0.9, 0.9, 0.1], [0, 0, 1, 1, 0.5, 0.1, 0.6], [0, 0, 1, 1, 0.1, 0.5, 0.5]])
    other = _Fixed([[0, 0, 1, 1, 0.9, 0.8, 0.1], [0, 0, 1, 1, 0.5, 0.1, 0.4], [0, 0, 1, 1, 0.1, 0.5, 0.5]])
    worst, kept = int8.drift(ref, other, [np.zeros(1)] * 3)
    assert worst == pytest.approx(0.1)  # stalk score of row 2: 0.30 -> 0.20
    assert kept == pytest.approx(1 / 2)  # float detections: bunch 0.81 (kept at 0.72), stalk 0.30 (lost at 0.20)
    nothing = _Fixed([[0, 0, 1, 1, 0.1, 0.5, 0.5]])  # no float detection: no share to keep, not 0 %
    worst, kept = int8.drift(nothing, _Fixed([[0, 0, 1, 1, 0.2, 0.5, 0.5]]), [np.zeros(1)])
    assert worst == pytest.approx(0.05) and np.isnan(kept)


@pytest.mark.parametrize(("layout", "int8_ops", "gone"), [
    ("QOperator, convolutions only", {"QLinearConv"}, {"Conv"}),  # the neck's LeakyReLU stays in float
    ("QOperator, convolutions and LeakyReLU", {"QLinearConv", "QLinearLeakyRelu"}, {"Conv", "LeakyRelu"}),
])
def test_quantised_shipped_model_keeps_the_metadata_the_runtime_needs(tmp_path, layout, int8_ops, gone):
    rng = np.random.default_rng(0)
    calib = [rng.random((1, 3, 224, 224), dtype=np.float32) for _ in range(2)]
    path = int8.quantize(int8.prepare(shipped_model_path(), tmp_path), tmp_path / "int8.onnx", calib, layout)
    det, ref = Detector(path), Detector(shipped_model_path())
    assert det.names == ref.names and det.stride == ref.stride and det.imgsz == ref.imgsz
    ops = {n.op_type for n in onnx.load(str(path)).graph.node}
    assert int8_ops <= ops and not ops & gone
    assert "Exp" in ops  # Mish stays in float
    assert det.raw(calib[0]).shape == ref.raw(calib[0]).shape


def test_the_default_layout_keeps_exactly_the_three_detection_heads_in_float(tmp_path):
    calib = [np.random.default_rng(0).random((1, 3, 224, 224), dtype=np.float32)]
    pre = int8.prepare(shipped_model_path(), tmp_path)
    assert sorted(int8.head_convolutions(pre)) == ["/head/convs.0/Conv", "/head/convs.1/Conv", "/head/convs.2/Conv"]
    path = int8.quantize(pre, tmp_path / "int8.onnx", calib)
    nodes = onnx.load(str(path)).graph.node
    assert sorted(n.name for n in nodes if n.op_type == "Conv") == sorted(int8.head_convolutions(pre))
    assert sum(n.op_type == "QLinearConv" for n in nodes) > 50  # every other convolution in INT8
    assert Detector(path).raw(calib[0]).shape == Detector(shipped_model_path()).raw(calib[0]).shape


def test_heads_in_float_needs_a_yolobanana_export(tmp_path):
    x = onnx.helper.make_tensor_value_info("images", onnx.TensorProto.FLOAT, [1, 3, 8, 8])
    w = onnx.numpy_helper.from_array(np.ones((1, 3, 1, 1), np.float32), "w")
    y = onnx.helper.make_tensor_value_info("y", onnx.TensorProto.FLOAT, [1, 1, 8, 8])
    graph = onnx.helper.make_graph([onnx.helper.make_node("Conv", ["images", "w"], ["y"], name="/other/Conv")],
                                   "g", [x], [y], [w])
    onnx.save(onnx.helper.make_model(graph), tmp_path / "foreign.onnx")
    with pytest.raises(InputError, match=r"foreign.onnx: no detection-head convolutions \(nodes named /head/"):
        int8.head_convolutions(tmp_path / "foreign.onnx")


def test_quantize_command_writes_a_model_that_run_loads_and_reports_its_drift(tmp_path, capsys):
    from yolobanana.commands.measure import sample_dir

    calib = _calib_folder(tmp_path / "calib")
    out = tmp_path / "m" / "int8.onnx"
    assert main(["quantize", str(shipped_model_path()), "--calib", str(calib), "--out", str(out),
                 "--frames", "3", "--held-out", "2"]) == 0
    text = capsys.readouterr().out
    assert f"wrote {out} (QOperator, convolutions and LeakyReLU, heads in float; calibrated on 3 images" in text
    # random colour fields: the float model detects nothing there, and the report says so
    assert "drift on 2 validation images: the float model detects nothing (score >= 0.25) there" in text
    assert "QLinearConv" in {n.op_type for n in onnx.load(str(out)).graph.node}
    assert [p.name for p in out.parent.iterdir()] == ["int8.onnx"]  # written atomically: no temporary left
    assert main(["run", str(sample_dir()), "--model", str(out), "--json", "--no-progress"]) == 0


def test_quantize_errors_name_the_problem_and_write_nothing(tmp_path, capsys):
    calib = _calib_folder(tmp_path / "calib", train=1)
    out = tmp_path / "int8.onnx"
    assert main(["quantize", str(shipped_model_path()), "--calib", str(calib), "--out", str(out)]) == 2
    assert "1 image in images/train, 32 needed (calibration images, --frames)" in capsys.readouterr().err
    assert main(["quantize", str(shipped_model_path()), "--calib", str(calib), "--out", str(out), "--frames", "1",
                 "--layout", "fp4"]) == 2
    assert "unknown INT8 layout 'fp4'; one of: 'QDQ, all operators'" in capsys.readouterr().err
    assert main(["quantize", str(tmp_path / "none.onnx"), "--calib", str(calib), "--out", str(out),
                 "--frames", "1"]) == 2
    assert "model file not found" in capsys.readouterr().err
    assert not out.exists()
    with pytest.raises(InputError, match="need at least one calibration image"):
        int8.quantize_detector(shipped_model_path(), out, calib, frames=0)


def test_quantize_runs_without_torch(tmp_path):
    from tests.helpers.blocked import run_blocked

    calib = _calib_folder(tmp_path / "calib", train=2, val=1)
    proc = run_blocked(f"""
        import sys
        from yolobanana.cli import main
        code = main(["quantize", {str(shipped_model_path())!r}, "--calib", {str(calib)!r}, "--out",
                     {str(tmp_path / "q.onnx")!r}, "--frames", "2", "--held-out", "1"])
        assert "torch" not in sys.modules
        sys.exit(code)
    """)
    assert proc.returncode == 0, proc.stderr


def test_a_model_with_nms_inside_is_refused(fixed_model, tmp_path):
    pytest.importorskip("torch")
    from yolobanana.export.onnx import export_onnx

    path = tmp_path / "nms.onnx"
    export_onnx(fixed_model, path, config={"name": "fixed"}, strides=(8, 16, 32), imgsz=416, dynamic=False,
                nms=True, check=False)
    with pytest.raises(InputError, match="exported with --nms"):
        int8.quantize_detector(path, tmp_path / "q.onnx", _calib_folder(tmp_path / "calib"), frames=1)


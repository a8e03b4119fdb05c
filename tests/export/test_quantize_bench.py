"""bench/quantize.py: INT8 copies of the detector that the runtime loads, and how far their scores drift."""

from __future__ import annotations

import numpy as np
import pytest

from tests.helpers.scripts import load_script

onnx = pytest.importorskip("onnx")
pytest.importorskip("onnxruntime.quantization")


class _Fixed:
    """Stands in for a Detector: ``raw`` returns the same predictions whatever the input."""

    def __init__(self, rows):
        self.rows = np.asarray(rows, np.float32)[None]

    def raw(self, blob):
        return self.rows


def test_drift_is_the_largest_score_change_and_the_share_of_float_detections_kept():
    tool = load_script("bench/quantize.py")
    # cx, cy, w, h, obj, p(bunch), p(stalk): scores obj * p
    ref = _Fixed([[0, 0, 1, 1, 0.9, 0.9, 0.1], [0, 0, 1, 1, 0.5, 0.1, 0.6], [0, 0, 1, 1, 0.1, 0.5, 0.5]])
    other = _Fixed([[0, 0, 1, 1, 0.9, 0.8, 0.1], [0, 0, 1, 1, 0.5, 0.1, 0.4], [0, 0, 1, 1, 0.1, 0.5, 0.5]])
    worst, kept = tool.drift(ref, other, [np.zeros(1)] * 3)
    assert worst == pytest.approx(0.1)  # stalk score of row 2: 0.30 -> 0.20
    assert kept == pytest.approx(1 / 2)  # float detections: bunch 0.81 (kept at 0.72), stalk 0.30 (lost at 0.20)


def test_quantised_shipped_model_keeps_the_metadata_the_runtime_needs(tmp_path):
    from yolobanana.detector import Detector

    tool = load_script("bench/quantize.py")
    rng = np.random.default_rng(0)
    calib = [rng.random((1, 3, 416, 416), dtype=np.float32) for _ in range(2)]
    layout = tool.LAYOUTS["QOperator, convolutions only"]
    path = tool.quantise(tool.prepare(tool.SHIPPED, tmp_path), tmp_path / "int8.onnx", calib, layout)
    det, ref = Detector(path), Detector(tool.SHIPPED)
    assert det.names == ref.names and det.stride == ref.stride
    ops = {n.op_type for n in onnx.load(str(path)).graph.node}
    assert "QLinearConv" in ops and "Conv" not in ops
    assert det.raw(calib[0]).shape == ref.raw(calib[0]).shape


def test_the_leaky_relu_layout_keeps_the_activations_in_int8_and_results_may_go_elsewhere(tmp_path):
    tool = load_script("bench/quantize.py")
    rng = np.random.default_rng(1)
    calib = [rng.random((1, 3, 224, 224), dtype=np.float32) for _ in range(2)]
    layout = tool.LAYOUTS["QOperator, convolutions and LeakyReLU"]
    path = tool.quantise(tool.prepare(tool.SHIPPED, tmp_path), tmp_path / "int8.onnx", calib, layout)
    ops = [n.op_type for n in onnx.load(str(path)).graph.node]
    assert "QLinearLeakyRelu" in ops and "LeakyRelu" not in ops  # the neck's 18 activations
    assert "Exp" in ops  # Mish stays in float
    assert tool.slug("QOperator, convolutions and LeakyReLU") == "qoperator-convolutions-and-leakyrelu"
    assert tool._results_flag(tool.RESULTS) == ""
    assert tool._results_flag(tmp_path / "r.md") == f" --results {tmp_path / 'r.md'}"

"""bench/quantize.py: file names for the saved INT8 models and where the section goes (the INT8 work itself:
tests/export/test_int8.py)."""

from __future__ import annotations

import pytest

from tests.helpers.scripts import load_script

onnx = pytest.importorskip("onnx")
pytest.importorskip("onnxruntime.quantization")


def test_saved_models_are_named_after_their_layout_and_results_may_go_elsewhere(tmp_path):
    tool = load_script("bench/quantize.py")
    assert tool.slug("QOperator, convolutions and LeakyReLU") == "qoperator-convolutions-and-leakyrelu"
    assert tool._results_flag(tool.RESULTS) == ""
    assert tool._results_flag(tmp_path / "r.md") == f" --results {tmp_path / 'r.md'}"

"""``yolobanana merge-refiners``: one refiner from the edge moves of one and the predicted IoU of another."""

import hashlib

import numpy as np
import pytest

from tests.pipeline.conftest import export_refiner_net
from yolobanana.cli import main
from yolobanana.errors import InputError
from yolobanana.pipeline import Pipeline
from yolobanana.refiner_merge import merge_refiners
from yolobanana.stalk_refine import CHANNELS, CropGeometry, StalkRefiner

pytest.importorskip("onnx")


@pytest.fixture(scope="module")
def two_refiners(tmp_path_factory):
    folder = tmp_path_factory.mktemp("parts")
    return (export_refiner_net(folder / "a.onnx", seed=1, random_head=True),
            export_refiner_net(folder / "b.onnx", seed=2, random_head=True))


def _crops(n):
    geometry = CropGeometry()
    rng = np.random.default_rng(3)
    return rng.uniform(-0.5, 0.5, (n, CHANNELS, geometry.out_h, geometry.out_w)).astype(np.float32)


def test_a_merged_refiner_moves_as_one_part_and_scores_as_the_other(two_refiners, tmp_path):
    a, b = two_refiners
    report = merge_refiners(a, b, tmp_path / "merged.onnx")
    assert report.path == tmp_path / "merged.onnx" and report.max_abs_diff < 1e-6
    crops = _crops(5)
    moves_a, quality_a = StalkRefiner(a).predict(crops)
    moves_b, quality_b = StalkRefiner(b).predict(crops)
    assert np.abs(moves_a - moves_b).max() > 1e-3 and np.abs(quality_a - quality_b).max() > 1e-3  # parts differ
    merged = StalkRefiner(report.path)
    moves, quality = merged.predict(crops)
    np.testing.assert_allclose(moves, moves_a, rtol=0, atol=1e-6)
    np.testing.assert_allclose(quality, quality_b, rtol=0, atol=1e-6)
    assert merged.geometry == CropGeometry() and merged.metrics == {"seed": 1}  # the moves part's training
    for role, path in (("moves", a), ("quality", b)):
        part = merged.parts[role]
        assert part["file"] == path.name and part["sha256"] == hashlib.sha256(path.read_bytes()).hexdigest()
    assert StalkRefiner(a).parts is None
    assert Pipeline.default(refiner=report.path).refiner.parts == merged.parts


def test_refiners_of_different_crops_or_no_refiner_do_not_merge(two_refiners, sample_onnx, tmp_path):
    a, _ = two_refiners
    small = export_refiner_net(tmp_path / "small.onnx", geometry=CropGeometry(out_w=32, out_h=64))
    with pytest.raises(InputError, match="crop differently"):
        merge_refiners(a, small, tmp_path / "m.onnx")
    with pytest.raises(InputError, match="not a yolobanana stalk refiner"):
        merge_refiners(a, sample_onnx, tmp_path / "m.onnx")
    with pytest.raises(InputError, match="not found"):
        merge_refiners(tmp_path / "missing.onnx", a, tmp_path / "m.onnx")
    assert not (tmp_path / "m.onnx").exists()


def test_merge_refiners_command(two_refiners, tmp_path, capsys):
    a, b = two_refiners
    out = tmp_path / "merged.onnx"
    assert main(["merge-refiners", "--moves", str(a), "--quality", str(b), "--out", str(out)]) == 0
    assert f"wrote {out}" in capsys.readouterr().out
    assert StalkRefiner(out).parts["quality"]["file"] == "b.onnx"
    assert main(["merge-refiners", "--moves", str(a), "--quality", str(tmp_path / "nope.onnx"),
                 "--out", str(tmp_path / "x.onnx")]) == 2
    assert "stalk refiner file not found" in capsys.readouterr().err


def test_the_shipped_refiner_is_the_merge_of_its_two_committed_parts(tmp_path):
    """The shipped file names its parts by SHA-256; merging the committed candidates again gives it back."""
    from pathlib import Path

    from yolobanana.stalk_refine import shipped_refiner_path

    candidates = Path(__file__).resolve().parents[2] / "candidates"
    moves = candidates / "stalk-refiner-v1" / "stalk-refiner.onnx"
    quality = candidates / "stalk-refiner-negatives" / "stalk-refiner.onnx"
    shipped = StalkRefiner(shipped_refiner_path())
    for role, path in (("moves", moves), ("quality", quality)):
        assert shipped.parts[role]["sha256"] == hashlib.sha256(path.read_bytes()).hexdigest(), role
    again = StalkRefiner(merge_refiners(moves, quality, tmp_path / "again.onnx").path)
    crops = _crops(4)
    for got, want in zip(again.predict(crops), shipped.predict(crops), strict=True):
        np.testing.assert_array_equal(got, want)

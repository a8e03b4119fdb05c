"""The axial depth noise's scale (``DepthNoise.depth_rms``, ``yolobanana synth --depth-rms``): its RMS against
SPEC §4.5's ``z² · subpixel / (fx · baseline)``, and that it changes nothing but the noise."""

from __future__ import annotations

import json

import numpy as np
import pytest

from yolobanana.cli import main
from yolobanana.data_synth.sensor import BASELINE_MM, DEFAULT_DEPTH_RMS, DepthNoise, depth_sensor

Z_MM = 2000.0
FX = 424.0
SUBPIXEL = 0.1


def _plane(depth_rms: float, seed: int) -> np.ndarray:
    """Raw depth (mm, float) of a flat wall at 2 m seen head-on, with only the axial noise left on."""
    noise = DepthNoise(subpixel=SUBPIXEL, max_range_mm=20000.0, hole_fraction=0.0, flying_prob=0.0,
                       depth_rms=depth_rms)
    z = np.full((480, 848), Z_MM)
    raw = depth_sensor(z, np.ones_like(z), FX, noise, np.random.default_rng(seed))
    return raw.astype(float) + np.where(raw > 0, 0.0, np.nan)  # depth unit 1 mm; the left band as NaN


@pytest.mark.parametrize("depth_rms", [DEFAULT_DEPTH_RMS, 1.0, 0.5])
def test_axial_noise_rms_is_depth_rms_times_the_spec_formula(depth_rms):
    sigma = Z_MM**2 * SUBPIXEL / (FX * BASELINE_MM)  # 18.9 mm
    rms = [np.sqrt(np.nanmean((_plane(depth_rms, seed) - Z_MM) ** 2)) for seed in range(4)]
    # 4 full frames: the RMS of the mixture varies by about 0.7 % from draw to draw (1 mm quantisation adds
    # 0.3 mm in quadrature, 0.01 % of it)
    assert np.mean(rms) / sigma == pytest.approx(depth_rms, rel=0.02)


def test_depth_rms_scales_the_same_draws():
    """Another depth_rms is the same noise, scaled: the frame's other random draws do not move."""
    base, spec = _plane(DEFAULT_DEPTH_RMS, 5) - Z_MM, _plane(1.0, 5) - Z_MM
    ok = np.isfinite(base)
    assert np.array_equal(ok, np.isfinite(spec))
    # rounding to the 1 mm unit is the only difference from an exact 1.25x
    assert np.abs(spec[ok] - base[ok] / DEFAULT_DEPTH_RMS).max() <= 1.0 + 1e-9


def test_a_frame_with_spec_noise_differs_only_in_its_depth():
    pytest.importorskip("open3d")
    from yolobanana.data_synth.frame import synthesize
    from yolobanana.data_synth.presets import PRESETS

    a = synthesize(11, 2, PRESETS["benchmark"], sensor_scale=0.25)
    b = synthesize(11, 2, PRESETS["benchmark"], sensor_scale=0.25, depth_rms=1.0)
    assert np.array_equal(a.color, b.color)
    assert a.truth == b.truth
    seen = (a.depth > 0) & (b.depth > 0)
    assert seen.mean() > 0.5 and not np.array_equal(a.depth, b.depth)
    # the noise, not the scene, changed: the two depths stay within the noise of each other
    assert np.median(np.abs(a.depth[seen].astype(float) - b.depth[seen])) < 40


def test_synth_records_depth_rms_and_refuses_to_mix_it(tmp_path, capsys):
    pytest.importorskip("open3d")
    out = tmp_path / "ds"
    args = ["synth", "--out", str(out), "--n", "1", "--sensor-scale", "0.25", "--imgsz", "64", "--quiet"]
    assert main([*args, "--depth-rms", "1"]) == 0
    capsys.readouterr()
    meta = json.loads((out / "dataset.json").read_text())
    assert meta["depth_rms"] == 1.0
    assert main(args) == 2
    assert "existing dataset has depth_rms=1.0, not 0.8" in capsys.readouterr().err
    # a set written before depth_rms was recorded was made with the default, and resumes with it
    meta.pop("depth_rms")
    meta["noise"] = True
    (out / "dataset.json").write_text(json.dumps(meta))
    assert main(args) == 0
    assert json.loads((out / "dataset.json").read_text())["depth_rms"] == DEFAULT_DEPTH_RMS
    capsys.readouterr()
    assert main([*args, "--depth-rms", "-1"]) == 2
    err = capsys.readouterr().err.strip()
    assert err == "yolobanana synth: error: --depth-rms must be in [0, 5] (SPEC §4.5's RMS is 1), got -1.0"


def test_the_help_names_the_default_the_generator_uses(capsys):
    with pytest.raises(SystemExit):
        main(["synth", "--help"])
    assert f"(default {DEFAULT_DEPTH_RMS:g}, what the" in " ".join(capsys.readouterr().out.split())

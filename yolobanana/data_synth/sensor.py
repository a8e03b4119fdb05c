"""A RealSense D435i as the generator sees it: two cameras, a depth→colour extrinsic, depth and colour noise.

Geometry (SPEC §4.5), sampled per frame around the nominal values of a D435i:

- depth camera (the left IR imager, origin of every truth point): 848×480, HFOV 87° ± 1.5°, principal
  point within ±4 px of the centre, model ``brown_conrady`` with zero coefficients (as the camera reports);
- colour camera: 1280×720, HFOV 69° ± 1°, principal point within ±6 px, model ``inverse_brown_conrady``
  with zero coefficients;
- depth→colour: ``p_color = R p_depth + t``, ``t ≈ (15, 0, 0) mm`` ± 0.3 mm per axis, ``R`` a rotation
  by up to ~0.3° about each axis.

Depth noise (all in the depth camera's pixels): axial, ``σ · (0.7 n + 0.45 s)`` with ``σ = z² · subpixel
/ (fx · baseline)`` (SPEC §4.5's RMS), baseline 50 mm, ``subpixel`` in [0.05, 0.15], ``n`` white and ``s``
a smooth field of RMS ≈ 0.86: RMS ≈ 0.80 σ, not σ (``docs/synth/README.md``, where the generator departs
from SPEC), unless ``DepthNoise.depth_rms`` asks for another multiple of σ (1.0: the SPEC's; the same draws,
scaled); the left invalid band (a pixel
``u < fx · baseline / z`` is not seen by the right imager); no depth below 280 mm, beyond a sampled
maximum range (6–10 m), on grazing surfaces and in random blob holes; flying pixels at depth edges;
quantisation to the depth unit (1 mm).

Colour: auto-exposure on the scene with jitter, white-balance gains, sensor noise, optional motion
and defocus blur, sRGB encoding.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from ..camera import Extrinsics, Intrinsics

BASELINE_MM = 50.0
DEPTH_SCALE = 0.001  # metres per depth unit
MIN_Z_MM = 280.0
#: RMS of the shipped axial noise mixture in units of SPEC §4.5's σ (0.801 ± 0.005 over 20 full-size draws)
DEFAULT_DEPTH_RMS = 0.80


def rotation_xyz(rx: float, ry: float, rz: float) -> np.ndarray:
    """Rotation matrix ``Rz @ Ry @ Rx`` (radians)."""
    cx, sx, cy, sy, cz, sz = np.cos(rx), np.sin(rx), np.cos(ry), np.sin(ry), np.cos(rz), np.sin(rz)
    rxm = np.array([[1, 0, 0], [0, cx, -sx], [0, sx, cx]])
    rym = np.array([[cy, 0, sy], [0, 1, 0], [-sy, 0, cy]])
    rzm = np.array([[cz, -sz, 0], [sz, cz, 0], [0, 0, 1]])
    return rzm @ rym @ rxm


def _sample_intrinsics(rng, size, hfov_deg, pp_px: float, nominal_width: int, model: str) -> Intrinsics:
    """Intrinsics of ``size`` (w, h) with HFOV uniform in ``hfov_deg``, fy within 0.1 % of fx and the
    principal point within ``pp_px`` (in pixels of a ``nominal_width`` image) of the centre."""
    w, h = size
    f = (w / 2) / np.tan(np.radians(rng.uniform(*hfov_deg)) / 2)
    k = w / nominal_width
    return Intrinsics(w, h, round(f, 4), round(f * (1 + rng.normal(0, 0.001)), 4),
                      round(w / 2 - 0.5 + rng.uniform(-pp_px, pp_px) * k, 4),
                      round(h / 2 - 0.5 + rng.uniform(-pp_px, pp_px) * k, 4), model)


@dataclass(frozen=True)
class D435i:
    """One sampled camera: intrinsics of both cameras and the depth→colour extrinsic."""

    depth: Intrinsics
    color: Intrinsics
    depth_to_color: Extrinsics

    @classmethod
    def sample(cls, rng, depth_size=(848, 480), color_size=(1280, 720)) -> D435i:
        depth = _sample_intrinsics(rng, depth_size, (85.5, 88.5), 4.0, 848, "brown_conrady")
        color = _sample_intrinsics(rng, color_size, (68.0, 70.0), 6.0, 1280, "inverse_brown_conrady")
        rot = rotation_xyz(*np.radians(rng.uniform(-0.3, 0.3, 3)))
        trans = np.array([15.0, 0.0, 0.0]) + rng.uniform(-0.3, 0.3, 3)
        return cls(depth, color, Extrinsics(rot, np.round(trans, 4)))

    def calibration(self) -> dict:
        """SPEC §4.1 ``calibration.json`` content."""
        return {
            "depth_scale": DEPTH_SCALE,
            "depth_intrinsics": self.depth.to_dict(),
            "color_intrinsics": self.color.to_dict(),
            "depth_to_color": self.depth_to_color.to_dict(),
        }


@dataclass(frozen=True)
class DepthNoise:
    """Parameters of the depth noise; ``enabled=False`` gives clean, quantised depth (range limits kept).

    ``depth_rms``: the axial noise's RMS as a multiple of SPEC §4.5's ``z² · subpixel / (fx · baseline)``;
    the default is what every shipped data set was made with (:data:`DEFAULT_DEPTH_RMS`), 1.0 follows the
    SPEC. Only the noise's scale changes: the random draws, and so the rest of the frame, stay the same.
    """

    subpixel: float = 0.08
    max_range_mm: float = 8000.0
    hole_fraction: float = 0.02
    flying_prob: float = 0.5
    enabled: bool = True
    depth_rms: float = DEFAULT_DEPTH_RMS

    @classmethod
    def sample(cls, rng) -> DepthNoise:
        return cls(
            float(rng.uniform(0.05, 0.15)),
            float(rng.uniform(6000, 10000)),
            float(rng.uniform(0.0, 0.04)),
            float(rng.uniform(0.2, 0.7)),
        )


def _smooth_noise(rng, shape, cells: int) -> np.ndarray:
    """Zero-mean, unit-RMS-ish smooth random field of ``shape`` from a coarse grid of ``cells`` columns."""
    h, w = shape
    ch = max(2, int(round(cells * h / w)))
    coarse = rng.normal(0, 1, (ch, cells)).astype(np.float32)
    return cv2.resize(coarse, (w, h), interpolation=cv2.INTER_CUBIC)


def depth_sensor(z_mm: np.ndarray, cos_incidence: np.ndarray, fx: float, noise: DepthNoise, rng) -> np.ndarray:
    """Turn true z (H, W) float mm (NaN / inf where no surface) into raw D435i depth (H, W) uint16 units.

    ``cos_incidence``: (H, W) |cos| of the angle between the viewing ray and the surface normal.
    """
    z = np.where(np.isfinite(z_mm), z_mm, 0.0).astype(np.float64)
    valid = (z > MIN_Z_MM) & (z < noise.max_range_mm)
    h, w = z.shape
    if noise.enabled:
        # flying pixels: at depth edges, some pixels take a depth between foreground and background
        zf = np.where(valid, z, noise.max_range_mm).astype(np.float32)
        k = np.ones((3, 3), np.uint8)
        zmax = cv2.dilate(zf, k)
        zmin = cv2.erode(zf, k)
        edge = (zmax - zmin) > 0.06 * zmin
        fly = edge & (rng.random((h, w)) < noise.flying_prob)
        alpha = rng.random((h, w))
        z = np.where(fly, zmin + alpha * (zmax - zmin), z)
        valid = np.where(fly, zmin + alpha * (zmax - zmin) < noise.max_range_mm, valid)
        # axial noise: 0.7 per pixel and 0.45 x a correlated field of RMS 0.86 give 0.80 x the RMS
        # z^2 * subpixel / (f * b) (the benchmark set was made so: docs/synth/README.md); depth_rms rescales it
        sigma = z**2 * noise.subpixel / (fx * BASELINE_MM)
        n = 0.7 * rng.normal(0, 1, (h, w)) + 0.3 * _smooth_noise(rng, (h, w), 40) * 1.5
        if noise.depth_rms != DEFAULT_DEPTH_RMS:
            n *= noise.depth_rms / DEFAULT_DEPTH_RMS
        z = z + sigma * n
        # grazing surfaces and far surfaces drop out
        graze = cos_incidence < rng.uniform(0.08, 0.2)
        far = rng.random((h, w)) < np.clip((z - 0.6 * noise.max_range_mm) / (0.4 * noise.max_range_mm), 0, 1)
        field = _smooth_noise(rng, (h, w), 60)
        blobs = field > np.quantile(field[::8, ::8], 1.0 - noise.hole_fraction)
        valid &= ~graze & ~far & ~blobs
    # left invalid band: the right imager does not see this part
    u = np.arange(w)[None, :]
    with np.errstate(divide="ignore"):
        band = u < fx * BASELINE_MM / np.maximum(z, 1.0)
    valid &= ~band & (z > MIN_Z_MM)
    out = np.where(valid, np.round(z / (DEPTH_SCALE * 1000.0)), 0)
    return np.clip(out, 0, 65535).astype(np.uint16)


@dataclass(frozen=True)
class ColorSensor:
    """Colour pipeline parameters: exposure jitter (stops), white-balance gains, noise, blur."""

    exposure_stops: float = 0.0
    wb: tuple = (1.0, 1.0, 1.0)
    noise: float = 0.01
    motion_px: float = 0.0
    motion_angle: float = 0.0
    defocus: float = 0.0

    @classmethod
    def sample(cls, rng) -> ColorSensor:
        return cls(
            float(rng.normal(0, 0.3)),
            tuple(np.exp(rng.normal(0, 0.05, 3)).tolist()),
            float(rng.uniform(0.004, 0.02)),
            float(rng.uniform(2, 9) if rng.random() < 0.3 else 0.0),
            float(rng.uniform(0, np.pi)),
            float(rng.uniform(0.3, 1.2)),
        )


_LUT_SIZE = 8192
_SRGB_LUT = None


def to_srgb8(x: np.ndarray) -> np.ndarray:
    """Linear 0–1 (clipped) to 8-bit sRGB, through an 8192-entry table (exact to ±1 code value)."""
    global _SRGB_LUT
    if _SRGB_LUT is None:
        lin = np.linspace(0.0, 1.0, _LUT_SIZE)
        s = np.where(lin <= 0.0031308, 12.92 * lin, 1.055 * np.power(lin, 1 / 2.4) - 0.055)
        _SRGB_LUT = np.round(s * 255.0).astype(np.uint8)
    idx = np.clip(x * np.float32(_LUT_SIZE - 1) + np.float32(0.5), 0, _LUT_SIZE - 1).astype(np.int32)
    return _SRGB_LUT[idx]


def color_sensor(radiance: np.ndarray, params: ColorSensor, rng) -> np.ndarray:
    """Linear radiance (H, W, 3) float32 -> 8-bit sRGB RGB (H, W, 3) after exposure, WB, noise, blur."""
    lum = radiance @ np.array([0.2126, 0.7152, 0.0722], np.float32)
    # auto exposure: the mean of (clipped) luminance is brought to mid grey, like a metering camera
    h, w = lum.shape
    centre = lum[h // 4 : 3 * h // 4, w // 4 : 3 * w // 4]
    meter = float(0.3 * np.mean(np.clip(lum, 0, 2.0)) + 0.7 * np.mean(np.clip(centre, 0, 2.0)))
    gain = 0.20 / max(meter, 1e-4) * 2.0**params.exposure_stops
    img = radiance * (gain * np.asarray(params.wb, np.float32))
    # soft shoulder: highlights roll off instead of clipping hard
    img = img / (1.0 + 0.25 * img)
    if params.motion_px >= 1.5:
        n = int(round(params.motion_px)) | 1
        k = np.zeros((n, n), np.float32)
        c = n // 2
        dx, dy = np.cos(params.motion_angle), np.sin(params.motion_angle)
        for t in np.linspace(-c, c, 2 * n):
            k[int(round(c + t * dy)), int(round(c + t * dx))] = 1.0
        img = cv2.filter2D(img, -1, k / k.sum(), borderType=cv2.BORDER_REFLECT)
    if params.defocus > 0.2:
        img = cv2.GaussianBlur(img, (0, 0), params.defocus)
    # signal-dependent sensor noise (shot + read)
    sigma = np.sqrt(params.noise**2 * (0.3 + np.clip(img, 0, 1)))
    img = img + sigma * rng.standard_normal(img.shape, dtype=np.float32)
    return to_srgb8(img)

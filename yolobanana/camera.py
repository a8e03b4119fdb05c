"""Camera model: intrinsics with librealsense's distortion models, extrinsics, depth-to-colour alignment.

Conventions (SPEC §3, §4.2):

- Camera frame: x right, y down, z forward, millimetres.
- Pixel ``(u, v)``: ``(0, 0)`` is the *centre* of the top-left pixel (librealsense), so pixel ``(i, j)``
  of an image array ``img[j, i]`` covers ``[i - 0.5, i + 0.5] x [j - 0.5, j + 0.5]``.
- Distortion models and coefficients ``(k1, k2, p1, p2, k3)`` have librealsense's meaning
  (``rs2_project_point_to_pixel`` / ``rs2_deproject_pixel_to_point``):

  ``none``
      pinhole.
  ``brown_conrady``
      projection applies radial then tangential distortion, the tangential terms evaluated at the
      *undistorted* normalised point; deprojection inverts it by librealsense's fixed-point iteration.
  ``inverse_brown_conrady``
      projection applies the tangential terms at the *radially distorted* point (librealsense's
      "modified" formula); deprojection inverts that one, again by fixed-point iteration.

  The iterations run to convergence (librealsense stops after 10 steps, which leaves up to ~1e-3 px
  in the corners of wide lenses).

  The arithmetic here is float64. For D4xx lenses (|k1| ≤ 0.3) results agree with librealsense's
  float32 to its precision (≤ 0.001 mm per metre); under strong barrel distortion its 10 steps stop
  short and the two part by more (0.35 mm per metre for coefficients (−0.4, 0.2, 0.002, −0.003, −0.05),
  an audit of 2026-12-22): there the converged value here is the self-consistent one.
- Depth images are uint16 with ``depth_scale`` metres per unit; 0 means "no depth".

Seed 002 Eq. 1–4 (alignment) and Eq. 11–12 (laser-rangefinder verification) live here too.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field

import numpy as np

MODELS = ("none", "brown_conrady", "inverse_brown_conrady")

# librealsense runs its undistortion fixed point a fixed 10 times; we run the same iteration until it
# has converged (|step| < 1e-13 in normalised units, at most 50 steps), so project(deproject(uv)) is uv
# to ~1e-9 px even in the corners of wide lenses, where 10 steps leave up to ~1e-3 px. The two agree
# to librealsense's float32 precision on D4xx lenses (not under strong barrel distortion: the module
# docstring). Points the fixed point leaves unconverged (near the fold of a
# strongly barrel-distorting model) are finished by Newton's method (``Intrinsics._newton_undistort``).
_UNDISTORT_MAX_ITERATIONS = 50
_UNDISTORT_TOLERANCE = 1e-13


# --------------------------------------------------------------------------------------------- helpers


def _finite_number(value, name: str) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float, np.integer, np.floating)):
        raise ValueError(f"{name} must be a number, got {value!r}")
    value = float(value)
    if not math.isfinite(value):
        raise ValueError(f"{name} must be finite, got {value}")
    return value


def _positive_int(value, name: str) -> int:
    number = _finite_number(value, name)
    if number != int(number) or number <= 0:
        raise ValueError(f"{name} must be a positive integer, got {value!r}")
    return int(number)


def _model_name(model) -> str:
    """Normalise ``"Brown Conrady"``, ``"distortion.brown_conrady"``, ... to one of :data:`MODELS`."""
    if not isinstance(model, str):
        raise ValueError(f"distortion model must be a string, got {model!r}")
    name = model.strip().lower().replace(" ", "_").replace("-", "_")
    name = name.removeprefix("distortion.").removeprefix("rs2_distortion_")
    if name not in MODELS:
        raise ValueError(f"unknown distortion model {model!r} (known: {', '.join(MODELS)})")
    return name


def _get(d: Mapping, key: str, what: str):
    if key not in d:
        raise ValueError(f"{what} is missing key '{key}'")
    return d[key]


def _as_points(a, last: int, name: str) -> np.ndarray:
    arr = np.asarray(a, dtype=np.float64)
    if arr.ndim < 1 or arr.shape[-1] != last:
        raise ValueError(f"{name} must have shape (N, {last}), got {arr.shape}")
    return arr


# ------------------------------------------------------------------------------------------ intrinsics


@dataclass(frozen=True)
class Intrinsics:
    """Pinhole intrinsics plus a librealsense distortion model.

    ``width``, ``height``: image size in pixels. ``fx``, ``fy``: focal lengths in pixels. ``ppx``,
    ``ppy``: principal point in pixels (pixel-centre convention). ``model``: one of :data:`MODELS`.
    ``coeffs``: ``(k1, k2, p1, p2, k3)``. Invalid values raise ``ValueError`` with a message.
    Instances are immutable and hashable (used as cache keys for per-pixel ray tables).
    """

    width: int
    height: int
    fx: float
    fy: float
    ppx: float
    ppy: float
    model: str = "none"
    coeffs: tuple[float, float, float, float, float] = field(default=(0.0, 0.0, 0.0, 0.0, 0.0))

    def __post_init__(self):
        set_ = functools.partial(object.__setattr__, self)
        set_("width", _positive_int(self.width, "width"))
        set_("height", _positive_int(self.height, "height"))
        for name in ("fx", "fy"):
            value = _finite_number(getattr(self, name), name)
            if value <= 0:
                raise ValueError(f"focal length {name} must be positive, got {value}")
            set_(name, value)
        for name in ("ppx", "ppy"):
            set_(name, _finite_number(getattr(self, name), name))
        set_("model", _model_name(self.model))
        coeffs = self.coeffs
        if isinstance(coeffs, (str, bytes)) or not isinstance(coeffs, (Sequence, np.ndarray)):
            raise ValueError(f"coeffs must be a list of 5 numbers, got {coeffs!r}")
        if len(coeffs) != 5:
            raise ValueError(f"coeffs must have 5 numbers (k1, k2, p1, p2, k3), got {len(coeffs)}")
        set_("coeffs", tuple(_finite_number(c, f"coeffs[{i}]") for i, c in enumerate(coeffs)))

    # -- construction / serialisation

    @classmethod
    def from_dict(cls, d: Mapping) -> Intrinsics:
        """Parse librealsense style or Open3D style intrinsics.

        librealsense style: ``{"width", "height", "fx", "fy", "ppx", "ppy", "model", "coeffs"}``
        (``model`` and ``coeffs`` optional: ``"none"`` and zeros). Open3D style (its
        ``PinholeCameraIntrinsic`` JSON): ``{"width", "height", "intrinsic_matrix": [9 floats,
        column-major]}``, pinhole. Raises ``ValueError`` naming the missing or bad key.
        """
        if not isinstance(d, Mapping):
            raise ValueError(f"intrinsics must be a JSON object, got {type(d).__name__}")
        width, height = _get(d, "width", "intrinsics"), _get(d, "height", "intrinsics")
        if "intrinsic_matrix" in d and "fx" not in d:
            m = d["intrinsic_matrix"]
            if isinstance(m, (str, bytes)) or not isinstance(m, Sequence) or len(m) != 9:
                raise ValueError("intrinsics 'intrinsic_matrix' must be a list of 9 numbers (column-major)")
            m = [_finite_number(x, f"intrinsic_matrix[{i}]") for i, x in enumerate(m)]
            # column-major: m[0] = K[0,0], m[4] = K[1,1], m[6] = K[0,2], m[7] = K[1,2]
            return cls(width, height, m[0], m[4], m[6], m[7])
        values = [_get(d, k, "intrinsics") for k in ("fx", "fy", "ppx", "ppy")]
        return cls(width, height, *values, model=d.get("model", "none"), coeffs=d.get("coeffs", (0.0,) * 5))

    def to_dict(self) -> dict:
        """librealsense-style dict (the calibration JSON's ``*_intrinsics``; round-trips with from_dict)."""
        return {
            "width": self.width,
            "height": self.height,
            "fx": self.fx,
            "fy": self.fy,
            "ppx": self.ppx,
            "ppy": self.ppy,
            "model": self.model,
            "coeffs": list(self.coeffs),
        }

    @property
    def matrix(self) -> np.ndarray:
        """The 3x3 camera matrix ``K`` (float64)."""
        return np.array([[self.fx, 0.0, self.ppx], [0.0, self.fy, self.ppy], [0.0, 0.0, 1.0]])

    @property
    def shape(self) -> tuple[int, int]:
        """``(height, width)``: the shape of an image array of this camera."""
        return (self.height, self.width)

    def scaled(self, width: int, height: int) -> Intrinsics:
        """The same camera resampled to ``width x height`` pixels (pixel-centre convention kept)."""
        sx, sy = width / self.width, height / self.height
        return Intrinsics(
            width, height, self.fx * sx, self.fy * sy,
            (self.ppx + 0.5) * sx - 0.5, (self.ppy + 0.5) * sy - 0.5, self.model, self.coeffs,
        )

    # -- projection

    def normalize(self, uv) -> np.ndarray:
        """Pixels ``(..., 2)`` -> undistorted normalised image coordinates ``(x/z, y/z)``, ``(..., 2)``.

        This is librealsense's deprojection without the depth factor: for the Brown–Conrady models the
        distortion is inverted by the fixed-point iteration of ``rs2_deproject_pixel_to_point``, run
        to convergence (librealsense stops after 10 steps), with Newton's method for the points it leaves
        unconverged. Pixels beyond the image circle of a strongly distorting lens model (past its fold),
        where no undistorted point exists, are NaN.
        """
        uv = _as_points(uv, 2, "uv")
        x0 = (uv[..., 0] - self.ppx) / self.fx
        y0 = (uv[..., 1] - self.ppy) / self.fy
        if self.model == "none" or not any(self.coeffs):
            return np.stack([x0, y0], axis=-1)
        with np.errstate(over="ignore", invalid="ignore", divide="ignore"):  # diverging points: NaN
            return self._undistort(x0, y0)

    def _undistort(self, x0: np.ndarray, y0: np.ndarray) -> np.ndarray:
        k1, k2, p1, p2, k3 = self.coeffs
        x, y = x0, y0
        converged = False
        for _ in range(_UNDISTORT_MAX_ITERATIONS):
            x_prev, y_prev = x, y
            r2 = x * x + y * y
            radial = 1.0 + ((k3 * r2 + k2) * r2 + k1) * r2
            # brown_conrady: tangential terms at the undistorted point; inverse_brown_conrady: at the
            # radially distorted one (the point its projection applies them to).
            xt, yt = (x, y) if self.model == "brown_conrady" else (x * radial, y * radial)
            dx = 2.0 * p1 * xt * yt + p2 * (r2 + 2.0 * xt * xt)
            dy = 2.0 * p2 * xt * yt + p1 * (r2 + 2.0 * yt * yt)
            x = (x0 - dx) / radial
            y = (y0 - dy) / radial
            step = np.maximum(np.abs(x - x_prev), np.abs(y - y_prev))
            if not (step > _UNDISTORT_TOLERANCE).any():  # NaN steps (diverged points) do not hold it up
                converged = True
                break
        if not converged:
            bad = ~(step <= _UNDISTORT_TOLERANCE)
            x, y = x.copy(), y.copy()
            x[bad], y[bad] = self._newton_undistort(x0[bad], y0[bad], x[bad], y[bad])
        return np.stack([x, y], axis=-1)

    def _newton_undistort(self, x0, y0, x, y):
        """Newton's method for the points the fixed point left unconverged: ``(x, y)`` with ``distort = (x0, y0)``.

        Near the fold of a strongly barrel-distorting model (where the distorted radius stops growing)
        the fixed point's contraction factor approaches 1 and 50 steps do not converge, although an
        undistorted point exists. Newton's steps (Jacobian by central differences, halved while they do
        not reduce the residual) start from the fixed point's last iterate, on the inner branch. A point
        is kept where the residual falls under the tolerance and its radius lies inside the fold (the
        first radius where ``d(r) = r (1 + k1 r² + k2 r⁴ + k3 r⁶)`` stops growing; beyond it the model
        maps other points onto the same pixels, mirrored ones too once the radial factor turns
        negative); the others, pixels beyond the lens model's image circle, are NaN.
        """
        def residual(px, py):
            uv = self.distort(np.stack([px, py], axis=-1))
            return (uv[..., 0] - self.ppx) / self.fx - x0, (uv[..., 1] - self.ppy) / self.fy - y0

        h = 1e-7
        fx_, fy_ = residual(x, y)
        for _ in range(_UNDISTORT_MAX_ITERATIONS):
            ax, ay = residual(x + h, y)
            bx, by = residual(x - h, y)
            cx, cy = residual(x, y + h)
            dx, dy = residual(x, y - h)
            j11, j21 = (ax - bx) / (2 * h), (ay - by) / (2 * h)
            j12, j22 = (cx - dx) / (2 * h), (cy - dy) / (2 * h)
            det = j11 * j22 - j12 * j21
            sx = (j22 * fx_ - j12 * fy_) / det
            sy = (j11 * fy_ - j21 * fx_) / det
            norm = np.hypot(fx_, fy_)
            t = np.ones_like(x)
            for _ in range(8):  # halve steps that do not reduce the residual
                nx, ny = residual(x - t * sx, y - t * sy)
                worse = ~(np.hypot(nx, ny) < norm)
                if not worse.any():
                    break
                t = np.where(worse, 0.5 * t, t)
            x, y = x - t * sx, y - t * sy
            fx_, fy_ = residual(x, y)
            if not (np.hypot(fx_, fy_) > _UNDISTORT_TOLERANCE).any():
                break
        ok = (np.hypot(fx_, fy_) <= 10 * _UNDISTORT_TOLERANCE) & (x * x + y * y < self._fold_r2)
        return np.where(ok, x, np.nan), np.where(ok, y, np.nan)

    @functools.cached_property
    def _fold_r2(self) -> float:
        """``r²`` of the radial model's fold: the smallest positive root of ``d'(r) = 1 + 3 k1 r² + 5 k2 r⁴
        + 7 k3 r⁶`` (inf when the distorted radius grows for ever)."""
        k1, k2, _, _, k3 = self.coeffs
        roots = np.roots(np.trim_zeros([7.0 * k3, 5.0 * k2, 3.0 * k1, 1.0], "f"))
        real = roots[np.abs(roots.imag) < 1e-12].real
        real = real[real > 0]
        return float(real.min()) if real.size else math.inf

    def deproject(self, uv, z_mm) -> np.ndarray:
        """Pixels and depths to points: ``uv`` (N, 2) px, ``z_mm`` (N,) mm -> ``xyz`` (N, 3) float64 mm.

        ``z_mm`` is the z coordinate (not the range) in this camera's frame; it broadcasts against
        ``uv[..., 0]``. Matches ``rs2_deproject_pixel_to_point`` (times 1000 for mm).
        """
        xy = self.normalize(uv)
        z = np.broadcast_to(np.asarray(z_mm, dtype=np.float64), xy.shape[:-1])
        return np.stack([xy[..., 0] * z, xy[..., 1] * z, z.copy()], axis=-1)

    def distort(self, xy) -> np.ndarray:
        """Normalised undistorted ``(x/z, y/z)`` (..., 2) -> pixels (..., 2) (the forward model)."""
        xy = _as_points(xy, 2, "xy")
        x, y = xy[..., 0], xy[..., 1]
        if self.model != "none":
            k1, k2, p1, p2, k3 = self.coeffs
            r2 = x * x + y * y
            radial = 1.0 + ((k3 * r2 + k2) * r2 + k1) * r2
            xr, yr = x * radial, y * radial
            xt, yt = (x, y) if self.model == "brown_conrady" else (xr, yr)
            x = xr + 2.0 * p1 * xt * yt + p2 * (r2 + 2.0 * xt * xt)
            y = yr + 2.0 * p2 * xt * yt + p1 * (r2 + 2.0 * yt * yt)
        return np.stack([x * self.fx + self.ppx, y * self.fy + self.ppy], axis=-1)

    def project(self, xyz_mm) -> np.ndarray:
        """Points ``xyz_mm`` (N, 3) in this camera's frame -> pixels ``uv`` (N, 2) float64.

        Matches ``rs2_project_point_to_pixel``. Points with ``z <= 0`` (behind the camera) give NaN.
        """
        xyz = _as_points(xyz_mm, 3, "xyz_mm")
        z = np.where(xyz[..., 2] > 0, xyz[..., 2], np.nan)
        return self.distort(np.stack([xyz[..., 0] / z, xyz[..., 1] / z], axis=-1))

    def rays(self) -> np.ndarray:
        """Per-pixel unit-z rays, ``(height, width, 2)`` float64, read-only: ``xyz = z * (x, y, 1)``.

        Deprojecting a whole depth image is then one multiply. Cached per intrinsics.
        """
        return _pixel_rays(self, 0.0)


@functools.lru_cache(maxsize=16)
def _pixel_rays(intr: Intrinsics, offset: float) -> np.ndarray:
    """Normalised rays of the pixel grid shifted by ``offset`` px: ``(H, W, 2)``; for ``offset = -0.5``
    the ``(H + 1, W + 1, 2)`` grid of pixel corners."""
    extra = 1 if offset else 0
    u = np.arange(intr.width + extra, dtype=np.float64) + offset
    v = np.arange(intr.height + extra, dtype=np.float64) + offset
    uu, vv = np.meshgrid(u, v)
    rays = intr.normalize(np.stack([uu, vv], axis=-1))
    rays.flags.writeable = False
    return rays


# ------------------------------------------------------------------------------------------ extrinsics


@dataclass(frozen=True, eq=False)
class Extrinsics:
    """Rigid transform ``p_to = R @ p_from + t`` between two camera frames.

    ``rotation``: (3, 3) orthonormal, det +1. ``translation_mm``: (3,) mm. Both are stored as read-only
    float64 arrays. Equality and hash compare the values.
    """

    rotation: np.ndarray
    translation_mm: np.ndarray

    def __post_init__(self):
        r = np.array(self.rotation, dtype=np.float64)
        t = np.array(self.translation_mm, dtype=np.float64)
        if r.shape != (3, 3):
            raise ValueError(f"rotation must be 3x3, got shape {r.shape}")
        if t.shape != (3,):
            raise ValueError(f"translation must have 3 numbers, got shape {t.shape}")
        if not (np.isfinite(r).all() and np.isfinite(t).all()):
            raise ValueError("extrinsics must be finite")
        if not np.allclose(r @ r.T, np.eye(3), atol=1e-4) or np.linalg.det(r) < 0:
            raise ValueError("rotation is not a proper rotation matrix (R R^T != I or det(R) < 0)")
        r.flags.writeable = False
        t.flags.writeable = False
        object.__setattr__(self, "rotation", r)
        object.__setattr__(self, "translation_mm", t)

    def __eq__(self, other):
        if not isinstance(other, Extrinsics):
            return NotImplemented
        return bool(
            np.array_equal(self.rotation, other.rotation)
            and np.array_equal(self.translation_mm, other.translation_mm)
        )

    def __hash__(self):
        return hash((self.rotation.tobytes(), self.translation_mm.tobytes()))

    def __repr__(self):
        return f"Extrinsics(rotation={self.rotation.tolist()}, translation_mm={self.translation_mm.tolist()})"

    @classmethod
    def identity(cls) -> Extrinsics:
        return cls(np.eye(3), np.zeros(3))

    @classmethod
    def from_dict(cls, d: Mapping) -> Extrinsics:
        """Parse ``{"rotation": [9 floats, row-major], "translation_m": [3 floats, metres]}``.

        (librealsense's ``rs2_extrinsics.rotation`` is column-major: transpose it before writing it
        here.) Raises ``ValueError`` naming the missing or bad key.
        """
        if not isinstance(d, Mapping):
            raise ValueError(f"extrinsics must be a JSON object, got {type(d).__name__}")
        rot = _get(d, "rotation", "extrinsics")
        trans = _get(d, "translation_m", "extrinsics")
        for name, seq, n in (("rotation", rot, 9), ("translation_m", trans, 3)):
            if isinstance(seq, (str, bytes)) or not isinstance(seq, Sequence) or len(seq) != n:
                raise ValueError(f"extrinsics '{name}' must be a list of {n} numbers")
        r = [_finite_number(x, f"rotation[{i}]") for i, x in enumerate(rot)]
        t = [_finite_number(x, f"translation_m[{i}]") for i, x in enumerate(trans)]
        return cls(np.reshape(r, (3, 3)), np.asarray(t) * 1000.0)

    def to_dict(self) -> dict:
        """``{"rotation": 9 floats row-major, "translation_m": 3 floats}`` (round-trips with from_dict)."""
        return {
            "rotation": self.rotation.ravel().tolist(),
            "translation_m": (self.translation_mm / 1000.0).tolist(),
        }

    @property
    def matrix(self) -> np.ndarray:
        """4x4 homogeneous transform (translation in mm)."""
        m = np.eye(4)
        m[:3, :3] = self.rotation
        m[:3, 3] = self.translation_mm
        return m

    def apply(self, xyz) -> np.ndarray:
        """Transform points ``(N, 3)`` mm -> ``(N, 3)`` float64 mm."""
        xyz = _as_points(xyz, 3, "xyz")
        return xyz @ self.rotation.T + self.translation_mm

    def inverse(self) -> Extrinsics:
        rt = self.rotation.T
        return Extrinsics(rt, -rt @ self.translation_mm)


# ------------------------------------------------------------------------------------------- alignment


def _check_depth(depth, intr: Intrinsics, name: str) -> np.ndarray:
    depth = np.asarray(depth)
    if depth.dtype.kind != "u" or depth.dtype.itemsize != 2:
        raise ValueError(f"{name} must be uint16, got {depth.dtype}")
    depth = depth.astype(np.uint16, copy=False)  # native byte order
    if depth.shape != intr.shape:
        if depth.ndim != 2:
            raise ValueError(f"{name} must be a single-channel image, got shape {depth.shape}")
        raise ValueError(
            f"{name} is {depth.shape[1]}x{depth.shape[0]} but its intrinsics say {intr.width}x{intr.height}"
        )
    return depth


def align_depth_to_color(
    depth,
    depth_intrinsics: Intrinsics,
    color_intrinsics: Intrinsics,
    depth_to_color: Extrinsics,
    depth_scale: float = 0.001,
    *,
    backend: str = "auto",
) -> np.ndarray:
    """Re-map a depth image into the colour camera (seed 002 Eq. 1–4).

    ``depth``: (Hd, Wd) uint16 in units of ``depth_scale`` metres, 0 = no depth, in the depth camera's
    pixels. Returns (Hc, Wc) uint16 in the same units, on the colour camera's pixels. Each valid depth
    pixel's footprint — its four corners (±0.5 px) deprojected at its depth, moved by
    ``depth_to_color`` and projected — covers the colour pixels that overlap the footprint's bounding
    box (by more than 0.01 px along each axis: librealsense's ``rs.align`` rule, which takes any
    overlap, without pixels that merely touch it, so equal cameras reproduce the input exactly), so a
    finer colour image gets no pinholes. Where several depth pixels cover one colour pixel the
    nearest surface wins; uncovered pixels stay 0.

    The value stored is the point's z in the **colour** camera's frame (Eq. 4's ``z_cc``), so
    ``color_intrinsics.deproject`` of the result is exact. (``rs.align`` copies the depth camera's z.)

    Values are rounded to the depth unit and clipped to 1..65535. ``backend``: ``"numba"`` (a
    compiled kernel, cached on disk after the first call; ~5 ms for 848x480 -> 1280x720), ``"numpy"``
    (vectorised, ~20x slower) or ``"auto"`` (numba when it can be imported). Both give identical
    output (the test suite checks it).
    """
    depth = _check_depth(depth, depth_intrinsics, "depth")
    scale = _finite_number(depth_scale, "depth_scale")
    if scale <= 0:
        raise ValueError(f"depth_scale must be positive, got {scale}")
    if backend == "auto":
        backend = "numba" if _numba_available() else "numpy"
    if backend == "numpy":
        return _align_numpy(depth, depth_intrinsics, color_intrinsics, depth_to_color, scale)
    if backend == "numba":
        return _align_numba(depth, depth_intrinsics, color_intrinsics, depth_to_color, scale)
    raise ValueError(f"unknown backend {backend!r} (auto, numba, numpy)")


@functools.cache
def _numba_available() -> bool:
    import importlib.util

    try:
        return importlib.util.find_spec("numba") is not None
    except (ImportError, ValueError):
        return False


def _align_numba(depth, depth_intr, color_intr, extr, scale):
    """:func:`align_depth_to_color` through the compiled kernel (identical to ``_align_numpy``)."""
    from . import _align_kernel

    tab = _align_tables(depth_intr, color_intr, extr)
    buf = np.full(color_intr.shape, 65535, dtype=np.uint16)
    c = color_intr
    _align_kernel.splat(
        np.ascontiguousarray(depth), tab.rx, tab.ry, tab.cx, tab.cy, tab.m, tab.tp, _PZ_MIN, _MIN_OVERLAP,
        scale * 1000.0, tab.model, tab.k, c.fx, c.fy, c.ppx, c.ppy, buf,
    )
    buf += 1
    return buf


# Clamp (mm) of a footprint corner's colour-frame z before its reciprocal: keeps every intermediate
# finite (footprints with a corner at z <= 0 are dropped anyway).
_PZ_MIN = 1e-9
# A colour pixel is covered by a depth pixel's footprint when it overlaps it by more than this (px)
# along both axes: librealsense's rule (any overlap) without the pixels that merely touch it.
_MIN_OVERLAP = 0.01
_MODEL_CODES = {"none": 0, "brown_conrady": 1, "inverse_brown_conrady": 2}  # as the kernel knows them


def _effective_model(intr: Intrinsics) -> str:
    """``"none"`` when all coefficients are zero: the distortion formulas are then exactly the identity."""
    return "none" if not any(intr.coeffs) else intr.model


@dataclass(frozen=True, eq=False)
class _AlignTables:
    """What both alignment backends need for one (depth camera, colour camera, extrinsics) triple.

    ``rx, ry`` (Hd + 1, Wd + 1): normalised rays of the depth pixels' corners; ``cx, cy`` (Hd, Wd):
    of their centres (broadcast views of 1-D tables for a pinhole depth camera). ``m`` (3, 3), ``tp``
    (3,): depth -> colour rotation and translation (mm); for a pinhole colour camera (``model`` 0)
    its camera matrix is folded in, so ``m @ p + tp`` is ``(z u, z v, z)``. ``model`` 0/1/2 and
    ``k`` (5,): the colour camera's distortion.
    """

    rx: np.ndarray
    ry: np.ndarray
    cx: np.ndarray
    cy: np.ndarray
    m: np.ndarray
    tp: np.ndarray
    model: int
    k: np.ndarray


@functools.lru_cache(maxsize=8)
def _align_tables(depth_intr: Intrinsics, color_intr: Intrinsics, extr: Extrinsics) -> _AlignTables:
    hd, wd = depth_intr.shape
    if _effective_model(depth_intr) == "none":
        def grid(offset: float, extra: int):
            u = (np.arange(wd + extra) + offset - depth_intr.ppx) / depth_intr.fx
            v = (np.arange(hd + extra) + offset - depth_intr.ppy) / depth_intr.fy
            shape = (hd + extra, wd + extra)
            return np.broadcast_to(u[None, :], shape), np.broadcast_to(v[:, None], shape)

        (rx, ry), (cx, cy) = grid(-0.5, 1), grid(0.0, 0)
    else:
        corners, centres = _pixel_rays(depth_intr, -0.5), _pixel_rays(depth_intr, 0.0)
        if not (np.isfinite(corners).all() and np.isfinite(centres).all()):
            raise ValueError("depth intrinsics: the distortion model cannot be inverted over the whole image")
        rx, ry, cx, cy = corners[..., 0], corners[..., 1], centres[..., 0], centres[..., 1]
    r, t = extr.rotation, extr.translation_mm
    model = _MODEL_CODES[_effective_model(color_intr)]
    if model == 0:
        c = color_intr
        m = np.array([c.fx * r[0] + c.ppx * r[2], c.fy * r[1] + c.ppy * r[2], r[2]])
        tp = np.array([c.fx * t[0] + c.ppx * t[2], c.fy * t[1] + c.ppy * t[2], t[2]])
    else:
        m, tp = r.copy(), t.copy()
    return _AlignTables(rx, ry, cx, cy, m, tp, model, np.array(color_intr.coeffs))


def _project_corner(z, rxc, ryc, tab: _AlignTables, color_intr: Intrinsics):
    """Eq. 1–4 for footprint corners: rays ``(rxc, ryc)`` at depth ``z`` (mm) -> colour pixel x, y and
    colour-frame z. Vectorised; the compiled kernel's ``_corner`` evaluates exactly these operations."""
    m, tp = tab.m, tab.tp
    pz = z * (m[2, 0] * rxc + (m[2, 1] * ryc + m[2, 2])) + tp[2]
    inv = 1.0 / np.maximum(pz, _PZ_MIN)
    px = (z * (m[0, 0] * rxc + (m[0, 1] * ryc + m[0, 2])) + tp[0]) * inv
    py = (z * (m[1, 0] * rxc + (m[1, 1] * ryc + m[1, 2])) + tp[1]) * inv
    if tab.model != 0:
        px, py = np.moveaxis(color_intr.distort(np.stack([px, py], axis=-1)), -1, 0)
    return px, py, pz


def _align_numpy(depth, depth_intr, color_intr, extr, scale):
    """Vectorised numpy implementation of :func:`align_depth_to_color` (the reference)."""
    tab = _align_tables(depth_intr, color_intr, extr)
    mm_per_unit = scale * 1000.0
    hc, wc = color_intr.shape
    vs, us = np.nonzero(depth)
    z = depth[vs, us] * mm_per_unit
    m = tab.m
    zcc = z * (m[2, 0] * tab.cx[vs, us] + (m[2, 1] * tab.cy[vs, us] + m[2, 2])) + tab.tp[2]
    xs, ys, pzs = zip(*(
        _project_corner(z, tab.rx[vs + dv, us + du], tab.ry[vs + dv, us + du], tab, color_intr)
        for dv, du in ((0, 0), (0, 1), (1, 0), (1, 1))
    ), strict=True)
    # Covered: the colour pixels [x0, x1) x [y0, y1) whose squares overlap the bounding box of the four
    # corners by more than _MIN_OVERLAP px along each axis (clipped to the image):
    # j + 0.5 > lo + d  <=>  j >= floor(lo + d - 0.5) + 1;  j - 0.5 < hi - d  <=>  j < ceil(hi - d + 0.5).
    lo_off, hi_off = _MIN_OVERLAP - 0.5, 0.5 - _MIN_OVERLAP
    x0 = np.floor(np.clip(np.min(xs, axis=0) + lo_off, -1.0, wc)).astype(np.int64) + 1
    x1 = np.ceil(np.clip(np.max(xs, axis=0) + hi_off, 0.0, wc)).astype(np.int64)
    y0 = np.floor(np.clip(np.min(ys, axis=0) + lo_off, -1.0, hc)).astype(np.int64) + 1
    y1 = np.ceil(np.clip(np.max(ys, axis=0) + hi_off, 0.0, hc)).astype(np.int64)
    value = (np.clip(zcc / mm_per_unit + 0.5, 1.0, 65535.0) - 1.0).astype(np.uint16)
    keep = (zcc > 0) & (np.min(pzs, axis=0) > 0) & (x1 > x0) & (y1 > y0)
    x0, x1, y0, y1, value = (a[keep] for a in (x0, x1, y0, y1, value))
    # z-buffer of value - 1 (65535 = empty): nearest wins by minimum; +1 wraps empty to 0.
    buf = np.full(hc * wc, 65535, dtype=np.uint16)
    nx, ny = x1 - x0, y1 - y0
    for dy in range(int(ny.max(initial=0))):  # a handful of offsets inside the footprints, not pixels
        for dx in range(int(nx.max(initial=0))):
            sel = (dx < nx) & (dy < ny)
            np.minimum.at(buf, (y0[sel] + dy) * wc + (x0[sel] + dx), value[sel])
    buf += 1
    return buf.reshape(hc, wc)


def depth_z_to_color_z(aligned, color_intrinsics: Intrinsics, depth_to_color: Extrinsics,
                       depth_scale: float = 0.001) -> np.ndarray:
    """Convert depth aligned to colour pixels but holding the *depth* camera's z (what librealsense's
    ``rs.align`` and Open3D's ``RSBagReader`` give) into the colour camera's z (``z_cc``, Eq. 4).

    ``aligned``: (Hc, Wc) uint16 in units of ``depth_scale`` m, 0 = no depth. The point seen at colour
    pixel q lies on q's ray, ``p_cc = z_cc * ray(q)``, and its depth-camera z is
    ``z_d = z_cc * (R' ray)_z + t'_z`` with ``(R', t')`` colour -> depth; solved for ``z_cc``.
    Returns uint16 in the same units (rounded; 0 stays 0).
    """
    aligned = _check_depth(aligned, color_intrinsics, "aligned depth")
    inv = depth_to_color.inverse()
    rays = color_intrinsics.rays()
    r = inv.rotation[2]
    ray_z = rays[..., 0] * r[0] + rays[..., 1] * r[1] + r[2]
    mm_per_unit = _finite_number(depth_scale, "depth_scale") * 1000.0
    zcc = (aligned * mm_per_unit - inv.translation_mm[2]) / ray_z
    out = np.clip(np.rint(zcc / mm_per_unit), 1, 65535).astype(np.uint16)
    out[aligned == 0] = 0
    return out


# ------------------------------------------------------------------------------ verification (Eq. 11-12)


def rangefinder_to_camera(l_mm, alpha, beta, T=(0.0, 0.0, 4.2)) -> np.ndarray:
    """Laser-rangefinder reading -> point in the depth-camera frame (seed 002 Eq. 11–12), mm.

    ``l_mm``: distance from the verification origin o' (on the camera's front glass) to the point, mm.
    ``alpha``: angle between o'p' and the horizontal plane, radians. ``beta``: horizontal angle of o'p'
    as used by Eq. 12, radians. Eq. 12 as printed in the paper,
    ``p' = (l cos α cos β, -l sin α, l cos α sin β)``, measures β from the camera's x axis (β = π/2 is
    straight ahead). Eq. 11: ``p = p' + T`` with ``T = (0, 0, 4.2)`` mm (the depth origin sits 4.2 mm
    behind the glass). Inputs broadcast; returns ``(..., 3)`` float64.
    """
    l_mm, alpha, beta = np.broadcast_arrays(*(np.asarray(a, dtype=np.float64) for a in (l_mm, alpha, beta)))
    p = np.stack(
        [l_mm * np.cos(alpha) * np.cos(beta), -l_mm * np.sin(alpha), l_mm * np.cos(alpha) * np.sin(beta)],
        axis=-1,
    )
    return p + np.asarray(T, dtype=np.float64)

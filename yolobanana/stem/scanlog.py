"""Scan logs of the pseudo-stem cart and their calibration (seed 000 §2.1, §2.3.1, Eq. 1–4).

A log is a CSV with a header naming at least ``t_ms, pulses, range_mm`` and optionally
``trigger`` (the 0/1 camera flag the logger raised), one row per range reading:

- ``t_ms``: milliseconds since the acquisition switch was pressed;
- ``pulses``: the encoder count at that reading (rotary encoder on the small gear);
- ``range_mm``: the VL53L1X reading in whole mm (1 mm resolution); ``0`` or negative = no target.
  A column that looks like metres or centimetres is refused (:func:`read_scan`).

Coordinates (§2.3.1): x is the distance travelled (mm) along the row, from the encoder by
Eq. 4, ``x = n π d / (f i)`` (``n`` pulses, wheel diameter ``d``, ``f`` pulses per encoder
revolution, gear ratio ``i``); y is the range (mm) along the beam, perpendicular to the travel,
pointing at the row (an encoder that counts down over the log is measured with x → −x, see
:func:`yolobanana.stem.pipeline.travel_sign`). Readings beyond ``background_mm`` (and "no target")
are background; they are set to the uniform value ``background_mm`` as the seed's §2.3.3
preprocessing does.
"""

from __future__ import annotations

import csv
import json
import math
from dataclasses import asdict, dataclass, fields
from pathlib import Path

import numpy as np

from ..atomic import write_text
from ..errors import InputError

COLUMNS = ("t_ms", "pulses", "range_mm")
MIN_MEDIAN_MM = 20.0  # valid ranges with a smaller median are not millimetres (the VL53L1X reads from 40 mm)


@dataclass(frozen=True)
class Calibration:
    """Cart calibration. Lengths in mm, angles in degrees (this is user-facing JSON).

    - ``wheel_diameter_mm`` (``d``), ``gear_ratio`` (``i``, seed: 1.5), ``pulses_per_rev``
      (``f``, encoder pulses per revolution of the encoder shaft);
    - ``threshold_mm``: the logger's trigger threshold (§2.3.2);
    - ``background_mm``: readings farther than this are background, set to this value;
    - ``fov_deg``: the sensor's effective full field of view (VL53L1X: 27° with the full
      16×16 SPAD region of interest; less with a smaller ROI). It is used by the beam-aware fit;
    - ``margin_mm``: travel kept on each side of a trigger segment for the clustering window.
    """

    wheel_diameter_mm: float = 125.0
    gear_ratio: float = 1.5
    pulses_per_rev: float = 1000.0
    threshold_mm: float = 600.0
    background_mm: float = 1000.0
    fov_deg: float = 27.0
    margin_mm: float = 40.0

    def __post_init__(self):
        for f in fields(self):
            v = getattr(self, f.name)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
                raise ValueError(f"calibration {f.name} must be a finite number, got {v!r}")
        for name in ("wheel_diameter_mm", "gear_ratio", "pulses_per_rev", "threshold_mm", "background_mm"):
            if getattr(self, name) <= 0:
                raise ValueError(f"calibration {name} must be positive, got {getattr(self, name)}")
        if not 0.0 <= self.fov_deg < 90.0:
            raise ValueError(f"calibration fov_deg must be in [0, 90), got {self.fov_deg}")
        if self.background_mm <= self.threshold_mm:
            raise ValueError("calibration background_mm must exceed threshold_mm")
        if self.margin_mm < 0:
            raise ValueError(f"calibration margin_mm must be >= 0, got {self.margin_mm}")

    @property
    def mm_per_pulse(self) -> float:
        """Travel per encoder pulse, Eq. 4 with ``n = 1``: ``π d / (f i)`` (mm)."""
        return math.pi * self.wheel_diameter_mm / (self.pulses_per_rev * self.gear_ratio)

    @property
    def half_fov(self) -> float:
        """Half of the field of view, radians."""
        return math.radians(self.fov_deg) / 2.0

    @classmethod
    def load(cls, path) -> Calibration:
        """Read a calibration JSON (any subset of the fields; unknown keys are errors)."""
        return cls.read(path)[0]

    @classmethod
    def read(cls, path) -> tuple[Calibration, list[str]]:
        """:meth:`load`, and the names of the fields the file leaves out (their defaults apply)."""
        try:
            data = json.loads(Path(path).read_text(encoding="utf-8-sig"))  # -sig: a BOM from Windows editors
        except OSError as exc:
            raise InputError(f"cannot read calibration: {exc.strerror or exc}", path) from exc
        except UnicodeDecodeError as exc:
            raise InputError("calibration is not UTF-8 text", path) from exc
        except json.JSONDecodeError as exc:
            raise InputError(f"calibration is not valid JSON ({exc.msg}, line {exc.lineno})", path) from exc
        if not isinstance(data, dict):
            raise InputError("calibration must be a JSON object", path)
        known = [f.name for f in fields(cls)]
        unknown = sorted(set(data) - set(known))
        if unknown:
            raise InputError(f"unknown calibration keys: {', '.join(unknown)}", path)
        try:
            return cls(**data), [name for name in known if name not in data]
        except ValueError as exc:
            raise InputError(str(exc), path) from exc

    def save(self, path) -> None:
        write_text(Path(path), json.dumps(asdict(self), indent=2) + "\n")


def pulses_to_x(pulses, calib: Calibration) -> np.ndarray:
    """Encoder counts → travel x (mm) by Eq. 4, ``x = n π d / (f i)``."""
    return np.asarray(pulses, dtype=np.float64) * calib.mm_per_pulse


@dataclass(frozen=True)
class ScanLog:
    """One acquisition: ``(N,)`` arrays ``t_ms``, ``pulses``, ``range_mm`` and ``trigger`` (or None)."""

    t_ms: np.ndarray
    pulses: np.ndarray
    range_mm: np.ndarray
    trigger: np.ndarray | None = None
    source: str = ""

    def __len__(self) -> int:
        return len(self.range_mm)

    def points(self, calib: Calibration) -> np.ndarray:
        """``(N, 2)`` cart-frame points (mm): x by Eq. 4, y = range with background made uniform."""
        return np.stack([pulses_to_x(self.pulses, calib), preprocess_range(self.range_mm, calib)], axis=1)


def preprocess_range(range_mm, calib: Calibration) -> np.ndarray:
    """Set 'no target' (``<= 0``) and readings beyond ``background_mm`` to ``background_mm``."""
    r = np.asarray(range_mm, dtype=np.float64)
    return np.where((r <= 0) | (r > calib.background_mm), calib.background_mm, r)


def read_scan(path) -> ScanLog:
    """Read a scan CSV (see the module docstring); bad files raise :class:`InputError`."""
    path = Path(path)
    try:
        with path.open(newline="", encoding="utf-8-sig") as f:  # -sig: the byte-order mark Excel writes
            rows = list(csv.reader(f))
    except OSError as exc:
        raise InputError(f"cannot read scan log: {exc.strerror or exc}", path) from exc
    except UnicodeDecodeError as exc:
        raise InputError("scan log is not a text CSV file", path) from exc
    rows = [r for r in rows if any(c.strip() for c in r)]
    if not rows:
        raise InputError("scan log is empty", path)
    header = [c.strip() for c in rows[0]]
    missing = [c for c in COLUMNS if c not in header]
    if missing:
        raise InputError(f"scan log lacks column(s) {', '.join(missing)} (header: {','.join(header)})", path)
    if len(rows) == 1:
        raise InputError("scan log has a header but no readings", path)
    wanted = list(COLUMNS) + (["trigger"] if "trigger" in header else [])
    idx = [header.index(c) for c in wanted]
    data = np.empty((len(rows) - 1, len(wanted)), dtype=np.float64)
    for line, row in enumerate(rows[1:], start=2):
        if len(row) < len(header):
            raise InputError(f"line {line}: expected {len(header)} fields, got {len(row)}", path)
        for j, k in enumerate(idx):
            try:
                data[line - 2, j] = float(row[k])
            except ValueError:
                raise InputError(f"line {line}: {wanted[j]} is not a number: {row[k]!r}", path) from None
    bad = ~np.isfinite(data)
    if bad.any():
        line, j = np.argwhere(bad)[0]
        raise InputError(f"line {line + 2}: {wanted[j]} is not finite", path)
    _check_millimetres(data[:, 2], path)
    trigger = None
    if len(wanted) == 4:
        if not np.isin(data[:, 3], (0, 1)).all():
            line = int(np.flatnonzero(~np.isin(data[:, 3], (0, 1)))[0]) + 2
            raise InputError(f"line {line}: trigger must be 0 or 1, got {_fmt(data[line - 2, 3])}", path)
        trigger = data[:, 3].astype(np.int8)
    return ScanLog(data[:, 0], data[:, 1], data[:, 2], trigger, str(path))


def _check_millimetres(range_mm: np.ndarray, path) -> None:
    """Refuse ranges that look like metres or centimetres: the VL53L1X reports whole millimetres.

    Judged on the valid (positive) readings: a median under :data:`MIN_MEDIAN_MM`, or most of them
    not whole numbers (``0.62``, ``45.3``).
    """
    valid = range_mm[range_mm > 0]
    if valid.size == 0:
        return
    median = float(np.median(valid))
    fractional = float(np.mean(valid != np.round(valid)))
    if median < MIN_MEDIAN_MM:
        why = f"median of the valid readings {median:g}"
    elif fractional > 0.5:
        why = f"{100 * fractional:.0f} % of the valid readings are not whole numbers"
    else:
        return
    raise InputError(f"range_mm looks like metres or centimetres ({why}): it must be whole millimetres, "
                     "as the VL53L1X reports them", path)


def write_scan(path, log: ScanLog) -> None:
    """Write ``log`` as CSV (integers, as the logger writes them), atomically."""
    cols = [log.t_ms, log.pulses, log.range_mm] + ([log.trigger] if log.trigger is not None else [])
    names = list(COLUMNS) + (["trigger"] if log.trigger is not None else [])
    table = np.stack([np.asarray(c, dtype=np.float64) for c in cols], axis=1)
    lines = [",".join(names)]
    lines += [",".join(_fmt(v) for v in row) for row in table]
    write_text(Path(path), "\n".join(lines) + "\n")


def _fmt(v: float) -> str:
    return str(int(v)) if float(v).is_integer() else f"{v:.3f}"

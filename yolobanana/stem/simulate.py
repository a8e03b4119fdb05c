"""Simulator of the seed-000 cart driving past a row of banana plants (for tests and the benchmark).

What it models (every number is a field of :class:`SimSettings`, recorded with each log):

- **Stems**: horizontal cross-sections at the sensor height, ellipses with long axes and axis
  ratios spanning the seed's Table 1 (long 65–170 mm, short/long 0.58–0.93), any orientation,
  with a small random non-elliptic irregularity (harmonics 3–6 of the radius, leaf-sheath
  bumps). The **truth** is what the seed's manual protocol measures on that shape: caliper long
  axis (largest width), short axis (smallest width) and tape circumference (perimeter of the
  convex hull) — not the ellipse parameters, so shape error is part of the measured error.
- **Row**: plants 1.5 m apart (±jitter), stem centre 20–50 cm from the sensor track (§2.1–2.2),
  the next row far behind (beyond the background limit, or out of range: "no target").
- **Sensor** (VL53L1X): the reading is the distance to the nearest surface point inside a cone
  of the effective field of view (27° full by default; see :mod:`yolobanana.stem.beam`),
  computed by brute force over densely sampled object outlines (0.25 mm); Gaussian range noise
  ``σ = noise_mm + noise_rel · r``; 1 mm quantisation; 0 for "no target" beyond 4 m;
  occasional invalid readings (reported as no target). The range is taken at the middle of the
  20 ms timing budget, the encoder latched at its end.
- **Encoder / cart**: pulses counted on the small gear (gear ratio, pulses per revolution),
  floor-quantised; the true rolling diameter differs from the calibrated one by a random
  factor; the speed of the pushed cart fluctuates smoothly (Ornstein–Uhlenbeck), the reading
  interval jitters, and the cart drifts sideways slowly over the row (15 mm rms, wavelengths of
  4–16 m); its heading follows the path, and the beam, fixed to the cart, turns with it. No wheel
  slip is modelled. Sources and reasoning for every default: ``docs/stem/README.md``.
- **Clutter** near each plant, each with its own probability: a support pole (30–60 mm), a few
  weed blades (3–10 mm) between the cart and the row, a dry leaf sheath hanging off the stem
  (a curved strip 5–60 mm off the surface). They may occlude the stem; that is the point.

The output is a :class:`~yolobanana.stem.scanlog.ScanLog` (with the logger's trigger column),
plus a truth table (one row per plant) and the settings.
"""

from __future__ import annotations

import csv
import json
import math
from dataclasses import asdict, dataclass, replace
from pathlib import Path

import numpy as np

from ..atomic import write_text
from .scanlog import Calibration, ScanLog, write_scan
from .trigger import segment, trigger_flags

NO_TARGET_BEYOND_MM = 4000.0
_OUTLINE_SPACING_MM = 0.25  # object outlines are sampled this densely


@dataclass(frozen=True)
class SimSettings:
    """Simulator settings (mm, ms, degrees, probabilities). Defaults: the seed's field conditions."""

    n_plants: int = 20
    seed: int = 0
    spacing_mm: float = 1500.0
    spacing_jitter_mm: float = 150.0
    long_axis_mm: tuple[float, float] = (65.0, 170.0)
    axis_ratio: tuple[float, float] = (0.58, 0.93)
    irregularity: float = 0.01
    centre_distance_mm: tuple[float, float] = (200.0, 500.0)
    far_row_mm: tuple[float, float] = (1500.0, 4500.0)
    speed_mm_s: float = 100.0
    speed_jitter: float = 0.2
    speed_corr_s: float = 1.0
    period_ms: float = 25.0
    period_jitter_ms: float = 2.0
    budget_ms: float = 20.0
    wheel_diameter_mm: float = 125.0
    wheel_diameter_error: float = 0.003
    gear_ratio: float = 1.5
    pulses_per_rev: float = 1000.0
    fov_deg: float = 27.0
    noise_mm: float = 1.0
    noise_rel: float = 0.005
    p_invalid: float = 0.003
    wander_mm: float = 15.0
    wander_length_mm: float = 8000.0
    p_pole: float = 0.3
    p_weeds: float = 0.3
    p_leaf: float = 0.3
    threshold_mm: float = 600.0

    def calibration(self) -> Calibration:
        """The calibration a user of this cart would write (nominal wheel diameter, same FOV)."""
        return Calibration(
            wheel_diameter_mm=self.wheel_diameter_mm,
            gear_ratio=self.gear_ratio,
            pulses_per_rev=self.pulses_per_rev,
            threshold_mm=self.threshold_mm,
            fov_deg=self.fov_deg,
        )

    def with_(self, **kw) -> SimSettings:
        return replace(self, **kw)


@dataclass(frozen=True)
class Plant:
    """Truth of one simulated plant (mm; angle in degrees; x along the true travel)."""

    index: int
    x_mm: float
    y_mm: float
    a_mm: float
    b_mm: float
    angle_deg: float
    long_axis_mm: float
    short_axis_mm: float
    circumference_mm: float
    x_encoder_mm: float
    clutter: str


@dataclass(frozen=True)
class Simulation:
    log: ScanLog
    plants: list[Plant]
    settings: SimSettings
    #: every clutter object, as a dict: ``plant`` (its index), ``kind`` (``pole``, ``weed``, ``leaf``),
    #: ``x_mm``, ``y_mm`` (a pole's or weed blade's centre; a leaf's arc centre, the plant's), ``radius_mm``
    #: and, for a leaf, the arc's ``from_deg``/``to_deg``; ``x_encoder_mm`` as the plants have it
    clutter: tuple = ()

    def save(self, path) -> tuple[Path, Path]:
        """Write the log CSV at ``path``, ``<stem>.truth.csv`` and ``<stem>.truth.json`` beside it."""
        path = Path(path)
        write_scan(path, self.log)
        truth_csv = path.with_suffix(".truth.csv")
        truth_json = path.with_suffix(".truth.json")
        names = list(asdict(self.plants[0]).keys()) if self.plants else list(Plant.__dataclass_fields__)
        rows = [",".join(names)]
        for p in self.plants:
            d = asdict(p)
            rows.append(",".join(f"{d[k]:.3f}" if isinstance(d[k], float) else str(d[k]) for k in names))
        write_text(truth_csv, "\n".join(rows) + "\n")
        doc = {
            "settings": asdict(self.settings),
            "calibration": asdict(self.settings.calibration()),
            "plants": [asdict(p) for p in self.plants],
            "clutter": list(self.clutter),
        }
        write_text(truth_json, json.dumps(doc, indent=1) + "\n")
        return truth_csv, truth_json


def read_truth(path) -> list[dict]:
    """Rows of a ``.truth.csv`` as dicts of floats (``index`` int, ``clutter`` str)."""
    with Path(path).open(newline="") as f:
        rows = list(csv.DictReader(f))
    out = []
    for r in rows:
        d = {k: (v if k == "clutter" else float(v)) for k, v in r.items()}
        d["index"] = int(d["index"])
        out.append(d)
    return out


# ----------------------------------------------------------------------------------------- shapes


def _stem_outline(rng, a: float, b: float, angle: float, irregularity: float, spacing: float):
    """Closed outline ``(M, 2)`` of an irregular ellipse centred at the origin (local → rotated)."""
    perim = math.pi * (3 * (a + b) - math.sqrt((3 * a + b) * (a + 3 * b)))
    m = max(256, int(perim / spacing))
    t = np.linspace(0.0, 2 * np.pi, m, endpoint=False)
    k = np.arange(3, 7)
    amp = rng.normal(0.0, irregularity / 2.0, k.size) * (a + b) / 2.0
    phase = rng.uniform(0, 2 * np.pi, k.size)
    bump = (amp[None] * np.cos(k[None] * t[:, None] + phase[None])).sum(axis=1)
    u, v = a * np.cos(t), b * np.sin(t)
    nrm = np.hypot(b * np.cos(t), a * np.sin(t))  # outward normal of the ellipse, unnormalised
    u = u + bump * b * np.cos(t) / nrm
    v = v + bump * a * np.sin(t) / nrm
    ca, sa = math.cos(angle), math.sin(angle)
    return np.stack([ca * u - sa * v, sa * u + ca * v], axis=1)


def _circle(cx: float, cy: float, radius: float, spacing: float) -> np.ndarray:
    m = max(16, int(2 * np.pi * radius / spacing))
    t = np.linspace(0.0, 2 * np.pi, m, endpoint=False)
    return np.stack([cx + radius * np.cos(t), cy + radius * np.sin(t)], axis=1)


def manual_measurements(outline: np.ndarray) -> tuple[float, float, float]:
    """What the seed's manual protocol reads on a closed outline ``(M, 2)`` (mm).

    Long axis: the largest caliper width (max Feret diameter); short axis: the smallest caliper
    width (min Feret width); circumference: a tape wound round it (convex-hull perimeter).
    Widths over 0.1° steps of caliper direction.
    """
    import cv2

    hull = cv2.convexHull(outline.astype(np.float32)).reshape(-1, 2).astype(np.float64)
    theta = np.radians(np.arange(0.0, 180.0, 0.1))
    proj = hull @ np.stack([np.cos(theta), np.sin(theta)])
    width = proj.max(axis=0) - proj.min(axis=0)
    closed = np.vstack([hull, hull[:1]])
    tape = float(np.sum(np.linalg.norm(np.diff(closed, axis=0), axis=1)))
    return float(width.max()), float(width.min()), tape


# ------------------------------------------------------------------------------------------ scene


def _scene(s: SimSettings, rng):
    """Plants (truth without the encoder column), the outline points of every object, the row's length
    and the clutter objects (:attr:`Simulation.clutter`, without the encoder column)."""
    plants, outlines, objects = [], [], []
    x = 800.0
    for i in range(s.n_plants):
        long_axis = rng.uniform(*s.long_axis_mm)
        a = long_axis / 2.0
        b = a * rng.uniform(*s.axis_ratio)
        angle = rng.uniform(0.0, math.pi)
        outline = _stem_outline(rng, a, b, angle, s.irregularity, _OUTLINE_SPACING_MM)
        cy = rng.uniform(*s.centre_distance_mm)
        near = cy + outline[:, 1].min()
        pts = [outline + [x, cy]]
        clutter = []
        r_eff = (a + b) / 2.0
        if rng.random() < s.p_pole:
            rp = rng.uniform(15.0, 30.0)
            d = r_eff + rp + rng.uniform(0.0, 250.0)
            phi = rng.uniform(0, 2 * np.pi)
            pts.append(_circle(x + d * math.cos(phi), cy + d * math.sin(phi), rp, _OUTLINE_SPACING_MM))
            clutter.append("pole")
            objects.append({"plant": i, "kind": "pole", "x_mm": x + d * math.cos(phi), "y_mm": cy + d * math.sin(phi),
                            "radius_mm": rp})
        if rng.random() < s.p_weeds:
            for _ in range(int(rng.integers(1, 6))):
                wx = x + rng.uniform(-400.0, 400.0)
                wy = rng.uniform(80.0, near + 150.0)
                rw = rng.uniform(1.5, 5.0)
                pts.append(_circle(wx, wy, rw, _OUTLINE_SPACING_MM))
                objects.append({"plant": i, "kind": "weed", "x_mm": wx, "y_mm": wy, "radius_mm": rw})
            clutter.append("weeds")
        if rng.random() < s.p_leaf:
            rad = r_eff + rng.uniform(5.0, 60.0)
            span = rng.uniform(40.0, 150.0) / rad
            mid = rng.uniform(0, 2 * np.pi)
            t = np.linspace(mid - span / 2, mid + span / 2, max(16, int(span * rad / _OUTLINE_SPACING_MM)))
            pts.append(np.stack([x + rad * np.cos(t), cy + rad * np.sin(t)], axis=1))
            clutter.append("leaf")
            objects.append({"plant": i, "kind": "leaf", "x_mm": x, "y_mm": cy, "radius_mm": rad,
                            "from_deg": math.degrees(mid - span / 2), "to_deg": math.degrees(mid + span / 2)})
        long_m, short_m, circ_m = manual_measurements(outline)
        plants.append(
            dict(
                index=i,
                x_mm=x,
                y_mm=cy,
                a_mm=a,
                b_mm=b,
                angle_deg=math.degrees(angle),
                long_axis_mm=long_m,
                short_axis_mm=short_m,
                circumference_mm=circ_m,
                clutter="+".join(clutter) or "none",
            )
        )
        outlines.append(np.concatenate(pts))
        x += s.spacing_mm + rng.uniform(-s.spacing_jitter_mm, s.spacing_jitter_mm)
    return plants, np.concatenate(outlines) if outlines else np.zeros((0, 2)), x + 800.0 - s.spacing_mm, objects


def _ou(rng, n: int, dt: np.ndarray, corr: float, sigma: float) -> np.ndarray:
    """Ornstein–Uhlenbeck samples with stationary std ``sigma`` and correlation ``corr`` (same units as dt)."""
    out = np.empty(n)
    out[0] = rng.normal(0.0, sigma)
    rho = np.exp(-dt / corr)
    z = rng.normal(0.0, 1.0, n)
    for k in range(1, n):  # a scalar recursion over time steps, not over points
        out[k] = rho[k] * out[k - 1] + sigma * math.sqrt(1 - rho[k] ** 2) * z[k]
    return out


def _nearest_in_cone(
    sensors: np.ndarray, pts: np.ndarray, half_fov: float, heading=None, chunk: int = 64
) -> np.ndarray:
    """Distance from each sensor ``(N, 2)`` to the nearest of ``pts`` (sorted by x) inside its cone; inf if none.

    ``heading``: ``(N,)`` yaw of the cart (rad, from +x towards +y; default 0). The beam is
    square to the heading: it points along ``(−sin ψ, cos ψ)``.
    """
    out = np.full(len(sensors), np.inf)
    if len(pts) == 0:
        return out
    psi = np.zeros(len(sensors)) if heading is None else np.asarray(heading, dtype=np.float64)
    tan_a = math.tan(half_fov)
    reach = (float(pts[:, 1].max()) - float(sensors[:, 1].min())) * (tan_a + float(np.abs(psi).max())) + 1.0
    for lo in range(0, len(sensors), chunk):
        s = sensors[lo : lo + chunk]
        i0, i1 = np.searchsorted(pts[:, 0], [s[:, 0].min() - reach, s[:, 0].max() + reach])
        if i1 <= i0:
            continue
        p = pts[i0:i1]
        dx = p[None, :, 0] - s[:, None, 0]
        dy = p[None, :, 1] - s[:, None, 1]
        c, sn = np.cos(psi[lo : lo + chunk])[:, None], np.sin(psi[lo : lo + chunk])[:, None]
        along, across = c * dy - sn * dx, c * dx + sn * dy
        ok = (along > 0) & (np.abs(across) <= along * tan_a + _OUTLINE_SPACING_MM)  # a pencil beam still hits
        d = np.where(ok, np.hypot(dx, dy), np.inf)
        out[lo : lo + chunk] = d.min(axis=1)
    return out


def simulate(settings: SimSettings | None = None) -> Simulation:
    """Drive the cart past ``settings.n_plants`` plants; deterministic in ``settings.seed``."""
    s = settings or SimSettings()
    rng = np.random.default_rng(s.seed)
    plants, pts, length, objects = _scene(s, rng)
    pts = pts[np.argsort(pts[:, 0], kind="stable")]
    # Timing and motion.
    n = int(length / s.speed_mm_s * 1000.0 / s.period_ms * 1.3) + 10
    dt = np.maximum(s.period_ms + rng.normal(0.0, s.period_jitter_ms, n), 0.5 * s.period_ms)
    t_ms = np.cumsum(dt)
    speed = s.speed_mm_s * np.maximum(1.0 + _ou(rng, n, dt, s.speed_corr_s * 1000.0, s.speed_jitter), 0.2)
    x_end = np.cumsum(speed * dt / 1000.0)  # position when the encoder is latched
    keep = x_end <= length
    t_ms, speed, x_end, dt = t_ms[keep], speed[keep], x_end[keep], dt[keep]
    x_mid = x_end - speed * s.budget_ms / 2000.0  # position at the middle of the ranging budget
    wander, heading = _smooth_wander(rng, x_mid, s.wander_mm, s.wander_length_mm)
    # Encoder: true rolling diameter differs from the calibrated one.
    d_true = s.wheel_diameter_mm * (1.0 + rng.normal(0.0, s.wheel_diameter_error))
    pulses = np.floor(x_end * s.pulses_per_rev * s.gear_ratio / (math.pi * d_true))
    # Range.
    sensors = np.stack([x_mid, wander], axis=1)
    dist = _nearest_in_cone(sensors, pts, math.radians(s.fov_deg) / 2.0, heading)
    far = _far_row(rng, s, x_mid, wander)
    dist = np.minimum(dist, far)
    noisy = dist + rng.normal(0.0, 1.0, len(dist)) * (
        s.noise_mm + s.noise_rel * np.where(np.isfinite(dist), dist, 0)
    )
    reading = np.where(np.isfinite(noisy) & (noisy <= NO_TARGET_BEYOND_MM), np.round(noisy), 0.0)
    reading[rng.random(len(reading)) < s.p_invalid] = 0.0
    # The logger's trigger (a "no target" reading counts as above the threshold).
    cmp = np.where(reading <= 0, np.inf, reading)
    flags = trigger_flags(segment(cmp, s.threshold_mm), len(reading))
    log = ScanLog(np.round(t_ms), pulses, reading, flags, "simulated")
    scale = s.wheel_diameter_mm / d_true
    out = [Plant(**p, x_encoder_mm=p["x_mm"] * scale) for p in plants]
    return Simulation(log, out, s, tuple({**o, "x_encoder_mm": o["x_mm"] * scale} for o in objects))


def _smooth_wander(rng, x: np.ndarray, sigma: float, length: float, k: int = 6):
    """Sideways drift of the steered cart (mm) along the travel ``x`` and the heading it implies.

    ``k`` random sinusoids with wavelengths 0.5–2 × ``length`` and total standard deviation
    ``sigma``. Returns ``(offset (N,) mm, heading (N,) rad)``; the heading is the path's slope
    ``atan(d offset / dx)`` (the sensor is fixed to the cart, its beam square to the heading).
    """
    lam = rng.uniform(0.5, 2.0, k) * length
    phase = rng.uniform(0, 2 * np.pi, k)
    amp = sigma * math.sqrt(2.0 / k)
    arg = 2 * np.pi * x[:, None] / lam + phase
    offset = amp * np.sin(arg).sum(axis=1)
    slope = amp * (2 * np.pi / lam * np.cos(arg)).sum(axis=1)
    return offset, np.arctan(slope)


def _far_row(rng, s: SimSettings, x: np.ndarray, wander: np.ndarray) -> np.ndarray:
    """Distance to the next row behind: piecewise constant over 0.3–1 m stretches, sometimes a gap (inf)."""
    edges = [0.0]
    while edges[-1] < x.max() + 1.0:
        edges.append(edges[-1] + rng.uniform(300.0, 1000.0))
    depth = rng.uniform(*s.far_row_mm, len(edges))
    depth[rng.random(len(edges)) < 0.3] = np.inf
    return depth[np.clip(np.searchsorted(edges, x) - 1, 0, len(edges) - 1)] - wander

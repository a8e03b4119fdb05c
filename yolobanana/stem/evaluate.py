"""Evaluation as the seed's Table 1 and Eq. 16–18, and the two plots (manual vs system, one fit).

``manual`` and ``system`` are mappings ``{"L": (N,), "S": (N,), "C": (N,)}`` in mm (long axis,
short axis, circumference). Errors are ``system − manual``; relative errors in percent; the
"average value" row is the mean of absolute values, as the seed's table note says.

Two lines per quantity: ``line`` is ``system = slope · manual + intercept`` (the usual
calibration view, :func:`yolobanana.metrics.line_fit`); ``paper_line`` is what the seed's
Eq. 16–18 actually are, found by feeding its Table 1 back in: the least-squares line of
**manual on system** (``manual = slope · system + intercept``), with the **adjusted** R²
``1 − (1 − R²)(n − 1)/(n − 2)``. Both reproduce the seed to all printed digits.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .. import metrics

QUANTITIES = ("L", "S", "C")
NAMES = {"L": "long axis", "S": "short axis", "C": "circumference"}


@dataclass(frozen=True)
class QuantityResult:
    errors: np.ndarray  # (N,) mm
    relative_pct: np.ndarray  # (N,) %
    mae: float  # mm
    mean_abs_relative_pct: float  # %
    r2: float  # R² of system against manual (1 − SS_res/SS_tot)
    line: metrics.LineFit  # system = slope · manual + intercept
    paper_line: metrics.LineFit  # manual = slope · system + intercept, adjusted R² (Eq. 16–18)


@dataclass(frozen=True)
class Evaluation:
    manual: dict
    system: dict
    per_quantity: dict  # name -> QuantityResult

    @property
    def total_mae(self) -> float:
        """Mean of the three mean absolute errors (the seed's 6.16 mm)."""
        return float(np.mean([self.per_quantity[q].mae for q in QUANTITIES]))

    @property
    def total_relative_pct(self) -> float:
        """Mean of the three mean absolute relative errors (the seed's 4.38 %)."""
        return float(np.mean([self.per_quantity[q].mean_abs_relative_pct for q in QUANTITIES]))

    def summary(self) -> dict:
        return {
            q: {
                "mae_mm": r.mae,
                "mean_abs_relative_pct": r.mean_abs_relative_pct,
                "r2": r.r2,
                "slope": r.line.slope,
                "intercept": r.line.intercept,
                "line_r2": r.line.r2,
                "paper_line": {"slope": r.paper_line.slope, "intercept": r.paper_line.intercept,
                               "adjusted_r2": r.paper_line.r2},
            }
            for q, r in self.per_quantity.items()
        } | {"total_mae_mm": self.total_mae, "total_relative_pct": self.total_relative_pct}

    def table(self) -> str:
        """Markdown table in the layout of the seed's Table 1 (one row per plant + averages)."""
        head = "| plant | L man | S man | C man | L sys | S sys | C sys | dL | dS | dC | dL % | dS % | dC % |"
        lines = [head, "|" + "---|" * 13]
        n = len(self.manual["L"])
        for i in range(n):
            cells = [self.manual[q][i] for q in QUANTITIES] + [self.system[q][i] for q in QUANTITIES]
            cells += [self.per_quantity[q].errors[i] for q in QUANTITIES]
            cells += [self.per_quantity[q].relative_pct[i] for q in QUANTITIES]
            lines.append(f"| {i + 1} | " + " | ".join(f"{c:.2f}" for c in cells) + " |")
        avg = [np.mean(self.manual[q]) for q in QUANTITIES] + [np.mean(self.system[q]) for q in QUANTITIES]
        avg += [self.per_quantity[q].mae for q in QUANTITIES]
        avg += [self.per_quantity[q].mean_abs_relative_pct for q in QUANTITIES]
        lines.append("| average | " + " | ".join(f"{c:.2f}" for c in avg) + " |")
        return "\n".join(lines)


def evaluate(manual, system) -> Evaluation:
    """Table-1 statistics of ``system`` against ``manual`` (see the module docstring)."""
    man = {q: np.asarray(manual[q], dtype=np.float64) for q in QUANTITIES}
    sys_ = {q: np.asarray(system[q], dtype=np.float64) for q in QUANTITIES}
    out = {}
    for q in QUANTITIES:
        t, e = man[q], sys_[q]
        out[q] = QuantityResult(
            errors=metrics.errors(t, e),
            relative_pct=100.0 * metrics.relative_errors(t, e),
            mae=metrics.mean_absolute_error(t, e),
            mean_abs_relative_pct=100.0 * metrics.mean_relative_error(t, e),
            r2=metrics.r2(t, e),
            line=metrics.line_fit(t, e),
            paper_line=_paper_line(t, e),
        )
    return Evaluation(man, sys_, out)


#: manual columns (mm) of each quantity, as a simulated row's ``.truth.csv`` and a ``--manual`` file name them
MANUAL_COLUMNS = {"L": "long_axis_mm", "S": "short_axis_mm", "C": "circumference_mm"}
MATCH_MM = 150.0  # a fit whose centre lies further than this from every plant's position matches none


@dataclass(frozen=True)
class Matching:
    """Fits paired with manual rows: ``pairs`` ``(row index, fit)`` in row order, each row once (the fit
    with the most stem readings when several reach it); fits left out, by why."""

    pairs: list
    unmatched: int  # fits with an ellipse and a kept status that reached no manual row
    not_fitted: int  # fits without an ellipse, or with a status left out

    def evaluation(self, rows) -> Evaluation:
        """Table-1 statistics of the matched fits against their rows' manual values."""
        manual = {q: np.array([float(rows[i][col]) for i, _ in self.pairs]) for q, col in MANUAL_COLUMNS.items()}
        system = {"L": np.array([r.ellipse.long_axis for _, r in self.pairs]),
                  "S": np.array([r.ellipse.short_axis for _, r in self.pairs]),
                  "C": np.array([r.ellipse.perimeter for _, r in self.pairs])}
        return evaluate(manual, system)


def match_plants(results, *, photos=None, positions_mm=None, statuses=("ok", "uncertain"),
                 tol_mm: float = MATCH_MM) -> Matching:
    """Pair the fits of ``results`` (:class:`~yolobanana.stem.pipeline.PlantResult`) whose status is in
    ``statuses`` with manual rows, by ``photos`` (each row's photo number: the trigger's photo the
    plant was checked on, as the seed did) or by ``positions_mm`` (each row's x along the travel; a
    fit's ellipse centre within ``tol_mm``)."""
    if (photos is None) == (positions_mm is None):
        raise ValueError("match by photos or by positions_mm, one of the two")
    best, unmatched, not_fitted = {}, 0, 0
    by_photo = None if photos is None else {int(p): i for i, p in enumerate(photos)}
    xs = None if positions_mm is None else np.asarray(positions_mm, dtype=np.float64)
    for r in results:
        if r.ellipse is None or r.status not in statuses:
            not_fitted += 1
            continue
        if by_photo is not None:
            j = by_photo.get(r.photo)
        else:
            j = int(np.argmin(np.abs(xs - r.ellipse.cx))) if len(xs) else None
            j = None if j is None or abs(xs[j] - r.ellipse.cx) > tol_mm else j
        if j is None:
            unmatched += 1
        elif j not in best or r.n_points > best[j].n_points:
            best[j] = r
    return Matching([(j, best[j]) for j in sorted(best)], unmatched, not_fitted)


def adjusted_r2(r2: float, n: int, predictors: int = 1) -> float:
    """``1 − (1 − R²)(n − 1)/(n − p − 1)``; nan when ``n <= p + 1``."""
    if n <= predictors + 1:
        return float("nan")
    return 1.0 - (1.0 - r2) * (n - 1) / (n - predictors - 1)


def _paper_line(manual: np.ndarray, system: np.ndarray) -> metrics.LineFit:
    fit = metrics.line_fit(system, manual)
    return metrics.LineFit(fit.slope, fit.intercept, adjusted_r2(fit.r2, len(manual)))


def plot_manual_vs_system(ev: Evaluation, path, title: str = "") -> None:
    """Three scatter panels (L, S, C) of system vs manual with the fitted line and y = x (PNG)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 3, figsize=(12, 4), dpi=80)
    for ax, q in zip(axes, QUANTITIES, strict=True):
        t, e, r = ev.manual[q], ev.system[q], ev.per_quantity[q]
        lo, hi = float(min(t.min(), e.min())), float(max(t.max(), e.max()))
        ax.scatter(t, e, s=8, alpha=0.6)
        xx = np.array([lo, hi])
        ax.plot(xx, xx, "k:", lw=1, label="y = x")
        ax.plot(xx, r.line.slope * xx + r.line.intercept, "r-", lw=1, label=str(r.line))
        ax.set_xlabel(f"manual {NAMES[q]} (mm)")
        ax.set_ylabel(f"system {NAMES[q]} (mm)")
        ax.set_title(f"MAE {r.mae:.2f} mm, {r.mean_abs_relative_pct:.2f} %", fontsize=9)
        ax.legend(fontsize=7, loc="upper left")
    if title:
        fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)


def plot_fit(points, labels, ellipse, path, truth=None, title: str = "", half_fov: float | None = None) -> None:
    """One plant's window (stem / noise / background points), the fitted ellipse and optional truth.

    The points are the raw readings ``(x, range)`` (mm): the nearest surface in the sensor's cone, which
    lies wider than the stem. With ``half_fov`` (radians) the readings the cone model predicts for the
    fitted ellipse (:func:`yolobanana.stem.beam.predict_range`) are drawn too, to compare like with like.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from .cluster import LABEL_NAMES

    p = np.asarray(points)
    fig, ax = plt.subplots(figsize=(5, 5), dpi=80)
    colours = {0: "tab:blue", 1: "tab:red", 2: "k"}
    fg = p[:, 1] < p[:, 1].max()  # background sits at one far value; keep the axes on the stem
    for k, name in LABEL_NAMES.items():
        m = (np.asarray(labels) == k) & fg
        if m.any():
            ax.scatter(p[m, 0], p[m, 1], s=6, c=colours[k], label=f"{name} ({int(m.sum())})")
    if ellipse is not None:
        c = ellipse.points(360)
        ax.plot(c[:, 0], c[:, 1], "b-", lw=1, label="fit")
        if half_fov is not None:
            from .beam import predict_range

            sx = np.unique(p[:, 0])
            ax.plot(sx, predict_range(ellipse, sx, half_fov), "-", c="tab:orange", lw=1.2,
                    label="fit's predicted readings")
    if truth is not None:
        c = truth.points(360)
        ax.plot(c[:, 0], c[:, 1], "g--", lw=1, label="truth")
    ax.set_aspect("equal")
    ax.invert_yaxis()
    ax.set_xlabel("x, travel (mm)")
    ax.set_ylabel("y, range (mm)")
    ax.legend(fontsize=7, title="points: raw readings (nearest\nsurface in the sensor's cone)", title_fontsize=7)
    if title:
        ax.set_title(title, fontsize=9)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)

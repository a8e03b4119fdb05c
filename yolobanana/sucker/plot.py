"""Figure of one sucker measurement: side and top views of the cloud with the ground plane, the
fitted stem cylinder and the leaf mesh (matplotlib, Agg backend)."""

from __future__ import annotations

from pathlib import Path

import numpy as np


def _frame(normal: np.ndarray):
    """Orthonormal (e1, e2, up) with ``up`` the ground normal."""
    up = normal / np.linalg.norm(normal)
    e1 = np.cross(up, [1.0, 0.0, 0.0] if abs(up[0]) < 0.9 else [0.0, 1.0, 0.0])
    e1 /= np.linalg.norm(e1)
    return e1, np.cross(up, e1), up


def _limits(values: np.ndarray, margin: float) -> tuple[float, float]:
    """(low, high) of ``values`` widened by ``margin`` of their range (at least 20 mm) on each side."""
    lo, hi = float(values.min()), float(values.max())
    pad = max(margin * (hi - lo), 20.0)
    return lo - pad, hi + pad


def measurement_figure(m):
    """The matplotlib figure of :class:`~yolobanana.sucker.measure.SuckerMeasurement` ``m``; the side
    views are framed on the plant cluster and the ground line (the whole cloud when there is none)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    pts = m.points
    normal = m.ground.normal if m.ground is not None else np.array([0.0, -1.0, 0.0])
    e1, e2, up = _frame(normal)
    ref = m.stem.point if m.stem is not None else pts.mean(axis=0)
    h = pts @ up + (m.ground.d if m.ground is not None else 0.0)
    x, y = (pts - ref) @ e1, (pts - ref) @ e2
    fig, axes = plt.subplots(1, 3, figsize=(15, 5.5))
    plant = m.plant_mask if m.plant_mask is not None else np.zeros(len(pts), bool)
    step = max(1, len(pts) // 40000)
    frame = plant if plant.any() else np.ones(len(pts), bool)
    for ax, (a, name) in zip(axes[:2], ((x, "e1"), (y, "e2")), strict=True):
        ax.scatter(a[~plant][::step], h[~plant][::step], s=0.3, c="0.6", label="ground / clutter")
        ax.scatter(a[plant][::step], h[plant][::step], s=0.3, c="tab:green",
                   label="plant" if m.found else "plant candidate (no stem)")
        ax.axhline(0.0, color="saddlebrown", lw=1, label="ground plane (RANSAC)")
        if m.stem is not None:
            r = m.stem.radius
            for s in (-r, r):
                ax.plot([s, s], [0, m.stem_top or 200], color="tab:red", lw=1.5)
            ax.plot([], [], color="tab:red", label=f"stem cylinder ⌀ {m.stem.diameter:.1f} mm")
        if m.height is not None:
            ax.axhline(m.height, color="tab:blue", ls="--", lw=1, label=f"height {m.height:.0f} mm")
        ax.set_xlabel(f"{name} (mm, ground plane)")
        ax.set_ylabel("height above ground (mm)")
        ax.set_xlim(*_limits(a[frame], 0.1))
        ax.set_ylim(*_limits(np.r_[h[frame], 0.0], 0.1))
        ax.set_aspect("equal", adjustable="box")
        ax.legend(loc="lower center", bbox_to_anchor=(0.5, 1.0), ncol=3, fontsize=7, markerscale=10)
    ax = axes[2]
    if m.leaf is not None and len(m.leaf.triangles):
        v = m.leaf.vertices
        lx, ly = (v - ref) @ e1, (v - ref) @ e2
        ax.triplot(lx, ly, m.leaf.triangles, lw=0.2, color="tab:green")
        cells = (m.leaf_area or 0.0) / 100
        ax.set_title(f"leaf mesh (top view)\nmesh {m.leaf.area / 100:.0f} cm², cells {cells:.0f} cm²")
        ax.set_aspect("equal", adjustable="datalim")
        ax.set_xlabel("e1 (mm)")
        ax.set_ylabel("e2 (mm)")
    else:  # no axes that mean nothing
        ax.set_axis_off()
        ax.text(0.5, 0.5, "no leaf mesh" if m.found else "no sucker found:\nno leaves measured", ha="center",
                va="center", fontsize=11, transform=ax.transAxes)
    if not m.found:
        fig.suptitle("no sucker found", color="tab:red")
    fig.tight_layout()
    return fig


def plot_measurement(m, path) -> Path:
    """Write :func:`measurement_figure` of ``m`` to ``path`` (PNG, atomically); returns ``path``."""
    import matplotlib.pyplot as plt

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig = measurement_figure(m)
    tmp = path.with_name(path.stem + ".tmp" + path.suffix)
    fig.savefig(tmp, dpi=110)
    plt.close(fig)
    tmp.replace(path)
    return path

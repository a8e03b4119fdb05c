"""The sucker pipeline (seed 001 Fig. 2): cloud(s) → plant height, stem diameter, leaf area.

1. each view: optional crop, voxel down-sampling, shadow-point (flying-pixel) removal, statistical
   outlier removal (Eq. 1);
2. two views: the plant prior of :mod:`.twoview` (ground and stem base in coincidence, yaw by
   free-space violation, point-to-plane ICP) brings view 2 into view 1's frame, or FPFH + RANSAC
   + ICP where a view shows no stem; merge;
3. RANSAC ground plane (refined by least squares); plant = largest DBSCAN cluster above it;
4. stem = plant points in a band ``stem_band`` above the ground, MLS-smoothed, cylinder fitted
   (RANSAC axis near the ground normal, then least squares); diameter = 2 r; clusters cut off
   from the plant that come near the stem axis or float above the clutter join it
   (:func:`attached_clusters`);
5. height = robust top of the plant above the plane (none without a stem: no sucker found);
6. the stem is followed upwards by refitting the cylinder in overlapping windows until the points
   stop lying on one surface (the crown); stem points are removed, the rest are leaves;
7. leaves: MLS-smoothed; the leaf area is the sum of each sample's tangent-plane Voronoi cell
   (:func:`.leaf.cell_areas`: no global mesh, so curved, crossing and two-view leaves need no
   segmentation). The seed's surface triangulation (thinned points split into normal patches,
   2.5-D Delaunay, Σ Heron areas, Eq. 2–3) is kept as ``leaf_area_mesh`` and for the figure;
   it loses the leaves that a patch joins to others at the crown (a patch is projected along one
   normal, so a second leaf in it folds away), 20–50 % on the benchmark suckers.

All lengths in mm; the config holds every threshold.
"""

from __future__ import annotations

import os
from dataclasses import asdict, dataclass, field

import numpy as np

from ..errors import InputError
from .cloud import (
    Plane,
    cluster_labels,
    crop,
    fit_ground,
    largest_cluster,
    remove_outliers,
    seed_random,
    shadow_mask,
    voxel_down,
)
from .cylinder import Cylinder, CylinderFitError, fit_cylinder
from .height import plant_height
from .leaf import LeafMesh, cell_areas, leaf_area, normal_patches, sample_spacing
from .mls import mls_smooth
from .register import Registration, register, transform


@dataclass(frozen=True)
class MeasureConfig:
    """Pipeline settings (mm unless stated)."""

    voxel: float = 4.0
    crop_lower: tuple | None = None
    crop_upper: tuple | None = None
    sor_k: int = 20
    sor_alpha: float = 2.0  # seed Eq. 1: T = μ + α σ
    shadow_deg: float | None = 80.0  # drop flying-pixel curtains (clouds in their camera frames); None: off
    ground_threshold: float = 15.0
    up: tuple | None = None  # optional ground-normal direction in the cloud frame
    min_plant_height: float = 25.0
    cluster_eps: float = 20.0
    n_top: int = 9
    stem_band: tuple = (40.0, 160.0)
    smooth: bool = True  # MLS before the cylinder fit (the seed's key step)
    stem_mls_radius: float = 15.0
    cylinder_threshold: float = 4.0
    stem_window: float = 100.0
    stem_tol: float = 10.0
    leaf_mls_radius: float = 20.0
    leaf_attach: float = 150.0  # clusters this close to the stem axis are plant (leaves cut off by a gap)
    float_height: float = 200.0  # clusters wholly above this are plant (clutter stays lower)
    leaf_voxel: float = 6.0
    patch_angle_deg: float = 25.0
    register_voxel: float = 10.0
    opposite_views: bool = True  # two views are front and back (cameras > 90° apart about the stem)
    seed: int = 0


@dataclass
class SuckerMeasurement:
    """Result of :func:`measure_sucker`. Lengths mm, area mm²; ``None`` where a step could not run,
    with the reason in ``notes``. ``leaf_area`` is the Voronoi-cell estimate, ``leaf_area_mesh``
    the area of the seed-style triangulation ``leaf`` (Eq. 2–3). Without a stem nothing is a
    sucker: ``found`` is False and ``height`` is None (a tall cluster of a room is no plant)."""

    height: float | None
    stem_diameter: float | None
    leaf_area: float | None
    n_points: int
    n_plant: int
    registration: Registration | None = None
    ground: Plane | None = None
    stem: Cylinder | None = None
    stem_top: float | None = None
    leaf: LeafMesh | None = None
    leaf_area_mesh: float | None = None
    points: np.ndarray | None = None
    plant_mask: np.ndarray | None = None
    notes: list = field(default_factory=list)

    @property
    def found(self) -> bool:
        """Whether a sucker (a stem on a ground plane) was found, so that something was measured."""
        return self.stem is not None

    def as_dict(self) -> dict:
        """JSON-ready summary (mm, mm², cm²)."""
        out = {
            "found": self.found,
            "height_mm": self.height,
            "stem_diameter_mm": self.stem_diameter,
            "leaf_area_mm2": self.leaf_area,
            "leaf_area_cm2": None if self.leaf_area is None else self.leaf_area / 100.0,
            "leaf_area_mesh_mm2": self.leaf_area_mesh,
            "n_points": self.n_points,
            "n_plant_points": self.n_plant,
            "stem_top_mm": self.stem_top,
            "notes": list(self.notes),
        }
        if self.ground is not None:
            out["ground"] = {"normal": self.ground.normal.tolist(), "d_mm": self.ground.d,
                             "inliers": self.ground.inliers}
        if self.registration is not None:
            r = self.registration
            out["registration"] = {"fitness": r.fitness, "rmse_mm": r.rmse, "threshold_mm": r.threshold,
                                   "transformation": r.transformation.tolist()}
        return out


def preprocess(xyz: np.ndarray, cfg: MeasureConfig) -> np.ndarray:
    """Crop, voxel down-sample, drop shadow points (``cfg.shadow_deg``, the view in its camera
    frame) and remove statistical outliers of one view, (N, 3) mm."""
    pts = np.asarray(xyz, dtype=np.float64)
    if cfg.crop_lower is not None or cfg.crop_upper is not None:
        pts = pts[crop(pts, cfg.crop_lower, cfg.crop_upper)]
    pts = voxel_down(pts, cfg.voxel)
    if cfg.shadow_deg is not None:
        pts = pts[shadow_mask(pts, cfg.shadow_deg)]
    return pts[remove_outliers(pts, cfg.sor_k, cfg.sor_alpha)]


def fit_stem(plant: np.ndarray, heights: np.ndarray, ground: Plane, cfg: MeasureConfig,
             smooth: bool | None = None) -> Cylinder:
    """Cylinder fitted to the stem band of the plant points (MLS-smoothed when ``smooth``)."""
    smooth = cfg.smooth if smooth is None else smooth
    lo, hi = cfg.stem_band
    margin = cfg.stem_mls_radius
    near = (heights >= lo - margin) & (heights <= hi + margin)
    pts = plant[near]
    band = (heights[near] >= lo) & (heights[near] <= hi)
    if band.sum() < 20:
        raise CylinderFitError(f"only {int(band.sum())} points in the stem band {lo:.0f}–{hi:.0f} mm")
    normals = None
    if smooth:
        res = mls_smooth(pts, cfg.stem_mls_radius, order=2)
        pts, normals = res.points, res.normals
    main = largest_cluster(pts[band], cfg.cluster_eps, 10)
    sel = np.flatnonzero(band)[main]
    return fit_cylinder(pts[sel], None if normals is None else normals[sel], threshold=cfg.cylinder_threshold,
                        radius_range=(8.0, 80.0), axis_hint=ground.normal, max_angle_deg=25.0, seed=cfg.seed)


def follow_stem(plant: np.ndarray, heights: np.ndarray, base: Cylinder, cfg: MeasureConfig):
    """Refit the stem cylinder in windows of ``stem_window`` mm going up until the points stop
    lying on one cylindrical surface. Returns (stem mask (N,) bool, stem top height mm)."""
    stem = np.zeros(len(plant), dtype=bool)
    cyl = base
    lo = cfg.stem_band[0]
    top = cfg.stem_band[1]
    for _ in range(60):  # windows along the stem (bounded), not a loop over points
        hi = lo + cfg.stem_window
        win = (heights >= lo) & (heights < hi)
        d = cyl.distance(plant)
        cand = win & (d < cyl.radius + 2 * cfg.stem_tol)
        if cand.sum() < 30:
            break
        try:
            new = fit_cylinder(plant[cand], threshold=cfg.cylinder_threshold,
                               radius_range=(0.4 * base.radius, 1.15 * base.radius),
                               axis_hint=cyl.axis, max_angle_deg=10.0, seed=cfg.seed)
        except CylinderFitError:
            break
        if new.inliers.mean() < 0.6:
            break
        cyl = new
        on = win & (np.abs(cyl.distance(plant) - cyl.radius) < cfg.stem_tol)
        stem |= on
        top = hi
        lo += cfg.stem_window / 2
    below = heights < cfg.stem_band[1]
    return stem | below, top


def attached_clusters(xyz: np.ndarray, heights: np.ndarray, labels: np.ndarray, stem: Cylinder,
                      cfg: MeasureConfig) -> np.ndarray:
    """(N,) bool: the points of the DBSCAN clusters (other than the largest) that belong to the
    plant: a cluster that comes within ``leaf_attach`` mm of the stem axis (a leaf cut off from the
    crown by a gap in the data: an edge-on stretch, an occluded band) or lies wholly higher than
    ``float_height`` mm (a leaf part floating above all ground clutter: stones, litter and weeds
    stay lower). Crop a neighbouring plant away before measuring."""
    out = np.zeros(len(xyz), dtype=bool)
    if labels.max() < 0:
        return out
    main = np.bincount(labels[labels >= 0]).argmax()
    near = stem.distance(xyz) < stem.radius + cfg.leaf_attach
    for k in np.unique(labels[(labels >= 0) & (labels != main)]):  # a loop over clusters, not points
        m = labels == k
        if near[m].any() or heights[m].min() > cfg.float_height:
            out |= m
    return out


def _ground_plant_stem(pts: np.ndarray, cfg: MeasureConfig):
    """(ground, plant mask, stem cylinder or None) of one preprocessed view."""
    ground = fit_ground(pts, cfg.ground_threshold, up=cfg.up, seed=cfg.seed)
    h = ground.height(pts)
    above = np.flatnonzero(h > cfg.min_plant_height)
    plant = np.zeros(len(pts), dtype=bool)
    if len(above) >= 50:
        plant[above[largest_cluster(pts[above], cfg.cluster_eps, 10)]] = True
    try:
        cyl = fit_stem(pts[plant], h[plant], ground, cfg)
    except CylinderFitError:
        cyl = None
    return ground, plant, cyl


def register_views(front: np.ndarray, back: np.ndarray, cfg: MeasureConfig) -> Registration:
    """Pose of the ``back`` view in the ``front`` view's frame (both preprocessed, mm, each in its
    own camera frame).

    When both views show a ground plane and a stem, the plant prior of :mod:`.twoview` is used
    (ground normals and stem bases in coincidence, yaw searched by free-space violation, ICP);
    otherwise plain FPFH + RANSAC + ICP on the whole clouds (:func:`register`).
    """
    from .twoview import ViewPrior, register_front_back

    priors = []
    for v in (front, back):
        try:
            g, m, c = _ground_plant_stem(v, cfg)
        except ValueError:
            return register(back, front, cfg.register_voxel, seed=cfg.seed)
        if c is None or m.sum() < 50:
            return register(back, front, cfg.register_voxel, seed=cfg.seed)  # no plant prior: plain FPFH
        priors.append(ViewPrior(v, g, m, c))
    reg, _ = register_front_back(priors[0], priors[1], voxel=cfg.register_voxel, opposite=cfg.opposite_views,
                                 seed=cfg.seed)
    return reg


def measure_sucker(clouds, cfg: MeasureConfig | None = None, pose: np.ndarray | None = None) -> SuckerMeasurement:
    """Measure one sucker from one view or two views, each (N, 3) mm in its own camera frame: one
    ``(N, 3)`` array, or a list of one or two (``yolobanana.sucker.cloud.read_cloud`` reads a file).

    With two views the second is registered onto the first (result in ``registration``); a known
    (4, 4) ``pose`` of view 2 in view 1 (the seed's "manual registration") skips registration.
    """
    cfg = cfg or MeasureConfig()
    seed_random(cfg.seed)
    if isinstance(clouds, (str, os.PathLike)):
        raise InputError("measure_sucker takes points, not a file: read it with yolobanana.sucker.cloud.read_cloud",
                         clouds)
    if isinstance(clouds, np.ndarray) and clouds.ndim == 2:
        clouds = [clouds]  # one view
    if not 1 <= len(clouds) <= 2:
        raise InputError(f"give one or two clouds, got {len(clouds)}")
    for c in clouds:
        if np.ndim(c) != 2 or np.shape(c)[1] != 3:
            raise InputError(f"a cloud is an (N, 3) array of points in mm, got shape {np.shape(c)}")
    views = [preprocess(c, cfg) for c in clouds]
    notes: list[str] = []
    reg = None
    pts = views[0]
    if len(views) == 2:
        if pose is None:
            from dataclasses import replace

            from scipy.spatial import cKDTree

            sample = views[1][:: max(1, len(views[1]) // 5000)]
            spacing = float(np.median(cKDTree(views[1]).query(sample, k=2)[0][:, 1]))
            reg = register_views(views[0], views[1], replace(cfg, register_voxel=max(cfg.register_voxel, spacing)))
        else:
            from .register import evaluate

            fit, rms = evaluate(views[1], views[0], pose, 1.5 * cfg.register_voxel)
            reg = Registration(np.asarray(pose, float), fit, rms, 1.5 * cfg.register_voxel, np.asarray(pose, float))
        pts = voxel_down(np.concatenate([views[0], reg.apply(views[1])]), cfg.voxel)
        if reg.fitness < 0.3:
            notes.append(f"registration fitness is low ({reg.fitness:.2f}): the merged cloud may be wrong")
    out = SuckerMeasurement(None, None, None, len(pts), 0, registration=reg, points=pts, notes=notes)
    try:
        ground = fit_ground(pts, cfg.ground_threshold, up=cfg.up, seed=cfg.seed)
    except ValueError as exc:
        notes.append(str(exc))
        return out
    out.ground = ground
    h = ground.height(pts)
    above = np.flatnonzero(h > cfg.min_plant_height)
    if len(above) < 50:
        notes.append("no plant above the ground plane")
        return out
    labels = cluster_labels(pts[above], cfg.cluster_eps, 10)
    plant_mask = np.zeros(len(pts), dtype=bool)
    if labels.max() >= 0:
        plant_mask[above[labels == np.bincount(labels[labels >= 0]).argmax()]] = True
    out.plant_mask = plant_mask
    plant, hp = pts[plant_mask], h[plant_mask]
    out.n_plant = len(plant)
    if len(plant) < 50:
        notes.append("plant cluster too small")
        return out
    try:
        cyl = fit_stem(plant, hp, ground, cfg)
    except CylinderFitError as exc:
        lo, hi = cfg.stem_band
        notes.append(f"no sucker found: no stem cylinder {lo:.0f}–{hi:.0f} mm above the ground plane: {exc}")
        return out
    out.stem, out.stem_diameter = cyl, cyl.diameter
    extra = attached_clusters(pts[above], h[above], labels, cyl, cfg)
    if extra.any():
        plant_mask[above[extra]] = True
        plant, hp = pts[plant_mask], h[plant_mask]
        out.n_plant = len(plant)
    out.height = plant_height(plant, ground, cfg.n_top)
    if out.stem_diameter > 0.5 * out.height:
        notes.append(f"implausible for a sucker: stem diameter {out.stem_diameter:.1f} mm is over half the plant "
                     f"height {out.height:.1f} mm; are the cloud's units right (--units)?")
    stem_mask, out.stem_top = follow_stem(plant, hp, cyl, cfg)
    leaves = plant[~stem_mask]
    if len(leaves) < 20:
        notes.append("no leaf points left after removing the stem")
        out.leaf_area = 0.0
        return out
    res = mls_smooth(leaves, cfg.leaf_mls_radius, order=2, k=80)
    # samples are centroids of cfg.voxel cells: at a margin they sit about a quarter voxel inside
    out.leaf_area = float(cell_areas(res.points, res.normals, sample_spacing(res.points),
                                     margin=0.25 * cfg.voxel).sum())
    thin = voxel_down(res.points, cfg.leaf_voxel)
    # normals of the thinned points: nearest smoothed point's normal
    from scipy.spatial import cKDTree

    nrm = res.normals[cKDTree(res.points).query(thin)[1]]
    labels = normal_patches(thin, nrm, 2.5 * cfg.leaf_voxel, cfg.patch_angle_deg)
    out.leaf = leaf_area(thin, labels, nrm, max_edge=5 * cfg.leaf_voxel)
    out.leaf_area_mesh = out.leaf.area
    return out


def config_dict(cfg: MeasureConfig) -> dict:
    """The config as a plain dict (for results files)."""
    return asdict(cfg)


__all__ = ["MeasureConfig", "SuckerMeasurement", "measure_sucker", "preprocess", "fit_stem",
           "follow_stem", "config_dict", "transform"]

"""Point-cloud I/O and the Open3D preprocessing chain (seed 001 §1.2, Fig. 2).

Arrays are (N, 3) float64 in **millimetres** throughout; :func:`read_cloud` converts files stored
in metres. Open3D is imported inside the functions that need it.
"""

from __future__ import annotations

import contextlib
import os
import re
import sys
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..errors import InputError, require

EXTENSIONS = (".ply", ".pcd")


def _o3d():
    return require("open3d", "3d", "point-cloud processing")


def to_o3d(xyz: np.ndarray, normals: np.ndarray | None = None):
    """An ``open3d.geometry.PointCloud`` holding ``xyz`` (N, 3) (and ``normals`` if given)."""
    o3d = _o3d()
    pc = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(np.asarray(xyz, dtype=np.float64)))
    if normals is not None:
        pc.normals = o3d.utility.Vector3dVector(np.asarray(normals, dtype=np.float64))
    return pc


def seed_random(seed: int) -> None:
    """Seed Open3D's global generator (feature-matching RANSAC of the registration) for repeatable runs."""
    _o3d().utility.random.seed(int(seed))


#: millimetres per file unit (``read_cloud``/``write_cloud``'s ``units``)
UNIT_MM = {"mm": 1.0, "cm": 10.0, "m": 1000.0}

#: bytes of the PLY scalar types
_PLY_SIZES = {"char": 1, "uchar": 1, "int8": 1, "uint8": 1, "short": 2, "ushort": 2, "int16": 2, "uint16": 2,
              "int": 4, "uint": 4, "int32": 4, "uint32": 4, "float": 4, "float32": 4, "double": 8, "float64": 8}


_SPACE = np.zeros(256, dtype=bool)
_SPACE[list(b" \t\r\n\v\f")] = True


def _count_tokens(path: Path, start: int, chunk: int = 1 << 23) -> int:
    """Number of whitespace-separated tokens in the file from byte ``start``, read ``chunk`` bytes at a
    time (an ASCII scan of gigabytes must not be held in memory)."""
    count, before = 0, False  # whether the byte before the chunk was part of a token
    with open(path, "rb") as f:
        f.seek(start)
        while data := f.read(chunk):
            word = ~_SPACE[np.frombuffer(data, np.uint8)]
            count += int(np.count_nonzero(word[1:] & ~word[:-1])) + int(word[0] and not before)
            before = bool(word[-1])
    return count


def _ply_layout(lines: list[list[str]]):
    """(vertices declared, values or bytes before them, bytes per vertex, values per vertex, binary) of a
    PLY header's words; None when list properties come before or with the vertices."""
    fmt = next(ln[1] for ln in lines if ln[:1] == ["format"])
    elements = []  # [name, count, bytes per record (None: has lists), values per record]
    for ln in lines:
        if ln[:1] == ["element"]:
            elements.append([ln[1], int(ln[2]), 0, 0])
        elif ln[:1] == ["property"] and elements:
            e = elements[-1]
            e[2] = None if ln[1] == "list" or e[2] is None else e[2] + _PLY_SIZES[ln[1]]
            e[3] += 1
    k = [e[0] for e in elements].index("vertex")
    if any(e[2] is None for e in elements[:k + 1]):
        return None
    binary = fmt != "ascii"
    skip = sum(e[1] * (e[2] if binary else e[3]) for e in elements[:k])
    return elements[k][1], skip, elements[k][2], elements[k][3], binary


def _pcd_layout(lines: list[list[str]]):
    """The same for a PCD header; None for compressed data."""
    field = {ln[0]: ln[1:] for ln in lines if ln}
    if field["DATA"][0] not in ("ascii", "binary"):
        return None
    counts = [int(c) for c in field["COUNT"]]
    size = sum(int(s) * c for s, c in zip(field["SIZE"], counts, strict=True))
    return int(field["POINTS"][0]), 0, size, sum(counts), field["DATA"][0] == "binary"


def _records_held(p: Path) -> tuple[int, int] | None:
    """(declared, held): the points a ``.ply``/``.pcd`` header declares and the complete point
    records the file holds (binary: from the file size; ASCII: from the number of values). None
    when the header does not tell (no recognisable header, list properties before the vertices,
    compressed PCD): Open3D then judges alone."""
    with open(p, "rb") as f:
        head = f.read(1 << 16)
    ply = p.suffix.lower() == ".ply"
    end = re.search(rb"^end_header[^\n]*\n" if ply else rb"^DATA[^\n]*\n", head, re.M)
    if end is None:
        return None
    lines = [ln.split() for ln in head[:end.end()].decode("ascii", "replace").splitlines()]
    try:
        layout = (_ply_layout if ply else _pcd_layout)(lines)
    except (StopIteration, KeyError, ValueError, IndexError):  # a malformed header: Open3D's to refuse
        return None
    if layout is None:
        return None
    declared, skip, size, values, binary = layout
    if binary:
        held = (p.stat().st_size - end.end() - skip) // max(size, 1)
    else:
        held = (_count_tokens(p, end.end()) - skip) // max(values, 1)
    return declared, int(np.clip(held, 0, declared))


@contextlib.contextmanager
def _quiet_stderr():
    """File descriptor 2 goes to /dev/null (RPly, Open3D's PLY parser, prints its errors there)."""
    sys.stderr.flush()
    saved = os.dup(2)
    try:
        with open(os.devnull, "wb") as null:
            os.dup2(null.fileno(), 2)
        yield
    finally:
        os.dup2(saved, 2)
        os.close(saved)


def read_cloud(path, units: str = "auto") -> np.ndarray:
    """Read a ``.ply`` / ``.pcd`` file into (N, 3) float64 **mm**.

    ``units``: ``"mm"``, ``"cm"``, ``"m"`` or ``"auto"`` (metres when the bounding-box diagonal is
    under 50 units — no sucker scene is 5 cm across, and no room-scale scan is 50 m —, else mm;
    auto never picks cm: a 3 m scene in cm and a cropped 0.3 m plant in mm span the same numbers).
    Non-finite points are dropped. Raises :class:`InputError` for a missing file, an unsupported
    extension, a truncated or unreadable file or a cloud without points.
    """
    p = Path(path)
    if units != "auto" and units not in UNIT_MM:
        raise ValueError(f"units must be one of auto, {', '.join(UNIT_MM)}; not {units!r}")
    if p.suffix.lower() not in EXTENSIONS:
        raise InputError(f"unsupported point-cloud extension {p.suffix or '(none)'!r}; use .ply or .pcd", p)
    if not p.is_file():
        raise InputError("no such file", p)
    held = _records_held(p)
    if held is not None and held[1] < held[0]:
        what = "vertices" if p.suffix.lower() == ".ply" else "points"
        raise InputError(f"truncated {p.suffix[1:].upper()}: header declares {held[0]} {what}, file holds {held[1]}",
                         p)
    o3d = _o3d()
    try:
        with o3d.utility.VerbosityContextManager(o3d.utility.VerbosityLevel.Error), _quiet_stderr():
            pc = o3d.io.read_point_cloud(str(p), format="auto", remove_nan_points=False,
                                         remove_infinite_points=False, print_progress=False)
    except Exception as exc:  # Open3D raises RuntimeError on some malformed headers
        raise InputError(f"cannot read point cloud: {exc}", p) from exc
    xyz = np.asarray(pc.points, dtype=np.float64)
    xyz = xyz[np.all(np.isfinite(xyz), axis=1)] if len(xyz) else xyz.reshape(0, 3)
    if len(xyz) == 0:
        raise InputError("point cloud is empty or unreadable (no finite points)", p)
    if units == "auto":
        units = "m" if np.linalg.norm(np.ptp(xyz, axis=0)) < 50.0 else "mm"
    return xyz * UNIT_MM[units]


def write_cloud(path, xyz: np.ndarray, units: str = "mm") -> None:
    """Write (N, 3) mm points to ``.ply``/``.pcd`` (binary), in ``units`` (``"mm"``, ``"cm"`` or ``"m"``)."""
    p = Path(path)
    if p.suffix.lower() not in EXTENSIONS:
        raise InputError(f"unsupported point-cloud extension {p.suffix or '(none)'!r}; use .ply or .pcd", p)
    p.parent.mkdir(parents=True, exist_ok=True)
    tmp = p.with_name(p.stem + ".tmp" + p.suffix)
    if not _o3d().io.write_point_cloud(str(tmp), to_o3d(np.asarray(xyz) / UNIT_MM[units])):
        raise InputError("could not write point cloud", p)
    tmp.replace(p)


def crop(xyz: np.ndarray, lower=None, upper=None) -> np.ndarray:
    """Boolean (N,) mask of points inside the axis-aligned box ``lower <= p <= upper`` (mm; None = open)."""
    xyz = np.asarray(xyz)
    m = np.ones(len(xyz), dtype=bool)
    if lower is not None:
        m &= np.all(xyz >= np.asarray(lower, dtype=float), axis=1)
    if upper is not None:
        m &= np.all(xyz <= np.asarray(upper, dtype=float), axis=1)
    return m


def voxel_down(xyz: np.ndarray, voxel: float) -> np.ndarray:
    """Voxel-grid down-sampling (centroid per occupied ``voxel`` mm cell), via Open3D."""
    if voxel <= 0:
        return np.asarray(xyz, dtype=np.float64)
    return np.asarray(to_o3d(xyz).voxel_down_sample(float(voxel)).points)


def remove_outliers(xyz: np.ndarray, k: int = 20, alpha: float = 2.0) -> np.ndarray:
    """Statistical outlier removal, seed Eq. 1: keep a point when its mean distance to its ``k``
    nearest neighbours is at most ``T = μ + α σ`` (μ, σ over the whole cloud). Returns (N,) bool."""
    xyz = np.asarray(xyz)
    keep = np.zeros(len(xyz), dtype=bool)
    if len(xyz) <= k:
        keep[:] = True
        return keep
    _, idx = to_o3d(xyz).remove_statistical_outlier(nb_neighbors=int(k), std_ratio=float(alpha))
    keep[np.asarray(idx, dtype=np.int64)] = True
    return keep


def shadow_mask(xyz: np.ndarray, max_angle_deg: float = 80.0, k: int = 20) -> np.ndarray:
    """(N,) bool: points to keep, dropping "shadow" (jump-edge) points of a depth view given in its
    own camera frame (camera at the origin): points whose local surface normal (PCA of ``k``
    neighbours, Open3D) is within ``90° − max_angle_deg`` of perpendicular to the viewing ray.

    A time-of-flight pixel on a depth edge mixes the near and the far return and lands between
    them; such flying pixels form thin curtains along the viewing rays, whose fitted normal is
    perpendicular to the ray. Real surfaces that steep return little or nothing (the Kinect V2
    drops incidence beyond about 85°). The idea of PCL's ``ShadowPoints`` filter."""
    pts = np.asarray(xyz, dtype=np.float64)
    keep = np.ones(len(pts), dtype=bool)
    if len(pts) <= k:
        return keep
    pc = to_o3d(pts)
    pc.estimate_normals(_o3d().geometry.KDTreeSearchParamKNN(int(k)))
    n = np.asarray(pc.normals)
    ray = pts / np.maximum(np.linalg.norm(pts, axis=1, keepdims=True), 1e-9)
    return np.abs(np.sum(n * ray, axis=1)) >= np.cos(np.radians(max_angle_deg))


@dataclass(frozen=True)
class Plane:
    """Plane ``n · p + d = 0`` with unit ``normal`` (3,) pointing to the plant side; ``d`` in mm."""

    normal: np.ndarray
    d: float
    inliers: int

    def height(self, xyz: np.ndarray) -> np.ndarray:
        """(N,) signed distance of ``xyz`` above the plane, mm."""
        return np.asarray(xyz) @ self.normal + self.d


#: RANSAC hypotheses of :func:`fit_ground` are scored on at most this many of the points (a random
#: subset); the winner's inliers are then taken from all of them.
RANSAC_SCORE_POINTS = 4096


def ransac_plane(xyz: np.ndarray, threshold: float, iterations: int, rng) -> np.ndarray:
    """Indices of the inliers (within ``threshold`` mm) of the plane through three of ``xyz`` (N, 3) that
    most points support: ``iterations`` random triples, scored on a random subset of
    :data:`RANSAC_SCORE_POINTS` points. ``rng``: a ``numpy.random.Generator``, so a seed repeats the
    result exactly (Open3D's ``segment_plane`` runs its hypotheses on several threads, each with its own
    generator, and gave other planes from one run to the next). Empty when every triple is degenerate."""
    pts = np.asarray(xyz, dtype=np.float64)
    sub = pts if len(pts) <= RANSAC_SCORE_POINTS else pts[rng.choice(len(pts), RANSAC_SCORE_POINTS, replace=False)]
    tri = sub[rng.integers(0, len(sub), size=(int(iterations), 3))]
    normal = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    length = np.linalg.norm(normal, axis=1)
    keep = length > 1e-9 * max(float(np.ptp(sub)), 1.0) ** 2
    if not keep.any():
        return np.zeros(0, dtype=np.int64)
    normal = normal[keep] / length[keep, None]
    offset = -np.einsum("ij,ij->i", normal, tri[keep, 0])
    support = np.concatenate([(np.abs(sub @ normal[i:i + 256].T + offset[i:i + 256]) <= threshold).sum(axis=0)
                              for i in range(0, len(normal), 256)])
    best = int(np.argmax(support))
    return np.flatnonzero(np.abs(pts @ normal[best] + offset[best]) <= threshold)


def fit_ground(xyz: np.ndarray, threshold: float = 15.0, *, up=None, max_tilt_deg: float = 30.0,
               iterations: int = 2000, tries: int = 4, seed: int = 0) -> Plane:
    """RANSAC ground plane (:func:`ransac_plane`) refined by least squares on its inliers.

    ``threshold``: inlier distance, mm. ``up``: optional (3,) direction the ground normal must lie
    within ``max_tilt_deg`` of; planes that fail are removed and RANSAC runs again (at most
    ``tries`` times). The normal is oriented so that most off-plane points lie above it (the plant
    stands on the ground). Raises :class:`ValueError` when no plane is found. The same ``seed`` gives
    the same plane.
    """
    pts = np.asarray(xyz, dtype=np.float64)
    rng = np.random.default_rng(seed)
    remaining = np.arange(len(pts))
    upv = None if up is None else np.asarray(up, float) / np.linalg.norm(up)
    for _ in range(tries):
        if len(remaining) < 3:
            break
        inl = remaining[ransac_plane(pts[remaining], float(threshold), int(iterations), rng)]
        if len(inl) < 3:
            break
        # least-squares refinement on the inliers (centroid + smallest principal axis)
        c = pts[inl].mean(axis=0)
        n = np.linalg.svd(pts[inl] - c, full_matrices=False)[2][2]
        if upv is not None and abs(n @ upv) < np.cos(np.radians(max_tilt_deg)):
            remaining = np.setdiff1d(remaining, inl)
            continue
        d = -float(n @ c)
        h = pts @ n + d
        off = np.abs(h) > 3 * threshold
        if upv is not None:
            sign = np.sign(n @ upv)
        else:
            sign = 1.0 if np.sum(h[off] > 0) >= np.sum(h[off] < 0) else -1.0
        return Plane(sign * n, sign * d, int(len(inl)))
    raise ValueError("no ground plane found")


def largest_cluster(xyz: np.ndarray, eps: float, min_points: int = 10) -> np.ndarray:
    """Boolean (N,) mask of the largest DBSCAN cluster (Open3D ``cluster_dbscan``)."""
    labels = cluster_labels(xyz, eps, min_points)
    mask = np.zeros(len(labels), dtype=bool)
    if labels.size and labels.max() >= 0:
        mask = labels == np.bincount(labels[labels >= 0]).argmax()
    return mask


def cluster_labels(xyz: np.ndarray, eps: float, min_points: int = 10) -> np.ndarray:
    """(N,) DBSCAN labels (−1 = noise), Open3D ``cluster_dbscan`` with ``eps`` mm."""
    if len(xyz) == 0:
        return np.zeros(0, dtype=np.int64)
    return np.asarray(to_o3d(xyz).cluster_dbscan(float(eps), int(min_points), print_progress=False),
                      dtype=np.int64)

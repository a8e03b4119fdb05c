"""Ray casting with Open3D's CPU ``RaycastingScene``: depth, instance ids, shading.

Rays are built from :class:`yolobanana.camera.Intrinsics` (``rays()``: the undistorted normalised
direction ``(x/z, y/z, 1)`` of every pixel centre), so the generator and the runtime share one
distortion model. With direction ``(x, y, 1)`` in a camera's own frame, Open3D's ``t_hit`` *is* the
hit's z in that camera (the quantity a depth camera reports). Everything is in the depth-camera frame
(mm); the colour camera's rays start at its centre ``-Rᵀt`` with directions ``Rᵀ(x, y, 1)``.

Shading (linear RGB): albedo × (sky ambient + sun · max(n·l, 0) · shadow), a transmission term for
leaves lit from behind (they glow yellow-green against the sun), a small specular lobe for the waxy
fingers, procedural stripes from the per-vertex ``pattern`` coordinate, and a sky gradient with a halo
around the sun. Shadows are cast rays toward the sun (``test_occlusions``).
"""

from __future__ import annotations

import functools

import numpy as np

from ..camera import Extrinsics, Intrinsics
from ..errors import require
from .mesh import vertex_normals
from .scene import FRUIT, LEAF, Scene


def _o3d():
    return require("open3d", "synth", "synthetic scenes")


class Geometry:
    """Scene meshes merged into flat arrays, in the depth-camera frame, plus one Open3D scene.

    Each :class:`~.scene.SceneObject` becomes one Open3D geometry; ``geom_material``, ``geom_instance``
    (0 = not a labelled object) and ``geom_tri_offset`` map Open3D's ``geometry_ids`` back."""

    def __init__(self, objects, vertices_cam: list[np.ndarray], instance_ids: list[int], nthreads: int = 0):
        o3d = _o3d()
        self.nthreads = nthreads
        self.scene = o3d.t.geometry.RaycastingScene()
        self.tri_offset, self.vert_offset = [], []
        verts, tris, cols, pats = [], [], [], []
        nv = nt = 0
        for obj, v in zip(objects, vertices_cam, strict=True):
            t = obj.mesh.triangles
            self.scene.add_triangles(o3d.core.Tensor(v.astype(np.float32)), o3d.core.Tensor(t.astype(np.uint32)))
            self.tri_offset.append(nt)
            self.vert_offset.append(nv)
            verts.append(v)
            tris.append(t + nv)
            cols.append(obj.mesh.colors)
            pats.append(obj.mesh.pattern)
            nv += len(v)
            nt += len(t)
        self.vertices = np.concatenate(verts)
        self.triangles = np.concatenate(tris)
        self.colors = np.concatenate(cols).astype(np.float32)
        self.pattern = np.concatenate(pats).astype(np.float32)
        self.normals = vertex_normals(self.vertices, self.triangles)
        # one packed per-vertex table (normal, albedo, pattern) so shading gathers once
        self.attributes = np.concatenate([self.normals, self.colors, self.pattern[:, None]], 1).astype(np.float32)
        self.tri_offset = np.array(self.tri_offset, np.int64)
        self.geom_material = np.array([o.material for o in objects], np.int64)
        self.geom_instance = np.array(instance_ids, np.int64)
        self.n_triangles = nt

    def cast(self, origins: np.ndarray, dirs: np.ndarray) -> dict:
        """Cast rays (P, 3) + (P, 3) float -> ``t`` (P,) (inf where none), ``geom`` (P,) int (-1 none),
        ``tri`` (P,) global triangle index, ``uv`` (P, 2) barycentrics of vertices 1 and 2."""
        o3d = _o3d()
        rays = np.empty(dirs.shape[:-1] + (6,), np.float32)
        rays[..., :3] = origins
        rays[..., 3:] = dirs
        r = self.scene.cast_rays(o3d.core.Tensor.from_numpy(rays), nthreads=self.nthreads)
        t = r["t_hit"].numpy()
        hit = np.isfinite(t)
        gid = r["geometry_ids"].numpy().astype(np.int64)
        gid[~hit] = -1
        tri = self.tri_offset[np.clip(gid, 0, None)] + r["primitive_ids"].numpy()
        tri[~hit] = -1
        return {
            "t": t,
            "geom": gid,
            "tri": tri,
            "uv": r["primitive_uvs"].numpy(),
            "hit": hit,
            "face_normal": r["primitive_normals"].numpy(),
        }

    def occluded(self, origins: np.ndarray, dirs: np.ndarray) -> np.ndarray:
        o3d = _o3d()
        rays = np.empty(origins.shape[:-1] + (6,), np.float32)
        rays[..., :3] = origins
        rays[..., 3:] = dirs
        return self.scene.test_occlusions(o3d.core.Tensor.from_numpy(rays), nthreads=self.nthreads).numpy() != 0

    def interpolate(self, hits: dict, attr: np.ndarray) -> np.ndarray:
        """Barycentric interpolation of a per-vertex attribute (N, C) at the hits (only hit rays)."""
        sel = hits["hit"]
        tri = self.triangles[hits["tri"][sel]]
        uv = hits["uv"][sel]
        w0 = (1.0 - uv[:, 0] - uv[:, 1])[:, None]
        out = attr[tri[:, 0]] * w0
        out += attr[tri[:, 1]] * uv[:, :1]
        out += attr[tri[:, 2]] * uv[:, 1:]
        return out


def camera_rays(
    intr: Intrinsics, extr: Extrinsics | None = None, stride: int = 1, window: tuple | None = None
) -> tuple[np.ndarray, np.ndarray, tuple]:
    """Rays of a camera's pixel centres, expressed in the depth-camera frame.

    ``extr``: depth -> this camera (None for the depth camera itself). ``window``: ``(u0, v0, u1, v1)``
    pixel range (may extend beyond the image) sampled every ``stride`` px. Returns ``origin`` (3,),
    ``dirs`` (H', W', 3) (z = 1 in the camera's own frame) and the sampled grid shape.
    """
    u0, v0, u1, v1 = window if window is not None else (0, 0, intr.width, intr.height)
    u = np.arange(u0, u1, stride, dtype=np.float64)
    v = np.arange(v0, v1, stride, dtype=np.float64)
    if not any(intr.coeffs):
        # zero coefficients: librealsense's undistortion is the identity, so this equals normalize()
        xy = np.empty((len(v), len(u), 2))
        xy[..., 0] = ((u - intr.ppx) / intr.fx)[None, :]
        xy[..., 1] = ((v - intr.ppy) / intr.fy)[:, None]
    else:
        uu, vv = np.meshgrid(u, v)
        xy = intr.normalize(np.stack([uu, vv], -1))
    d = np.concatenate([xy, np.ones(xy.shape[:-1] + (1,))], axis=-1)
    if extr is None:
        return np.zeros(3), d, d.shape[:2]
    rt = extr.rotation.T
    return -rt @ extr.translation_mm, d @ rt.T, d.shape[:2]


def _shadows(geo: Geometry, hits: dict, p: np.ndarray, n: np.ndarray, sun: np.ndarray, shape) -> np.ndarray:
    """Sun visibility of the hit points ``p`` (K, 3) (normals ``n``) of an image of ``shape`` (H, W).

    Shadow rays are cast from every 2nd pixel in each direction; a pixel takes the answer of its
    2×2 block's top-left pixel where that pixel hit the same geometry, else casts its own ray."""
    sel = hits["hit"]
    idx = np.full(sel.shape, -1, np.int64)
    idx[sel] = np.arange(len(p))
    pix = np.flatnonzero(sel)
    rep_sel = _block_corner(tuple(shape))[sel]  # flat index of each hit pixel's 2x2 block corner
    same = hits["geom"][rep_sel] == hits["geom"][sel]  # (a miss has geom -1: never the same)
    need = ~same | (rep_sel == pix)
    lit = np.zeros(len(p), bool)
    cast = np.flatnonzero(need)
    lit[cast] = ~geo.occluded(p[cast] + n[cast] * np.float32(2.0), sun)
    borrow = np.flatnonzero(~need)
    lit[borrow] = lit[idx[rep_sel[borrow]]]
    return lit


@functools.lru_cache(maxsize=4)
def _block_corner(shape: tuple[int, int]) -> np.ndarray:
    """Flat index of the top-left pixel of each pixel's 2x2 block, ``(H * W,)`` int64, read-only."""
    h, w = shape
    vv, uu = np.divmod(np.arange(h * w), w)
    out = (vv - vv % 2) * w + (uu - uu % 2)
    out.flags.writeable = False
    return out


def shade(geo: Geometry, scene: Scene, hits: dict, origin: np.ndarray, dirs: np.ndarray, rng, shape) -> np.ndarray:
    """Linear radiance (P, 3) float32 of camera rays ``dirs`` (P, 3) = the pixels of an image of
    ``shape`` (H, W), with their ``hits``."""
    f32 = np.float32
    sel = hits["hit"]
    dirs = dirs.astype(f32)
    ray_len = np.sqrt(np.einsum("ij,ij->i", dirs, dirs))
    sun = scene.dir_to_camera(scene.sun_dir).astype(f32)
    up = scene.dir_to_camera(np.array([0.0, 0.0, 1.0])).astype(f32)
    sun_col = np.array([1.0, 0.93, 0.82], f32) * f32(scene.sun_strength)
    sky_col = np.array([0.55, 0.70, 1.0], f32) * f32(scene.sky_strength)
    horizon = sky_col * f32(1.6 * 1.3) + sun_col * f32(0.15)
    out = np.empty((len(dirs), 3), f32)
    # sky: brighter toward the horizon and around the sun
    miss = ~sel
    ds = dirs[miss] / ray_len[miss, None]
    elev = np.clip(ds @ up, 0, 1)
    halo = np.exp((ds @ sun - f32(1.0)) * f32(12.0))
    out[miss] = horizon - (sky_col * f32(0.8 * 1.3)) * elev[:, None] + sun_col * (f32(2.0) * halo)[:, None]
    if not sel.any():
        return out
    d = dirs[sel]
    t = hits["t"][sel]
    p = d * t[:, None]
    p += origin.astype(f32)
    d /= ray_len[sel, None]
    attr = geo.interpolate(hits, geo.attributes)
    n = attr[:, :3]
    n /= np.maximum(np.sqrt(np.einsum("ij,ij->i", n, n)), f32(1e-9))[:, None]
    back = np.einsum("ij,ij->i", n, d) > 0  # the side opposite the winding's normal is seen
    n *= np.where(back, f32(-1.0), f32(1.0))[:, None]  # two-sided: the normal faces the camera
    mat = geo.geom_material[hits["geom"][sel]]
    fruit = mat == FRUIT
    # albedo x procedural stripes x per-pixel grain
    grain = np.cos(f32(2 * np.pi) * attr[:, 6])
    grain *= np.where(fruit, f32(0.06), f32(0.12))
    grain += f32(1.0)
    grain *= f32(1.0) + f32(0.06) * rng.standard_normal(len(p), f32)
    albedo = attr[:, 3:6]
    albedo *= grain[:, None]
    # a banana leaf's underside is paler and greyer than its upper side (lamina normals point up)
    under = back & (mat == LEAF)
    albedo[under] = albedo[under] * np.array([1.25, 1.15, 1.3], f32) + f32(0.01)
    ndl = n @ sun
    lit = _shadows(geo, hits, p, n, sun, shape)
    light = (f32(0.45) + f32(0.35) * (n @ up))[:, None] * sky_col
    light += f32(0.04)
    light += sun_col * (np.maximum(ndl, f32(0)) * lit)[:, None]
    rad = albedo * light
    leafy = (mat == LEAF) & (ndl < 0) & lit  # leaves lit from behind glow through
    rad[leafy] += albedo[leafy] * (np.array([1.1, 1.25, 0.45], f32) * sun_col * f32(0.45)) * (-ndl[leafy])[:, None]
    shiny = fruit & lit  # waxy fingers: a small specular lobe
    hv = sun[None] - d[shiny]
    hv /= np.sqrt(np.einsum("ij,ij->i", hv, hv))[:, None]
    rad[shiny] += (np.clip(np.einsum("ij,ij->i", n[shiny], hv), 0, 1) ** 40 * f32(0.08))[:, None] * sun_col
    # aerial perspective: far surfaces fade toward the horizon sky (visibility 150-1500 m)
    fog = np.exp(-(t * ray_len[sel]) / f32(scene.visibility_mm))[:, None]
    rad *= fog
    rad += horizon * (f32(1.0) - fog)
    out[sel] = rad
    return out


def solo_pixel_counts(
    vertices_cam: np.ndarray, triangles: np.ndarray, color: Intrinsics, extr: Extrinsics, stride: int = 2
) -> tuple[float, float]:
    """Pixels of the colour camera an object would cover with nothing in front of it: ``(amodal,
    in_frame)``, without the image border (the amodal area, for the visible fraction) and the part of
    it inside the image. Rays every ``stride`` px (more for windows over 150k rays) over its projected
    bounding box (clamped to ±1 image size around the image), each hit counting ``stride²`` pixels."""
    o3d = _o3d()
    v_col = extr.apply(vertices_cam)
    v_col = v_col[v_col[:, 2] > 1.0]
    if not len(v_col):
        return 0.0, 0.0
    uv = color.project(v_col)
    lo = np.floor(np.nanmin(uv, axis=0)) - 1
    hi = np.ceil(np.nanmax(uv, axis=0)) + 2
    w, h = color.width, color.height
    lo = np.maximum(lo, [-w, -h])
    hi = np.minimum(hi, [2 * w, 2 * h])
    if np.any(hi <= lo):
        return 0.0, 0.0
    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(o3d.core.Tensor(vertices_cam.astype(np.float32)), o3d.core.Tensor(triangles.astype(np.uint32)))
    # sample pixel centres on the same lattice as the image (integer u, v) every `stride` px, coarser
    # for huge windows (a close bunch far beyond the image) so that at most ~150k rays are cast
    area = float(np.prod(hi - lo))
    stride = max(stride, int(np.ceil(np.sqrt(area / 150e3))))
    u0, v0, u1, v1 = int(lo[0]), int(lo[1]), int(hi[0]), int(hi[1])
    origin, dirs, grid = camera_rays(color, extr, stride, (u0, v0, u1, v1))
    dirs = dirs.reshape(-1, 3)
    rays = np.concatenate([np.broadcast_to(origin, dirs.shape), dirs], 1).astype(np.float32)
    hits = np.isfinite(scene.cast_rays(o3d.core.Tensor(rays), nthreads=1)["t_hit"].numpy()).reshape(grid)
    u, v = np.arange(u0, u1, stride), np.arange(v0, v1, stride)
    inside = ((v >= 0) & (v < h))[:, None] & ((u >= 0) & (u < w))[None, :]
    return float(hits.sum() * stride * stride), float(hits[inside].sum() * stride * stride)

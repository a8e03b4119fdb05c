"""One synthetic frame: scene -> rendered colour, raw depth, instance ids and physical truth.

Truth definitions (all points in the depth-camera frame, mm; boxes in colour-image coordinates with the
``yolobanana.boxes`` convention: pixel ``(u, v)`` covers ``[u, u + 1) x [v, v + 1)``):

- ``box``: the extent of the object's instance mask in ``instances.png``: ``[u_min, v_min, u_max + 1,
  v_max + 1]`` (null when no pixel is visible).
- ``visible_fraction``: visible mask pixels / the pixels the object would cover in the colour camera
  with nothing in front of it and no image border (ray-cast alone, every 2nd pixel). Objects under
  0.2 are flagged ``"ignore": true`` (left out of the YOLO labels, ``iscrowd`` in COCO). Its two parts:
  ``in_frame_fraction``, the share of that area inside the image, and ``occlusion_fraction``, the share
  of the part inside the image that objects in front hide (SPEC §4.5's occlusion, the border cut kept
  apart): ``visible ≈ in_frame · (1 − occlusion)`` (null for an object not seen; ``stalk_…`` for the
  stalk).
- ``h_mm`` / ``w_mm``: the bunch's true vertical and horizontal extent in the camera frame: ``max(y) -
  min(y)`` and ``max(x) - min(x)`` over the vertices of its fingers and weighed rachis (the whole
  bunch, visible or not).
- ``weight_kg``: from :class:`~.bunch.Bunch` (finger volumes × density + rachis), ``fingers``: count.
- ``stalk_axis_xyz_mm``: the point of the stalk's centreline (a polyline, crown to bunch top) that
  projects into the colour image on the centre row ``(v_min + v_max) / 2`` of the visible stalk mask
  (nearest in ``u`` to the mask box centre where the curve crosses that row several times);
  ``stalk_surface_xyz_mm``: where the ray from the depth camera's origin toward that axis point enters
  the stalk's cylinder (its radius about the local centreline tangent): the surface point a camera sees
  in front of the axis; ``axis = surface + radius / cos(tilt) · ray``, the tilt being the angle
  between the ray and the stalk's cross-section plane.
- ``stalk_centreline_xyz_mm``: the labelled stalk's centreline, 14 points from its top end down to the
  bunch top (0.1 mm): what a point's distance to the stalk's axis is measured against (a point
  within ``stalk_radius_mm`` of it lies inside the stalk).
- ``distance_mm``: z of the target bunch's bounding-box centre.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from .presets import Preset
from .render import Geometry, camera_rays, shade, solo_pixel_counts
from .scene import build_scene
from .sensor import DEFAULT_DEPTH_RMS, ColorSensor, D435i, DepthNoise, color_sensor, depth_sensor

IGNORE_BELOW = 0.2
GENERATOR_VERSION = "1"


@dataclass
class FrameData:
    """``color`` (Hc, Wc, 3) uint8 RGB; ``depth`` (Hd, Wd) uint16 raw, 1 mm units, depth camera's pixels;
    ``instances`` (Hc, Wc) uint16 (0 = none); ``color_z_mm`` (Hc, Wc) float64 true z in the colour
    camera (inf where nothing), for checks; ``calibration`` SPEC §4.1 dict; ``truth`` SPEC §4.5 dict."""

    color: np.ndarray
    depth: np.ndarray
    instances: np.ndarray
    color_z_mm: np.ndarray
    calibration: dict
    truth: dict
    camera: D435i


def frame_rng(seed: int, index: int) -> np.random.Generator:
    """The random stream of frame ``index`` of a dataset with ``seed`` (independent of the worker)."""
    return np.random.default_rng(np.random.SeedSequence([int(seed), int(index), 0x5EED]))


def _mask_box(mask: np.ndarray):
    rows = np.flatnonzero(mask.any(axis=1))
    if not len(rows):
        return None
    cols = np.flatnonzero(mask.any(axis=0))
    return [int(cols[0]), int(rows[0]), int(cols[-1]) + 1, int(rows[-1]) + 1]


def ray_cylinder_entry(axis_point: np.ndarray, tangent: np.ndarray, radius: float) -> np.ndarray:
    """Where the ray from the origin toward ``axis_point`` (3,) enters the cylinder of ``radius`` about
    the line through ``axis_point`` along unit ``tangent`` (3,): the surface point a camera at the
    origin sees in front of that axis point. Falls back to ``axis - radius * ray`` for a ray along the
    axis."""
    dist = np.linalg.norm(axis_point)
    u = axis_point / dist
    # |q - (q.t) t|^2 = r^2 with q = s u - a  ->  A s^2 + B s + C = 0
    ut = u @ tangent
    a_coef = 1.0 - ut**2
    if a_coef < 1e-6:
        return axis_point - radius * u
    at = axis_point @ tangent
    b_coef = -2.0 * (dist - ut * at)
    c_coef = dist**2 - at**2 - radius**2
    s = (-b_coef - np.sqrt(max(b_coef**2 - 4 * a_coef * c_coef, 0.0))) / (2 * a_coef)
    return s * u


def _stalk_points(stalk, scene, cam: D435i, box):
    """Axis and surface points (3,) mm of the visible stalk's centre (module docstring)."""
    line = scene.world_to_camera(stalk.centreline)  # the labelled part only
    uv = cam.color.project(cam.depth_to_color.apply(line))
    vc = 0.5 * (box[1] + box[3] - 1)
    uc = 0.5 * (box[0] + box[2] - 1)
    dv = uv[:, 1] - vc
    cross = np.flatnonzero(dv[:-1] * dv[1:] <= 0)
    if len(cross):
        a = dv[cross]
        b = dv[cross + 1]
        f = np.where(np.abs(a - b) > 1e-12, a / (a - b), 0.0)
        u_at = uv[cross, 0] + f * (uv[cross + 1, 0] - uv[cross, 0])
        j = int(np.argmin(np.abs(u_at - uc)))
        axis = line[cross[j]] + f[j] * (line[cross[j] + 1] - line[cross[j]])
    else:
        axis = line[int(np.nanargmin(np.hypot(uv[:, 0] - uc, uv[:, 1] - vc)))]
    # tangent of the centreline at the axis point
    k = int(np.clip(np.argmin(np.linalg.norm(line - axis, axis=1)), 1, len(line) - 2))
    tangent = line[k + 1] - line[k - 1]
    surf = ray_cylinder_entry(axis, tangent / np.linalg.norm(tangent), stalk.radius)
    return axis, surf


def _occlusion(prefix: str, visible: float, amodal: float, in_frame: float) -> dict:
    """The visible fraction's two parts: ``in_frame_fraction`` (of the amodal area, inside the image) and
    ``occlusion_fraction`` (of that part, hidden by objects in front); null for an object not seen."""
    if visible <= 0 or amodal <= 0 or in_frame <= 0:
        return {f"{prefix}in_frame_fraction": None, f"{prefix}occlusion_fraction": None}
    return {
        f"{prefix}in_frame_fraction": round(min(1.0, in_frame / amodal), 4),
        f"{prefix}occlusion_fraction": round(max(0.0, 1.0 - visible / in_frame), 4),
    }


def synthesize(
    seed: int,
    index: int,
    preset: Preset,
    *,
    noise: bool = True,
    sensor_scale: float = 1.0,
    nthreads: int = 0,
    depth_rms: float = DEFAULT_DEPTH_RMS,
) -> FrameData:
    """Render frame ``index`` of the dataset ``(seed, preset)``; identical output for identical inputs.

    ``sensor_scale`` shrinks both cameras (tests use 0.25: 212×120 depth, 320×180 colour); ``noise``
    False gives clean depth (range limits and the left band kept) and noise-free colour; ``depth_rms``
    scales the axial depth noise (:class:`~.sensor.DepthNoise`; 1.0 is SPEC §4.5's RMS) and nothing else."""
    rng = frame_rng(seed, index)
    cond = preset.conditions(rng, index)
    sizes = dict(
        depth_size=(int(round(848 * sensor_scale)), int(round(480 * sensor_scale))),
        color_size=(int(round(1280 * sensor_scale)), int(round(720 * sensor_scale))),
    )
    cam = D435i.sample(rng, **sizes)
    dnoise = replace(DepthNoise.sample(rng), depth_rms=depth_rms)
    csensor = ColorSensor.sample(rng)
    if not noise:
        dnoise = DepthNoise(max_range_mm=dnoise.max_range_mm, enabled=False)
        csensor = ColorSensor()
    scene = build_scene(
        rng,
        distance_mm=cond["distance_mm"],
        light=cond["light"],
        occlusion=cond["occlusion"],
        dense=cond["dense"],
    )
    inst_of = []
    for obj in scene.objects:
        if obj.label == "bunch":
            inst_of.append(2 * obj.group + 1)
        elif obj.label == "stalk":
            inst_of.append(2 * obj.group + 2)
        else:
            inst_of.append(0)
    verts_cam = [scene.world_to_camera(o.mesh.vertices) for o in scene.objects]
    geo = Geometry(scene.objects, verts_cam, inst_of, nthreads=nthreads)
    # colour camera
    hc, wc = cam.color.height, cam.color.width
    o_c, d_c, _ = camera_rays(cam.color, cam.depth_to_color)
    d_c = d_c.reshape(-1, 3)
    hits_c = geo.cast(o_c, d_c)
    radiance = shade(geo, scene, hits_c, o_c, d_c, rng, (hc, wc)).reshape(hc, wc, 3)
    color = color_sensor(radiance, csensor, rng)
    instances = np.where(hits_c["hit"], geo.geom_instance[np.clip(hits_c["geom"], 0, None)], 0)
    instances = instances.reshape(hc, wc).astype(np.uint16)
    color_z = hits_c["t"].reshape(hc, wc)
    # depth camera
    hd, wd = cam.depth.height, cam.depth.width
    o_d, d_d, _ = camera_rays(cam.depth)
    d_d = d_d.reshape(-1, 3)
    hits_d = geo.cast(o_d, d_d)
    # |cos| of the incidence angle on the (flat) triangle hit, for the grazing-angle dropout
    fn = hits_d["face_normal"]
    cos_inc = np.abs(np.einsum("ij,ij->i", fn, d_d)) / (
        np.linalg.norm(fn, axis=1) * np.linalg.norm(d_d, axis=1) + 1e-12
    )
    depth = depth_sensor(hits_d["t"].reshape(hd, wd), cos_inc.reshape(hd, wd), cam.depth.fx, dnoise, rng)
    truth = _truth(scene, cam, instances, cond)
    return FrameData(color, depth, instances, color_z, cam.calibration(), truth, cam)


def _truth(scene, cam: D435i, instances: np.ndarray, cond: dict) -> dict:
    ids, counts = np.unique(instances, return_counts=True)
    count_of = dict(zip(ids.tolist(), counts.tolist(), strict=True))
    bunches = []
    distance = None
    for g, rec in enumerate(scene.bunches):
        b = rec.bunch
        mesh = b.mesh
        verts = scene.world_to_camera(mesh.vertices)
        lo, hi = verts.min(0), verts.max(0)
        centre = 0.5 * (lo + hi)
        if rec.target:
            distance = float(centre[2])
        bid, sid = 2 * g + 1, 2 * g + 2
        vis_b = count_of.get(bid, 0)
        box = _mask_box(instances == bid) if vis_b else None
        amodal, in_frame = (solo_pixel_counts(verts, mesh.triangles, cam.color, cam.depth_to_color) if vis_b
                            else (0.0, 0.0))
        vf = min(1.0, vis_b / amodal) if amodal > 0 else 0.0
        vis_s = count_of.get(sid, 0)
        sbox = _mask_box(instances == sid) if vis_s else None
        s_verts = scene.world_to_camera(rec.stalk.mesh.vertices)
        s_amodal, s_in_frame = (solo_pixel_counts(s_verts, rec.stalk.mesh.triangles, cam.color, cam.depth_to_color)
                                if vis_s else (0.0, 0.0))
        svf = min(1.0, vis_s / s_amodal) if s_amodal > 0 else 0.0
        axis = surf = None
        if sbox is not None:
            axis, surf = _stalk_points(rec.stalk, scene, cam, sbox)
        if box is None and sbox is None and not rec.target:
            continue  # an unseen neighbour bunch and stalk: not part of this frame's truth
        bunches.append(
            {
                "box": box,
                "visible_fraction": round(vf, 4),
                **_occlusion("", vis_b, amodal, in_frame),
                "ignore": bool(vf < IGNORE_BELOW),
                "h_mm": round(float(hi[1] - lo[1]), 3),
                "w_mm": round(float(hi[0] - lo[0]), 3),
                "weight_kg": round(b.weight_kg, 5),
                "fingers": int(b.n_fingers),
                "hands": int(b.params.n_hands),
                "finger_volume_mm3": round(float(b.finger_volumes_mm3.sum()), 1),
                "rachis_volume_mm3": round(float(b.rachis_volume_mm3), 1),
                "finger_density_g_cm3": round(b.params.finger_density, 5),
                "rachis_density_g_cm3": round(b.params.rachis_density, 5),
                "centre_xyz_mm": [round(float(c), 3) for c in centre],
                "stalk_box": sbox,
                "stalk_visible_fraction": round(svf, 4),
                **_occlusion("stalk_", vis_s, s_amodal, s_in_frame),
                "stalk_ignore": bool(sbox is None or svf < IGNORE_BELOW),
                "stalk_surface_xyz_mm": None if surf is None else [round(float(c), 3) for c in surf],
                "stalk_axis_xyz_mm": None if axis is None else [round(float(c), 3) for c in axis],
                "stalk_radius_mm": round(float(rec.stalk.radius), 3),
                "stalk_centreline_xyz_mm": None if sbox is None else
                np.round(scene.world_to_camera(rec.stalk.centreline), 1).tolist(),
                "instance_id": bid,
                "stalk_instance_id": sid,
                "target": bool(rec.target),
                "male_bud": bool(b.params.male_bud),
            }
        )
    return {
        "bunches": bunches,
        "distance_mm": round(distance, 3) if distance is not None else None,
        "light": scene.light,
        "occlusion_target": round(float(cond["occlusion"]), 4),
        "overcast": scene.info["overcast"],
        "camera_height_mm": round(scene.info["camera_height_mm"], 2),
        "generator_version": GENERATOR_VERSION,
    }

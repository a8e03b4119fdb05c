"""Regenerate ``frame_000/``: an analytic D435-like RGB-D frame of a banana-bunch stand-in.

Run from the repository root: ``python yolobanana/assets/samples/make_frame_000.py``. Deterministic
(seed 0). The scene is ray-cast in closed form with numpy (no renderer): a bunch of 8 hands of
spherical "fingers" on a rachis, a vertical stalk cylinder above it, a pseudo-stem, far foliage and
sky. It writes the frame folder of SPEC §4.1 (raw 848x480 depth in the depth camera's pixels,
1280x720 colour, ``calibration.json``), ``boxes.json`` (the bunch and stalk boxes taken from the
colour camera's object-id image, as a detector would give them) and ``truth.json`` (SPEC §4.5
layout: stalk surface and axis points in the depth camera's frame, bunch extents, finger weight).
Geometry is in millimetres in the depth camera's frame (x right, y down, z forward).
"""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np

from yolobanana.camera import Extrinsics, Intrinsics

OUT = Path(__file__).resolve().parent / "frame_000"
DEPTH_INTR = Intrinsics(848, 480, 425.6, 425.6, 423.1, 239.4, "brown_conrady")
COLOR_INTR = Intrinsics(1280, 720, 912.3, 911.8, 641.2, 362.5, "inverse_brown_conrady")
_ANGLE = np.deg2rad(0.3)
DEPTH_TO_COLOR = Extrinsics(
    np.array([[np.cos(_ANGLE), 0, np.sin(_ANGLE)], [0, 1, 0], [-np.sin(_ANGLE), 0, np.cos(_ANGLE)]]),
    np.array([14.8, 0.1, 0.3]),
)
DEPTH_SCALE = 0.001  # metres per unit

# Scene (mm, depth-camera frame). Ids: 0 sky, 1 foliage, 2 pseudo-stem, 3 bunch, 4 stalk, 5 rachis.
AXIS_X, AXIS_Z = 40.0, 1350.0
FINGER_R = 38.0
STALK_R, STALK_Y = 35.0, (-520.0, -250.0)
HANDS = 8
FOLIAGE_Z, SKY_Y_PER_Z = 4200.0, -0.42  # rays with y/z above this see sky
COLORS = {1: (60, 110, 45), 2: (80, 95, 50), 3: (150, 190, 60), 4: (95, 120, 55), 5: (120, 130, 60)}


def fingers() -> np.ndarray:
    """(M, 4) sphere centres and radii: 8 hands, 14 fingers a ring, helical offset, tapering rings."""
    out = []
    for k in range(HANDS):
        y = -250.0 + k * 85.0
        ring = 185.0 - 8.0 * k
        theta = np.arange(14) * (2 * np.pi / 14) + 0.2 * k
        out.append(np.stack([AXIS_X + ring * np.cos(theta), np.full(14, y), AXIS_Z + ring * np.sin(theta),
                             np.full(14, FINGER_R)], axis=1))
    return np.concatenate(out)


def _vertical_cylinder(o, d, x0, z0, r, y_range):
    """Ray parameter of the first hit on a vertical cylinder (inf where missed)."""
    ox, oz = o[0] - x0, o[2] - z0
    a = d[:, 0] ** 2 + d[:, 2] ** 2
    b = 2 * (ox * d[:, 0] + oz * d[:, 2])
    c = ox * ox + oz * oz - r * r
    disc = b * b - 4 * a * c
    with np.errstate(invalid="ignore"):
        s = (-b - np.sqrt(disc)) / (2 * a)
    y = o[1] + s * d[:, 1]
    ok = (disc >= 0) & (s > 0) & (y >= y_range[0]) & (y <= y_range[1])
    return np.where(ok, s, np.inf)


def raycast(o: np.ndarray, d: np.ndarray):
    """First hits of rays ``o + s d`` (d: (N, 3)); returns (s, id, normal) per ray."""
    n = len(d)
    best = np.full(n, np.inf)
    ids = np.zeros(n, dtype=np.int64)
    normal = np.zeros((n, 3))
    sky = d[:, 1] / d[:, 2] < SKY_Y_PER_Z
    s_fol = np.where(sky, np.inf, (FOLIAGE_Z - o[2]) / d[:, 2])
    best, ids = np.where(s_fol < best, s_fol, best), np.where(s_fol < best, 1, ids)
    normal[ids == 1] = (0, 0, -1)
    for cyl, x0, z0, r, yr in ((2, -430.0, 1750.0, 150.0, (-5000, 5000)),
                               (4, AXIS_X, AXIS_Z, STALK_R, STALK_Y),
                               (5, AXIS_X, AXIS_Z, 30.0, (STALK_Y[1], 420.0))):
        s = _vertical_cylinder(o, d, x0, z0, r, yr)
        hit = s < best
        best[hit], ids[hit] = s[hit], cyl
        p = o + s[hit, None] * d[hit]
        normal[hit] = np.stack([p[:, 0] - x0, np.zeros(hit.sum()), p[:, 2] - z0], axis=1) / r
    for cx, cy, cz, r in fingers():
        oc = o - np.array([cx, cy, cz])
        b = d @ oc
        c = oc @ oc - r * r
        a = np.einsum("ij,ij->i", d, d)
        disc = b * b - a * c
        with np.errstate(invalid="ignore"):
            s = (-b - np.sqrt(disc)) / a
        hit = (disc >= 0) & (s > 0) & (s < best)
        best[hit], ids[hit] = s[hit], 3
        normal[hit] = (o + s[hit, None] * d[hit] - (cx, cy, cz)) / r
    return best, ids, normal


def pixel_rays(intr: Intrinsics) -> np.ndarray:
    """(H*W, 3) unit-z rays of every pixel centre in the camera's own frame."""
    xy = intr.rays().reshape(-1, 2)
    return np.concatenate([xy, np.ones((len(xy), 1))], axis=1)


def render_depth(rng) -> np.ndarray:
    d = pixel_rays(DEPTH_INTR)
    s, ids, _ = raycast(np.zeros(3), d)  # unit-z rays: s is z in mm
    z = np.where(ids == 0, 0.0, s)
    # D435-like noise: RMS = z^2 * subpixel / (f * baseline), baseline 50 mm, subpixel 0.06.
    z = z + rng.normal(size=z.shape) * z * z * 0.06 / (DEPTH_INTR.fx * 50.0)
    depth = np.rint(z / (DEPTH_SCALE * 1000.0)).reshape(DEPTH_INTR.shape)
    depth[:, :40] = 0  # the stereo matcher's left invalid band
    depth[rng.random(depth.shape) < 0.01] = 0  # speckle holes
    return np.clip(depth, 0, 65535).astype(np.uint16)


def render_color(rng) -> tuple[np.ndarray, np.ndarray]:
    r = DEPTH_TO_COLOR.rotation
    origin = -r.T @ DEPTH_TO_COLOR.translation_mm  # colour camera centre in the depth frame
    d = pixel_rays(COLOR_INTR) @ r  # colour rays rotated into the depth frame (r.T @ ray, row-wise)
    s, ids, normal = raycast(origin, d)
    light = np.array([0.3, -0.6, -0.75])
    light /= np.linalg.norm(light)
    shade = 0.35 + 0.65 * np.clip(normal @ light, 0.0, 1.0)  # Lambert, light towards the camera and up
    rgb = np.zeros((len(ids), 3))
    rgb[ids == 0] = (170, 200, 235)
    for k, c in COLORS.items():
        sel = ids == k
        rgb[sel] = np.asarray(c) * shade[sel, None]
    texture = rng.normal(scale=6.0, size=rgb.shape[0])
    rgb[ids == 1] += (texture[ids == 1] * 3)[:, None]
    rgb += rng.normal(scale=2.0, size=rgb.shape)
    image = np.clip(rgb, 0, 255).astype(np.uint8).reshape(COLOR_INTR.height, COLOR_INTR.width, 3)
    return image, ids.reshape(COLOR_INTR.shape)


def box_of(mask: np.ndarray) -> list[float]:
    """Tight box around a mask's pixels in image coordinates (``yolobanana.boxes``): ``[u_min, v_min,
    u_max + 1, v_max + 1]``, as the synthetic truth draws it."""
    v, u = np.nonzero(mask)
    return [float(u.min()), float(v.min()), float(u.max()) + 1.0, float(v.max()) + 1.0]


def main() -> None:
    rng = np.random.default_rng(0)
    OUT.mkdir(parents=True, exist_ok=True)
    depth = render_depth(rng)
    color, ids = render_color(rng)
    cv2.imwrite(str(OUT / "depth.png"), depth)
    bgr = cv2.cvtColor(color, cv2.COLOR_RGB2BGR)
    cv2.imwrite(str(OUT / "color.jpg"), bgr, [cv2.IMWRITE_JPEG_QUALITY, 88])
    calib = {
        "depth_scale": DEPTH_SCALE,
        "depth_intrinsics": DEPTH_INTR.to_dict(),
        "color_intrinsics": COLOR_INTR.to_dict(),
        "depth_to_color": DEPTH_TO_COLOR.to_dict(),
    }
    (OUT / "calibration.json").write_text(json.dumps(calib, indent=2) + "\n")
    bunch_box, stalk_box = box_of(ids == 3), box_of(ids == 4)
    boxes = [{"cls": "bunch", "xyxy": bunch_box, "score": 0.95},
             {"cls": "stalk", "xyxy": stalk_box, "score": 0.88}]
    (OUT / "boxes.json").write_text(json.dumps(boxes, indent=2) + "\n")

    # Truth: the colour ray through the stalk box centre meets the stalk at the surface point; the axis
    # point is the point of the axis nearest that ray (where the ray, pushed on, passes the axis).
    # Both in the depth camera's frame.
    r = DEPTH_TO_COLOR.rotation
    origin = -r.T @ DEPTH_TO_COLOR.translation_mm
    cu, cv = 0.5 * (stalk_box[0] + stalk_box[2]) - 0.5, 0.5 * (stalk_box[1] + stalk_box[3]) - 0.5  # pixel coords
    ray = np.append(COLOR_INTR.normalize(np.array([[cu, cv]]))[0], 1.0) @ r
    s = _vertical_cylinder(origin, ray[None], AXIS_X, AXIS_Z, STALK_R, STALK_Y)[0]
    surface = origin + s * ray
    s_axis = ((AXIS_X - origin[0]) * ray[0] + (AXIS_Z - origin[2]) * ray[2]) / (ray[0] ** 2 + ray[2] ** 2)
    axis = np.array([AXIS_X, origin[1] + s_axis * ray[1], AXIS_Z])
    f = fingers()
    volume_cm3 = float(np.sum(4.0 / 3.0 * np.pi * f[:, 3] ** 3)) / 1000.0
    truth = {
        "bunches": [{
            "box": bunch_box,
            "visible_fraction": 1.0,
            "h_mm": float(f[:, 1].max() - f[:, 1].min() + 2 * FINGER_R),
            "w_mm": float(np.ptp(f[:, 0]) + 2 * FINGER_R),
            "weight_kg": round(volume_cm3 * 0.97 / 1000.0, 3),
            "fingers": int(len(f)),
            "stalk_box": stalk_box,
            "stalk_surface_xyz_mm": [round(float(v), 2) for v in surface],
            "stalk_axis_xyz_mm": [round(float(v), 2) for v in axis],
        }],
        "distance_mm": AXIS_Z,
        "light": "front",
        "note": "analytic stand-in scene from make_frame_000.py (spherical fingers at density 0.97 g/cm3)",
    }
    (OUT / "truth.json").write_text(json.dumps(truth, indent=2) + "\n")


if __name__ == "__main__":
    main()

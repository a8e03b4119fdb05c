"""Analytic depth maps for the measurement tests: a fronto-parallel rectangle and stalk cylinders,
with the exact boxes and points a measurement must recover."""

from __future__ import annotations

import math

import numpy as np

from yolobanana.boxes import pixel_slices
from yolobanana.camera import Intrinsics

CAM = Intrinsics(848, 480, 425.6, 425.6, 423.1, 239.4)


def rect_scene(intr, x0, y0, z, w_mm, h_mm, background=0.0):
    """Depth (mm) of a fronto-parallel rectangle centred at (x0, y0, z) and its exact image box (image
    coordinates: a pixel coordinate plus half a pixel, ``yolobanana.boxes``)."""
    u1, v1 = intr.project(np.array([[x0 - w_mm / 2, y0 - h_mm / 2, z]]))[0] + 0.5
    u2, v2 = intr.project(np.array([[x0 + w_mm / 2, y0 + h_mm / 2, z]]))[0] + 0.5
    depth = np.full(intr.shape, background, dtype=np.float32)
    rows, cols = pixel_slices((u1, v1, u2, v2), intr.width, intr.height)
    depth[rows, cols] = z
    return depth, (u1, v1, u2, v2)


def cylinder_scene(intr, x0, z0, radius, y_range, background=4000.0):
    """Depth (mm) of a vertical cylinder (axis x = x0, z = z0) over a far wall, and its pixel mask."""
    rays = intr.rays()
    dx, dy = rays[..., 0], rays[..., 1]  # ray = (dx, dy, 1); point = z * ray
    a = dx * dx + 1.0
    b = -2.0 * (x0 * dx + z0)
    c = x0 * x0 + z0 * z0 - radius * radius
    disc = b * b - 4 * a * c
    with np.errstate(invalid="ignore"):
        z = (-b - np.sqrt(disc)) / (2 * a)
    y = z * dy
    hit = (disc >= 0) & (y >= y_range[0]) & (y <= y_range[1])
    return np.where(hit, z, background).astype(np.float32), hit


def mask_box(mask):
    """The box of a mask's pixels, as the synthetic truth draws it: ``[u_min, v_min, u_max + 1, v_max + 1]``."""
    v, u = np.nonzero(mask)
    return (float(u.min()), float(v.min()), u.max() + 1.0, v.max() + 1.0)


def cylinder_truth(intr, box, x0, z0, radius):
    """Surface point where the box-centre ray meets the cylinder; axis point nearest that ray."""
    cu, cv = 0.5 * (box[0] + box[2]) - 0.5, 0.5 * (box[1] + box[3]) - 0.5  # in pixel coordinates
    d = np.append(intr.normalize(np.array([[cu, cv]]))[0], 1.0)
    a = d[0] ** 2 + d[2] ** 2
    b = -2.0 * (x0 * d[0] + z0 * d[2])
    c = x0 * x0 + z0 * z0 - radius * radius
    s = (-b - math.sqrt(b * b - 4 * a * c)) / (2 * a)
    s_axis = (x0 * d[0] + z0 * d[2]) / a
    return s * d, np.array([x0, s_axis * d[1], z0])



def tilted_cylinder_scene(intr, p0, axis, radius, half_length, background=4000.0):
    """Depth (mm) of a cylinder through ``p0`` along the unit ``axis`` (``±half_length`` of it) over a far
    wall, and its pixel mask: the ray ``s (x, y, 1)`` meets it where ``|s w - q| = radius``, with ``w``
    and ``q`` the ray and ``p0`` less their components along the axis."""
    rays = np.concatenate([intr.rays(), np.ones(intr.shape + (1,))], axis=-1)
    w = rays - (rays @ axis)[..., None] * axis
    q = p0 - (p0 @ axis) * axis
    a, b, c = (w * w).sum(-1), -2.0 * (w @ q), q @ q - radius * radius
    disc = b * b - 4 * a * c
    with np.errstate(invalid="ignore"):
        z = (-b - np.sqrt(disc)) / (2 * a)
    along = (z[..., None] * rays - p0) @ axis
    hit = (disc >= 0) & (np.abs(along) <= half_length)
    return np.where(hit, z, background).astype(np.float32), hit


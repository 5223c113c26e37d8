"""Ray-primitive intersection in one NumPy pass per primitive type.

Every function takes ray origins ``o`` and unit directions ``d`` as ``(3, M)`` and the
primitives as rows, one ray-primitive pair per column, and returns the hit distance
``t`` ``(M,)`` float32 in metres along the ray, ``inf`` for no hit. Hits closer than
:data:`T_MIN` are ignored (no surface is that close to a sensor).
"""

from __future__ import annotations

import numpy as np

from dxq_lightning.data.synthetic.noise import fbm3

T_MIN = 0.05
"""Nearest accepted hit distance in metres."""

HOLE_SEED = 41
"""Offset of the crown-hole noise from the scene's texture seed (the foliage texture uses it too)."""


def _safe(d: np.ndarray) -> np.ndarray:
    return np.where(np.abs(d) < 1e-12, np.float32(1e-12), d)


def intersect_boxes(o, d, boxes) -> np.ndarray:
    """Slab test against yaw-rotated boxes, one ray per box.

    Args:
        o: ``(3, M)`` or ``(3, 1)`` ray origins.
        d: ``(3, M)`` unit directions.
        boxes: ``(7, M)`` ``[cx, cy, cz, hx, hy, hz, yaw]`` per ray.

    Returns:
        ``(M,)`` float32 entry distance, ``inf`` on a miss or a hit closer than ``T_MIN``.
    """
    c, s = np.cos(boxes[6]), np.sin(boxes[6])
    qx0, qy0, qz = o[0] - boxes[0], o[1] - boxes[1], o[2] - boxes[2]
    qx, qy = c * qx0 + s * qy0, -s * qx0 + c * qy0
    dx, dy, dz = c * d[0] + s * d[1], -s * d[0] + c * d[1], d[2]
    t_near = np.full(qx.shape, -np.inf, np.float32)
    t_far = np.full(qx.shape, np.inf, np.float32)
    for q, dd, h in ((qx, dx, boxes[3]), (qy, dy, boxes[4]), (qz, dz, boxes[5])):
        inv = 1.0 / _safe(dd)
        t1 = (-h - q) * inv
        t2 = (h - q) * inv
        t_near = np.maximum(t_near, np.minimum(t1, t2))
        t_far = np.minimum(t_far, np.maximum(t1, t2))
    hit = (t_near <= t_far) & (t_near > T_MIN)
    return np.where(hit, t_near, np.inf).astype(np.float32)


def intersect_cylinders(o, d, cyl) -> np.ndarray:
    """Vertical capped cylinders ``(5, M)`` ``[cx, cy, z0, z1, r]``; see :func:`intersect_boxes`."""
    qx, qy = o[0] - cyl[0], o[1] - cyl[1]
    oz = o[2] * np.ones_like(qx)
    a = d[0] * d[0] + d[1] * d[1]
    b = qx * d[0] + qy * d[1]
    c = qx * qx + qy * qy - cyl[4] * cyl[4]
    disc = b * b - a * c
    with np.errstate(invalid="ignore", divide="ignore"):
        t_side = (-b - np.sqrt(np.maximum(disc, 0.0))) / _safe(a)
    z_side = oz + t_side * d[2]
    side_ok = (disc >= 0) & (a > 1e-12) & (t_side > T_MIN) & (z_side >= cyl[2]) & (z_side <= cyl[3])
    best = np.where(side_ok, t_side, np.inf)
    inv = 1.0 / _safe(d[2])
    for z_cap in (cyl[3], cyl[2]):
        t_cap = (z_cap - oz) * inv
        px, py = qx + t_cap * d[0], qy + t_cap * d[1]
        cap_ok = (t_cap > T_MIN) & (px * px + py * py <= cyl[4] * cyl[4])
        best = np.where(cap_ok & (t_cap < best), t_cap, best)
    return best.astype(np.float32)


def sphere_hole(point: np.ndarray, sph: np.ndarray, seed: int) -> np.ndarray:
    """Whether points ``(3, M)`` on porous spheres ``(6, M)`` fall into a hole of the crown."""
    scale = sph[5]
    n = fbm3(point[0] * scale, point[1] * scale, point[2] * scale, seed + HOLE_SEED)
    return n < sph[4]


def intersect_spheres(o, d, sph, seed: int = 0) -> np.ndarray:
    """Spheres ``(6, M)`` ``[cx, cy, cz, r, porosity, hole_scale]``; see :func:`intersect_boxes`.

    A ray entering a porous sphere through a hole hits the far side of the crown
    instead, unless that is a hole too (then it passes through).
    """
    qx, qy, qz = o[0] - sph[0], o[1] - sph[1], o[2] - sph[2]
    b = qx * d[0] + qy * d[1] + qz * d[2]
    c = qx * qx + qy * qy + qz * qz - sph[3] * sph[3]
    disc = b * b - c
    root = np.sqrt(np.maximum(disc, 0.0))
    t_in, t_out = -b - root, -b + root
    t = np.where((disc >= 0) & (t_in > T_MIN), t_in, np.inf).astype(np.float32)
    porous = np.flatnonzero(np.isfinite(t) & (sph[4] > 0))
    if porous.size:
        sub = sph[:, porous]
        oo = o if o.shape[1] == 1 else o[:, porous]
        dd = d[:, porous]
        entry_hole = sphere_hole(oo + dd * t[porous], sub, seed)
        far = porous[entry_hole]
        exit_hole = sphere_hole(
            (o if o.shape[1] == 1 else o[:, far]) + d[:, far] * t_out[far], sph[:, far], seed
        )
        t[far] = np.where(exit_hole, np.inf, t_out[far])
    return t


# the intersection test of each primitive type, as the scene stores them
INTERSECT = {"box": intersect_boxes, "cylinder": intersect_cylinders, "sphere": intersect_spheres}


def intersect_ground(o: np.ndarray, d: np.ndarray) -> np.ndarray:
    """Distance to the plane ``z = 0`` from above, ``(M,)`` float32 (``inf`` if not downwards)."""
    with np.errstate(divide="ignore"):
        t = -o[2] / np.where(d[2] < -1e-9, d[2], np.float32(-1e-30))
    return np.where((d[2] < -1e-9) & (t > T_MIN), t, np.inf).astype(np.float32)

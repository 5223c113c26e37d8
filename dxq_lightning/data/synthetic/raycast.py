"""Vectorised ray casting against the scene's primitives, with per-sensor culling.

Rays come in regular grids (camera pixels, LiDAR beam x azimuth, a shadow map). Each
grid can say, for a primitive's bounding box, which rectangle of its rays can possibly
hit it (:meth:`RayGrid.cover`); only those (ray, primitive) pairs are tested. The pairs
of all primitives of one type are intersected in one NumPy pass and reduced to the
nearest hit per ray with ``np.minimum.at``: no Python loop over rays or primitives.

The grids live in :mod:`~dxq_lightning.data.synthetic.ray_grids`, the per-type intersection
tests in :mod:`~dxq_lightning.data.synthetic.intersect`; this module casts and describes the
hit surfaces, and re-exports both so that ``raycast`` stays the one import for ray casting.

Conventions: directions are unit vectors, so the hit distance ``t`` is in metres along
the ray; ``t = inf`` and ``prim = -1`` mean no hit. Hits closer than :data:`T_MIN` are
ignored (no surface is that close to a sensor).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from dxq_lightning.data.synthetic.intersect import (
    HOLE_SEED,
    INTERSECT,
    T_MIN,
    intersect_boxes,
    intersect_cylinders,
    intersect_ground,
    intersect_spheres,
    sphere_hole,
)
from dxq_lightning.data.synthetic.ray_grids import (
    OrthoGrid,
    PinholeGrid,
    RayGrid,
    SphericalGrid,
    box_corners,
    dot,
    primitive_bounds,
    rotate,
)
from dxq_lightning.data.synthetic.scene import Scene

__all__ = [
    "HOLE_SEED",
    "T_MIN",
    "Hits",
    "OrthoGrid",
    "PinholeGrid",
    "RayGrid",
    "SphericalGrid",
    "Surface",
    "box_corners",
    "cast",
    "cast_brute_force",
    "dot",
    "intersect_boxes",
    "intersect_cylinders",
    "intersect_ground",
    "intersect_spheres",
    "primitive_bounds",
    "rotate",
    "sphere_hole",
    "surface",
]


def _pairs(rects: np.ndarray, cols: int) -> tuple[np.ndarray, np.ndarray]:
    """Flat ``(ray, primitive)`` index pairs of every ray in every rectangle."""
    if len(rects) == 0:
        return np.zeros(0, np.int64), np.zeros(0, np.int64)
    prim, r0, r1, c0, c1 = rects.T
    width = c1 - c0
    sizes = (r1 - r0) * width
    total = int(sizes.sum())
    owner = np.repeat(np.arange(len(rects)), sizes)
    local = np.arange(total) - np.repeat(np.cumsum(sizes) - sizes, sizes)
    w = width[owner]
    ray = (r0[owner] + local // w) * cols + c0[owner] + local % w
    return ray, prim[owner]


def _extra(name: str, scene: Scene) -> dict:
    return {"seed": scene.texture_seed} if name == "sphere" else {}


def _geometry(scene: Scene) -> dict[str, np.ndarray]:
    return {"box": scene.boxes, "cylinder": scene.cylinders, "sphere": scene.spheres}


def _offsets(scene: Scene) -> dict[str, int]:
    return {"box": scene.box_offset, "cylinder": scene.cylinder_offset, "sphere": scene.sphere_offset}


@dataclass
class Hits:
    """Nearest hit per ray of a grid.

    Attributes:
        t: ``(N,)`` float32 distance, ``inf`` where nothing was hit.
        prim: ``(N,)`` int32 global primitive id (0 ground), -1 where nothing was hit.
    """

    t: np.ndarray
    prim: np.ndarray


def cast(scene: Scene, grid: RayGrid, ground: bool = True, max_distance: float = np.inf) -> Hits:
    """Nearest intersection of every ray of ``grid`` with the scene.

    Args:
        scene: the primitives.
        grid: the rays.
        ground: include the ground plane (a shadow map does not need it: it occludes nothing).
        max_distance: hits farther than this count as misses.

    Returns:
        :class:`Hits`.
    """
    n = grid.num_rays
    if ground:
        o_all = grid.origin if grid.origin.ndim == 2 else grid.origin[:, None]
        t_best = intersect_ground(o_all, grid.dirs)
    else:
        t_best = np.full(n, np.inf, np.float32)
    t_best = np.where(t_best <= max_distance, t_best, np.inf).astype(np.float32)
    prim = np.where(np.isfinite(t_best), 0, -1).astype(np.int32)
    bounds = primitive_bounds(scene)
    geometry = _geometry(scene)
    offsets = _offsets(scene)
    cols = grid.shape[1]
    for name, fn in INTERSECT.items():
        if len(geometry[name]) == 0:
            continue
        ray, local = _pairs(grid.cover(bounds[name]), cols)
        if ray.size == 0:
            continue
        params = geometry[name].T.astype(np.float32)[:, local]
        t = fn(grid.origins_of(ray), grid.dirs[:, ray], params, **_extra(name, scene))
        closer = t < t_best[ray]
        ray, local, t = ray[closer], local[closer], t[closer]
        np.minimum.at(t_best, ray, t)
        won = t == t_best[ray]
        prim[ray[won]] = offsets[name] + local[won]
    return Hits(t_best, prim)


def cast_brute_force(scene: Scene, origins: np.ndarray, dirs: np.ndarray, ground: bool = True) -> Hits:
    """Reference caster: every ray against every primitive, no culling.

    Args:
        scene: the primitives.
        origins: ``(3,)`` shared or ``(3, N)`` per-ray origins.
        dirs: ``(3, N)`` unit directions.
        ground: include the ground plane.

    Returns:
        :class:`Hits`.
    """
    dirs = np.asarray(dirs, np.float32)
    o = np.asarray(origins, np.float32)
    o = o[:, None] if o.ndim == 1 else o
    n = dirs.shape[1]
    t_best = intersect_ground(o, dirs) if ground else np.full(n, np.inf, np.float32)
    prim = np.where(np.isfinite(t_best), 0, -1).astype(np.int32)
    geometry, offsets = _geometry(scene), _offsets(scene)
    for name, fn in INTERSECT.items():
        for k, row in enumerate(geometry[name].astype(np.float32)):
            t = fn(o, dirs, np.repeat(row[:, None], n, axis=1), **_extra(name, scene))
            better = t < t_best
            t_best = np.where(better, t, t_best)
            prim = np.where(better, offsets[name] + k, prim)
    return Hits(t_best, prim)


# ---------------------------------------------------------------------------- hit surfaces


@dataclass
class Surface:
    """Geometry at the hit points of the rays that hit something.

    Attributes:
        rays: ``(M,)`` indices of the rays that hit.
        prim: ``(M,)`` global primitive ids.
        t: ``(M,)`` distances.
        point: ``(M, 3)`` float32 world hit points.
        normal: ``(M, 3)`` float32 outward unit normals.
        face: ``(M,)`` int8 face id: boxes ``2 * axis + (sign > 0)`` in the box frame
            (0/1 -x/+x, 2/3 -y/+y, 4/5 bottom/top); cylinders 0 side, 5 top, 4 bottom;
            spheres 5 (4: the inside of a crown's far side, seen through a hole), the ground 5.
        uv: ``(M, 2)`` float32 texture coordinates in metres: boxes, along the face
            (vertical faces: ``(horizontal, height above the box bottom)``); cylinders
            ``(arc length, height above the base)``; spheres ``(longitude, latitude)``
            arc lengths; the ground ``(x, y)``.
    """

    rays: np.ndarray
    prim: np.ndarray
    t: np.ndarray
    point: np.ndarray
    normal: np.ndarray
    face: np.ndarray
    uv: np.ndarray


def surface(scene: Scene, grid: RayGrid, hits: Hits) -> Surface:
    """Hit points, normals, faces and texture coordinates of the rays that hit."""
    rays = np.flatnonzero(hits.prim >= 0)
    prim = hits.prim[rays]
    t = hits.t[rays]
    o = grid.origins_of(rays)
    point = (o + grid.dirs[:, rays] * t).T.astype(np.float32)
    m = len(rays)
    normal = np.zeros((m, 3), np.float32)
    normal[:, 2] = 1.0
    face = np.full(m, 5, np.int8)
    uv = point[:, :2].copy()

    sel = np.flatnonzero((prim >= scene.box_offset) & (prim < scene.cylinder_offset))
    if sel.size:
        bx = scene.boxes[prim[sel] - scene.box_offset].astype(np.float32)
        c, s = np.cos(bx[:, 6]), np.sin(bx[:, 6])
        q = point[sel] - bx[:, :3]
        lx, ly, lz = c * q[:, 0] + s * q[:, 1], -s * q[:, 0] + c * q[:, 1], q[:, 2]
        h = bx[:, 3:6]
        local = np.stack([lx, ly, lz], 1)
        axis = np.argmax(np.abs(local) / np.maximum(h, 1e-6), axis=1)
        sign = np.sign(local[np.arange(sel.size), axis])
        sign[sign == 0] = 1.0
        face[sel] = (2 * axis + (sign > 0)).astype(np.int8)
        n_local = np.zeros_like(local)
        n_local[np.arange(sel.size), axis] = sign
        normal[sel] = np.stack(
            [c * n_local[:, 0] - s * n_local[:, 1], s * n_local[:, 0] + c * n_local[:, 1], n_local[:, 2]], 1
        )
        # vertical faces: u along the face (left to right seen from outside), v height
        u = np.where(axis == 0, sign * ly + h[:, 1], np.where(axis == 1, -sign * lx + h[:, 0], lx + h[:, 0]))
        v = np.where(axis == 2, ly + h[:, 1], lz + h[:, 2])
        uv[sel] = np.stack([u, v], 1)

    sel = np.flatnonzero((prim >= scene.cylinder_offset) & (prim < scene.sphere_offset))
    if sel.size:
        cy = scene.cylinders[prim[sel] - scene.cylinder_offset].astype(np.float32)
        q = point[sel, :2] - cy[:, :2]
        z = point[sel, 2]
        eps = 1e-3 * np.maximum(1.0, np.abs(cy[:, 3]))
        top, bottom = z >= cy[:, 3] - eps, z <= cy[:, 2] + eps
        side = ~(top | bottom)
        rad = np.maximum(np.hypot(q[:, 0], q[:, 1]), 1e-6)
        n = np.zeros((sel.size, 3), np.float32)
        n[side, 0], n[side, 1] = q[side, 0] / rad[side], q[side, 1] / rad[side]
        n[top, 2], n[bottom, 2] = 1.0, -1.0
        normal[sel] = n
        face[sel] = np.where(side, 0, np.where(top, 5, 4)).astype(np.int8)
        uv[sel] = np.stack([np.arctan2(q[:, 1], q[:, 0]) * cy[:, 4], z - cy[:, 2]], 1)

    sel = np.flatnonzero(prim >= scene.sphere_offset)
    if sel.size:
        sp = scene.spheres[prim[sel] - scene.sphere_offset].astype(np.float32)
        n = (point[sel] - sp[:, :3]) / sp[:, 3:4]
        n /= np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-6)
        # seen through a hole: the inside of the far side, facing the sensor
        far_side = np.sum(n * grid.dirs[:, rays[sel]].T, axis=1) > 0
        normal[sel] = np.where(far_side[:, None], -n, n)
        face[sel] = np.where(far_side, 4, 5).astype(np.int8)
        uv[sel] = np.stack(
            [np.arctan2(n[:, 1], n[:, 0]) * sp[:, 3], np.arcsin(np.clip(n[:, 2], -1, 1)) * sp[:, 3]], 1
        )
    return Surface(rays, prim, t, point, normal, face, uv)

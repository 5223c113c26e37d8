"""Vectorised ray casting against the scene's primitives, with per-sensor culling.

Rays come in regular grids (camera pixels, LiDAR beam x azimuth, a shadow map). Each
grid can say, for a primitive's bounding box, which rectangle of its rays can possibly
hit it (:meth:`RayGrid.cover`); only those (ray, primitive) pairs are tested. The pairs
of all primitives of one type are intersected in one NumPy pass and reduced to the
nearest hit per ray with ``np.minimum.at``: no Python loop over rays or primitives.

Conventions: directions are unit vectors, so the hit distance ``t`` is in metres along
the ray; ``t = inf`` and ``prim = -1`` mean no hit. Hits closer than :data:`T_MIN` are
ignored (no surface is that close to a sensor).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from dxq_lightning.data.synthetic.noise import fbm3
from dxq_lightning.data.synthetic.scene import Scene

T_MIN = 0.05
"""Nearest accepted hit distance in metres."""

HOLE_SEED = 41
"""Offset of the crown-hole noise from the scene's texture seed (the foliage texture uses it too)."""

_BIG = np.float32(1e30)
# Corner signs of a box: corner k has bit 0 -> x, bit 1 -> y, bit 2 -> z.
_CORNER_SIGNS = np.array([[(k >> a & 1) * 2 - 1 for a in range(3)] for k in range(8)], float)
_EDGES = np.array([(a, a | (1 << bit)) for a in range(8) for bit in range(3) if not a >> bit & 1])


def _wrap(angle: np.ndarray) -> np.ndarray:
    """Angles to ``(-pi, pi]``."""
    return np.pi - np.mod(np.pi - angle, 2 * np.pi)


def rotate(R: np.ndarray, v: np.ndarray) -> np.ndarray:
    """``R @ v`` for ``(3, N)`` vectors, written out elementwise.

    A BLAS product may sum in a different order depending on ``N``; this does not, so a
    ray is bit-identical whether it is cast alone or with the whole scan.
    """
    return np.stack([R[i, 0] * v[0] + R[i, 1] * v[1] + R[i, 2] * v[2] for i in range(3)])


def dot(a: np.ndarray, v: np.ndarray) -> np.ndarray:
    """``a @ v`` for ``(..., 3)`` vectors and one ``(3,)`` vector, elementwise (see :func:`rotate`)."""
    return a[..., 0] * v[0] + a[..., 1] * v[1] + a[..., 2] * v[2]


def box_corners(bounds: np.ndarray) -> np.ndarray:
    """Corners of yaw-rotated boxes.

    Args:
        bounds: ``(P, 7)`` ``[cx, cy, cz, hx, hy, hz, yaw]``.

    Returns:
        ``(P, 8, 3)`` world corners, corner ``k`` at signs ``_CORNER_SIGNS[k]``.
    """
    local = _CORNER_SIGNS[None] * bounds[:, None, 3:6]
    c, s = np.cos(bounds[:, 6])[:, None], np.sin(bounds[:, 6])[:, None]
    x = c * local[..., 0] - s * local[..., 1]
    y = s * local[..., 0] + c * local[..., 1]
    return np.stack([x, y, local[..., 2]], axis=-1) + bounds[:, None, :3]


def primitive_bounds(scene: Scene) -> dict[str, np.ndarray]:
    """Yaw-rotated bounding boxes ``(P_type, 7)`` of each primitive type."""
    cyl, sph = scene.cylinders, scene.spheres
    return {
        "box": scene.boxes,
        "cylinder": np.column_stack(
            [
                cyl[:, 0],
                cyl[:, 1],
                (cyl[:, 2] + cyl[:, 3]) / 2,
                cyl[:, 4],
                cyl[:, 4],
                (cyl[:, 3] - cyl[:, 2]) / 2,
                np.zeros(len(cyl)),
            ]
        ).reshape(-1, 7),
        "sphere": np.column_stack([sph[:, :3], sph[:, 3], sph[:, 3], sph[:, 3], np.zeros(len(sph))]).reshape(
            -1, 7
        ),
    }


class RayGrid:
    """A ``rows x cols`` grid of rays in the world frame.

    Attributes:
        shape: ``(rows, cols)``.
        dirs: ``(3, rows * cols)`` float32 unit directions, row-major ray order.
        origin: ``(3,)`` float32 common origin, or ``(3, rows * cols)`` per-ray origins.
    """

    shape: tuple[int, int]
    dirs: np.ndarray
    origin: np.ndarray

    @property
    def num_rays(self) -> int:
        return self.shape[0] * self.shape[1]

    def cover(self, bounds: np.ndarray) -> np.ndarray:
        """Ray rectangles that may hit each bounding box (conservative).

        Args:
            bounds: ``(P, 7)`` yaw-rotated boxes.

        Returns:
            ``(M, 5)`` int64 ``[primitive, row0, row1, col0, col1]`` (half-open ranges),
            possibly several rectangles per primitive, none for a primitive no ray can hit.
        """
        raise NotImplementedError

    def origins_of(self, rays: np.ndarray) -> np.ndarray:
        """``(3, M)`` origins of the given rays, or ``(3, 1)`` when shared."""
        return self.origin[:, rays] if self.origin.ndim == 2 else self.origin[:, None]


def _rects(prim, r0, r1, c0, c1, rows, cols) -> np.ndarray:
    r0 = np.clip(r0, 0, rows)
    r1 = np.clip(r1, 0, rows)
    c0 = np.clip(c0, 0, cols)
    c1 = np.clip(c1, 0, cols)
    keep = (r1 > r0) & (c1 > c0)
    return np.stack([prim, r0, r1, c0, c1], axis=1)[keep].astype(np.int64)


class PinholeGrid(RayGrid):
    """One ray through every pixel centre of a pinhole camera (pixel centres at integers).

    Args:
        K: ``(3, 3)`` intrinsics.
        R_world_cam: ``(3, 3)`` camera-to-world rotation (camera x right, y down, z forward).
        center: ``(3,)`` camera centre in the world.
        image_size: ``(H, W)``.
    """

    NEAR = 0.02

    def __init__(self, K, R_world_cam, center, image_size) -> None:
        H, W = image_size
        self.shape = (int(H), int(W))
        self.K = np.asarray(K, float)
        self.R = np.asarray(R_world_cam, float)
        self.center = np.asarray(center, float)
        u, v = np.meshgrid(np.arange(W, dtype=float), np.arange(H, dtype=float))
        # K^-1 [u, v, 1] written out (K is upper triangular): elementwise, so a ray's
        # direction does not depend on how many rays are computed with it
        y = (v.ravel() - self.K[1, 2]) / self.K[1, 1]
        x = (u.ravel() - self.K[0, 2] - self.K[0, 1] * y) / self.K[0, 0]
        ray_cam = np.stack([x, y, np.ones_like(x)])
        self.ray_norm = np.sqrt(x * x + y * y + 1.0)
        self.dirs = rotate(self.R, ray_cam / self.ray_norm).astype(np.float32)
        self.origin = self.center.astype(np.float32)
        self.optical_axis = self.R[:, 2]

    def cover(self, bounds: np.ndarray) -> np.ndarray:
        H, W = self.shape
        corners = (box_corners(bounds) - self.center) @ self.R  # camera frame (P, 8, 3)
        z = corners[..., 2]
        a, b = corners[:, _EDGES[:, 0]], corners[:, _EDGES[:, 1]]  # (P, 12, 3)
        za, zb = a[..., 2], b[..., 2]
        crossing = (za - self.NEAR) * (zb - self.NEAR) < 0
        with np.errstate(divide="ignore", invalid="ignore"):
            f = np.where(crossing, (self.NEAR - za) / (zb - za), 0.0)
        cut = a + f[..., None] * (b - a)
        pts = np.concatenate([corners, cut], axis=1)
        valid = np.concatenate([z >= self.NEAR, crossing], axis=1)
        zc = np.where(valid, pts[..., 2], 1.0)
        u = self.K[0, 0] * pts[..., 0] / zc + self.K[0, 1] * pts[..., 1] / zc + self.K[0, 2]
        v = self.K[1, 1] * pts[..., 1] / zc + self.K[1, 2]
        any_valid = valid.any(axis=1)
        umin = np.where(valid, u, np.inf).min(axis=1)
        umax = np.where(valid, u, -np.inf).max(axis=1)
        vmin = np.where(valid, v, np.inf).min(axis=1)
        vmax = np.where(valid, v, -np.inf).max(axis=1)
        prim = np.flatnonzero(any_valid)
        lim = 1e7  # near-plane points project far outside; clip before the int cast
        c0 = np.floor(np.clip(umin[prim], -lim, lim)) - 1
        c1 = np.ceil(np.clip(umax[prim], -lim, lim)) + 2
        r0 = np.floor(np.clip(vmin[prim], -lim, lim)) - 1
        r1 = np.ceil(np.clip(vmax[prim], -lim, lim)) + 2
        return _rects(prim, r0, r1, c0, c1, H, W)


class OrthoGrid(RayGrid):
    """Parallel rays along ``-direction`` (a shadow map seen from the sun).

    Ray ``(i, j)`` starts at ``corner + (j + 0.5) * texel * e_u + (i + 0.5) * texel * e_v``.

    Args:
        direction: ``(3,)`` unit vector towards the light; rays travel along ``-direction``.
        corner: ``(3,)`` origin of ray (0, 0) minus half a texel in both axes.
        e_u, e_v: ``(3,)`` orthonormal axes perpendicular to ``direction``.
        texel: spacing in metres.
        shape: ``(rows, cols)``.
    """

    def __init__(self, direction, corner, e_u, e_v, texel, shape) -> None:
        self.shape = (int(shape[0]), int(shape[1]))
        self.direction = np.asarray(direction, float)
        self.corner = np.asarray(corner, float)
        self.e_u, self.e_v = np.asarray(e_u, float), np.asarray(e_v, float)
        self.texel = float(texel)
        rows, cols = self.shape
        j, i = np.meshgrid(np.arange(cols) + 0.5, np.arange(rows) + 0.5)
        o = self.corner[:, None] + self.texel * (
            self.e_u[:, None] * j.ravel() + self.e_v[:, None] * i.ravel()
        )
        self.origin = o.astype(np.float32)
        self.dirs = np.repeat((-self.direction).astype(np.float32)[:, None], rows * cols, axis=1)

    def coords(self, points: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Grid ``(col, row)`` (ray centres at integers) and depth along the rays of ``(..., 3)`` points."""
        rel = points - self.corner
        col = dot(rel, self.e_u) / self.texel - 0.5
        row = dot(rel, self.e_v) / self.texel - 0.5
        depth = -dot(rel, self.direction)
        return col, row, depth

    def cover(self, bounds: np.ndarray) -> np.ndarray:
        col, row, _ = self.coords(box_corners(bounds))
        prim = np.arange(len(bounds))
        return _rects(
            prim,
            np.floor(row.min(1)) - 1,
            np.ceil(row.max(1)) + 2,
            np.floor(col.min(1)) - 1,
            np.ceil(col.max(1)) + 2,
            *self.shape,
        )


class SphericalGrid(RayGrid):
    """A spinning multi-beam LiDAR: rows are beams, columns azimuth steps.

    Column ``j`` of the grid is column ``(col_start + j) mod n_full`` of a full turn, at
    azimuth ``(col_start + j) * step + beam_offset[row]`` in the LiDAR frame (x forward,
    y left, z up; azimuth counter-clockwise from x).

    Args:
        elevations: ``(rows,)`` beam elevations in radians, strictly decreasing.
        beam_offsets: ``(rows,)`` per-beam azimuth offsets in radians, in ``[0, step)``.
        step: azimuth step in radians.
        n_full: columns in a full turn (``n_full * step = 2 pi``).
        col_start: first column; ``cols`` columns follow (with wrap-around).
        cols: number of columns.
        T_world_lidar: ``(4, 4)`` LiDAR pose.
    """

    def __init__(self, elevations, beam_offsets, step, n_full, col_start, cols, T_world_lidar) -> None:
        self.elevations = np.asarray(elevations, float)
        self.beam_offsets = np.asarray(beam_offsets, float)
        self.step, self.n_full = float(step), int(n_full)
        self.col_start, self.cols = int(col_start), int(cols)
        self.shape = (len(self.elevations), self.cols)
        self.full_turn = self.cols >= self.n_full
        T = np.asarray(T_world_lidar, float)
        self.R, self.center = T[:3, :3], T[:3, 3]
        self.columns = (self.col_start + np.arange(self.cols)) % self.n_full
        az = self.columns[None, :] * self.step + self.beam_offsets[:, None]
        el = self.elevations[:, None]
        d = np.stack([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el) * np.ones_like(az)])
        self.dirs_lidar = d.reshape(3, -1)
        self.dirs = rotate(self.R, self.dirs_lidar).astype(np.float32)
        self.origin = self.center.astype(np.float32)
        # Bounds are computed in a levelled frame (LiDAR heading, world up); the LiDAR's
        # small pitch/roll is absorbed by a margin.
        self.heading = math.atan2(self.R[1, 0], self.R[0, 0])
        tilt = math.acos(float(np.clip(self.R[2, 2], -1.0, 1.0)))
        self.el_margin = tilt + math.radians(0.05)
        self.az_margin = 2.0 * tilt + 2.0 * self.step

    def cover(self, bounds: np.ndarray) -> np.ndarray:
        rows = self.shape[0]
        P = len(bounds)
        prim = np.arange(P)
        c, s = np.cos(bounds[:, 6]), np.sin(bounds[:, 6])
        rel = bounds[:, :2] - self.center[:2]  # box centre relative to the LiDAR, world xy
        # exact 2D distance from the LiDAR axis to the footprint rectangle
        qx = -(c * rel[:, 0] + s * rel[:, 1])
        qy = -(-s * rel[:, 0] + c * rel[:, 1])
        dx = np.maximum(np.abs(qx) - bounds[:, 3], 0.0)
        dy = np.maximum(np.abs(qy) - bounds[:, 4], 0.0)
        rho_min = np.hypot(dx, dy)
        foot = box_corners(bounds)[:, :4, :2] - self.center[:2]  # (P, 4, 2), z-independent
        rho_max = np.linalg.norm(foot, axis=-1).max(axis=1)
        z_lo = bounds[:, 2] - bounds[:, 5] - self.center[2]
        z_hi = bounds[:, 2] + bounds[:, 5] - self.center[2]
        with np.errstate(divide="ignore", invalid="ignore"):
            el_hi = np.where(z_hi > 0, np.arctan2(z_hi, rho_min), np.arctan2(z_hi, rho_max))
            el_lo = np.where(z_lo < 0, np.arctan2(z_lo, rho_min), np.arctan2(z_lo, rho_max))
        el_hi += self.el_margin
        el_lo -= self.el_margin
        # elevations decrease with the row: rows with el_lo <= el <= el_hi
        neg = -self.elevations
        r0 = np.searchsorted(neg, -el_hi, side="left")
        r1 = np.searchsorted(neg, -el_lo, side="right")

        centre_az = np.arctan2(rel[:, 1], rel[:, 0])
        corner_az = _wrap(np.arctan2(foot[..., 1], foot[..., 0]) - centre_az[:, None])
        lo = centre_az + corner_az.min(axis=1) - self.heading - self.az_margin
        span = corner_az.max(axis=1) - corner_az.min(axis=1) + 2 * self.az_margin
        everywhere = (rho_min <= 1e-9) | (span >= math.pi)

        # columns, relative to col_start, of the interval [lo, lo + span] (and its 2 pi alias)
        first = np.mod(lo - self.col_start * self.step, 2 * math.pi) / self.step
        last = first + span / self.step
        out = []
        for shift in (0.0, -self.n_full):
            c0 = np.floor(first + shift) - 1
            c1 = np.ceil(last + shift) + 1
            c0 = np.where(everywhere, 0, c0)
            c1 = np.where(everywhere, self.cols, c1)
            out.append(_rects(prim, r0, r1, c0, c1, rows, self.cols))
        rects = np.concatenate(out)
        # an 'everywhere' primitive appears in both aliases with the same rectangle: keep one
        dup = everywhere[rects[:, 0]] & (np.arange(len(rects)) >= len(out[0]))
        return rects[~dup]


# ---------------------------------------------------------------------------- intersections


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


_INTERSECT = {"box": intersect_boxes, "cylinder": intersect_cylinders, "sphere": intersect_spheres}


def _extra(name: str, scene: Scene) -> dict:
    return {"seed": scene.texture_seed} if name == "sphere" else {}


def _geometry(scene: Scene) -> dict[str, np.ndarray]:
    return {"box": scene.boxes, "cylinder": scene.cylinders, "sphere": scene.spheres}


def _offsets(scene: Scene) -> dict[str, int]:
    return {"box": scene.box_offset, "cylinder": scene.cylinder_offset, "sphere": scene.sphere_offset}


def intersect_ground(o: np.ndarray, d: np.ndarray) -> np.ndarray:
    """Distance to the plane ``z = 0`` from above, ``(M,)`` float32 (``inf`` if not downwards)."""
    with np.errstate(divide="ignore"):
        t = -o[2] / np.where(d[2] < -1e-9, d[2], np.float32(-1e-30))
    return np.where((d[2] < -1e-9) & (t > T_MIN), t, np.inf).astype(np.float32)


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
    for name, fn in _INTERSECT.items():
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
    for name, fn in _INTERSECT.items():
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

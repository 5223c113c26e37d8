"""Regular ray grids (camera pixels, LiDAR beam x azimuth, a shadow map) and their culling.

Each grid can say, for a primitive's bounding box, which rectangle of its rays can possibly
hit it (:meth:`RayGrid.cover`); the caster tests only those (ray, primitive) pairs.
Directions are unit vectors.
"""

from __future__ import annotations

import math
from abc import ABC, abstractmethod

import numpy as np

from dxq_lightning.data.synthetic.scene import Scene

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


class RayGrid(ABC):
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

    @abstractmethod
    def cover(self, bounds: np.ndarray) -> np.ndarray:
        """Ray rectangles that may hit each bounding box (conservative).

        Args:
            bounds: ``(P, 7)`` yaw-rotated boxes.

        Returns:
            ``(M, 5)`` int64 ``[primitive, row0, row1, col0, col1]`` (half-open ranges),
            possibly several rectangles per primitive, none for a primitive no ray can hit.
        """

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

"""A spinning LiDAR's scan, ray-cast from the LiDAR's own origin.

The pattern is a :class:`~dxq_lightning.data.synthetic.lidar_models.LidarModel` (beam elevations,
azimuth steps, range limit, intensity response); the default is the KITTI rig's HDL-64E: 64 beams,
the upper block of 32 from +2.0 to -8.33 deg (1/3 deg apart), the lower block of 32 from -8.87 to
-24.9 deg (about 1/2 deg apart), each with a small fixed elevation error and azimuth offset (a
"sensor calibration"), 2083 azimuth steps per turn (0.173 deg at 10 Hz), range limit 120 m.

Per return: range noise ``N(0, 2 cm)`` (foliage adds scatter into the crown), intensity
``reflectivity * (0.75 + 0.25 cos i) * min(1, cos i / 0.06)^0.8 * exp(-max(r - 30, 0) / 40)``
(``i`` the incidence angle) plus ``N(0, 0.02)``, clipped to ``[0, 0.99]`` and quantised
to 0.01 like KITTI's (then the model's response ``clip(gain * i) ** gamma``). Returns are lost on the sky, beyond the range limit, at grazing
incidence (beyond ~89 deg), often on weak echoes (dark, far), mostly on glass, and at
random (0.5 %). Most of the returns that survive glass come from behind it (0.5-4.5 m
into a room, 0.4-1.2 m into a car, one depth per window), as real scans show points
inside buildings and cars. All randomness is hashed from (seed, beam, azimuth column), so
a ray returns the same point in a full scan and in a camera-view scan.

Points are in firing order (ring by ring from the top beam down, azimuth increasing
from straight ahead), like a KITTI ``.bin``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from dxq_lightning.data.synthetic import materials as mat
from dxq_lightning.data.synthetic.lidar_models import HDL64E, LidarModel
from dxq_lightning.data.synthetic.noise import hash_normal, hash_uniform, value_noise
from dxq_lightning.data.synthetic.raycast import SphericalGrid, cast, rotate, surface
from dxq_lightning.data.synthetic.scene import Scene

MAX_RANGE = HDL64E.max_range
AZIMUTH_STEPS = HDL64E.azimuth_steps
RANGE_NOISE = HDL64E.range_noise
INTENSITY_NOISE = 0.02
RANDOM_DROPOUT = 0.005
GLASS_DROPOUT = 0.75
GLASS_INTERIOR = 0.8
"""Threshold on a smooth noise field: glass patches below it return from behind the glass."""
FOV_MARGIN = 0.06
"""Camera-view scans keep rays reaching within this fraction of the image size outside it."""

BEAM_ELEVATIONS, BEAM_AZIMUTH_OFFSETS = HDL64E.elevations, HDL64E.azimuth_offsets
"""``(64,)`` beam elevations (radians, decreasing) and azimuth offsets (radians) of the HDL-64E."""


@dataclass
class Scan:
    """A LiDAR scan with its ground truth.

    Attributes:
        points: ``(N, 4)`` float32 ``x, y, z, intensity`` in the LiDAR frame.
        prim: ``(N,)`` int32 primitive each point lies on.
        material: ``(N,)`` uint8 material of each point.
        beam: ``(N,)`` int16 beam index (0 = top).
        column: ``(N,)`` int32 azimuth column in the full turn.
    """

    points: np.ndarray
    prim: np.ndarray
    material: np.ndarray
    beam: np.ndarray
    column: np.ndarray


def camera_view_rays(
    K: np.ndarray,
    T_cam_lidar: np.ndarray,
    image_size: tuple[int, int],
    margin: float = FOV_MARGIN,
    model: LidarModel = HDL64E,
) -> tuple[np.ndarray, int, int, np.ndarray]:
    """Which rays of the full pattern can land in the camera image.

    Each ray is sampled at 1-120 m and projected with ``K``, ``T_cam_lidar``; it is
    kept when a sample falls inside the image grown by ``margin`` of its size on each
    side (the camera sits ahead of the LiDAR, so near samples matter: parallax).

    Args:
        K: ``(3, 3)`` intrinsics.
        T_cam_lidar: ``(4, 4)``.
        image_size: ``(H, W)``.
        margin: fraction of the image size added around it.
        model: the LiDAR.

    Returns:
        ``beams`` (indices of the beams kept), ``col_start``, ``cols`` (a contiguous
        column range, with wrap-around) and ``mask`` ``(len(beams), cols)`` of the rays kept.
    """
    H, W = image_size
    steps, n_beams = model.azimuth_steps, model.beams
    stride = 4
    cols_coarse = np.arange(0, steps, stride)
    az = cols_coarse[None, :] * (2 * math.pi / steps) + model.azimuth_offsets[:, None]
    el = model.elevations[:, None]
    d = np.stack([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el) * np.ones_like(az)])
    R, t = T_cam_lidar[:3, :3], T_cam_lidar[:3, 3]
    dc = rotate(R, d.reshape(3, -1)).reshape(d.shape)
    hit = np.zeros(d.shape[1:], bool)
    for r in (1.0, 2.0, 4.0, 8.0, 16.0, 32.0, 64.0, model.max_range):
        x, y, z = dc[0] * r + t[0], dc[1] * r + t[1], dc[2] * r + t[2]
        zs = np.where(z > 0.1, z, 1.0)
        u = K[0, 0] * x / zs + K[0, 1] * y / zs + K[0, 2]
        v = K[1, 1] * y / zs + K[1, 2]
        hit |= (
            (z > 0.1)
            & (u > -margin * W)
            & (u < (1 + margin) * W)
            & (v > -margin * H)
            & (v < (1 + margin) * H)
        )
    # coarse columns -> all columns, grown by one coarse step on both sides
    full = np.zeros((n_beams, steps), bool)
    for shift in range(-stride, 2 * stride):
        full[:, (cols_coarse + shift) % steps] |= hit
    beams = np.flatnonzero(full.any(axis=1))
    used = np.flatnonzero(full.any(axis=0))
    if beams.size == 0:
        return beams, 0, 0, np.zeros((0, 0), bool)
    rel = (used + steps // 2) % steps - steps // 2  # around straight ahead
    lo, hi = int(rel.min()), int(rel.max())
    if hi - lo + 1 >= steps // 2:
        # a camera facing sideways or backwards: its view may straddle the turn's seam, so
        # measure the columns around the middle of the view instead
        angle = used * (2 * math.pi / steps)
        centre = int(round(math.atan2(np.sin(angle).mean(), np.cos(angle).mean()) / (2 * math.pi) * steps))
        rel = (used - centre + steps // 2) % steps - steps // 2
        lo, hi = int(rel.min()) + centre, int(rel.max()) + centre
    if hi - lo + 1 >= steps // 2:  # an unusual rig: give up culling
        lo, hi = 0, steps - 1
    col_start, cols = lo % steps, hi - lo + 1
    columns = (col_start + np.arange(cols)) % steps
    return beams, col_start, cols, full[beams][:, columns]


def scan_lidar(scene: Scene, noise_seed: int, view: tuple | None = None, model: LidarModel = HDL64E) -> Scan:
    """Cast a scan from the LiDAR's pose in ``scene``.

    Args:
        scene: the world; ``scene.T_world_lidar`` places the sensor.
        noise_seed: seed of the hashed range/intensity noise and dropouts.
        view: ``None`` for the full 360-degree scan, or the output of
            :func:`camera_view_rays` (with the same ``model``) to cast only the rays that can
            reach the image.
        model: the LiDAR.

    Returns:
        :class:`Scan`.
    """
    steps, max_range = model.azimuth_steps, model.max_range
    step = 2 * math.pi / steps
    if view is None:
        beams, col_start, cols, keep = np.arange(model.beams), 0, steps, None
    else:
        beams, col_start, cols, keep = view
    grid = SphericalGrid(
        model.elevations[beams],
        model.azimuth_offsets[beams],
        step,
        steps,
        col_start,
        cols,
        scene.T_world_lidar,
    )
    hits = cast(scene, grid, max_distance=max_range)
    if keep is not None:
        hits.prim[~keep.ravel()] = -1
    surf = surface(scene, grid, hits)
    app = mat.appearance(scene, surf, np.zeros(len(surf.rays), np.float32))

    rays = surf.rays
    beam = beams[rays // cols].astype(np.int64)
    column = grid.columns[rays % cols].astype(np.int64)
    d = grid.dirs[:, rays]
    cos_inc = np.abs(np.sum(surf.normal.T * d, axis=0))
    r = surf.t

    # echo strength: falls off at grazing incidence (incidence beyond ~86 deg) and beyond
    # 30 m; KITTI's far road returns have intensities near 0
    grazing = np.clip(cos_inc / 0.06, 0.0, 1.0) ** 0.8
    attenuation = np.exp(-np.maximum(r - 30.0, 0.0) / 40.0)
    echo = app.reflect * (0.75 + 0.25 * cos_inc) * grazing * attenuation

    u_drop = hash_uniform(noise_seed, beam, column, 0)
    u_glass = hash_uniform(noise_seed, beam, column, 1)
    p_lost = RANDOM_DROPOUT + np.clip(1.0 - echo / 0.03, 0.0, 0.7) + np.clip(1.0 - cos_inc / 0.015, 0.0, 1.0)
    keep_ret = u_drop >= p_lost
    transparent = np.isin(app.material, mat.TRANSPARENT)
    keep_ret &= ~(transparent & (u_glass < GLASS_DROPOUT))

    noisy_r = r + model.range_noise * hash_normal(noise_seed, beam, column, 2)
    # most returns that make it through glass come from what is behind it (one depth per
    # window, so range jumps sit on the window's edges); patches of glass reflect instead
    p = surf.point
    inside = transparent & (value_noise(p[:, 0] + p[:, 1], p[:, 2], scene.texture_seed + 78) < GLASS_INTERIOR)
    noisy_r = np.where(inside, noisy_r + app.interior, noisy_r)
    behind = 0.1 + 0.25 * hash_uniform(noise_seed, beam, column, 5)  # what the room is made of
    echo = np.where(inside, behind * (0.75 + 0.25 * cos_inc) * grazing * attenuation, echo)
    leaves = app.material == mat.LEAVES
    scatter = -0.15 * np.log(hash_uniform(noise_seed, beam, column, 3) + np.float32(1e-6))
    noisy_r = np.where(leaves, noisy_r + np.minimum(scatter, 1.0), noisy_r)
    intensity = echo + INTENSITY_NOISE * hash_normal(noise_seed, beam, column, 4)
    intensity = np.clip(intensity, 0.0, 0.99)
    if model.gain != 1.0 or model.gamma != 1.0:
        intensity = np.clip(model.gain * intensity, 0.0, 0.99) ** model.gamma
    intensity = np.round(intensity * 100.0) / 100.0
    keep_ret &= noisy_r < max_range

    sel = np.flatnonzero(keep_ret)
    dirs_lidar = grid.dirs_lidar[:, rays[sel]]
    xyz = (dirs_lidar * noisy_r[sel]).T
    points = np.column_stack([xyz, intensity[sel]]).astype(np.float32)
    return Scan(
        points=points,
        prim=surf.prim[sel].astype(np.int32),
        material=app.material[sel],
        beam=beam[sel].astype(np.int16),
        column=column[sel].astype(np.int32),
    )

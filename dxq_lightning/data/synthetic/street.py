"""Draw one street scene: the road layout, then the composers fill each side of the street.

The draws from the scene's generator happen in a fixed order (road, then per side:
sidewalk, buildings, lamps, signs, trees, bushes, bollards, pedestrians, clutter, parked
cars; then moving traffic, a closing building, the lighting and the ego pose), so a
scene depends only on its seed.
"""

from __future__ import annotations

import math

import numpy as np

from dxq_lightning.data.synthetic.compose_buildings import add_buildings, add_end_building
from dxq_lightning.data.synthetic.compose_furniture import (
    add_bollards,
    add_clutter,
    add_sidewalk,
    add_street_lamps,
    add_traffic_signs,
)
from dxq_lightning.data.synthetic.compose_traffic import add_moving_traffic, add_parked_cars, add_pedestrians
from dxq_lightning.data.synthetic.compose_vegetation import add_bushes, add_trees
from dxq_lightning.data.synthetic.scene import LIDAR_HEIGHT, Lighting, Road, Scene, SceneBuilder, hsv


def generate_scene(rng: np.random.Generator) -> Scene:
    """Draw one street scene.

    Args:
        rng: the scene's generator (the caller derives it from ``(seed, index)``).

    Returns:
        :class:`Scene` with the LiDAR near ``x = 0`` in one of the right-hand lanes.
    """
    b = SceneBuilder()
    style = rng.choice(["urban", "residential", "open"], p=[0.5, 0.35, 0.15])

    # --- road: lanes centred on y = 0, optional parking strips, right-hand traffic
    lane_w = rng.uniform(2.9, 3.6)
    n_lanes = int(rng.choice([2, 2, 3, 4]))
    n_forward = max(1, n_lanes // 2 + (n_lanes == 3 and rng.random() < 0.5))
    parking = (rng.random() < 0.6, rng.random() < 0.6)
    park_w = rng.uniform(2.0, 2.4)
    half = n_lanes * lane_w / 2
    right, left = -half - parking[0] * park_w, half + parking[1] * park_w
    ego_lane = int(rng.integers(0, n_forward))
    y_ego = -half + (ego_lane + 0.5) * lane_w + float(np.clip(rng.normal(0, 0.25), -0.5, 0.5))
    lines, yellow = lane_lines(rng, n_lanes, n_forward, lane_w, half, parking)
    crosswalks = np.zeros((0, 3))
    if rng.random() < 0.25:
        x0 = rng.uniform(8.0, 45.0)
        crosswalks = np.array([[x0, x0 + rng.uniform(3.0, 5.0), rng.uniform(0.9, 1.1)]])
    verge = np.array([0, 0] if style == "urban" else [rng.choice([1, 2], p=[0.8, 0.2]) for _ in range(2)])
    asphalt = hsv(rng.uniform(0.55, 0.65), rng.uniform(0.0, 0.08), rng.uniform(0.28, 0.45))
    road = Road(
        right, left, lines, yellow, crosswalks, verge, asphalt, rng.uniform(0.15, 0.35), lane_w, -half
    )

    for side, edge in ((-1, right), (1, left)):
        street = add_sidewalk(b, rng, style, side, edge)
        add_buildings(b, rng, street)
        add_street_lamps(b, rng, street)
        add_traffic_signs(b, rng, street)
        add_trees(b, rng, street)
        add_bushes(b, rng, street)
        add_bollards(b, rng, street)
        if street.has_sidewalk:
            add_pedestrians(b, rng, street)
            add_clutter(b, rng, street)
        if parking[int(side > 0)]:
            add_parked_cars(b, rng, side * (half + park_w / 2))

    add_moving_traffic(b, rng, n_lanes, n_forward, lane_w, half, ego_lane)
    add_end_building(b, rng, style, right, left)
    light = lighting(rng)
    T_world_lidar = ego_pose(rng, y_ego)
    return b.build(road, light, T_world_lidar, int(rng.integers(0, 2**31 - 1)))


def lane_lines(rng, n_lanes: int, n_forward: int, lane_w: float, half: float, has_parking):
    """Lane markings ``(L, 5)`` ``[y, width, dash, gap, phase]`` and their ``(L,)`` yellow flags."""
    lines, yellow = [], []
    unmarked = rng.random() < 0.15
    dash, gap = (3.0, 6.0) if rng.random() < 0.6 else (6.0, 12.0)
    for k in range(n_lanes + 1):
        y = -half + k * lane_w
        if k in (0, n_lanes):
            if unmarked or rng.random() < 0.35:
                continue
            side_dash = (dash, gap) if has_parking[int(k == n_lanes)] and rng.random() < 0.4 else (1.0, 0.0)
            lines.append([y, rng.uniform(0.12, 0.25), side_dash[0], side_dash[1], rng.uniform(0, 9)])
            yellow.append(False)
        elif k == n_forward:
            if unmarked and rng.random() < 0.5:
                continue
            double = rng.random() < 0.25
            style = (1.0, 0.0) if rng.random() < 0.5 else (dash, gap)
            is_yellow = rng.random() < 0.1
            for dy in (-0.15, 0.15) if double else (0.0,):
                lines.append([y + dy, rng.uniform(0.1, 0.16), style[0], style[1], rng.uniform(0, 9)])
                yellow.append(is_yellow)
        elif not unmarked:
            lines.append([y, rng.uniform(0.1, 0.15), dash, gap, rng.uniform(0, 9)])
            yellow.append(False)
    return np.array(lines, float).reshape(-1, 5), np.array(yellow, bool)


def lighting(rng) -> Lighting:
    """A random sun (clear or overcast), ambient light and sky."""
    overcast = rng.random() < 0.3
    elevation = math.radians(rng.uniform(12.0, 65.0))
    azimuth = rng.uniform(0.0, 2 * math.pi)
    sun_dir = np.array(
        [
            math.cos(elevation) * math.cos(azimuth),
            math.cos(elevation) * math.sin(azimuth),
            math.sin(elevation),
        ]
    )
    warm = np.array([1.0, 0.96, 0.88]) * np.array([1.0, 1.0, 1.0 - 0.15 * (1 - elevation / 1.2)])
    if overcast:
        sun = warm * rng.uniform(0.0, 0.6)
        ambient = np.array([0.95, 0.97, 1.0]) * rng.uniform(1.0, 1.5)
        grey = rng.uniform(0.6, 0.85)
        horizon = np.array([1.0, 1.0, 1.02]) * grey
        zenith = np.array([0.9, 0.93, 1.0]) * grey * rng.uniform(0.75, 0.95)
        clouds = rng.uniform(0.6, 1.0)
    else:
        sun = warm * rng.uniform(2.5, 4.0)
        ambient = np.array([0.75, 0.85, 1.0]) * rng.uniform(0.25, 0.55)
        horizon = np.array([rng.uniform(0.72, 0.88), rng.uniform(0.8, 0.9), rng.uniform(0.88, 0.98)])
        zenith = np.array([rng.uniform(0.2, 0.35), rng.uniform(0.38, 0.55), rng.uniform(0.75, 0.95)])
        clouds = rng.uniform(0.0, 0.6)
    return Lighting(sun_dir, sun, ambient, horizon * 2.2, zenith * 2.2, clouds, rng.uniform(600.0, 3000.0))


def ego_pose(rng, y_ego: float) -> np.ndarray:
    """``(4, 4)`` LiDAR pose in the world: in its lane at ``y_ego``, slightly yawed, pitched and rolled."""
    yaw = math.radians(float(np.clip(rng.normal(0, 2.0), -6, 6)))
    pitch = math.radians(float(np.clip(rng.normal(0, 0.4), -1.2, 1.2)))
    roll = math.radians(float(np.clip(rng.normal(0, 0.4), -1.2, 1.2)))
    cz, sz = math.cos(yaw), math.sin(yaw)
    cy, sy = math.cos(pitch), math.sin(pitch)
    cx, sx = math.cos(roll), math.sin(roll)
    Rz = np.array([[cz, -sz, 0], [sz, cz, 0], [0, 0, 1]])
    Ry = np.array([[cy, 0, sy], [0, 1, 0], [-sy, 0, cy]])
    Rx = np.array([[1, 0, 0], [0, cx, -sx], [0, sx, cx]])
    T = np.eye(4)
    T[:3, :3] = Rz @ Ry @ Rx
    T[:3, 3] = [0.0, y_ego, LIDAR_HEIGHT + float(np.clip(rng.normal(0, 0.02), -0.05, 0.05))]
    return T

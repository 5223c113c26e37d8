"""Random street layouts built from a few primitive shapes.

World frame: ``x`` along the street, ``y`` to the left, ``z`` up, the road surface is
the plane ``z = 0``. A scene holds

- yaw-rotated boxes (buildings, sidewalks, cars, walls, hedges, sign plates ...),
- vertical capped cylinders (poles, sign posts, tree trunks, pedestrians),
- spheres (tree canopies, heads),
- the road description (lanes, markings, crosswalks, verge) textured onto the plane,
- the lighting (sun, ambient, sky) and the pose of the LiDAR in the world.

Every primitive has a *kind* (what it is, which picks its texture function), a base
albedo, a base LiDAR reflectivity and a few kind-specific texture parameters.
Primitive ids are global: 0 is the ground plane, then boxes, cylinders, spheres.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

# Primitive kinds (texture functions are in materials.py).
KIND_GROUND = 0
KIND_SIDEWALK = 1
KIND_BUILDING = 2
KIND_WALL = 3
KIND_HEDGE = 4
KIND_POLE = 5
KIND_METAL_BOX = 6
KIND_SIGN = 7
KIND_TRUNK = 8
KIND_CANOPY = 9
KIND_CAR_BODY = 10
KIND_CAR_CABIN = 11
KIND_WHEEL = 12
KIND_PERSON = 13
KIND_HEAD = 14
KIND_CLUTTER = 15

N_PARAMS = 8
"""Kind-specific texture parameters per primitive (see materials.py for their meaning)."""

LIDAR_HEIGHT = 1.73
"""KITTI's Velodyne is mounted about 1.73 m above the road."""

# Street extent: the LiDAR sees 360 degrees, the camera looks along +x.
X_BEHIND, X_AHEAD = -90.0, 170.0


@dataclass
class Road:
    """The road surface painted onto the ground plane.

    Attributes:
        right, left: ``y`` of the right (negative) and left (positive) road edge.
        lines: ``(L, 5)`` lane markings ``[y, width, dash, gap, phase]``; ``gap = 0`` is solid.
        line_yellow: ``(L,)`` bool, yellow instead of white paint.
        crosswalks: ``(C, 3)`` zebra crossings ``[x_start, x_end, stripe_period]``.
        verge: ``(2,)`` ground beyond the road edges, right then left: 0 paving, 1 grass, 2 dirt.
        asphalt_albedo: ``(3,)`` linear RGB.
        asphalt_reflect: LiDAR reflectivity of the asphalt.
        lane_width: width of one lane (wheel tracks are darker).
        lanes_right: ``y`` of the right edge of the lanes (the parking strip lies beyond).
    """

    right: float
    left: float
    lines: np.ndarray
    line_yellow: np.ndarray
    crosswalks: np.ndarray
    verge: np.ndarray
    asphalt_albedo: np.ndarray
    asphalt_reflect: float
    lane_width: float
    lanes_right: float


@dataclass
class Lighting:
    """Sun, ambient light and sky of a scene (linear RGB radiance units).

    Attributes:
        sun_dir: ``(3,)`` unit vector towards the sun.
        sun_rgb: ``(3,)`` sun irradiance (0 under overcast sky).
        ambient_rgb: ``(3,)`` sky-light irradiance.
        sky_horizon, sky_zenith: ``(3,)`` sky radiance at the horizon and the zenith.
        clouds: cloud cover in ``[0, 1]``.
        haze: distance in metres at which aerial haze reaches ``1 - 1/e``.
    """

    sun_dir: np.ndarray
    sun_rgb: np.ndarray
    ambient_rgb: np.ndarray
    sky_horizon: np.ndarray
    sky_zenith: np.ndarray
    clouds: float
    haze: float


@dataclass
class Scene:
    """One street scene.

    Attributes:
        boxes: ``(Nb, 7)`` ``[cx, cy, cz, hx, hy, hz, yaw]`` (centre, half sizes, yaw about z).
        cylinders: ``(Nc, 5)`` ``[cx, cy, z0, z1, r]`` vertical, capped.
        spheres: ``(Ns, 6)`` ``[cx, cy, cz, r, porosity, hole_scale]``: a porous sphere (a tree
            crown) has holes where ``fbm3(point * hole_scale) < porosity``; rays pass through them.
        kind: ``(P,)`` int, ``P = 1 + Nb + Nc + Ns``; index 0 is the ground plane.
        albedo: ``(P, 3)`` base linear RGB albedo.
        reflect: ``(P,)`` base LiDAR reflectivity.
        params: ``(P, N_PARAMS)`` kind-specific texture parameters.
        road: :class:`Road`.
        light: :class:`Lighting`.
        T_world_lidar: ``(4, 4)`` pose of the LiDAR in the world.
        texture_seed: seed of every procedural texture of this scene.
    """

    boxes: np.ndarray
    cylinders: np.ndarray
    spheres: np.ndarray
    kind: np.ndarray
    albedo: np.ndarray
    reflect: np.ndarray
    params: np.ndarray
    road: Road
    light: Lighting
    T_world_lidar: np.ndarray
    texture_seed: int

    @property
    def box_offset(self) -> int:
        return 1

    @property
    def cylinder_offset(self) -> int:
        return 1 + len(self.boxes)

    @property
    def sphere_offset(self) -> int:
        return 1 + len(self.boxes) + len(self.cylinders)

    @property
    def num_primitives(self) -> int:
        return len(self.kind)


class _Builder:
    """Collects primitives in any order; :meth:`build` assigns the global ids."""

    def __init__(self) -> None:
        self.items: dict[str, list] = {"box": [], "cylinder": [], "sphere": []}

    def _add(self, shape, geometry, kind, albedo, reflect, params) -> None:
        p = np.zeros(N_PARAMS)
        p[: len(params)] = params
        self.items[shape].append((geometry, kind, np.asarray(albedo, float), float(reflect), p))

    def box(self, center, half, yaw, kind, albedo, reflect, params=()) -> None:
        self._add("box", [*center, *half, yaw], kind, albedo, reflect, params)

    def cylinder(self, x, y, z0, z1, r, kind, albedo, reflect, params=()) -> None:
        self._add("cylinder", [x, y, z0, z1, r], kind, albedo, reflect, params)

    def sphere(self, center, r, kind, albedo, reflect, params=(), porosity=0.0, hole_scale=1.0) -> None:
        self._add("sphere", [*center, r, porosity, hole_scale], kind, albedo, reflect, params)

    def build(self, road, light, T_world_lidar, texture_seed) -> Scene:
        width = {"box": 7, "cylinder": 5, "sphere": 6}
        geometry = {
            s: np.array([g for g, *_ in items], float).reshape(-1, width[s])
            for s, items in self.items.items()
        }
        ordered = self.items["box"] + self.items["cylinder"] + self.items["sphere"]
        kind = np.array([KIND_GROUND] + [k for _, k, *_ in ordered], np.int64)
        albedo = np.array([road.asphalt_albedo] + [a for _, _, a, _, _ in ordered], float)
        reflect = np.array([road.asphalt_reflect] + [r for *_, r, _ in ordered], float)
        params = np.array([np.zeros(N_PARAMS)] + [p for *_, p in ordered], float)
        return Scene(
            boxes=geometry["box"],
            cylinders=geometry["cylinder"],
            spheres=geometry["sphere"],
            kind=kind,
            albedo=albedo,
            reflect=reflect,
            params=params,
            road=road,
            light=light,
            T_world_lidar=T_world_lidar,
            texture_seed=texture_seed,
        )


def _hsv(h: float, s: float, v: float) -> np.ndarray:
    """HSV (all in [0, 1]) to linear RGB, via sRGB."""
    i = int(h * 6.0) % 6
    f = h * 6.0 - math.floor(h * 6.0)
    p, q, t = v * (1 - s), v * (1 - f * s), v * (1 - (1 - f) * s)
    rgb = [(v, t, p), (q, v, p), (p, v, t), (p, q, v), (t, p, v), (v, p, q)][i]
    return np.asarray(rgb) ** 2.2


def _reflect_from(albedo: np.ndarray, rng, base: float, slope: float, spread: float) -> float:
    """A LiDAR reflectivity weakly tied to the visible brightness (905 nm is not visible light)."""
    lum = float(albedo @ [0.2126, 0.7152, 0.0722])
    return float(np.clip(base + slope * lum + rng.normal(0.0, spread), 0.02, 0.95))


def _wall_colour(rng) -> tuple[np.ndarray, int]:
    """Facade albedo and pattern: 0 plaster, 1 brick, 2 concrete panels."""
    pattern = int(rng.choice(3, p=[0.55, 0.25, 0.2]))
    if pattern == 0:
        hue = rng.choice([0.08, 0.11, 0.14, 0.02, 0.55, 0.0])
        return _hsv(hue + rng.normal(0, 0.02), rng.uniform(0.05, 0.4), rng.uniform(0.55, 0.92)), 0
    if pattern == 1:
        return _hsv(rng.uniform(0.0, 0.06), rng.uniform(0.45, 0.7), rng.uniform(0.35, 0.6)), 1
    return _hsv(rng.uniform(0.05, 0.15), rng.uniform(0.0, 0.1), rng.uniform(0.4, 0.7)), 2


def _car_colour(rng) -> np.ndarray:
    choice = rng.choice(6, p=[0.25, 0.2, 0.3, 0.08, 0.1, 0.07])
    if choice == 0:
        return _hsv(0.1, 0.03, rng.uniform(0.85, 0.95))
    if choice == 1:
        return _hsv(0.6, 0.1, rng.uniform(0.12, 0.25))
    if choice == 2:
        return _hsv(0.6, 0.05, rng.uniform(0.5, 0.75))
    if choice == 3:
        return _hsv(rng.uniform(-0.02, 0.02) % 1.0, 0.85, rng.uniform(0.5, 0.8))
    if choice == 4:
        return _hsv(rng.uniform(0.55, 0.65), 0.7, rng.uniform(0.35, 0.7))
    return _hsv(rng.uniform(0, 1), rng.uniform(0.3, 0.8), rng.uniform(0.3, 0.8))


def _add_car(b: _Builder, rng, x: float, y: float, yaw: float) -> float:
    """A car (body, cabin, two axle blocks) or a van/truck; returns its length."""
    kind = rng.choice(3, p=[0.72, 0.2, 0.08])
    paint = _car_colour(rng)
    reflect = _reflect_from(paint, rng, 0.08, 0.3, 0.05)
    c, s = math.cos(yaw), math.sin(yaw)
    light_style = float(rng.integers(0, 3))
    if kind == 2:  # truck: cab and cargo box
        length, width = rng.uniform(6.0, 9.0), rng.uniform(2.3, 2.5)
        cab = rng.uniform(1.8, 2.3)
        cargo = length - cab - 0.2
        cargo_colour = _hsv(rng.uniform(0, 1), rng.uniform(0, 0.3), rng.uniform(0.5, 0.9))
        h = rng.uniform(2.6, 3.4)
        off = -length / 2 + cargo / 2
        b.box(
            (x + c * off, y + s * off, 0.55 + h / 2),
            (cargo / 2, width / 2, h / 2),
            yaw,
            KIND_CAR_BODY,
            cargo_colour,
            _reflect_from(cargo_colour, rng, 0.1, 0.3, 0.05),
            (light_style, 0.0),
        )
        off = length / 2 - cab / 2
        ch = rng.uniform(2.0, 2.5)
        b.box(
            (x + c * off, y + s * off, 0.45 + ch / 2),
            (cab / 2, width / 2 - 0.02, ch / 2),
            yaw,
            KIND_CAR_CABIN,
            paint,
            reflect,
            (1.0,),
        )
        wheel_x = (length / 2 - 1.0, -length / 2 + 1.3)
        wheel_r, wheel_w = 0.5, width / 2 - 0.03
    else:
        if kind == 0:
            length, width = rng.uniform(3.7, 4.9), rng.uniform(1.65, 1.9)
            body_h, cabin_frac, cabin_h = (
                rng.uniform(0.5, 0.7),
                rng.uniform(0.45, 0.6),
                rng.uniform(0.42, 0.55),
            )
        else:  # van / SUV
            length, width = rng.uniform(4.3, 5.3), rng.uniform(1.8, 2.05)
            body_h, cabin_frac, cabin_h = rng.uniform(0.75, 1.0), rng.uniform(0.6, 0.8), rng.uniform(0.6, 0.9)
        z0 = 0.3
        b.box(
            (x, y, z0 + body_h / 2),
            (length / 2, width / 2, body_h / 2),
            yaw,
            KIND_CAR_BODY,
            paint,
            reflect,
            (light_style, 1.0),
        )
        cabin_len = cabin_frac * length
        off = -rng.uniform(0.0, 0.12) * length if kind == 0 else -(length - cabin_len) / 2 + 0.1
        b.box(
            (x + c * off, y + s * off, z0 + body_h + cabin_h / 2),
            (cabin_len / 2, width / 2 * rng.uniform(0.86, 0.93), cabin_h / 2),
            yaw,
            KIND_CAR_CABIN,
            paint,
            reflect,
            (0.0,),
        )
        wheel_x = (length / 2 - 0.8, -length / 2 + 0.85)
        wheel_r, wheel_w = rng.uniform(0.3, 0.34), width / 2 - 0.04
    for wx in wheel_x:
        b.box(
            (x + c * wx, y + s * wx, wheel_r),
            (wheel_r, wheel_w, wheel_r),
            yaw,
            KIND_WHEEL,
            np.full(3, 0.03),
            rng.uniform(0.04, 0.09),
            (wheel_r,),
        )
    return length


def _add_balconies(b: _Builder, rng, x0, length, front, side, floors, floor_h, spacing, wall) -> None:
    """Slabs with a parapet in front of every other window column (geometry on the facade)."""
    n_cols = max(int(length // spacing), 1)
    margin = (length - n_cols * spacing) / 2
    depth = rng.uniform(0.8, 1.4)
    width = spacing * rng.uniform(0.6, 0.9)
    colour = wall * rng.uniform(0.7, 1.1) if rng.random() < 0.6 else _hsv(0.6, 0.05, rng.uniform(0.3, 0.8))
    refl = _reflect_from(colour, rng, 0.12, 0.3, 0.05)
    # the window grid of materials.py is centred on the facade, so these are window columns
    for k in range(int(rng.integers(0, 2)), n_cols, 2):
        cx = x0 + margin + (k + 0.5) * spacing
        for fl in range(1, min(floors, 5)):
            b.box(
                (cx, front - side * depth / 2, fl * floor_h + 0.5),
                (width / 2, depth / 2, 0.5),
                0.0,
                KIND_WALL,
                colour,
                refl,
                (float(rng.integers(0, 2**20)),),
            )


def _add_tree(b: _Builder, rng, x: float, y: float, z0: float) -> None:
    trunk_r = rng.uniform(0.1, 0.32)
    trunk_h = rng.uniform(1.8, 4.0)
    bark = _hsv(rng.uniform(0.05, 0.1), rng.uniform(0.3, 0.5), rng.uniform(0.2, 0.35))
    b.cylinder(x, y, z0, z0 + trunk_h, trunk_r, KIND_TRUNK, bark, rng.uniform(0.25, 0.4))
    leaves = _hsv(rng.uniform(0.2, 0.33), rng.uniform(0.45, 0.75), rng.uniform(0.18, 0.4))
    refl = rng.uniform(0.35, 0.55)  # foliage is bright at 905 nm, dark in the visible
    radius = rng.uniform(1.4, 3.6)
    top = z0 + trunk_h + 0.6 * radius
    porosity = rng.uniform(0.3, 0.42)  # 10-35 % holes: sky and background show through the crown
    scale = rng.uniform(1.2, 2.5)
    b.sphere((x, y, top), radius, KIND_CANOPY, leaves, refl, (scale,), porosity, scale)
    for _ in range(int(rng.integers(0, 3))):
        r2 = radius * rng.uniform(0.55, 0.85)
        dx, dy, dz = rng.normal(0, 0.5 * radius, 3)
        b.sphere(
            (x + dx, y + dy, top + abs(dz) * 0.5),
            r2,
            KIND_CANOPY,
            leaves * rng.uniform(0.8, 1.2),
            refl,
            (scale,),
            porosity,
            scale,
        )


def _lane_lines(rng, n_lanes: int, n_forward: int, lane_w: float, half: float, has_parking):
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


def _lighting(rng) -> Lighting:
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


def _ego_pose(rng, y_ego: float) -> np.ndarray:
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


def generate_scene(rng: np.random.Generator) -> Scene:
    """Draw one street scene.

    Args:
        rng: the scene's generator (the caller derives it from ``(seed, index)``).

    Returns:
        :class:`Scene` with the LiDAR near ``x = 0`` in one of the right-hand lanes.
    """
    b = _Builder()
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
    lines, yellow = _lane_lines(rng, n_lanes, n_forward, lane_w, half, parking)
    crosswalks = np.zeros((0, 3))
    if rng.random() < 0.25:
        x0 = rng.uniform(8.0, 45.0)
        crosswalks = np.array([[x0, x0 + rng.uniform(3.0, 5.0), rng.uniform(0.9, 1.1)]])
    verge = np.array([0, 0] if style == "urban" else [rng.choice([1, 2], p=[0.8, 0.2]) for _ in range(2)])
    asphalt = _hsv(rng.uniform(0.55, 0.65), rng.uniform(0.0, 0.08), rng.uniform(0.28, 0.45))
    road = Road(
        right, left, lines, yellow, crosswalks, verge, asphalt, rng.uniform(0.15, 0.35), lane_w, -half
    )

    x_len = X_AHEAD - X_BEHIND
    x_mid = (X_AHEAD + X_BEHIND) / 2
    for side, edge in ((-1, right), (1, left)):
        has_sidewalk = style != "open" or rng.random() < 0.5
        sw_w = rng.uniform(2.0, 4.8) if style == "urban" else rng.uniform(1.4, 2.6)
        sw_h = rng.uniform(0.1, 0.16)
        outer = edge
        if has_sidewalk:
            paving = _hsv(rng.uniform(0.05, 0.12), rng.uniform(0.0, 0.15), rng.uniform(0.5, 0.72))
            b.box(
                (x_mid, edge + side * sw_w / 2, sw_h / 2),
                (x_len / 2, sw_w / 2, sw_h / 2),
                0.0,
                KIND_SIDEWALK,
                paving,
                _reflect_from(paving, rng, 0.12, 0.3, 0.04),
                (-side, rng.uniform(0.25, 0.5), rng.uniform(0.15, 0.3)),
            )
            outer = edge + side * sw_w
        z_walk = sw_h if has_sidewalk else 0.0

        # buildings
        p_build = {"urban": 0.92, "residential": 0.8, "open": 0.3}[style]
        if rng.random() < p_build:
            x = X_BEHIND + rng.uniform(0, 20)
            while x < X_AHEAD:
                if rng.random() < (0.18 if style == "urban" else 0.35):
                    x += rng.uniform(3.0, 16.0)
                    continue
                if style == "urban":
                    length, setback, floors = rng.uniform(7, 30), rng.uniform(0, 1.2), int(rng.integers(2, 8))
                elif style == "residential":
                    length, setback, floors = rng.uniform(8, 16), rng.uniform(3, 10), int(rng.integers(1, 4))
                else:
                    length, setback, floors = rng.uniform(8, 25), rng.uniform(6, 30), int(rng.integers(1, 3))
                floor_h = rng.uniform(2.8, 3.6)
                height = floors * floor_h + rng.uniform(0.2, 1.5)
                depth = rng.uniform(8, 20)
                front = outer + side * setback
                wall, pattern = _wall_colour(rng)
                spacing = rng.uniform(1.8, 3.8)
                params = (
                    floor_h,
                    spacing,
                    rng.uniform(0.35, 0.65),
                    rng.uniform(0.4, 0.62),
                    rng.uniform(0.2, 0.32),
                    float(rng.choice(3, p=[0.4, 0.35, 0.25])),
                    float(rng.integers(0, 2**20)),
                    float(pattern),
                )
                b.box(
                    (x + length / 2, front + side * depth / 2, height / 2),
                    (length / 2, depth / 2, height / 2),
                    0.0,
                    KIND_BUILDING,
                    wall,
                    _reflect_from(wall, rng, 0.12, 0.3, 0.06),
                    params,
                )
                if style == "urban" and floors >= 3 and rng.random() < 0.35:
                    _add_balconies(b, rng, x, length, front, side, floors, floor_h, spacing, wall)
                if style == "residential" and rng.random() < 0.6:
                    hedge = rng.random() < 0.5
                    hh = rng.uniform(0.7, 1.7)
                    hw = rng.uniform(0.3, 0.7)
                    if hedge:
                        colour = _hsv(rng.uniform(0.22, 0.32), 0.6, rng.uniform(0.2, 0.35))
                        b.box(
                            (x + length / 2, outer + side * (0.4 + hw / 2), hh / 2),
                            (length / 2 - 1.2, hw / 2, hh / 2),
                            0.0,
                            KIND_HEDGE,
                            colour,
                            rng.uniform(0.35, 0.55),
                            (2.0,),
                        )
                    else:
                        colour, _ = _wall_colour(rng)
                        b.box(
                            (x + length / 2, outer + side * (0.4 + hw / 4), hh / 2),
                            (length / 2 - 1.2, hw / 4, hh / 2),
                            0.0,
                            KIND_WALL,
                            colour,
                            _reflect_from(colour, rng, 0.12, 0.3, 0.05),
                            (float(rng.integers(0, 2**20)),),
                        )
                x += length + (rng.uniform(0, 1.5) if rng.random() < 0.5 else 0.0)

        # street lamps along the kerb, arms over the road
        if rng.random() < 0.8:
            x = X_BEHIND + 30 + rng.uniform(0, 30)
            spacing = rng.uniform(18, 35)
            grey = _hsv(0.6, 0.05, rng.uniform(0.35, 0.7))
            refl = rng.uniform(0.25, 0.5)
            while x < 110:
                r, height = rng.uniform(0.07, 0.13), rng.uniform(5.5, 9.0)
                py = edge + side * 0.5
                b.cylinder(x, py, z_walk, z_walk + height, r, KIND_POLE, grey, refl)
                arm = rng.uniform(1.0, 2.5)
                b.box(
                    (x, py - side * arm / 2, z_walk + height - 0.1),
                    (0.06, arm / 2, 0.06),
                    0.0,
                    KIND_METAL_BOX,
                    grey,
                    refl,
                )
                b.box(
                    (x, py - side * arm, z_walk + height - 0.2),
                    (0.3, 0.18, 0.1),
                    0.0,
                    KIND_METAL_BOX,
                    grey,
                    refl,
                )
                x += spacing + rng.normal(0, 1.0)

        # traffic signs (retroreflective plates facing the traffic)
        for _ in range(int(rng.integers(0, 5))):
            x = rng.uniform(-40, 90)
            py = edge + side * rng.uniform(0.3, 1.0)
            top = z_walk + rng.uniform(2.0, 2.8)
            b.cylinder(x, py, z_walk, top, rng.uniform(0.03, 0.045), KIND_POLE, _hsv(0.6, 0.05, 0.55), 0.4)
            hw, hh = rng.uniform(0.3, 0.45), rng.uniform(0.3, 0.45)
            face = -1.0 if side < 0 else 1.0  # right-side signs face the ego direction (-x)
            colour = [
                np.array([0.6, 0.03, 0.03]),
                np.array([0.02, 0.12, 0.5]),
                np.array([0.75, 0.55, 0.02]),
                np.array([0.8, 0.8, 0.8]),
            ][int(rng.integers(0, 4))]
            b.box(
                (x + face * 0.06, py, top + hh - 0.05),
                (0.015, hw, hh),
                0.0,
                KIND_SIGN,
                colour,
                rng.uniform(0.8, 0.95),
                (face,),
            )

        # trees
        n_trees = int(rng.integers(*{"urban": (0, 9), "residential": (3, 13), "open": (5, 20)}[style]))
        for _ in range(n_trees):
            x = rng.uniform(-60, 110)
            if style == "urban" and has_sidewalk:
                ty, tz = edge + side * rng.uniform(0.7, max(0.8, sw_w - 0.6)), z_walk
            else:
                ty, tz = outer + side * rng.uniform(0.8, 6.0 if style == "residential" else 25.0), 0.0
            _add_tree(b, rng, x, ty, tz)

        # bushes along the property line / verge
        for _ in range(int(rng.integers(0, {"urban": 4, "residential": 10, "open": 14}[style]))):
            r = rng.uniform(0.35, 1.1)
            bx = rng.uniform(-50, 100)
            by = outer + side * rng.uniform(0.3 + r * 0.5, 4.0 if style != "open" else 15.0)
            leaves = _hsv(rng.uniform(0.2, 0.33), rng.uniform(0.45, 0.75), rng.uniform(0.15, 0.35))
            scale = rng.uniform(2.5, 4.5)
            b.sphere(
                (bx, by, r * rng.uniform(0.3, 0.7)),
                r,
                KIND_CANOPY,
                leaves,
                rng.uniform(0.35, 0.55),
                (scale,),
                rng.uniform(0.0, 0.3),
                scale,
            )

        # bollards along the kerb
        if has_sidewalk and style == "urban" and rng.random() < 0.3:
            x = rng.uniform(-30, 60)
            stop = x + rng.uniform(8, 30)
            gap = rng.uniform(1.5, 3.0)
            grey = _hsv(0.6, 0.05, rng.uniform(0.1, 0.6))
            while x < stop:
                b.cylinder(
                    x, edge + side * 0.35, z_walk, z_walk + rng.uniform(0.8, 1.0), 0.08, KIND_POLE, grey, 0.35
                )
                x += gap

        # pedestrians and street clutter on the sidewalk
        if has_sidewalk:
            for _ in range(int(rng.integers(0, 4))):
                x = rng.uniform(-30, 70)
                py = edge + side * rng.uniform(0.5, sw_w - 0.4)
                r, h = rng.uniform(0.18, 0.25), rng.uniform(1.05, 1.45)
                cloth = _hsv(rng.uniform(0, 1), rng.uniform(0, 0.6), rng.uniform(0.08, 0.6))
                b.cylinder(
                    x,
                    py,
                    z_walk,
                    z_walk + h,
                    r,
                    KIND_PERSON,
                    cloth,
                    _reflect_from(cloth, rng, 0.1, 0.3, 0.05),
                )
                hr = rng.uniform(0.1, 0.12)
                skin = _hsv(rng.uniform(0.04, 0.09), rng.uniform(0.3, 0.6), rng.uniform(0.25, 0.8))
                b.sphere((x, py, z_walk + h + hr + 0.03), hr, KIND_HEAD, skin, rng.uniform(0.2, 0.4))
            for _ in range(int(rng.integers(0, 4))):
                x = rng.uniform(-30, 80)
                hx, hy, hz = rng.uniform(0.2, 0.6), rng.uniform(0.15, 0.4), rng.uniform(0.4, 0.75)
                py = outer - side * (hy + rng.uniform(0.1, 0.6))
                colour = _hsv(rng.uniform(0, 1), rng.uniform(0, 0.6), rng.uniform(0.2, 0.7))
                b.box(
                    (x, py, z_walk + hz),
                    (hx, hy, hz),
                    rng.normal(0, 0.1),
                    KIND_CLUTTER,
                    colour,
                    _reflect_from(colour, rng, 0.1, 0.3, 0.06),
                )

        # parked cars
        if parking[int(side > 0)]:
            occupancy = rng.uniform(0.35, 0.95)
            x = X_BEHIND + 35 + rng.uniform(0, 5)
            py = side * (half + park_w / 2)
            while x < 100:
                if rng.random() < occupancy:
                    facing = 0.0 if rng.random() < 0.8 else math.pi
                    length = _add_car(b, rng, x + 2.5, py + rng.normal(0, 0.1), facing + rng.normal(0, 0.02))
                    x += length + rng.uniform(0.6, 2.5)
                else:
                    x += rng.uniform(4.0, 7.0)

    # moving traffic: each lane, forward lanes face +x; keep the ego's own spot free
    for lane in range(n_lanes):
        y = -half + (lane + 0.5) * lane_w
        forward = lane < n_forward
        xs = np.sort(rng.uniform(-55, 100, int(rng.poisson(1.3))))
        last = -1e9
        for x in xs:
            if lane == ego_lane and -9.0 < x < 10.0:
                continue
            if x - last < 10.0:
                continue
            _add_car(
                b, rng, float(x), y + rng.normal(0, 0.25), (0.0 if forward else math.pi) + rng.normal(0, 0.02)
            )
            last = x

    # a building across the far end of the street closes some views
    if style == "urban" and rng.random() < 0.35:
        x0 = rng.uniform(70.0, 160.0)
        wall, pattern = _wall_colour(rng)
        h = rng.uniform(8, 25)
        span = (left - right) / 2 + 40
        params = (
            rng.uniform(2.8, 3.6),
            rng.uniform(1.8, 3.8),
            0.5,
            0.5,
            0.25,
            0.0,
            float(rng.integers(0, 2**20)),
            float(pattern),
        )
        b.box(
            (x0 + 8, (left + right) / 2, h / 2),
            (8, span, h / 2),
            0.0,
            KIND_BUILDING,
            wall,
            _reflect_from(wall, rng, 0.12, 0.3, 0.06),
            params,
        )

    light = _lighting(rng)
    T_world_lidar = _ego_pose(rng, y_ego)
    return b.build(road, light, T_world_lidar, int(rng.integers(0, 2**31 - 1)))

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

:func:`~dxq_lightning.data.synthetic.street.generate_scene` draws a scene: it lays out the
road and asks the composers (``compose_buildings``, ``compose_furniture``,
``compose_vegetation``, ``compose_traffic``) to fill each street side through a
:class:`SceneBuilder`; :func:`hsv` and :func:`reflect_from` are their shared palette.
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


@dataclass(frozen=True)
class Roadside:
    """One side of the street as the composers see it.

    Attributes:
        style: ``"urban"``, ``"residential"`` or ``"open"``.
        side: ``-1`` right of the road (negative ``y``), ``+1`` left.
        edge: ``y`` of the road edge (the kerb).
        outer: ``y`` of the far edge of the sidewalk (``edge`` without one).
        z_walk: height of the sidewalk surface (0 without one).
        sidewalk_width: width of the sidewalk (drawn even without one).
        has_sidewalk: whether the side has a sidewalk.
    """

    style: str
    side: int
    edge: float
    outer: float
    z_walk: float
    sidewalk_width: float
    has_sidewalk: bool


class SceneBuilder:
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


# -- palette shared by the composers ------------------------------------------------------
def hsv(h: float, s: float, v: float) -> np.ndarray:
    """HSV (all in [0, 1]) to linear RGB, via sRGB."""
    i = int(h * 6.0) % 6
    f = h * 6.0 - math.floor(h * 6.0)
    p, q, t = v * (1 - s), v * (1 - f * s), v * (1 - (1 - f) * s)
    rgb = [(v, t, p), (q, v, p), (p, v, t), (p, q, v), (t, p, v), (v, p, q)][i]
    return np.asarray(rgb) ** 2.2


def reflect_from(albedo: np.ndarray, rng, base: float, slope: float, spread: float) -> float:
    """A LiDAR reflectivity weakly tied to the visible brightness (905 nm is not visible light)."""
    lum = float(albedo @ [0.2126, 0.7152, 0.0722])
    return float(np.clip(base + slope * lum + rng.normal(0.0, spread), 0.02, 0.95))

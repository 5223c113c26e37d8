"""Scenes beyond the town street: highways, parking lots, off-road tracks and hedge-lined suburbs.

A calibration network that has only seen streets lined with buildings can lean on their facades.
:func:`generate_typed_scene` draws one of :data:`SCENE_TYPES` and builds it from the same composers
as the street (``street.py``), with the parts that make each type different:

- ``street``: the town street of :func:`~dxq_lightning.data.synthetic.street.generate_scene`
  (urban, residential or open), unchanged;
- ``highway``: three to five wide marked lanes, no sidewalk, metal guard rails on both edges,
  embankments of trees and bushes, few and distant buildings, sign gantries' posts, more traffic;
- ``parking``: a wide open lot, rows of parked cars on both sides of the aisle, lamp posts, low
  buildings behind;
- ``offroad``: an unmarked dirt or gravel track through trees and bushes, no buildings or street
  furniture;
- ``suburb``: a narrow residential street lined with tall hedges (and a few garden walls) along the
  property lines, the houses set back behind them and partly hidden, trees in the gardens.

Draws happen in a fixed order, so a scene depends only on its generator's seed.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from dxq_lightning.data.synthetic.compose_buildings import add_buildings
from dxq_lightning.data.synthetic.compose_furniture import add_sidewalk, add_street_lamps, add_traffic_signs
from dxq_lightning.data.synthetic.compose_traffic import add_moving_traffic, add_parked_cars, add_pedestrians
from dxq_lightning.data.synthetic.compose_vegetation import add_bushes, add_hedge_rows, add_trees
from dxq_lightning.data.synthetic.scene import (
    KIND_METAL_BOX,
    KIND_POLE,
    X_AHEAD,
    X_BEHIND,
    Road,
    Roadside,
    Scene,
    SceneBuilder,
    hsv,
)
from dxq_lightning.data.synthetic.street import ego_pose, generate_scene, lane_lines, lighting

SCENE_TYPES = ("street", "highway", "parking", "offroad", "suburb")
"""Every scene type, in the order :func:`generate_typed_scene` draws them (uniformly)."""


def check_scene_types(types: Sequence[str], name: str = "scene_types") -> tuple[str, ...]:
    """``types`` as a tuple, or a ValueError naming ``name`` and the unknown entries."""
    types = tuple(types)
    unknown = [t for t in types if t not in SCENE_TYPES]
    if not types or unknown:
        raise ValueError(f"{name}: must be a non-empty list of {list(SCENE_TYPES)}, got {list(types)}")
    return types


def generate_typed_scene(rng: np.random.Generator, types: Sequence[str] = ("street",)) -> Scene:
    """Draw a scene of one of ``types`` (uniformly; no draw when there is one type).

    With ``types=("street",)`` this is exactly :func:`~dxq_lightning.data.synthetic.street.generate_scene`.
    """
    kind = types[0] if len(types) == 1 else str(types[int(rng.integers(0, len(types)))])
    if kind == "street":
        return generate_scene(rng)
    return {"highway": _highway, "parking": _parking, "offroad": _offroad, "suburb": _suburb}[kind](rng)


def _road(rng, n_lanes: int, lane_w: float, extra: tuple[float, float], marked: bool, asphalt, verge) -> tuple:
    half = n_lanes * lane_w / 2
    n_forward = max(1, n_lanes // 2)
    ego_lane = int(rng.integers(0, n_forward))
    y_ego = -half + (ego_lane + 0.5) * lane_w + float(np.clip(rng.normal(0, 0.25), -0.5, 0.5))
    if marked:
        lines, yellow = lane_lines(rng, n_lanes, n_forward, lane_w, half, (False, False))
    else:
        lines, yellow = np.zeros((0, 5)), np.zeros(0, bool)
    right, left = -half - extra[0], half + extra[1]
    road = Road(right, left, lines, yellow, np.zeros((0, 3)), np.array(verge), asphalt,
                rng.uniform(0.15, 0.35), lane_w, -half)
    return road, half, n_forward, ego_lane, y_ego


def _guard_rail(b: SceneBuilder, rng, y: float) -> None:
    """A metal beam on posts along the whole road edge at ``y``."""
    steel = hsv(0.58, 0.05, rng.uniform(0.45, 0.7))
    refl = rng.uniform(0.35, 0.6)
    height = rng.uniform(0.6, 0.8)
    b.box(((X_AHEAD + X_BEHIND) / 2, y, height), ((X_AHEAD - X_BEHIND) / 2, 0.04, 0.16), 0.0, KIND_METAL_BOX,
          steel, refl)
    spacing = rng.uniform(2.0, 4.0)
    for x in np.arange(X_BEHIND + 5, X_AHEAD - 5, spacing):
        b.cylinder(float(x), y + 0.08 * np.sign(y), 0.0, height + 0.1, 0.06, KIND_POLE, steel, refl)


def _highway(rng) -> Scene:
    b = SceneBuilder()
    lane_w = rng.uniform(3.5, 3.8)
    n_lanes = int(rng.integers(3, 6))
    shoulder = (rng.uniform(1.5, 3.0), rng.uniform(0.5, 2.5))
    asphalt = hsv(rng.uniform(0.55, 0.65), rng.uniform(0.0, 0.06), rng.uniform(0.25, 0.4))
    road, half, n_forward, ego_lane, y_ego = _road(rng, n_lanes, lane_w, shoulder, True, asphalt, [1, 1])
    for side, edge in ((-1, road.right), (1, road.left)):
        _guard_rail(b, rng, edge + side * 0.3)
        street = Roadside("open", side, edge + side * 1.0, edge + side * rng.uniform(4.0, 12.0), 0.0, 1.0, False)
        add_trees(b, rng, street)
        add_bushes(b, rng, street)
        if rng.random() < 0.3:
            add_buildings(b, rng, Roadside("open", side, street.outer, street.outer + side * 20.0, 0.0, 1.0, False))
        add_traffic_signs(b, rng, street)
    add_moving_traffic(b, rng, n_lanes, n_forward, lane_w, half, ego_lane)
    add_moving_traffic(b, rng, n_lanes, n_forward, lane_w, half, ego_lane)  # denser than in town
    return b.build(road, lighting(rng), ego_pose(rng, y_ego), int(rng.integers(0, 2**31 - 1)))


def _parking(rng) -> Scene:
    b = SceneBuilder()
    aisle = rng.uniform(5.5, 7.5)
    lot = rng.uniform(14.0, 30.0)  # asphalt on each side of the aisle
    asphalt = hsv(rng.uniform(0.55, 0.65), rng.uniform(0.0, 0.08), rng.uniform(0.3, 0.5))
    road, half, _, _, y_ego = _road(rng, 2, aisle / 2, (lot, lot), False, asphalt, [0, 0])
    for side in (-1, 1):
        y = side * (aisle / 2 + 2.6)
        while abs(y) < aisle / 2 + lot - 2.0:  # rows of cars, every other gap a driving lane
            add_parked_cars(b, rng, y)
            y += side * (rng.uniform(2.3, 2.8) if rng.random() < 0.5 else rng.uniform(5.5, 8.0))
        edge = side * (aisle / 2 + lot)
        street = Roadside("residential", side, edge, edge + side * rng.uniform(0.0, 3.0), 0.0, 1.0, False)
        add_street_lamps(b, rng, Roadside("open", side, side * (aisle / 2 + rng.uniform(3.0, lot - 3.0)),
                                          edge, 0.0, 1.0, False))
        add_buildings(b, rng, street)
        add_bushes(b, rng, street)
    return b.build(road, lighting(rng), ego_pose(rng, y_ego), int(rng.integers(0, 2**31 - 1)))


def _offroad(rng) -> Scene:
    b = SceneBuilder()
    width = rng.uniform(2.8, 4.5)
    dirt = hsv(rng.uniform(0.06, 0.11), rng.uniform(0.25, 0.5), rng.uniform(0.25, 0.5))
    road, _, _, _, y_ego = _road(rng, 1, width, (0.0, 0.0), False, dirt, [2, 2])
    for side, edge in ((-1, road.right), (1, road.left)):
        for _ in range(2):  # a wood on each side: twice the trees and bushes of open country
            street = Roadside("open", side, edge, edge + side * rng.uniform(0.5, 3.0), 0.0, 1.0, False)
            add_trees(b, rng, street)
            add_bushes(b, rng, street)
    return b.build(road, lighting(rng), ego_pose(rng, y_ego), int(rng.integers(0, 2**31 - 1)))


def _suburb(rng) -> Scene:
    b = SceneBuilder()
    lane_w = rng.uniform(2.7, 3.3)
    parking = rng.random() < 0.5
    asphalt = hsv(rng.uniform(0.55, 0.65), rng.uniform(0.0, 0.08), rng.uniform(0.28, 0.45))
    extra = (rng.uniform(2.0, 2.4) if parking else 0.0, 0.0)
    road, half, n_forward, ego_lane, y_ego = _road(rng, 2, lane_w, extra, rng.random() < 0.5, asphalt, [0, 0])
    for side, edge in ((-1, road.right), (1, road.left)):
        street = add_sidewalk(b, rng, "residential", side, edge)
        gardens = add_hedge_rows(b, rng, street) if rng.random() < 0.85 else street.outer
        behind = Roadside("residential", side, gardens, gardens + side * rng.uniform(0.5, 2.0), 0.0, 1.0, False)
        add_buildings(b, rng, behind)
        add_trees(b, rng, behind)
        add_bushes(b, rng, street)
        add_street_lamps(b, rng, street)
        if street.has_sidewalk:
            add_pedestrians(b, rng, street)
    if parking:
        add_parked_cars(b, rng, -half - extra[0] / 2)
    add_moving_traffic(b, rng, 2, n_forward, lane_w, half, ego_lane)
    return b.build(road, lighting(rng), ego_pose(rng, y_ego), int(rng.integers(0, 2**31 - 1)))

"""Buildings: facade rows along each street side, balconies, front gardens, a closing building.

Every function draws from ``rng`` in a fixed order, so a scene depends only on its seed.
"""

from __future__ import annotations

import numpy as np

from dxq_lightning.data.synthetic.scene import (
    KIND_BUILDING,
    KIND_HEDGE,
    KIND_WALL,
    X_AHEAD,
    X_BEHIND,
    Roadside,
    SceneBuilder,
    hsv,
    reflect_from,
)


def wall_colour(rng) -> tuple[np.ndarray, int]:
    """Facade albedo and pattern: 0 plaster, 1 brick, 2 concrete panels."""
    pattern = int(rng.choice(3, p=[0.55, 0.25, 0.2]))
    if pattern == 0:
        hue = rng.choice([0.08, 0.11, 0.14, 0.02, 0.55, 0.0])
        return hsv(hue + rng.normal(0, 0.02), rng.uniform(0.05, 0.4), rng.uniform(0.55, 0.92)), 0
    if pattern == 1:
        return hsv(rng.uniform(0.0, 0.06), rng.uniform(0.45, 0.7), rng.uniform(0.35, 0.6)), 1
    return hsv(rng.uniform(0.05, 0.15), rng.uniform(0.0, 0.1), rng.uniform(0.4, 0.7)), 2


def add_buildings(b: SceneBuilder, rng, street: Roadside) -> None:
    """Maybe (more likely in town) a row of buildings with gaps along ``street``."""
    style, side, outer = street.style, street.side, street.outer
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
            wall, pattern = wall_colour(rng)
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
                reflect_from(wall, rng, 0.12, 0.3, 0.06),
                params,
            )
            if style == "urban" and floors >= 3 and rng.random() < 0.35:
                _add_balconies(b, rng, x, length, front, side, floors, floor_h, spacing, wall)
            if style == "residential" and rng.random() < 0.6:
                _add_front_garden(b, rng, x, length, outer, side)
            x += length + (rng.uniform(0, 1.5) if rng.random() < 0.5 else 0.0)


def _add_front_garden(b: SceneBuilder, rng, x: float, length: float, outer: float, side: int) -> None:
    """A hedge or a low wall along the property line of a residential building."""
    hedge = rng.random() < 0.5
    hh = rng.uniform(0.7, 1.7)
    hw = rng.uniform(0.3, 0.7)
    if hedge:
        kind, half_w = KIND_HEDGE, hw / 2
        colour = hsv(rng.uniform(0.22, 0.32), 0.6, rng.uniform(0.2, 0.35))
        reflect, params = rng.uniform(0.35, 0.55), (2.0,)
    else:  # a wall half as thick
        kind, half_w = KIND_WALL, hw / 4
        colour, _ = wall_colour(rng)
        reflect, params = reflect_from(colour, rng, 0.12, 0.3, 0.05), (float(rng.integers(0, 2**20)),)
    b.box(
        (x + length / 2, outer + side * (0.4 + half_w), hh / 2),
        (length / 2 - 1.2, half_w, hh / 2),
        0.0,
        kind,
        colour,
        reflect,
        params,
    )


def _add_balconies(b: SceneBuilder, rng, x0, length, front, side, floors, floor_h, spacing, wall) -> None:
    """Slabs with a parapet in front of every other window column (geometry on the facade)."""
    n_cols = max(int(length // spacing), 1)
    margin = (length - n_cols * spacing) / 2
    depth = rng.uniform(0.8, 1.4)
    width = spacing * rng.uniform(0.6, 0.9)
    colour = wall * rng.uniform(0.7, 1.1) if rng.random() < 0.6 else hsv(0.6, 0.05, rng.uniform(0.3, 0.8))
    refl = reflect_from(colour, rng, 0.12, 0.3, 0.05)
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


def add_end_building(b: SceneBuilder, rng, style: str, right: float, left: float) -> None:
    """Sometimes (urban streets) a building across the far end of the street closes the view."""
    if not (style == "urban" and rng.random() < 0.35):
        return
    x0 = rng.uniform(70.0, 160.0)
    wall, pattern = wall_colour(rng)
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
        reflect_from(wall, rng, 0.12, 0.3, 0.06),
        params,
    )

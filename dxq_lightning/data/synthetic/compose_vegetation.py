"""Vegetation: trees (a trunk and porous crowns), bushes and hedge rows.

Every function draws from ``rng`` in a fixed order, so a scene depends only on its seed.
"""

from __future__ import annotations

from dxq_lightning.data.synthetic.scene import (
    KIND_CANOPY,
    KIND_HEDGE,
    KIND_TRUNK,
    KIND_WALL,
    X_AHEAD,
    X_BEHIND,
    Roadside,
    SceneBuilder,
    hsv,
)


def add_trees(b: SceneBuilder, rng, street: Roadside) -> None:
    """Trees on the sidewalk (urban) or beyond it; more of them outside town."""
    style, side, edge, outer, z_walk = street.style, street.side, street.edge, street.outer, street.z_walk
    has_sidewalk, sw_w = street.has_sidewalk, street.sidewalk_width
    n_trees = int(rng.integers(*{"urban": (0, 9), "residential": (3, 13), "open": (5, 20)}[style]))
    for _ in range(n_trees):
        x = rng.uniform(-60, 110)
        if style == "urban" and has_sidewalk:
            ty, tz = edge + side * rng.uniform(0.7, max(0.8, sw_w - 0.6)), z_walk
        else:
            ty, tz = outer + side * rng.uniform(0.8, 6.0 if style == "residential" else 25.0), 0.0
        _add_tree(b, rng, x, ty, tz)


def add_bushes(b: SceneBuilder, rng, street: Roadside) -> None:
    """Bushes along the property line or the verge."""
    style, side, outer = street.style, street.side, street.outer
    for _ in range(int(rng.integers(0, {"urban": 4, "residential": 10, "open": 14}[style]))):
        r = rng.uniform(0.35, 1.1)
        bx = rng.uniform(-50, 100)
        by = outer + side * rng.uniform(0.3 + r * 0.5, 4.0 if style != "open" else 15.0)
        leaves = hsv(rng.uniform(0.2, 0.33), rng.uniform(0.45, 0.75), rng.uniform(0.15, 0.35))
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


def add_hedge_rows(b: SceneBuilder, rng, street: Roadside) -> float:
    """A tall hedge along the property line for most of the street, broken by gates and driveways.

    The surface a suburban street shows the camera most is often a hedge: leaf texture everywhere in
    the image and a smooth plane in the scan, with the only depth edge along its top. Nothing in the
    street scenes' low front-garden hedges (in front of a facade) is like it. About one segment in
    seven is a garden wall instead.

    Returns:
        ``y`` of the hedges' back, where the gardens behind them begin.
    """
    side, outer = street.side, street.outer
    setback = rng.uniform(0.0, 0.6)
    thickness = rng.uniform(0.6, 1.5)
    height = rng.uniform(1.4, 3.5)
    leaves = hsv(rng.uniform(0.2, 0.33), rng.uniform(0.45, 0.8), rng.uniform(0.18, 0.5))
    refl = rng.uniform(0.35, 0.55)  # foliage is bright at 905 nm, dark in the visible
    scale = rng.uniform(3.0, 7.0)  # clumps of 15-30 cm, leaves of 4-8 cm: a clipped hedge's grain
    x = X_BEHIND + rng.uniform(0, 10)
    while x < X_AHEAD:
        length = rng.uniform(10.0, 60.0)
        h = max(0.8, height + rng.normal(0, 0.15))
        if rng.random() < 0.15:
            colour = hsv(rng.uniform(0.05, 0.12), rng.uniform(0.05, 0.3), rng.uniform(0.35, 0.7))
            kind, half_w, hh = KIND_WALL, 0.15, min(h, 2.0) / 2
            params: tuple = (float(rng.integers(0, 2**20)),)
            colour_refl = rng.uniform(0.15, 0.35)
        else:
            colour = leaves * rng.uniform(0.85, 1.15)
            kind, half_w, hh, params, colour_refl = KIND_HEDGE, thickness / 2, h / 2, (scale,), refl
        y = outer + side * (setback + half_w)
        b.box((x + length / 2, y, hh), (length / 2, half_w, hh), 0.0, kind, colour, colour_refl, params)
        x += length + (rng.uniform(2.5, 6.0) if rng.random() < 0.7 else 0.0)
    return outer + side * (setback + thickness)


def _add_tree(b: SceneBuilder, rng, x: float, y: float, z0: float) -> None:
    """A trunk at ``(x, y)`` standing on ``z0`` and one to three porous crown spheres."""
    trunk_r = rng.uniform(0.1, 0.32)
    trunk_h = rng.uniform(1.8, 4.0)
    bark = hsv(rng.uniform(0.05, 0.1), rng.uniform(0.3, 0.5), rng.uniform(0.2, 0.35))
    b.cylinder(x, y, z0, z0 + trunk_h, trunk_r, KIND_TRUNK, bark, rng.uniform(0.25, 0.4))
    leaves = hsv(rng.uniform(0.2, 0.33), rng.uniform(0.45, 0.75), rng.uniform(0.18, 0.4))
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

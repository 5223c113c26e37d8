"""Street furniture: sidewalks, street lamps, traffic signs, bollards and clutter.

Every function draws from ``rng`` in a fixed order, so a scene depends only on its seed.
"""

from __future__ import annotations

import numpy as np

from dxq_lightning.data.synthetic.scene import (
    KIND_CLUTTER,
    KIND_METAL_BOX,
    KIND_POLE,
    KIND_SIDEWALK,
    KIND_SIGN,
    X_AHEAD,
    X_BEHIND,
    Roadside,
    SceneBuilder,
    hsv,
    reflect_from,
)


def add_sidewalk(b: SceneBuilder, rng, style: str, side: int, edge: float) -> Roadside:
    """Maybe a raised sidewalk along the road edge ``edge``; returns the side it makes."""
    x_len = X_AHEAD - X_BEHIND
    x_mid = (X_AHEAD + X_BEHIND) / 2
    has_sidewalk = style != "open" or rng.random() < 0.5
    sw_w = rng.uniform(2.0, 4.8) if style == "urban" else rng.uniform(1.4, 2.6)
    sw_h = rng.uniform(0.1, 0.16)
    outer = edge
    if has_sidewalk:
        paving = hsv(rng.uniform(0.05, 0.12), rng.uniform(0.0, 0.15), rng.uniform(0.5, 0.72))
        b.box(
            (x_mid, edge + side * sw_w / 2, sw_h / 2),
            (x_len / 2, sw_w / 2, sw_h / 2),
            0.0,
            KIND_SIDEWALK,
            paving,
            reflect_from(paving, rng, 0.12, 0.3, 0.04),
            (-side, rng.uniform(0.25, 0.5), rng.uniform(0.15, 0.3)),
        )
        outer = edge + side * sw_w
    z_walk = sw_h if has_sidewalk else 0.0
    return Roadside(style, side, edge, outer, z_walk, sw_w, has_sidewalk)


def add_street_lamps(b: SceneBuilder, rng, street: Roadside) -> None:
    """Usually a row of lamps along the kerb, their arms over the road."""
    side, edge, z_walk = street.side, street.edge, street.z_walk
    if rng.random() < 0.8:
        x = X_BEHIND + 30 + rng.uniform(0, 30)
        spacing = rng.uniform(18, 35)
        grey = hsv(0.6, 0.05, rng.uniform(0.35, 0.7))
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


def add_traffic_signs(b: SceneBuilder, rng, street: Roadside) -> None:
    """A few signs on posts by the kerb: retroreflective plates facing the traffic."""
    side, edge, z_walk = street.side, street.edge, street.z_walk
    for _ in range(int(rng.integers(0, 5))):
        x = rng.uniform(-40, 90)
        py = edge + side * rng.uniform(0.3, 1.0)
        top = z_walk + rng.uniform(2.0, 2.8)
        b.cylinder(x, py, z_walk, top, rng.uniform(0.03, 0.045), KIND_POLE, hsv(0.6, 0.05, 0.55), 0.4)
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


def add_bollards(b: SceneBuilder, rng, street: Roadside) -> None:
    """Sometimes (urban sidewalks) a run of bollards along the kerb."""
    style, side, edge, z_walk = street.style, street.side, street.edge, street.z_walk
    has_sidewalk = street.has_sidewalk
    if has_sidewalk and style == "urban" and rng.random() < 0.3:
        x = rng.uniform(-30, 60)
        stop = x + rng.uniform(8, 30)
        gap = rng.uniform(1.5, 3.0)
        grey = hsv(0.6, 0.05, rng.uniform(0.1, 0.6))
        while x < stop:
            b.cylinder(
                x, edge + side * 0.35, z_walk, z_walk + rng.uniform(0.8, 1.0), 0.08, KIND_POLE, grey, 0.35
            )
            x += gap


def add_clutter(b: SceneBuilder, rng, street: Roadside) -> None:
    """Boxes (bins, cabinets) at the back of the sidewalk."""
    side, outer, z_walk = street.side, street.outer, street.z_walk
    for _ in range(int(rng.integers(0, 4))):
        x = rng.uniform(-30, 80)
        hx, hy, hz = rng.uniform(0.2, 0.6), rng.uniform(0.15, 0.4), rng.uniform(0.4, 0.75)
        py = outer - side * (hy + rng.uniform(0.1, 0.6))
        colour = hsv(rng.uniform(0, 1), rng.uniform(0, 0.6), rng.uniform(0.2, 0.7))
        b.box(
            (x, py, z_walk + hz),
            (hx, hy, hz),
            rng.normal(0, 0.1),
            KIND_CLUTTER,
            colour,
            reflect_from(colour, rng, 0.1, 0.3, 0.06),
        )

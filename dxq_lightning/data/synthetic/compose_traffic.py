"""Road users: cars, vans and trucks (parked and moving) and pedestrians.

Every function draws from ``rng`` in a fixed order, so a scene depends only on its seed.
"""

from __future__ import annotations

import math

import numpy as np

from dxq_lightning.data.synthetic.scene import (
    KIND_CAR_BODY,
    KIND_CAR_CABIN,
    KIND_HEAD,
    KIND_PERSON,
    KIND_WHEEL,
    X_BEHIND,
    Roadside,
    SceneBuilder,
    hsv,
    reflect_from,
)


def add_moving_traffic(
    b: SceneBuilder, rng, n_lanes: int, n_forward: int, lane_w: float, half: float, ego_lane: int
) -> None:
    """Cars in every lane, forward lanes facing +x; the ego's own spot stays free."""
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
            add_car(
                b, rng, float(x), y + rng.normal(0, 0.25), (0.0 if forward else math.pi) + rng.normal(0, 0.02)
            )
            last = x


def add_parked_cars(b: SceneBuilder, rng, y: float) -> None:
    """A row of parked cars (with gaps) centred on ``y``, most facing +x."""
    occupancy = rng.uniform(0.35, 0.95)
    x = X_BEHIND + 35 + rng.uniform(0, 5)
    while x < 100:
        if rng.random() < occupancy:
            facing = 0.0 if rng.random() < 0.8 else math.pi
            length = add_car(b, rng, x + 2.5, y + rng.normal(0, 0.1), facing + rng.normal(0, 0.02))
            x += length + rng.uniform(0.6, 2.5)
        else:
            x += rng.uniform(4.0, 7.0)


def add_pedestrians(b: SceneBuilder, rng, street: Roadside) -> None:
    """A few people (a body cylinder and a head) on the sidewalk."""
    side, edge, z_walk, sw_w = street.side, street.edge, street.z_walk, street.sidewalk_width
    for _ in range(int(rng.integers(0, 4))):
        x = rng.uniform(-30, 70)
        py = edge + side * rng.uniform(0.5, sw_w - 0.4)
        r, h = rng.uniform(0.18, 0.25), rng.uniform(1.05, 1.45)
        cloth = hsv(rng.uniform(0, 1), rng.uniform(0, 0.6), rng.uniform(0.08, 0.6))
        b.cylinder(
            x,
            py,
            z_walk,
            z_walk + h,
            r,
            KIND_PERSON,
            cloth,
            reflect_from(cloth, rng, 0.1, 0.3, 0.05),
        )
        hr = rng.uniform(0.1, 0.12)
        skin = hsv(rng.uniform(0.04, 0.09), rng.uniform(0.3, 0.6), rng.uniform(0.25, 0.8))
        b.sphere((x, py, z_walk + h + hr + 0.03), hr, KIND_HEAD, skin, rng.uniform(0.2, 0.4))


def _car_colour(rng) -> np.ndarray:
    choice = rng.choice(6, p=[0.25, 0.2, 0.3, 0.08, 0.1, 0.07])
    if choice == 0:
        return hsv(0.1, 0.03, rng.uniform(0.85, 0.95))
    if choice == 1:
        return hsv(0.6, 0.1, rng.uniform(0.12, 0.25))
    if choice == 2:
        return hsv(0.6, 0.05, rng.uniform(0.5, 0.75))
    if choice == 3:
        return hsv(rng.uniform(-0.02, 0.02) % 1.0, 0.85, rng.uniform(0.5, 0.8))
    if choice == 4:
        return hsv(rng.uniform(0.55, 0.65), 0.7, rng.uniform(0.35, 0.7))
    return hsv(rng.uniform(0, 1), rng.uniform(0.3, 0.8), rng.uniform(0.3, 0.8))


def add_car(b: SceneBuilder, rng, x: float, y: float, yaw: float) -> float:
    """A car (body, cabin, two axle blocks) or a van/truck; returns its length."""
    kind = rng.choice(3, p=[0.72, 0.2, 0.08])
    paint = _car_colour(rng)
    reflect = reflect_from(paint, rng, 0.08, 0.3, 0.05)
    c, s = math.cos(yaw), math.sin(yaw)
    light_style = float(rng.integers(0, 3))
    if kind == 2:  # truck: cab and cargo box
        length, width = rng.uniform(6.0, 9.0), rng.uniform(2.3, 2.5)
        cab = rng.uniform(1.8, 2.3)
        cargo = length - cab - 0.2
        cargo_colour = hsv(rng.uniform(0, 1), rng.uniform(0, 0.3), rng.uniform(0.5, 0.9))
        h = rng.uniform(2.6, 3.4)
        off = -length / 2 + cargo / 2
        b.box(
            (x + c * off, y + s * off, 0.55 + h / 2),
            (cargo / 2, width / 2, h / 2),
            yaw,
            KIND_CAR_BODY,
            cargo_colour,
            reflect_from(cargo_colour, rng, 0.1, 0.3, 0.05),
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

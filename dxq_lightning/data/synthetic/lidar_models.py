"""Spinning LiDAR models: beam elevations, azimuth steps, range and intensity response.

Each :class:`LidarModel` is one real sensor class's vertical pattern (uniform or denser near the
horizon), its azimuth resolution at 10 Hz and its range limit, with a small fixed per-beam
elevation error and azimuth offset (one "unit", the same in every frame). The patterns follow the
manufacturers' data sheets to the accuracy that matters here (the beam spacing and the vertical
field of view, which set how dense and how wide the depth image is):

- ``vlp16``: Velodyne VLP-16, 16 beams, -15 to +15 deg, 2 deg apart (uniform).
- ``hdl32``: Velodyne HDL-32E, 32 beams, -30.67 to +10.67 deg, 1.33 deg apart (uniform).
- ``vlp32c``: Velodyne VLP-32C, 32 beams, -25 to +15 deg, 0.33 deg apart near the horizon.
- ``hdl64``: Velodyne HDL-64E (KITTI), 64 beams, +2 to -24.9 deg in two blocks.
- ``pandar64``: Hesai Pandar64, 64 beams, -25 to +15 deg, 0.167 deg apart from -6 to +2 deg.
- ``os1_64`` / ``os1_128``: Ouster OS1, 64 / 128 beams, uniform over 45 deg, 1024 columns.

The intensity response (``gain``, ``gamma``) differs between vendors (raw echo, calibrated
reflectivity, 8-bit scales): the written intensity is ``clip(gain * echo) ** gamma``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class LidarModel:
    """One spinning LiDAR.

    Attributes:
        name: catalogue key.
        elevations: ``(B,)`` beam elevations, radians, from the top beam down.
        azimuth_offsets: ``(B,)`` per-beam azimuth offsets, radians (within one step).
        azimuth_steps: columns per turn.
        max_range: metres.
        range_noise: one standard deviation of the range noise, metres.
        gain, gamma: intensity response (see the module docstring).
    """

    name: str
    elevations: np.ndarray
    azimuth_offsets: np.ndarray
    azimuth_steps: int
    max_range: float
    range_noise: float = 0.02
    gain: float = 1.0
    gamma: float = 1.0

    @property
    def beams(self) -> int:
        return int(len(self.elevations))


def _unit(name: str, nominal_deg: np.ndarray, steps: int, max_range: float, unit_seed: int, **kw) -> LidarModel:
    """A model with the fixed per-unit beam errors drawn from ``unit_seed``."""
    sensor = np.random.default_rng(unit_seed)
    nominal = np.sort(np.asarray(nominal_deg, np.float64))[::-1]
    elevations = np.radians(nominal + sensor.normal(0.0, 0.02, len(nominal)))
    offsets = sensor.uniform(0.0, 1.0, len(nominal)) * (2 * math.pi / steps)
    return LidarModel(name, elevations, offsets, steps, max_range, **kw)


def _hdl64() -> LidarModel:
    # the order of the draws is the one the KITTI-like scenes have always used (unit seed 64)
    sensor = np.random.default_rng(64)
    nominal = np.concatenate([np.linspace(2.0, -8.33, 32), np.linspace(-8.87, -24.9, 32)])
    elevations = np.radians(nominal + sensor.normal(0.0, 0.02, 64))
    offsets = sensor.uniform(0.0, 1.0, 64) * (2 * math.pi / 2083)
    return LidarModel("hdl64", elevations, offsets, 2083, 120.0)


_VLP32C = [
    -25.0, -15.639, -11.31, -8.843, -7.254, -6.148, -5.333, -4.667, -4.0, -3.667, -3.333, -3.0,
    -2.667, -2.333, -2.0, -1.667, -1.333, -1.0, -0.667, -0.333, 0.0, 0.333, 0.667, 1.0, 1.333,
    1.667, 2.333, 3.333, 4.667, 7.0, 10.333, 15.0,
]  # fmt: skip
_PANDAR64 = np.concatenate(
    [[15.0, 11.0, 8.0, 5.0, 3.0, 2.0], np.linspace(1.833, -6.0, 48), [-7.0, -8.0, -9.0, -10.0, -11.0,
     -12.0, -13.0, -14.0, -19.0, -25.0]]
)  # fmt: skip

HDL64E = _hdl64()
"""The KITTI rig's LiDAR (the default of every scan)."""

LIDAR_MODELS: dict[str, LidarModel] = {
    "vlp16": _unit("vlp16", np.linspace(15.0, -15.0, 16), 1800, 100.0, 16, range_noise=0.03, gain=1.2, gamma=0.8),
    "hdl32": _unit("hdl32", np.linspace(10.67, -30.67, 32), 2170, 100.0, 32, range_noise=0.02, gamma=0.9),
    "vlp32c": _unit("vlp32c", np.array(_VLP32C), 1800, 120.0, 320, range_noise=0.03, gain=1.1),
    "hdl64": HDL64E,
    "pandar64": _unit("pandar64", _PANDAR64, 1800, 120.0, 640, range_noise=0.02, gain=0.8, gamma=1.1),
    "os1_64": _unit("os1_64", np.linspace(22.5, -22.5, 64), 1024, 120.0, 641, range_noise=0.03, gain=1.4, gamma=0.7),
    "os1_128": _unit("os1_128", np.linspace(22.5, -22.5, 128), 1024, 120.0, 1280, range_noise=0.03, gain=1.4, gamma=0.7),
}
"""The catalogue, by name."""

"""Randomized camera + LiDAR rigs: other cameras, other LiDARs, other mounts.

A model trained on one rig learns that rig (its field of view, its LiDAR's beam pattern, its
lever arm), not the matching of an image against a depth image. :func:`draw_rig` draws a whole
rig per frame from ranges that cover the rigs of public driving datasets and of research cars
(docs/synthetic.md gives each range and its reason):

- camera: horizontal field of view 40-120 deg, aspect 4:3 to 4:1 (one of :data:`ASPECTS`, so
  that frames of one aspect can be batched), principal point up to 6 % / 8 % of the width / height
  off centre, square pixels within 0.3 %;
- LiDAR: one of :data:`~dxq_lightning.data.synthetic.lidar_models.LIDAR_MODELS` (16 to 128
  beams, uniform and non-uniform vertical patterns), mounted 1.2-2.2 m above the road;
- mount: the camera 0.1-2 m from the LiDAR (log-uniform), never above it by more than 10 cm nor
  lower than 0.8 m above the road; facing forward (60 %), left or right (15 % each) or backward
  (10 %), with a yaw of N(0, 5 deg) about that, a downward tilt of N(3, 4) deg and a roll of
  N(0, 2) deg.

The image size follows the camera's aspect at a fixed pixel budget
(:func:`~dxq_lightning.data.sizing.network_image_size`),
as the network sees a user's camera: the whole image, not a crop.

``factors`` draws only some of the three (:data:`RIG_FACTORS`); the others keep the KITTI-like rig's
values (its camera at the pixel budget, the HDL-64E, its mount at 1.73 m), so that the cost of each kind
of variation can be measured alone (``experiments/rig_factors.py``) or a curriculum can widen one at a time.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from dxq_lightning.data.sizing import DEFAULT_PIXEL_BUDGET, network_image_size
from dxq_lightning.data.synthetic.lidar_models import LIDAR_MODELS, LidarModel
from dxq_lightning.data.synthetic.rig import (
    AXES_CAM_FROM_LIDAR,
    KITTI_HEIGHT,
    KITTI_WIDTH,
    kitti_extrinsic,
    kitti_intrinsics,
    round_to_calib_precision,
)
from dxq_lightning.data.synthetic.scene import LIDAR_HEIGHT

ASPECTS = (4 / 3, 16 / 10, 16 / 9, 2.0, 2.5, 3.3, 3.75, 4.0)
"""Camera aspects (width / height) the random rigs draw from: 4:3 industrial and phone cameras,
16:10 and 16:9 automotive cameras (1920 x 1200, 1600 x 900, 1920 x 1080), 2:1, and the wide crops of
rectified stereo rigs (KITTI 3.3:1, KITTI-360 3.75:1) up to 4:1."""

RIG_FACTORS = ("camera", "lidar", "mount")
"""What a random rig draws: the camera (field of view, aspect, principal point), the LiDAR model, the mount."""

FACINGS = ((0.0, 0.6), (90.0, 0.15), (-90.0, 0.15), (180.0, 0.10))
"""Camera yaw about the LiDAR's vertical axis (deg, left positive) and its probability."""


@dataclass(frozen=True)
class RigDraw:
    """One drawn rig.

    Attributes:
        image_size: ``(H, W)`` of the rendered image.
        K: ``(3, 3)`` intrinsics.
        T_cam_lidar: ``(4, 4)`` LiDAR -> camera.
        lidar: the LiDAR model.
        lidar_height: metres above the road.
        facing: ``"front"``, ``"left"``, ``"right"`` or ``"back"``.
    """

    image_size: tuple[int, int]
    K: np.ndarray
    T_cam_lidar: np.ndarray
    lidar: LidarModel
    lidar_height: float
    facing: str

    @property
    def family(self) -> str:
        """A label for per-family reports: ``<lidar>/<facing>/<aspect>``."""
        H, W = self.image_size
        return f"{self.lidar.name}/{self.facing}/{W / H:.2f}"


def _rotation(axis: np.ndarray, angle: float) -> np.ndarray:
    axis = axis / np.linalg.norm(axis)
    Kx = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
    return np.eye(3) + math.sin(angle) * Kx + (1 - math.cos(angle)) * Kx @ Kx


def _clipped_normal(rng: np.random.Generator, mean: float, std: float, lo: float, hi: float) -> float:
    return float(np.clip(rng.normal(mean, std), lo, hi))


def draw_intrinsics(rng: np.random.Generator, pixel_budget: int) -> tuple[tuple[int, int], np.ndarray]:
    """A random pinhole camera: ``(H, W)`` at the budget and its ``(3, 3)`` ``K``."""
    aspect = float(ASPECTS[int(rng.integers(0, len(ASPECTS)))])
    H, W = network_image_size(1000, int(round(1000 * aspect)), pixel_budget)
    hfov = math.radians(rng.uniform(40.0, 120.0))
    f = (W / 2.0) / math.tan(hfov / 2.0)
    fy = f * (1.0 + _clipped_normal(rng, 0.0, 0.003, -0.006, 0.006))
    cx = (W - 1) / 2.0 + _clipped_normal(rng, 0.0, 0.03, -0.06, 0.06) * W
    cy = (H - 1) / 2.0 + _clipped_normal(rng, 0.0, 0.04, -0.08, 0.08) * H
    K = np.array([[f, 0.0, cx], [0.0, fy, cy], [0.0, 0.0, 1.0]])
    return (H, W), round_to_calib_precision(K)


def draw_mount(rng: np.random.Generator, lidar_height: float, rotation_deg: float) -> tuple[np.ndarray, str]:
    """A random camera pose on the LiDAR: ``(4, 4)`` ``T_cam_lidar`` and the facing's name."""
    p = np.array([w for _, w in FACINGS])
    choice = int(rng.choice(len(FACINGS), p=p / p.sum()))
    facing = ("front", "left", "right", "back")[choice]
    yaw = math.radians(FACINGS[choice][0] + _clipped_normal(rng, 0.0, 5.0, -12.0, 12.0))
    tilt = math.radians(_clipped_normal(rng, 3.0, 4.0, -6.0, 15.0))  # positive looks down
    roll = math.radians(_clipped_normal(rng, 0.0, 2.0, -5.0, 5.0))
    extra = np.radians(np.clip(rng.normal(0.0, rotation_deg, 3), -2.5 * rotation_deg, 2.5 * rotation_deg))

    # camera axes in the LiDAR frame: start facing +x, roll about the optical axis, tilt down about
    # the camera's right axis, then yaw about the LiDAR's up axis
    R_lidar_cam = AXES_CAM_FROM_LIDAR.T  # columns: camera x, y, z in LiDAR coordinates
    R_lidar_cam = _rotation(np.array([1.0, 0.0, 0.0]), roll) @ R_lidar_cam
    R_lidar_cam = _rotation(np.array([0.0, 1.0, 0.0]), tilt) @ R_lidar_cam
    R_lidar_cam = _rotation(np.array([0.0, 0.0, 1.0]), yaw) @ R_lidar_cam
    for axis, angle in zip(np.eye(3), extra):  # the rig's own spread, as for the KITTI-like rig
        R_lidar_cam = _rotation(axis, float(angle)) @ R_lidar_cam

    lever = math.exp(rng.uniform(math.log(0.1), math.log(2.0)))
    lowest = -min(lever, lidar_height - 0.8)
    dz = float(rng.uniform(max(lowest, -0.9), min(0.1, lever)))
    horizontal = math.sqrt(max(lever**2 - dz**2, 0.0))
    # the camera sits on the side it looks to more often than not (a roof bar, a bumper)
    direction = yaw + rng.normal(0.0, 0.7) if rng.random() < 0.7 else rng.uniform(0.0, 2 * math.pi)
    center = np.array([horizontal * math.cos(direction), horizontal * math.sin(direction), dz])

    T = np.eye(4)
    T[:3, :3] = R_lidar_cam.T
    T[:3, 3] = -R_lidar_cam.T @ center
    return round_to_calib_precision(T), facing


def check_rig_factors(factors) -> tuple[str, ...]:
    """``factors`` as a tuple in :data:`RIG_FACTORS` order (empty: the KITTI-like rig at the pixel budget);
    ``ValueError`` for an unknown name."""
    if isinstance(factors, str):
        raise ValueError(f"rig factors must be a list of names from {list(RIG_FACTORS)}, got {factors!r}")
    chosen = tuple(str(f) for f in factors)
    unknown = sorted(set(chosen) - set(RIG_FACTORS))
    if unknown:
        raise ValueError(f"rig factors must be a subset of {list(RIG_FACTORS)}, got {list(chosen)}")
    return tuple(f for f in RIG_FACTORS if f in chosen)


def draw_rig(
    rng: np.random.Generator,
    pixel_budget: int = DEFAULT_PIXEL_BUDGET,
    rotation_deg: float = 3.0,
    factors=RIG_FACTORS,
) -> RigDraw:
    """Draw a whole rig (camera, LiDAR, mount) from ``rng``; see the module docstring for the ranges.

    ``factors``: what to draw (:data:`RIG_FACTORS`); the others are the KITTI-like rig's. Every factor is
    drawn first, so a frame's drawn factors are the same whichever of the others are replaced.
    """
    factors = check_rig_factors(factors)
    image_size, K = draw_intrinsics(rng, pixel_budget)
    names = sorted(LIDAR_MODELS)
    lidar = LIDAR_MODELS[names[int(rng.integers(0, len(names)))]]
    height = float(rng.uniform(1.2, 2.2))
    T, facing = draw_mount(rng, height, rotation_deg)
    if factors != RIG_FACTORS:
        nominal = np.random.default_rng(int(rng.integers(0, 2**31 - 1)))  # the KITTI-like rig's own variation
        if "camera" not in factors:
            image_size = network_image_size(KITTI_HEIGHT, KITTI_WIDTH, pixel_budget)
            K = kitti_intrinsics(image_size, nominal)
        if "lidar" not in factors:
            lidar = LIDAR_MODELS["hdl64"]
        if "mount" not in factors:
            T, height, facing = kitti_extrinsic(nominal, rotation_deg), LIDAR_HEIGHT, "front"
    return RigDraw(image_size, K, T, lidar, height, facing)

"""What every surface shader shares: the material ids, the per-hit :class:`Appearance` and its buffer."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from dxq_lightning.data.synthetic.scene import Scene

# Material ids.
SKY, ASPHALT, PAINT, PAVING, KERB, GRASS, DIRT, WALL, GLASS, FRAME, ROOF = range(11)
METAL, SIGN, BARK, LEAVES, CAR_PAINT, CAR_GLASS, RUBBER, CLOTH, SKIN, LAMP, PLATE = range(11, 22)
MATERIAL_NAMES = (
    "sky",
    "asphalt",
    "paint",
    "paving",
    "kerb",
    "grass",
    "dirt",
    "wall",
    "glass",
    "frame",
    "roof",
    "metal",
    "sign",
    "bark",
    "leaves",
    "car_paint",
    "car_glass",
    "rubber",
    "cloth",
    "skin",
    "lamp",
    "plate",
)
TRANSPARENT = (GLASS, CAR_GLASS)
"""Materials the LiDAR mostly sees through (no return)."""


@dataclass
class Appearance:
    """Per hit point ``(M,)``.

    Attributes:
        material: uint8 material id.
        albedo: ``(M, 3)`` float32 linear RGB.
        reflect: float32 LiDAR reflectivity.
        interior: float32 depth in metres of what lies behind a transparent surface
            (a room behind a window, the seats behind a car window), 0 elsewhere.
        mirror: float32 brightness in ``[0, 1]`` (relative to the horizon sky) of what a
            glass surface reflects (sky, the street opposite), 0 on other materials.
    """

    material: np.ndarray
    albedo: np.ndarray
    reflect: np.ndarray
    interior: np.ndarray
    mirror: np.ndarray


class ShadeBuffer:
    """What the shaders write, per hit point ``(M,)``: the fields of :class:`Appearance`."""

    def __init__(self, m: int) -> None:
        self.material = np.zeros(m, np.uint8)
        self.albedo = np.zeros((m, 3), np.float32)
        self.reflect = np.zeros(m, np.float32)
        self.interior = np.zeros(m, np.float32)
        self.mirror = np.zeros(m, np.float32)

    def set(self, idx, material, albedo, reflect) -> None:
        self.material[idx] = material
        self.albedo[idx] = albedo
        self.reflect[idx] = reflect


def box_half(scene: Scene, prim: np.ndarray) -> np.ndarray:
    """``(M, 3)`` float32 half-widths of the boxes ``prim (M,)`` (scene-wide primitive indices)."""
    return scene.boxes[prim - scene.box_offset, 3:6].astype(np.float32)

"""The shaders of the street's actors: cars (paint, lamps, number plates, windows, wheels) and people."""

from __future__ import annotations

import numpy as np

from dxq_lightning.data.synthetic.noise import hash_uniform, value_noise
from dxq_lightning.data.synthetic.shading import (
    CAR_GLASS,
    CAR_PAINT,
    CLOTH,
    LAMP,
    METAL,
    PLATE,
    RUBBER,
    SKIN,
    box_half,
)


def car_body(scene, s, idx, fine, seed, out) -> None:
    prim = s.prim[idx]
    h = box_half(scene, prim)
    u, v = s.uv[idx, 0], s.uv[idx, 1]
    face = s.face[idx]
    paint = scene.albedo[prim].astype(np.float32)
    refl = scene.reflect[prim].astype(np.float32)
    albedo = paint * (0.95 + 0.1 * value_noise(u * 2.0, v * 2.0, seed + 61))[:, None]
    reflect = refl.copy()
    material = np.full(idx.size, CAR_PAINT, np.uint8)
    is_car = scene.params[prim, 1] > 0
    W, H = 2 * h[:, 1], 2 * h[:, 2]
    rear, front = face == 0, face == 1
    fu, fv = u / np.maximum(W, 1e-3), v / np.maximum(H, 1e-3)
    lamp = (rear | front) & (fv > 0.5) & (fv < 0.85) & ((fu < 0.22) | (fu > 0.78)) & (fu > 0.03) & (fu < 0.97)
    plate = (rear | front) & is_car & (np.abs(fu - 0.5) < 0.12) & (fv > 0.15) & (fv < 0.38)
    grille = front & is_car & (np.abs(fu - 0.5) < 0.22) & (fv > 0.45) & (fv < 0.75)
    trim = (face == 2) | (face == 3)
    trim &= (v < 0.07) | (np.abs(u - h[:, 0]) < 0.012)
    albedo = np.where(grille[:, None] | trim[:, None], np.float32([0.03, 0.03, 0.03]), albedo)
    reflect = np.where(grille | trim, 0.08, reflect)
    material[grille | trim] = RUBBER
    lamp_col = np.where(rear[:, None], np.float32([0.45, 0.02, 0.02]), np.float32([0.7, 0.7, 0.68]))
    albedo = np.where(lamp[:, None], lamp_col, albedo)
    reflect = np.where(lamp, np.where(rear, 0.9, 0.65), reflect)
    material[lamp] = LAMP
    albedo = np.where(plate[:, None], np.float32([0.75, 0.75, 0.7]), albedo)
    reflect = np.where(plate, 0.95, reflect)
    material[plate] = PLATE
    out.set(idx, material, albedo, reflect)


def car_cabin(scene, s, idx, fine, seed, out) -> None:
    prim = s.prim[idx]
    h = box_half(scene, prim)
    u, v = s.uv[idx, 0], s.uv[idx, 1]
    face = s.face[idx]
    truck = scene.params[prim, 0] > 0
    width = np.where(face < 2, 2 * h[:, 1], 2 * h[:, 0])
    pillar = 0.09
    glass = (face < 4) & (u > pillar) & (u < width - pillar) & (v > 0.06) & (v < 2 * h[:, 2] - 0.06)
    glass &= ~truck | (v > h[:, 2])
    paint = scene.albedo[prim].astype(np.float32)
    sheen = np.clip(v / np.maximum(2 * h[:, 2], 1e-3), 0, 1)
    glass_col = np.float32([0.03, 0.035, 0.04]) + np.float32([0.1, 0.12, 0.15]) * sheen[:, None]
    albedo = np.where(glass[:, None], glass_col, paint)
    reflect = np.where(glass, 0.05, scene.reflect[prim]).astype(np.float32)
    out.set(idx, np.where(glass, CAR_GLASS, CAR_PAINT).astype(np.uint8), albedo, reflect)
    out.interior[idx] = np.where(glass, 0.4 + 0.8 * hash_uniform(seed + 29, prim), 0.0)
    out.mirror[idx] = np.where(glass, 0.4 + 0.5 * hash_uniform(seed + 30, prim), 0.0)


def wheel(scene, s, idx, fine, seed, out) -> None:
    prim = s.prim[idx]
    r = scene.params[prim, 0].astype(np.float32)
    u, v = s.uv[idx, 0], s.uv[idx, 1]
    side = (s.face[idx] == 2) | (s.face[idx] == 3)
    rim = side & (np.hypot(u - r, v - r) < 0.55 * r)
    albedo = np.where(rim[:, None], np.float32([0.4, 0.4, 0.42]), np.float32([0.03, 0.03, 0.03]))
    reflect = np.where(rim, 0.3, scene.reflect[prim]).astype(np.float32)
    out.set(idx, np.where(rim, METAL, RUBBER).astype(np.uint8), albedo, reflect)


def person(scene, s, idx, fine, seed, out) -> None:
    prim = s.prim[idx]
    v = s.uv[idx, 1]
    height = (
        scene.cylinders[prim - scene.cylinder_offset, 3] - scene.cylinders[prim - scene.cylinder_offset, 2]
    )
    legs = v < 0.45 * height.astype(np.float32)
    trousers = hash_uniform(seed + 71, prim)[:, None] * np.float32([0.15, 0.15, 0.25]) + 0.03
    albedo = np.where(legs[:, None], trousers, scene.albedo[prim].astype(np.float32))
    out.set(idx, CLOTH, albedo, scene.reflect[prim].astype(np.float32))


def head(scene, s, idx, fine, seed, out) -> None:
    prim = s.prim[idx]
    hair = s.normal[idx, 2] > 0.3
    albedo = np.where(hair[:, None], np.float32([0.05, 0.04, 0.03]), scene.albedo[prim].astype(np.float32))
    out.set(idx, np.where(hair, CLOTH, SKIN).astype(np.uint8), albedo, scene.reflect[prim].astype(np.float32))

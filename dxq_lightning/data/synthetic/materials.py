"""What a surface point is made of: material, visible albedo and LiDAR reflectivity.

One function of the hit geometry serves both sensors, so a window, a lane marking or a
number plate is at the same place for the camera and for the LiDAR. The two channels
are related the way they are in the real world, not copied: paint and retroreflective
signs are bright in both; foliage and grass are dark in the visible but bright at the
LiDAR's 905 nm; glass is dark-to-reflective in the image and mostly transparent (no
return) for the LiDAR; fine visible texture (tiles, bricks, grain) hardly changes the
reflectivity.
"""

from __future__ import annotations

import numpy as np

from dxq_lightning.data.synthetic import scene as sc
from dxq_lightning.data.synthetic.materials_actors import car_body, car_cabin, head, person, wheel
from dxq_lightning.data.synthetic.noise import fbm, fbm3, hash_uniform, value_noise, value_noise3
from dxq_lightning.data.synthetic.raycast import HOLE_SEED, Surface
from dxq_lightning.data.synthetic.scene import Scene
from dxq_lightning.data.synthetic.shading import (
    ASPHALT,
    BARK,
    DIRT,
    FRAME,
    GLASS,
    GRASS,
    KERB,
    LEAVES,
    METAL,
    PAINT,
    PAVING,
    ROOF,
    SIGN,
    TRANSPARENT,
    WALL,
    Appearance,
    ShadeBuffer,
    box_half,
)

__all__ = ["ASPHALT", "LEAVES", "PAINT", "TRANSPARENT", "Appearance", "appearance"]


def _ground(scene: Scene, s: Surface, idx, fine, seed, out: ShadeBuffer) -> None:
    road = scene.road
    x, y = s.uv[idx, 0], s.uv[idx, 1]
    f = fine[idx]
    coarse = fbm(x / 4.0, y / 4.0, seed + 1)
    mid = value_noise(x * 1.3, y * 1.3, seed + 6) - 0.5
    grain = value_noise(x * 7.0, y * 7.0, seed + 2) - 0.5
    on_road = (y >= road.right) & (y <= road.left)
    # asphalt with repaired patches (rectangular, darker: they make edges a network must
    # ignore), tar-sealed cracks, and polished (lighter) wheel tracks in every lane
    cell_x, cell_y = np.floor(x / 5.0), np.floor(y / 2.5)
    patch = hash_uniform(seed + 3, cell_x, cell_y) < 0.05
    crack = np.abs(value_noise(x * 0.6, y * 0.9, seed + 7) - 0.5) < 0.006 * (0.5 + f)
    in_lane = np.mod(y - road.lanes_right, road.lane_width) - road.lane_width / 2
    track = np.exp(-(((np.abs(in_lane) - 0.85) / 0.3) ** 2))
    tone = (0.65 + 0.7 * coarse + 0.35 * mid) * (1.0 + 0.8 * f * grain) * (1.0 + 0.12 * track)
    tone = tone * np.where(patch, 0.72, 1.0) * np.where(crack, 0.7, 1.0)
    albedo = scene.albedo[0][None].astype(np.float32) * tone[:, None]
    reflect = np.float32(scene.reflect[0]) * (0.8 + 0.4 * coarse) * np.where(patch, 0.85, 1.0)
    material = np.full(idx.size, ASPHALT, np.uint8)

    paint = np.zeros(idx.size, bool)
    yellow = np.zeros(idx.size, bool)
    for (ly, width, dash, gap, phase), is_yellow in zip(road.lines, road.line_yellow):
        on = np.abs(y - ly) < width / 2
        if gap > 0:
            on &= np.mod(x - phase, dash + gap) < dash
        paint |= on
        yellow |= on & is_yellow
    for x0, x1, period in road.crosswalks:
        paint |= (
            (x >= x0)
            & (x <= x1)
            & (y > road.right + 0.4)
            & (y < road.left - 0.4)
            & (np.mod(y, period) < period / 2)
        )
    paint &= on_road
    wear = np.clip(0.55 + 0.7 * fbm(x * 1.5, y * 1.5, seed + 4), 0.3, 1.0)
    white = np.where(yellow[:, None], np.float32([0.75, 0.5, 0.05]), np.float32([0.72, 0.72, 0.7]))
    albedo = np.where(paint[:, None], white * wear[:, None] + albedo * (1 - wear[:, None]), albedo)
    reflect = np.where(paint, 0.5 + 0.35 * wear, reflect)
    material[paint] = PAINT

    # beyond the road: paving, grass or dirt
    for side, sel in ((0, y < road.right), (1, y > road.left)):
        if not sel.any():
            continue
        kind = int(road.verge[side])
        n = coarse[sel]
        if kind == 0:
            albedo[sel] = np.float32([0.42, 0.4, 0.37]) * (0.8 + 0.4 * n)[:, None]
            reflect[sel] = 0.28 + 0.1 * n
            material[sel] = PAVING
        elif kind == 1:
            blades = value_noise(x[sel] * 9.0, y[sel] * 9.0, seed + 5)
            tufts = value_noise(x[sel] * 2.0, y[sel] * 2.0, seed + 8)
            tone = 0.35 + 0.9 * n + 0.7 * tufts - 0.35 + 1.2 * f[sel] * (blades - 0.5)
            albedo[sel] = np.float32([0.07, 0.13, 0.035]) * tone[:, None]
            reflect[sel] = 0.42 + 0.2 * n
            material[sel] = GRASS
        else:
            albedo[sel] = np.float32([0.26, 0.2, 0.14]) * (0.7 + 0.6 * n)[:, None]
            reflect[sel] = 0.25 + 0.1 * n
            material[sel] = DIRT
    out.set(idx, material, albedo, reflect)


def _sidewalk(scene, s, idx, fine, seed, out) -> None:
    prim = s.prim[idx]
    p = scene.params[prim].astype(np.float32)
    road_dir, kerb_w, tile = p[:, 0], p[:, 1], p[:, 2]
    h = box_half(scene, prim)
    u, v = s.uv[idx, 0], s.uv[idx, 1]
    face = s.face[idx]
    top = face == 5
    from_road = np.where(road_dir > 0, 2 * h[:, 1] - v, v)  # top face: v runs along +y
    kerb = (face == np.where(road_dir > 0, 3, 2)) | (top & (from_road < kerb_w))
    ti, tj = np.floor(u / tile), np.floor(v / tile)
    joint = (np.mod(u, tile) < 0.025) | (np.mod(v, tile) < 0.025)
    tone = (0.92 + 0.16 * hash_uniform(seed + 11, ti, tj)) * np.where(joint, 1.0 - 0.3 * fine[idx], 1.0)
    stain = fbm(u / 3.0, v / 3.0, seed + 12)
    base = scene.albedo[prim].astype(np.float32)
    albedo = base * (tone * (0.8 + 0.4 * stain))[:, None]
    reflect = scene.reflect[prim].astype(np.float32) * (0.85 + 0.3 * stain)
    albedo = np.where(kerb[:, None], np.float32([0.55, 0.55, 0.53]) * (0.85 + 0.3 * stain)[:, None], albedo)
    reflect = np.where(kerb, 0.33 + 0.08 * stain, reflect)
    out.set(idx, np.where(kerb, KERB, PAVING).astype(np.uint8), albedo, reflect)


def _building(scene, s, idx, fine, seed, out) -> None:
    prim = s.prim[idx]
    p = scene.params[prim].astype(np.float32)
    floor_h, spacing, win_w, win_h, sill, ground_type, tseed, pattern = p.T
    h = box_half(scene, prim)
    u, v = s.uv[idx, 0], s.uv[idx, 1]
    face = s.face[idx]
    f = fine[idx]
    vertical = face < 4
    width = np.where(face < 2, 2 * h[:, 1], 2 * h[:, 0])
    n_cols = np.maximum(np.floor(width / spacing), 1.0)
    margin = (width - n_cols * spacing) / 2
    k = np.floor((u - margin) / spacing)
    fu = (u - margin) / spacing - k
    fl = np.floor(v / floor_h)
    fv = v / floor_h - fl
    n_floors = np.floor((2 * h[:, 2] - 0.3) / floor_h)
    in_grid = vertical & (k >= 0) & (k < n_cols) & (fl < n_floors)
    tseed_i = tseed.astype(np.int64) + 1000 * face.astype(np.int64)
    cell = hash_uniform(seed + 21, tseed_i, k, fl)
    du = np.abs(fu - 0.5)
    window = in_grid & (du < win_w / 2) & (fv > sill) & (fv < sill + win_h)
    frame_w, frame_h = 0.12 / spacing, 0.12 / floor_h
    framed = in_grid & (du < win_w / 2 + frame_w) & (fv > sill - frame_h) & (fv < sill + win_h + frame_h)
    ground = fl == 0
    shop = ground & (ground_type == 1) & in_grid & (du < 0.44) & (fv > 0.1) & (fv < 0.82)
    door = ground & (ground_type == 2) & in_grid & (cell < 0.4) & (du < 0.18) & (fv < 0.74)
    window = np.where(ground & (ground_type > 0), shop | (window & ~door & (ground_type == 2)), window)
    framed = np.where(
        ground & (ground_type == 1), shop | (in_grid & (du < 0.46) & (fv < 0.85) & (fv > 0.08)), framed
    )
    framed |= door
    band = vertical & (fl >= 1) & (fv < 0.06)  # a cornice between floors

    base = scene.albedo[prim].astype(np.float32)
    stain = fbm(u / 4.0, v / 4.0, seed + 22)
    fine_noise = value_noise(u * 6.0, v * 6.0, seed + 23) - 0.5
    brick_row = np.floor(v / 0.075)
    mortar = (np.mod(v, 0.075) < 0.012) | (np.mod(u + 0.12 * np.mod(brick_row, 2), 0.24) < 0.015)
    panel = (np.mod(u, spacing) < 0.03) | (fv < 0.015)
    streaks = value_noise(u * 1.5, v * 0.15, seed + 27) - 0.5
    grime = 1.0 - 0.25 * np.exp(-v / 0.6)  # splash-dirty plinth
    tone = (0.75 + 0.5 * stain + 0.25 * streaks) * (1.0 + 0.5 * f * fine_noise) * grime
    tone = np.where((pattern == 1) & mortar, tone * (1.0 - 0.35 * f) + 0.25 * f, tone)
    tone = np.where((pattern == 2) & panel, tone * (1.0 - 0.4 * f), tone)
    tone = np.where(band, tone * 0.65, tone)
    albedo = base * tone[:, None]
    reflect = scene.reflect[prim].astype(np.float32) * (0.85 + 0.3 * stain)
    material = np.full(idx.size, WALL, np.uint8)

    # frames contrast with the wall more often than not (white on dark walls, dark on light)
    wall_lum = base @ np.float32([0.2126, 0.7152, 0.0722])
    dark_frames = hash_uniform(seed + 24, tseed.astype(np.int64)) < np.where(wall_lum > 0.35, 0.7, 0.2)
    frame_col = np.where(dark_frames[:, None], np.float32([0.07, 0.06, 0.05]), np.float32([0.7, 0.7, 0.68]))
    door_col = np.float32([0.12, 0.08, 0.05]) * (0.6 + 0.8 * cell[:, None])
    fr = framed & ~window
    albedo = np.where(fr[:, None], np.where(door[:, None], door_col, frame_col), albedo)
    reflect = np.where(fr, np.where(door, 0.2, np.where(dark_frames, 0.12, 0.45)), reflect)
    material[fr] = FRAME
    # glass: dark interior to sky reflection per pane; shop windows are lit
    reflection = hash_uniform(seed + 25, tseed_i, k, fl * 3 + 1)
    glass = np.float32([0.02, 0.025, 0.03]) + np.float32([0.05, 0.06, 0.08]) * (reflection[:, None] ** 3)
    glass = np.where(shop[:, None], glass + np.float32([0.12, 0.1, 0.07]), glass)
    out.mirror[idx] = np.where(window, 0.25 + 0.75 * reflection, 0.0)
    albedo = np.where(window[:, None], glass, albedo)
    reflect = np.where(window, 0.05, reflect)
    material[window] = GLASS
    room = 0.5 + 4.0 * hash_uniform(seed + 28, tseed_i, k, fl)  # one depth per window
    out.interior[idx] = np.where(window, room, 0.0)
    roof = face == 5
    roof_col = np.where(
        (hash_uniform(seed + 26, tseed.astype(np.int64)) < 0.5)[:, None],
        np.float32([0.12, 0.12, 0.13]),
        np.float32([0.3, 0.09, 0.06]),
    )
    albedo = np.where(roof[:, None], roof_col * (0.8 + 0.4 * stain[:, None]), albedo)
    reflect = np.where(roof, 0.2, reflect)
    material[roof] = ROOF
    out.set(idx, material, albedo, reflect)


def _plain(material: int, noise_scale: float, amplitude: float, reflect_amp: float):
    def shade(scene, s, idx, fine, seed, out) -> None:
        prim = s.prim[idx]
        u, v = s.uv[idx, 0], s.uv[idx, 1]
        n = fbm(u * noise_scale, v * noise_scale, seed + 31 + material)
        albedo = scene.albedo[prim].astype(np.float32) * (1.0 - amplitude / 2 + amplitude * n)[:, None]
        reflect = scene.reflect[prim].astype(np.float32) * (1.0 - reflect_amp / 2 + reflect_amp * n)
        out.set(idx, material, albedo, reflect)

    return shade


def _wall(scene, s, idx, fine, seed, out) -> None:
    _plain(WALL, 0.5, 0.35, 0.2)(scene, s, idx, fine, seed, out)
    top = s.face[idx] == 5
    out.albedo[idx[top]] *= 1.15


def _foliage(scene, s, idx, fine, seed, out) -> None:
    prim = s.prim[idx]
    scale = np.maximum(scene.params[prim, 0], 1.0).astype(np.float32)
    p = s.point[idx] * scale[:, None]
    # the same field that cuts the holes of porous crowns (intersect.sphere_hole)
    clumps = fbm3(p[:, 0], p[:, 1], p[:, 2], seed + HOLE_SEED)
    leaves = value_noise3(p[:, 0] * 4.0, p[:, 1] * 4.0, p[:, 2] * 4.0, seed + 42)
    porosity = np.zeros(idx.size, np.float32)
    is_sphere = prim >= scene.sphere_offset
    porosity[is_sphere] = scene.spheres[prim[is_sphere] - scene.sphere_offset, 4]
    tone = (0.3 + 1.3 * clumps) * (1.0 + 1.5 * fine[idx] * (leaves - 0.5))
    tone = np.where(clumps < porosity + 0.12, tone * 0.4, tone)  # shaded rims around the holes
    tone = np.where(s.face[idx] == 4, tone * 0.5, tone)  # the inside of the crown
    albedo = scene.albedo[prim].astype(np.float32) * tone[:, None]
    reflect = scene.reflect[prim].astype(np.float32) * (0.7 + 0.6 * clumps)
    out.set(idx, LEAVES, albedo, reflect)


def _bark(scene, s, idx, fine, seed, out) -> None:
    prim = s.prim[idx]
    u, v = s.uv[idx, 0], s.uv[idx, 1]
    streak = value_noise(u * 12.0, v * 1.5, seed + 51)
    albedo = scene.albedo[prim].astype(np.float32) * (0.6 + 0.8 * streak)[:, None]
    out.set(idx, BARK, albedo, scene.reflect[prim].astype(np.float32) * (0.9 + 0.2 * streak))


def _sign(scene, s, idx, fine, seed, out) -> None:
    prim = s.prim[idx]
    facing = scene.params[prim, 0]
    h = box_half(scene, prim)
    u, v = s.uv[idx, 0], s.uv[idx, 1]
    front = s.face[idx] == np.where(facing > 0, 1, 0)
    border = (u < 0.05) | (u > 2 * h[:, 1] - 0.05) | (v < 0.05) | (v > 2 * h[:, 2] - 0.05)
    r = np.hypot(u - h[:, 1], v - h[:, 2])
    symbol = r < 0.45 * np.minimum(h[:, 1], h[:, 2])
    white = np.float32([0.78, 0.78, 0.76])
    face_col = np.where((border | symbol)[:, None], white, scene.albedo[prim].astype(np.float32))
    grey = np.float32([0.35, 0.35, 0.36])
    albedo = np.where(front[:, None], face_col, grey)
    reflect = np.where(front, scene.reflect[prim], 0.35).astype(np.float32)
    out.set(idx, np.where(front, SIGN, METAL).astype(np.uint8), albedo, reflect)


_SHADERS = {
    sc.KIND_GROUND: _ground,
    sc.KIND_SIDEWALK: _sidewalk,
    sc.KIND_BUILDING: _building,
    sc.KIND_WALL: _wall,
    sc.KIND_HEDGE: _foliage,
    sc.KIND_POLE: _plain(METAL, 1.0, 0.2, 0.1),
    sc.KIND_METAL_BOX: _plain(METAL, 1.0, 0.2, 0.1),
    sc.KIND_SIGN: _sign,
    sc.KIND_TRUNK: _bark,
    sc.KIND_CANOPY: _foliage,
    sc.KIND_CAR_BODY: car_body,
    sc.KIND_CAR_CABIN: car_cabin,
    sc.KIND_WHEEL: wheel,
    sc.KIND_PERSON: person,
    sc.KIND_HEAD: head,
    sc.KIND_CLUTTER: _plain(METAL, 1.5, 0.3, 0.2),
}


def appearance(scene: Scene, surf: Surface, fine: np.ndarray) -> Appearance:
    """Material, albedo and reflectivity at every hit point.

    Args:
        scene: the scene the hits belong to.
        surf: the hit points (:func:`~dxq_lightning.data.synthetic.raycast.surface`).
        fine: ``(M,)`` weight in ``[0, 1]`` of fine texture detail (fade it out where a
            sample covers a large patch, which would alias).

    Returns:
        :class:`Appearance`.
    """
    out = ShadeBuffer(len(surf.prim))
    kinds = scene.kind[surf.prim]
    seed = scene.texture_seed
    for kind, shader in _SHADERS.items():
        idx = np.flatnonzero(kinds == kind)
        if idx.size:
            shader(scene, surf, idx, fine.astype(np.float32), seed, out)
    np.clip(out.reflect, 0.0, 1.0, out=out.reflect)
    np.clip(out.albedo, 0.0, 1.0, out=out.albedo)
    return Appearance(out.material, out.albedo, out.reflect, out.interior, out.mirror)

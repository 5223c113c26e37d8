"""The camera image: one ray per pixel, Lambertian shading, sun shadows, sky, sensor effects.

Radiance of a surface point is ``albedo * (sun * max(0, n.s) * lit + ambient * (0.55 +
0.45 n_z))`` (hemispherical sky light: upward faces get more); glass adds a reflection
of its surroundings (Schlick's Fresnel term); distant points fade into the horizon haze.
``lit`` comes from a shadow map cast from the sun over the visible part of the scene
(4-tap filtered, so shadow edges are soft). Misses show a sky gradient with clouds and a
sun glow.

The sensor then applies an auto-exposure with a random bias, a white-balance error,
vignetting, a slight highlight roll-off, sRGB gamma and an S-shaped contrast curve, a
slight optical blur and read + shot noise, and quantises to 8 bits.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np

from dxq_lightning.data.synthetic import materials as mat
from dxq_lightning.data.synthetic.noise import fbm
from dxq_lightning.data.synthetic.raycast import OrthoGrid, PinholeGrid, cast, dot, surface
from dxq_lightning.data.synthetic.scene import Scene

SHADOW_RANGE = 90.0
"""Shadows are computed for visible points up to this distance (metres)."""

EXPOSURE_KEY = 0.09
"""Auto-exposure maps the median non-sky radiance to this linear value (before its random bias)."""
GAMMA = 2.2
CONTRAST = 1.35
BLUR_SIGMA = 0.45
"""Optical blur in pixels (a single ray per pixel is sharper than a real lens)."""


CAMERA_IMAGES = ("photo", "depth")
"""What the camera image shows: the rendered photograph, or the camera's own depth (a diagnostic)."""


def depth_shaded_image(depth: np.ndarray) -> np.ndarray:
    """The camera's depth as a grey image: a diagnostic stand-in for the photograph.

    Grey level ``min(1, sqrt(2 m / z))`` (1 up to 2 m, 0.5 at 8 m, 0.2 at 50 m), black on the sky.
    With it the network matches depth against depth, the easiest case there is: a model that
    does not learn a flow component even then is not held back by the cross-modal gap.

    Args:
        depth: ``(H, W)`` camera-frame z in metres, 0 on the sky.

    Returns:
        ``(H, W, 3)`` uint8, the three channels equal.
    """
    grey = np.where(depth > 0, np.sqrt(2.0 / np.maximum(depth, 1e-6)), 0.0)
    grey_u8 = np.round(np.clip(grey, 0.0, 1.0) * 255.0).astype(np.uint8)
    return np.repeat(grey_u8[..., None], 3, axis=2)


@dataclass
class CameraRender:
    """A rendered image with its ground truth.

    Attributes:
        image: ``(H, W, 3)`` uint8 RGB.
        depth: ``(H, W)`` float32 camera-frame z of the surface seen at each pixel centre, 0 on the sky.
        prim: ``(H, W)`` int32 primitive seen at each pixel, -1 on the sky.
        material: ``(H, W)`` uint8 material id (:mod:`materials`), 0 on the sky.
    """

    image: np.ndarray
    depth: np.ndarray
    prim: np.ndarray
    material: np.ndarray


def _shadow_grid(scene: Scene, points: np.ndarray, max_rays: int) -> OrthoGrid | None:
    s = scene.light.sun_dir
    if s[2] < 0.05 or len(points) == 0 or not np.any(scene.light.sun_rgb > 0):
        return None
    e_u = np.cross(s, [0.0, 0.0, 1.0])
    e_u /= np.linalg.norm(e_u)
    e_v = np.cross(s, e_u)
    a, b = dot(points, e_u), dot(points, e_v)
    a0, a1, b0, b1 = a.min() - 1.0, a.max() + 1.0, b.min() - 1.0, b.max() + 1.0
    texel = max(math.sqrt((a1 - a0) * (b1 - b0) / max_rays), 0.03)
    shape = (math.ceil((b1 - b0) / texel), math.ceil((a1 - a0) / texel))
    corner = 400.0 * s + a0 * e_u + b0 * e_v  # beyond every object of the scene
    return OrthoGrid(s, corner, e_u, e_v, texel, shape)


def _lit_fraction(
    grid: OrthoGrid, depth_map: np.ndarray, points: np.ndarray, normals: np.ndarray
) -> np.ndarray:
    """Filtered shadow-map test; normal offset + bias keep surfaces from shadowing themselves."""
    rows, cols = grid.shape
    col, row, depth = grid.coords(points + normals * (1.5 * grid.texel))
    c0, r0 = np.floor(col).astype(np.int64), np.floor(row).astype(np.int64)
    fc, fr = (col - c0).astype(np.float32), (row - r0).astype(np.float32)
    lit = np.zeros(len(points), np.float32)
    bias = 0.05 + 0.5 * grid.texel
    for dr, dc, w in (
        (0, 0, (1 - fr) * (1 - fc)),
        (0, 1, (1 - fr) * fc),
        (1, 0, fr * (1 - fc)),
        (1, 1, fr * fc),
    ):
        rr, cc = np.clip(r0 + dr, 0, rows - 1), np.clip(c0 + dc, 0, cols - 1)
        occluder = depth_map[rr, cc]
        lit += w * (depth <= occluder + bias)
    return lit


def _sky(scene: Scene, dirs: np.ndarray) -> np.ndarray:
    """Sky radiance ``(M, 3)`` for world directions ``(3, M)``."""
    light = scene.light
    up = np.clip(dirs[2], 0.0, 1.0)
    mix = np.sqrt(up)[:, None]
    sky = light.sky_horizon[None] * (1 - mix) + light.sky_zenith[None] * mix
    # clouds on a plane 1 km up, thinning towards the horizon
    h = np.maximum(dirs[2], 0.02)
    cx, cy = dirs[0] / h * 1.5, dirs[1] / h * 1.5
    cover = fbm(cx, cy, scene.texture_seed + 91, octaves=3)
    amount = np.clip((cover - (1.0 - light.clouds)) * 2.5, 0.0, 1.0) * np.clip(dirs[2] * 8.0, 0.0, 1.0)
    cloud = light.sky_horizon.mean() * 1.15 * (0.75 + 0.35 * cover)
    sky = sky * (1 - amount[:, None]) + cloud[:, None] * amount[:, None]
    glow = np.clip(dot(dirs.T, light.sun_dir), 0.0, 1.0) ** 200
    return (sky + glow[:, None] * light.sun_rgb[None] * 2.0).astype(np.float32)


def render_camera(
    scene: Scene,
    K: np.ndarray,
    T_world_cam: np.ndarray,
    image_size: tuple[int, int],
    rng: np.random.Generator,
    shadows: bool = True,
) -> CameraRender:
    """Render the camera image of ``scene``.

    Args:
        scene: the world.
        K: ``(3, 3)`` intrinsics.
        T_world_cam: ``(4, 4)`` camera pose in the world (camera x right, y down, z forward).
        image_size: ``(H, W)``.
        rng: source of the sensor effects (exposure, white balance, noise).
        shadows: cast sun shadows (about a third of the render time).

    Returns:
        :class:`CameraRender`.
    """
    H, W = image_size
    grid = PinholeGrid(K, T_world_cam[:3, :3], T_world_cam[:3, 3], (H, W))
    hits = cast(scene, grid)
    surf = surface(scene, grid, hits)
    d = grid.dirs[:, surf.rays]
    cos_view = np.abs(np.sum(surf.normal.T * d, axis=0))
    footprint = surf.t / K[0, 0] / np.maximum(cos_view, 0.1)
    # fine detail fades where one pixel covers more than a few cm (it would alias), but
    # not completely: real images keep some high-frequency texture everywhere
    fine = np.clip(0.05 / np.maximum(footprint, 1e-6), 0.3, 1.0)
    app = mat.appearance(scene, surf, fine)

    light = scene.light
    n = surf.normal
    cos_sun = np.clip(dot(n, light.sun_dir.astype(np.float32)), 0.0, None)
    lit = np.ones(len(surf.rays), np.float32)
    if shadows:
        near = np.flatnonzero((surf.t < SHADOW_RANGE) & (cos_sun > 0))
        sgrid = _shadow_grid(scene, surf.point[near].astype(np.float64), max(H * W // 3, 8192))
        if sgrid is not None:
            smap = cast(scene, sgrid, ground=False).t.reshape(sgrid.shape)
            lit[near] = _lit_fraction(sgrid, smap, surf.point[near], n[near])
    irradiance = light.sun_rgb[None] * (cos_sun * lit)[:, None] + light.ambient_rgb[None] * (
        0.55 + 0.45 * n[:, 2:3]
    )
    radiance = app.albedo * irradiance.astype(np.float32)
    # glass mirrors its surroundings, strongly at grazing view (Schlick's Fresnel term)
    glass = np.flatnonzero(app.mirror > 0)
    fresnel = 0.04 + 0.96 * (1.0 - cos_view[glass]) ** 5
    radiance[glass] += (fresnel * app.mirror[glass])[:, None] * light.sky_horizon[None].astype(np.float32)
    haze = 1.0 - np.exp(-surf.t / light.haze)
    radiance = radiance * (1 - haze[:, None]) + light.sky_horizon[None] * haze[:, None]

    image = np.empty((H * W, 3), np.float32)
    miss = np.flatnonzero(hits.prim < 0)
    image[miss] = _sky(scene, grid.dirs[:, miss])
    image[surf.rays] = radiance

    # sensor: exposure, white balance, vignetting, roll-off, gamma, blur, noise
    lum = dot(image, np.float32([0.2126, 0.7152, 0.0722]))
    key = np.median(lum[surf.rays]) if surf.rays.size else np.median(lum)
    exposure = (
        EXPOSURE_KEY / max(float(key), 1e-4) * math.exp(float(np.clip(rng.normal(0.0, 0.25), -0.6, 0.6)))
    )
    balance = 1.0 + np.clip(rng.normal(0.0, 0.03, 3), -0.08, 0.08)
    image = image.reshape(H, W, 3) * np.float32(exposure) * balance.astype(np.float32)
    yy, xx = np.meshgrid(
        np.linspace(-1, 1, H, dtype=np.float32), np.linspace(-1, 1, W, dtype=np.float32), indexing="ij"
    )
    image *= (1.0 - 0.22 * (xx * xx * 0.8 + yy * yy * 0.2))[..., None]
    image = image / (1.0 + 0.1 * image)  # a slight highlight roll-off; bright walls still clip
    image = np.clip(image * 1.1, 0.0, 1.0) ** np.float32(1 / GAMMA)
    image = np.clip(0.5 + CONTRAST * (image - 0.5), 0.0, 1.0)  # a camera's S-shaped response
    image = cv2.GaussianBlur(image, (0, 0), sigmaX=BLUR_SIGMA)
    sigma = 1.2 / 255 + 0.012 * np.sqrt(image)
    image = image + sigma * rng.standard_normal((H, W, 3), dtype=np.float32)
    image_u8 = np.clip(np.round(image * 255.0), 0, 255).astype(np.uint8)

    depth = np.zeros(H * W, np.float32)
    ray_dirs_cam_z = dot(grid.dirs[:, surf.rays].T, grid.optical_axis.astype(np.float32))
    depth[surf.rays] = surf.t * ray_dirs_cam_z
    prim = hits.prim.reshape(H, W)
    material = np.zeros(H * W, np.uint8)
    material[surf.rays] = app.material
    return CameraRender(image_u8, depth.reshape(H, W), prim, material.reshape(H, W))

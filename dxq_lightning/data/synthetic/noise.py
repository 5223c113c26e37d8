"""Counter-based hashing and value noise: randomness that is a pure function of its inputs.

Textures and LiDAR noise are functions of (seed, integer coordinates), not draws from a
stateful generator, so a surface point looks the same to the camera and to the LiDAR,
and a LiDAR ray gets the same noise whether the full scan or only the camera-view part
is cast. Everything is vectorised NumPy on integer arithmetic that wraps identically on
every platform (byte-identical frames).
"""

from __future__ import annotations

import numpy as np

_MASK32 = 0xFFFFFFFF
_MULTIPLIERS = (0x85EBCA77, 0xC2B2AE3D, 0x27D4EB2F, 0x165667B1, 0x9E3779B1)


def _u32(x) -> np.ndarray:
    """Any integer array -> uint32, wrapping modulo 2**32 (well defined for negatives)."""
    return (np.asarray(x).astype(np.int64) & _MASK32).astype(np.uint32)


def hash_u32(seed: int, *coords) -> np.ndarray:
    """Mix a seed and integer coordinate arrays (broadcast together) into uint32 hashes."""
    h = np.full(np.broadcast_shapes(*(np.shape(c) for c in coords)), seed & _MASK32, np.uint32)
    for i, c in enumerate(coords):
        h ^= _u32(c) * np.uint32(_MULTIPLIERS[i % len(_MULTIPLIERS)])
        h = (h << np.uint32(13)) | (h >> np.uint32(19))
        h = h * np.uint32(5) + np.uint32(0xE6546B64)
    # murmur3 finaliser: good avalanche, so neighbouring coordinates are uncorrelated
    h ^= h >> np.uint32(16)
    h *= np.uint32(0x85EBCA6B)
    h ^= h >> np.uint32(13)
    h *= np.uint32(0xC2B2AE35)
    h ^= h >> np.uint32(16)
    return h


def hash_uniform(seed: int, *coords) -> np.ndarray:
    """Uniform float32 in ``[0, 1)`` per coordinate tuple."""
    return (hash_u32(seed, *coords) >> np.uint32(8)).astype(np.float32) * np.float32(2.0**-24)


def hash_normal(seed: int, *coords) -> np.ndarray:
    """Standard normal float32 per coordinate tuple (Box-Muller on two hashed uniforms)."""
    u1 = hash_uniform(seed, *coords, 1) + np.float32(2.0**-25)
    u2 = hash_uniform(seed, *coords, 2)
    return (np.sqrt(-2.0 * np.log(u1)) * np.cos(np.float32(2.0 * np.pi) * u2)).astype(np.float32)


def value_noise(x: np.ndarray, y: np.ndarray, seed: int) -> np.ndarray:
    """2D value noise in ``[0, 1)``: hashed lattice values, smoothstep-interpolated.

    Args:
        x, y: float arrays of the same shape (lattice spacing 1).
        seed: selects an independent noise field.

    Returns:
        float32 array of the same shape.
    """
    xf = np.floor(x)
    yf = np.floor(y)
    fx = (x - xf).astype(np.float32)
    fy = (y - yf).astype(np.float32)
    xi = xf.astype(np.int64)
    yi = yf.astype(np.int64)
    sx = fx * fx * (3.0 - 2.0 * fx)
    sy = fy * fy * (3.0 - 2.0 * fy)
    v00 = hash_uniform(seed, xi, yi)
    v10 = hash_uniform(seed, xi + 1, yi)
    v01 = hash_uniform(seed, xi, yi + 1)
    v11 = hash_uniform(seed, xi + 1, yi + 1)
    a = v00 + sx * (v10 - v00)
    b = v01 + sx * (v11 - v01)
    return (a + sy * (b - a)).astype(np.float32)


def fbm(x: np.ndarray, y: np.ndarray, seed: int, octaves: int = 2) -> np.ndarray:
    """Fractal sum of :func:`value_noise` octaves (frequency x2, amplitude x0.5), in ``[0, 1)``."""
    total = np.zeros(np.shape(x), dtype=np.float32)
    amplitude, norm, scale = 1.0, 0.0, 1.0
    for octave in range(octaves):
        total += np.float32(amplitude) * value_noise(x * scale, y * scale, seed + 7919 * octave)
        norm += amplitude
        amplitude *= 0.5
        scale *= 2.0
    return total / np.float32(norm)


def value_noise3(x: np.ndarray, y: np.ndarray, z: np.ndarray, seed: int) -> np.ndarray:
    """3D value noise in ``[0, 1)`` (trilinear, smoothstep): seamless on curved surfaces."""
    cells = [np.floor(c) for c in (x, y, z)]
    f = [(c - cf).astype(np.float32) for c, cf in zip((x, y, z), cells)]
    s = [t * t * (3.0 - 2.0 * t) for t in f]
    xi, yi, zi = (c.astype(np.int64) for c in cells)
    corner = {
        (a, b, c): hash_uniform(seed, xi + a, yi + b, zi + c) for a in (0, 1) for b in (0, 1) for c in (0, 1)
    }
    x00 = corner[0, 0, 0] + s[0] * (corner[1, 0, 0] - corner[0, 0, 0])
    x10 = corner[0, 1, 0] + s[0] * (corner[1, 1, 0] - corner[0, 1, 0])
    x01 = corner[0, 0, 1] + s[0] * (corner[1, 0, 1] - corner[0, 0, 1])
    x11 = corner[0, 1, 1] + s[0] * (corner[1, 1, 1] - corner[0, 1, 1])
    y0 = x00 + s[1] * (x10 - x00)
    y1 = x01 + s[1] * (x11 - x01)
    return (y0 + s[2] * (y1 - y0)).astype(np.float32)


def fbm3(x: np.ndarray, y: np.ndarray, z: np.ndarray, seed: int, octaves: int = 2) -> np.ndarray:
    """Fractal sum of :func:`value_noise3` octaves, in ``[0, 1)``."""
    total = np.zeros(np.shape(x), dtype=np.float32)
    amplitude, norm, scale = 1.0, 0.0, 1.0
    for octave in range(octaves):
        total += np.float32(amplitude) * value_noise3(x * scale, y * scale, z * scale, seed + 7919 * octave)
        norm += amplitude
        amplitude *= 0.5
        scale *= 2.0
    return total / np.float32(norm)

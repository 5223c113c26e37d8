"""Time the procedural street-scene generator on one core, against two peers.

Two settings, median seconds per frame over ``--frames`` frames (frames 0.. of seed 0):

- ``375x1242 full``: a KITTI-size image and a full 360-degree HDL-64E-like scan
  (goal: <= 2 s per frame on one core);
- ``128x416 fov``: a small image and the camera-view part of the scan (goal: <= 0.3 s).

Peers, in the same run, on the same scenes and rays:

- ``brute-force``: the vectorised caster without culling (every ray against every
  primitive, a NumPy pass per primitive), on all the frame's camera + LiDAR rays;
- ``per-ray loop``: a plain Python loop over rays and primitives (the naive way),
  timed on ``--loop-rays`` rays and extrapolated to all of them.

Both peers only cast rays (no shading, textures, shadows or noise), so the ratios
understate what culling and vectorisation save on a whole frame.

    python benchmarks/bench_synthetic.py [--frames 5] [--loop-rays 300]
"""

from __future__ import annotations

import os

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "NUMEXPR_NUM_THREADS"):
    os.environ[_var] = "1"  # one core, set before NumPy is imported

import argparse
import math
import platform
import statistics
import time

import cv2
import numpy as np

from dxq_lightning.data.synthetic import generate_sample
from dxq_lightning.data.synthetic.generator import _rigid_inverse
from dxq_lightning.data.synthetic.lidar import (
    AZIMUTH_STEPS,
    BEAM_AZIMUTH_OFFSETS,
    BEAM_ELEVATIONS,
    camera_view_rays,
)
from dxq_lightning.data.synthetic.raycast import (
    T_MIN,
    PinholeGrid,
    SphericalGrid,
    cast_brute_force,
)

cv2.setNumThreads(1)

SETTINGS = [("375x1242 full", (375, 1242), "full"), ("128x416 fov", (128, 416), "fov")]


def _sensor_rays(sample, size, scan):
    """The camera grid and the LiDAR grid the generator casts for this frame."""
    scene, f = sample.scene, sample.frame
    T_world_cam = scene.T_world_lidar @ _rigid_inverse(f.T_cam_lidar)
    camera = PinholeGrid(f.K, T_world_cam[:3, :3], T_world_cam[:3, 3], size)
    if scan == "full":
        beams, start, cols = np.arange(64), 0, AZIMUTH_STEPS
    else:
        beams, start, cols, _ = camera_view_rays(f.K, f.T_cam_lidar, size)
    lidar = SphericalGrid(
        BEAM_ELEVATIONS[beams],
        BEAM_AZIMUTH_OFFSETS[beams],
        2 * math.pi / AZIMUTH_STEPS,
        AZIMUTH_STEPS,
        start,
        cols,
        scene.T_world_lidar,
    )
    return camera, lidar


def _loop_cast(scene, origin, dirs) -> list[float]:
    """The naive caster: Python floats, one ray and one primitive at a time."""
    out = []
    boxes = scene.boxes.tolist()
    cyls = scene.cylinders.tolist()
    sphs = scene.spheres.tolist()
    ox, oy, oz = (float(v) for v in origin)
    for dx, dy, dz in dirs.T.tolist():
        best = -oz / dz if dz < -1e-9 else math.inf
        for cx, cy, cz, hx, hy, hz, yaw in boxes:
            c, s = math.cos(yaw), math.sin(yaw)
            qx, qy, qz = ox - cx, oy - cy, oz - cz
            lo, hi = -math.inf, math.inf
            for q, d, h in (
                (c * qx + s * qy, c * dx + s * dy, hx),
                (-s * qx + c * qy, -s * dx + c * dy, hy),
                (qz, dz, hz),
            ):
                if abs(d) < 1e-12:
                    if abs(q) > h:
                        lo = math.inf
                    continue
                t1, t2 = (-h - q) / d, (h - q) / d
                lo, hi = max(lo, min(t1, t2)), min(hi, max(t1, t2))
            if lo <= hi and T_MIN < lo < best:
                best = lo
        for cx, cy, z0, z1, r in cyls:
            qx, qy = ox - cx, oy - cy
            a = dx * dx + dy * dy
            b = qx * dx + qy * dy
            disc = b * b - a * (qx * qx + qy * qy - r * r)
            if disc >= 0 and a > 1e-12:
                t = (-b - math.sqrt(disc)) / a
                if T_MIN < t < best and z0 <= oz + t * dz <= z1:
                    best = t
        for cx, cy, cz, r, _porosity, _scale in sphs:
            qx, qy, qz = ox - cx, oy - cy, oz - cz
            b = qx * dx + qy * dy + qz * dz
            disc = b * b - (qx * qx + qy * qy + qz * qz - r * r)
            if disc >= 0:
                t = -b - math.sqrt(disc)
                if T_MIN < t < best:
                    best = t
        out.append(best)
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--frames", type=int, default=5)
    parser.add_argument("--loop-rays", type=int, default=300)
    args = parser.parse_args()
    print(
        f"machine: {platform.processor() or platform.machine()}, {os.cpu_count()} cores visible, "
        f"1 thread (OMP/OPENBLAS/MKL/cv2), numpy {np.__version__}"
    )
    generate_sample(0, 0, (128, 416), "fov")  # warm caches and imports
    print(
        f"{'setting':<15} {'frame [s]':>10} {'points':>8} {'rays':>8} {'brute [s]':>10} {'loop [s]':>10} "
        f"{'brute/gen':>10} {'loop/gen':>9}"
    )
    for name, size, scan in SETTINGS:
        gen, brute, loop, points, rays = [], [], [], [], []
        for index in range(args.frames):
            t0 = time.perf_counter()
            sample = generate_sample(0, index, size, scan)
            gen.append(time.perf_counter() - t0)
            points.append(len(sample.frame.points))
            camera, lidar = _sensor_rays(sample, size, scan)
            n_rays = camera.num_rays + lidar.num_rays
            rays.append(n_rays)
            t0 = time.perf_counter()
            for grid in (camera, lidar):
                cast_brute_force(sample.scene, grid.origin, grid.dirs)
            brute.append(time.perf_counter() - t0)
            rng = np.random.default_rng(index)
            pick = rng.choice(camera.num_rays, size=args.loop_rays, replace=False)
            t0 = time.perf_counter()
            _loop_cast(sample.scene, camera.origin, camera.dirs[:, pick].astype(np.float64))
            loop.append((time.perf_counter() - t0) / args.loop_rays * n_rays)
        g, b, lp = statistics.median(gen), statistics.median(brute), statistics.median(loop)
        print(
            f"{name:<15} {g:>10.3f} {int(statistics.median(points)):>8d} {int(statistics.median(rays)):>8d} "
            f"{b:>10.3f} {lp:>10.1f} {b / g:>10.1f} {lp / g:>9.0f}"
        )


if __name__ == "__main__":
    main()

"""Procedural street scenes, ray casting: intersections against closed forms, porous spheres
against a float64 reference, and the culled caster against the brute-force one on every ray grid."""

from __future__ import annotations

import math

import numpy as np
import pytest

from dxq_lightning.data.synthetic import generate_sample
from dxq_lightning.data.synthetic.lidar import AZIMUTH_STEPS, BEAM_AZIMUTH_OFFSETS, BEAM_ELEVATIONS
from dxq_lightning.data.synthetic.raycast import (
    OrthoGrid,
    PinholeGrid,
    SphericalGrid,
    cast,
    cast_brute_force,
    sphere_hole,
    surface,
)
from dxq_lightning.data.synthetic.rig import AXES_CAM_FROM_LIDAR
from dxq_lightning.data.synthetic.scene import Lighting, Road, Scene

SMALL = (64, 208)


def _scene(boxes=(), cylinders=(), spheres=()) -> Scene:
    boxes = np.array(boxes, float).reshape(-1, 7)
    cylinders = np.array(cylinders, float).reshape(-1, 5)
    spheres = np.array(spheres, float).reshape(-1, 6)
    P = 1 + len(boxes) + len(cylinders) + len(spheres)
    road = Road(
        -5,
        5,
        np.zeros((0, 5)),
        np.zeros(0, bool),
        np.zeros((0, 3)),
        np.zeros(2, int),
        np.full(3, 0.1),
        0.2,
        3.5,
        -3.5,
    )
    light = Lighting(np.array([0, 0, 1.0]), np.ones(3), np.ones(3), np.ones(3), np.ones(3), 0.0, 1000.0)
    return Scene(
        boxes,
        cylinders,
        spheres,
        np.zeros(P, int),
        np.full((P, 3), 0.5),
        np.full(P, 0.3),
        np.zeros((P, 8)),
        road,
        light,
        np.eye(4),
        0,
    )


def _unit(*v):
    v = np.array(v, float)
    return v / np.linalg.norm(v)


def test_intersections_match_closed_forms():
    half_pi = math.pi / 2
    scene = _scene(
        boxes=[[10, 0, 1, 1, 2, 1, 0.0], [0, -10, 1, 1, 2, 1, half_pi]],
        cylinders=[[0, 5, 0, 3, 0.5]],
        spheres=[[0, 0, 10, 2, 0, 1]],
    )
    origins = np.array([[0, 0, 1], [0, 0, 1], [0, 0, 1], [0, 5, 10], [0, 0, 0.5], [0, 0, 1.73]], float).T
    dirs = np.stack(
        [_unit(1, 0, 0), _unit(0, -1, 0), _unit(0, 1, 0), _unit(0, 0, -1), _unit(0, 0, 1), _unit(1, 0.3, -1)],
        axis=1,
    )
    hits = cast_brute_force(scene, origins, dirs)
    # box front face at x = 9; the yawed box's half size 2 now lies along x, so its +y face is at
    # y = -9; the cylinder side at y = 4.5; its top cap from above; the sphere from below; the ground
    expected_t = [9.0, 9.0, 4.5, 7.0, 7.5, 1.73 / math.sin(math.atan2(1, math.hypot(1, 0.3)))]
    np.testing.assert_allclose(hits.t, expected_t, rtol=1e-6)
    np.testing.assert_array_equal(hits.prim, [1, 2, 3, 3, 4, 0])

    class _Rays:  # a grid-like holder for surface()
        pass

    rays = _Rays()
    rays.dirs, rays.origin = dirs.astype(np.float32), origins.astype(np.float32)
    rays.origins_of = lambda idx: rays.origin[:, idx]
    surf = surface(scene, rays, hits)
    np.testing.assert_allclose(
        surf.normal, [[-1, 0, 0], [0, 1, 0], [0, -1, 0], [0, 0, 1], [0, 0, -1], [0, 0, 1]], atol=1e-6
    )
    np.testing.assert_array_equal(surf.face, [0, 1, 0, 5, 5, 5])  # the yawed box: local +x is world +y


def test_porous_sphere_lets_rays_through_its_holes():
    centre, r = np.array([0.0, 0.0, 0.0]), 3.0
    scene = _scene(spheres=[[*centre, r, 0.45, 2.0]])
    rng = np.random.default_rng(0)
    n = 2000
    origins = rng.normal(size=(3, n))
    origins = origins / np.linalg.norm(origins, axis=0) * 10.0
    target = rng.uniform(-1.5, 1.5, size=(3, n))  # aim inside the sphere: every ray crosses it
    dirs = target - origins
    dirs /= np.linalg.norm(dirs, axis=0)
    hits = cast_brute_force(scene, origins, dirs, ground=False)
    # reference: both crossing points of every line with the sphere, in float64
    b = np.sum(origins * dirs, axis=0)
    root = np.sqrt(b * b - (np.sum(origins**2, axis=0) - r * r))
    t_in, t_out = -b - root, -b + root
    params = np.repeat(scene.spheres.T.astype(np.float32), n, axis=1)
    hole_in = sphere_hole((origins + dirs * t_in).astype(np.float32), params, scene.texture_seed)
    hole_out = sphere_hole((origins + dirs * t_out).astype(np.float32), params, scene.texture_seed)
    expected = np.where(~hole_in, t_in, np.where(~hole_out, t_out, np.inf))
    agree = np.isclose(hits.t, expected, rtol=1e-5) | (np.isinf(hits.t) & np.isinf(expected))
    assert agree.mean() > 0.995  # float32 vs float64 at hole borders
    assert 0.1 < hole_in.mean() < 0.6 and np.isinf(hits.t).any()


@pytest.fixture(scope="module")
def small_sample():
    return generate_sample(3, 5, SMALL, "full")


def test_culled_casting_equals_brute_force_on_every_grid(small_sample):
    scene = small_sample.scene
    T = scene.T_world_lidar
    R_world_cam = T[:3, :3] @ AXES_CAM_FROM_LIDAR.T
    grids = [
        PinholeGrid(small_sample.frame.K, R_world_cam, T[:3, 3], SMALL),
        SphericalGrid(
            BEAM_ELEVATIONS,
            BEAM_AZIMUTH_OFFSETS,
            2 * math.pi / AZIMUTH_STEPS,
            AZIMUTH_STEPS,
            0,
            AZIMUTH_STEPS,
            T,
        ),
        SphericalGrid(
            BEAM_ELEVATIONS[10:40],
            BEAM_AZIMUTH_OFFSETS[10:40],
            2 * math.pi / AZIMUTH_STEPS,
            AZIMUTH_STEPS,
            AZIMUTH_STEPS - 200,
            500,
            T,
        ),  # a wrapping partial turn
        OrthoGrid(
            _unit(0.3, 0.2, 1.0),
            _unit(0.3, 0.2, 1.0) * 300 - [60, 40, 0],
            _unit(1, 0, -0.3),
            np.cross(_unit(0.3, 0.2, 1.0), _unit(1, 0, -0.3)),
            0.5,
            (160, 240),
        ),
    ]
    rng = np.random.default_rng(1)
    for grid in grids:
        fast = cast(scene, grid)
        rays = rng.choice(grid.num_rays, size=min(4000, grid.num_rays), replace=False)
        ref = cast_brute_force(scene, grid.origins_of(rays), grid.dirs[:, rays])
        np.testing.assert_array_equal(fast.t[rays], ref.t)
        assert np.mean(fast.prim[rays] == ref.prim) > 0.999  # exact ties may pick another primitive
        assert np.isfinite(ref.t).mean() > 0.3  # the test is not vacuous

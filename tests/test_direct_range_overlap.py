"""Range weighting, the fixed point set of a comparison and the grid's several starts, against closed forms.

The scene: two textured walls facing the rig, a near one (4 m) over most of the view and a far one
(30 m). The texture is painted so that the camera image is a function of the viewing direction only,
and the LiDAR intensity of a point is the texture where it lies, so at the true extrinsic both agree
exactly. With a lateral translation error ``t``, the yaw that re-aligns a wall at range ``Z`` is
``atan(t / Z)`` (the parallax), a different yaw for each wall: the closed-form reference.
"""

import math

import numpy as np
import pytest
import torch

from dxq_lightning.calibration.direct import JointObjective, prepare_view
from dxq_lightning.calibration.direct.objective import correction_matrix, range_weight
from dxq_lightning.calibration.direct.overlap import box_corners, in_view_throughout
from dxq_lightning.calibration.direct.refine import Stage, _grid_cells, _grid_starts
from dxq_lightning.data.frame import Frame
from dxq_lightning.geometry import project_points

# LiDAR x forward, y left, z up -> camera x right, y down, z forward; the two share an origin
T_CAM_LIDAR = np.array([[0.0, -1, 0, 0], [0, 0, -1, 0], [1, 0, 0, 0], [0, 0, 0, 1]])
K = np.array([[400.0, 0, 200], [0, 400, 100], [0, 0, 1]])
H, W = 200, 400
NEAR_M, FAR_M, EDGE_AZ_DEG = 4.0, 30.0, -10.0  # the near wall covers azimuths above -10 degrees
LATERAL_ERROR_M = 0.08


def texture(a: np.ndarray, b: np.ndarray, phase: float) -> np.ndarray:
    """Grey level in ``[0, 1]`` of the direction ratios ``a = y / x``, ``b = z / x``: several orientations."""
    value = np.full(np.shape(a), 0.5)
    for period_px, angle_deg in ((13.0, 10.0), (17.0, 70.0), (23.0, 130.0)):
        k = 2 * np.pi * K[0, 0] / period_px
        c, s = math.cos(math.radians(angle_deg)), math.sin(math.radians(angle_deg))
        value += 0.15 * np.sin(k * (c * a + s * b) + phase)
    return value


def two_walls() -> Frame:
    u, v = np.meshgrid(np.arange(W), np.arange(H))
    a, b = -(u - K[0, 2]) / K[0, 0], -(v - K[1, 2]) / K[1, 1]  # y / x and z / x of the pixel's ray
    near = a > math.tan(math.radians(EDGE_AZ_DEG))
    grey = np.where(near, texture(a, b, 0.0), texture(a, b, 1.7))
    image = np.repeat((grey * 255).round().astype(np.uint8)[..., None], 3, axis=2)
    az, el = np.meshgrid(np.deg2rad(np.arange(-25, 25.01, 0.2)), np.deg2rad(np.arange(-12, 12.01, 0.25)))
    az, el = az.ravel(), el.ravel()
    direction = np.column_stack([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)])
    on_near = az > math.radians(EDGE_AZ_DEG)
    points = direction * (np.where(on_near, NEAR_M, FAR_M) / direction[:, 0])[:, None]
    ratio_a, ratio_b = points[:, 1] / points[:, 0], points[:, 2] / points[:, 0]
    intensity = np.where(on_near, texture(ratio_a, ratio_b, 0.0), texture(ratio_a, ratio_b, 1.7))
    return Frame(image=image, points=np.column_stack([points, intensity]).astype(np.float32), K=K,
                 T_cam_lidar=T_CAM_LIDAR, frame_id="walls/0", camera="image_2")  # fmt: skip


@pytest.fixture(scope="module")
def walls_view():
    frame = two_walls()
    T_start = T_CAM_LIDAR.copy()
    T_start[:3, 3] = -T_CAM_LIDAR[:3, :3] @ [0.0, LATERAL_ERROR_M, 0.0]  # the LiDAR's origin off by 8 cm in y
    return prepare_view(frame, T_start, levels=1)


def best_yaw(view, range_m: float) -> float:
    objective = JointObjective([view], info_weight=0.0, gradient_weight=1.0, gradient_range_m=range_m)
    yaws = np.arange(-0.5, 2.01, 0.025)
    values = [objective(np.array([0, 0, 0, 0, 0, math.radians(y)])) for y in yaws]
    return float(yaws[int(np.argmin(values))])


def test_range_weight_is_min_of_one_and_range_ratio_squared():
    points = np.array([[3.0, 4.0, 0.0], [0.0, 0.0, 20.0], [30.0, 0.0, 0.0]])  # ranges 5, 20, 30
    np.testing.assert_allclose(range_weight(points, 20.0), [1 / 16, 1.0, 1.0])
    np.testing.assert_allclose(range_weight(points, 0.0), 1.0)


def test_range_weight_moves_the_yaw_minimum_to_the_far_walls_parallax(walls_view):
    near_parallax = math.degrees(math.atan(LATERAL_ERROR_M / NEAR_M))  # 1.15 degrees
    far_parallax = math.degrees(math.atan(LATERAL_ERROR_M / FAR_M))  # 0.15 degrees
    # every point counted the same: the near wall (most of the view) decides, a degree off
    assert abs(best_yaw(walls_view, 0.0) - near_parallax) <= 0.15
    # near points down-weighted by (r / 30 m)^2: the yaw error left is the far wall's parallax
    assert abs(best_yaw(walls_view, FAR_M) - far_parallax) <= 0.1


def test_box_corners_span_the_free_axes_only():
    corners = box_corners(np.arange(6.0), [0, 0.5, 0, 0, 0, 2.0])
    assert corners.shape == (5, 6)
    np.testing.assert_array_equal(corners[0], np.arange(6.0))
    expected = {(1 + dy, 5 + dyaw) for dy in (-0.5, 0.5) for dyaw in (-2.0, 2.0)}
    assert {(c[1], c[5]) for c in corners[1:]} == expected
    np.testing.assert_array_equal(corners[1:, [0, 2, 3, 4]], np.tile([0.0, 2, 3, 4], (4, 1)))


def test_in_view_throughout_matches_a_projection_loop(walls_view):
    poses = box_corners(np.zeros(6), [0.05, 0, 0, 0, math.radians(2), math.radians(3)])
    keep = in_view_throughout(walls_view, poses)
    # reference: geometry.project_points, one pose at a time
    points = torch.as_tensor(walls_view.points)[None]
    expected = np.ones(len(walls_view.points), dtype=bool)
    for p in poses:
        T = torch.as_tensor(walls_view.T_start @ correction_matrix(p))[None]
        uv, inv_depth, valid = project_points(points, T, torch.as_tensor(K)[None])
        u, v = uv[0, :, 0].numpy(), uv[0, :, 1].numpy()
        in_front = valid[0].numpy() & (inv_depth[0].numpy() < 1.0)  # beyond 1 m
        expected &= in_front & (u >= 0) & (u < W - 1) & (v >= 0) & (v < H - 1)
    np.testing.assert_array_equal(keep, expected)
    assert 0 < keep.sum() < len(keep)  # a 3-degree yaw box loses the image's left and right borders


def test_grid_starts_are_the_best_cells_that_are_not_neighbours():
    # two basins, at (+2, 0, 0) and (-2, 0, 0) grid steps; the deeper one first
    def objective(p):
        x = np.degrees(p[3:])
        return min(np.sum((x - [2, 0, 0]) ** 2), 0.5 + np.sum((x - [-2, 0, 0]) ** 2))

    cells = _grid_cells(Stage(0, 1, 0.01, 1.0, False, grid_deg=1.0, grid_steps=3), np.ones(6, bool))
    starts = _grid_starts(objective, np.zeros(6), cells, count=3)
    cells = [tuple(np.round(np.degrees(s[3:])).astype(int)) for s in starts]
    assert cells[0] == (2, 0, 0) and cells[1] == (-2, 0, 0)
    assert all(max(abs(a - b) for a, b in zip(c, d)) > 1 for i, c in enumerate(cells) for d in cells[:i])
    # brute-force reference for the third: the best cell not next to the first two
    grid = [(i, j, k) for i in range(-3, 4) for j in range(-3, 4) for k in range(-3, 4)]
    free = [c for c in grid if all(max(abs(a - b) for a, b in zip(c, d)) > 1 for d in cells[:2])]
    best = min(objective(np.radians([0, 0, 0, *c])) for c in free)
    assert objective(starts[2]) == pytest.approx(best) and cells[2] in free

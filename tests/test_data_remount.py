"""Virtual re-mounting (``data.remount_deg``): the warped image agrees with OpenCV's projection of the turned rig.

A bright spot on a known ray is found, after the warp, where ``cv2.projectPoints`` puts the same LiDAR
point under the turned extrinsic; the identity changes nothing; the training split turns ``T_gt`` by a
pure rotation within the range and the test split never does.
"""

import cv2
import numpy as np
import pytest
import torch
from test_data_dataset import K_KITTI, T_AXES, TinySource

from dxq_lightning.data.dataset import CalibrationDataset
from dxq_lightning.data.datamodule import DXQDataModule
from dxq_lightning.data.remount import camera_rotation, random_camera_rotation, remount


def spot_image(u: int, v: int, size=(375, 1242)) -> np.ndarray:
    image = np.zeros((*size, 3), dtype=np.uint8)
    image[v - 2 : v + 3, u - 2 : u + 3] = 255
    return image


def lidar_point_on_ray(u: float, v: float, depth: float, K: np.ndarray, T_cam_lidar: np.ndarray) -> np.ndarray:
    """``(3,)`` the LiDAR-frame point that projects to pixel ``(u, v)`` at ``depth`` metres."""
    p_cam = depth * np.linalg.solve(K, np.array([u, v, 1.0]))
    return (np.linalg.inv(T_cam_lidar) @ np.append(p_cam, 1.0))[:3]


def brightest(image: np.ndarray) -> np.ndarray:
    grey = image[..., 0].astype(np.float64)
    vs, us = np.nonzero(grey == grey.max())
    return np.array([us.mean(), vs.mean()])


@pytest.mark.parametrize("angles", [(4.0, -3.0, 5.0), (-2.0, 6.0, -7.5), (0.0, 0.0, 9.0)])
def test_the_spot_moves_where_opencv_projects_the_turned_rig(angles):
    u, v = 700, 150
    X = lidar_point_on_ray(u, v, 12.0, K_KITTI, T_AXES)
    warped, T_turned = remount(spot_image(u, v), K_KITTI, T_AXES, camera_rotation(*angles))
    rvec, _ = cv2.Rodrigues(T_turned[:3, :3])
    expected, _ = cv2.projectPoints(X[None], rvec, T_turned[:3, 3], K_KITTI, None)
    np.testing.assert_allclose(brightest(warped), expected.reshape(2), atol=1.0)
    # the turn is about the camera centre: the LiDAR origin's position in the camera is turned, not moved
    np.testing.assert_allclose(T_turned[:3, 3], camera_rotation(*angles) @ T_AXES[:3, 3], atol=1e-12)


def test_positive_pitch_turns_the_view_down_and_the_identity_changes_nothing():
    image = spot_image(621, 187)
    same, T_same = remount(image, K_KITTI, T_AXES, np.eye(3))
    assert np.array_equal(same, image) and np.array_equal(T_same, T_AXES)
    down, _ = remount(image, K_KITTI, T_AXES, camera_rotation(0.0, 3.0, 0.0))
    assert brightest(down)[1] < 187 - 30  # what was ahead now appears higher in the image
    assert not down[-5:].any()  # the turned camera sees below the original image: black there


def test_random_rotations_stay_within_the_range_and_are_rotations():
    g = torch.Generator().manual_seed(0)
    for _ in range(50):
        R = random_camera_rotation((2.0, 4.0, 6.0), generator=g)
        np.testing.assert_allclose(R @ R.T, np.eye(3), atol=1e-12)
        assert np.linalg.det(R) == pytest.approx(1.0)
        angle = np.degrees(np.arccos(np.clip((np.trace(R) - 1) / 2, -1, 1)))
        assert angle <= np.sqrt(2.0**2 + 4.0**2 + 6.0**2) + 1e-9


def test_training_samples_are_turned_by_a_pure_rotation_and_test_samples_never():
    source = TinySource(n=2)
    train = CalibrationDataset(source, image_size=(128, 416), split="train", remount_deg=(3.0, 3.0, 3.0))
    test = CalibrationDataset(source, image_size=(128, 416), split="test", remount_deg=(3.0, 3.0, 3.0))
    torch.manual_seed(0)
    sample = train[0]
    turn = sample["T_gt"].numpy() @ np.linalg.inv(T_AXES)
    np.testing.assert_allclose(turn[:3, 3], 0.0, atol=1e-12)  # no translation: a turn about the camera centre
    np.testing.assert_allclose(turn[:3, :3] @ turn[:3, :3].T, np.eye(3), atol=1e-12)
    assert 0.01 < np.degrees(np.arccos((np.trace(turn[:3, :3]) - 1) / 2)) <= np.sqrt(27.0)
    np.testing.assert_allclose(sample["T_init"].numpy(), (sample["T_gt"] @ torch.linalg.inv(sample["dT"])).numpy())
    assert np.array_equal(test[0]["T_gt"].numpy(), T_AXES)


def test_the_datamodule_names_a_bad_range():
    with pytest.raises(ValueError, match="data.remount_deg: at most 20 degrees"):
        DXQDataModule(remount_deg=30.0)
    with pytest.raises(ValueError, match="data.remount_deg"):
        DXQDataModule(remount_deg=[1.0, 2.0])

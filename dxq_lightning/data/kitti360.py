"""KITTI-360 perspective cameras and Velodyne scans, read in the official layout.

Same policies as :mod:`dxq_lightning.data.kitti`: lazy per index, frames are the stems
with both a scan and a rectified image (others skipped with one warning), bad files
raise :class:`~dxq_lightning.data.errors.DataError`, frames with no point inside the
image are still returned.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from dxq_lightning.data.errors import DataError
from dxq_lightning.data.io import (
    PairedFrameReader,
    as_rigid_transform,
    calib_values,
    check_image_size,
    homogeneous,
    list_stems,
    pair_by_stem,
    read_calib_text,
    read_matrix_text,
    require_dir,
    split_projection,
)

KITTI360_CAMERAS = ("image_00", "image_01")
"""The perspective (pinhole) cameras; the fisheye image_02/03 are not supported."""


def kitti360_sequence_name(sequence: str | int) -> str:
    """Full drive folder name: ``"0000"`` or ``0`` -> ``"2013_05_28_drive_0000_sync"``.

    Anything that is not a bare number is taken as the folder name already
    (e.g. ``"2013_05_28_drive_unknown_sync"``).
    """
    if isinstance(sequence, int):
        sequence = f"{sequence:04d}"
    if sequence.isdigit():
        return f"2013_05_28_drive_{int(sequence):04d}_sync"
    return sequence


class Kitti360(PairedFrameReader):
    """One KITTI-360 drive, perspective camera ``image_00`` or ``image_01``.

    Layout::

        root/calibration/{perspective.txt, calib_cam_to_velo.txt, calib_cam_to_pose.txt}
        root/data_2d_raw/<sequence>/image_0X/data_rect/*.png
        root/data_3d_raw/<sequence>/velodyne_points/data/*.bin

    ``calib_cam_to_velo.txt`` maps the *unrectified* image_00 camera to the Velodyne, so

    - image_00: ``T_cam_lidar = offset(P_rect_00) @ R_rect_00 @ inv(T_cam0_to_velo)``
      (``offset(P_rect_00)`` is the identity);
    - image_01: ``T_cam_lidar = R_rect_01 @ inv(T_cam1_to_velo)`` with
      ``T_cam1_to_velo = T_cam0_to_velo @ inv(T_cam0_to_pose) @ T_cam1_to_pose`` from
      ``calib_cam_to_pose.txt``, as the KITTI-360 devkit does. ``T_cam1_to_pose`` already
      holds the 0.59 m baseline, so ``P_rect_01``'s 4th column is *not* applied again;
      the result agrees with the stereo-rectified ``offset(P_rect_01) @ R_rect_00 @
      inv(T_cam0_to_velo)`` to well under a millimetre and 0.1 degree.

    ``K = P_rect_0X[:, :3]``; each image must be the calibration's ``S_rect_0X`` size.
    Frame ids are ``"<sequence>/<stem>"``.

    Args:
        root: KITTI-360 root (holding ``calibration/``, ``data_2d_raw/``, ``data_3d_raw/``).
        sequence: drive folder name (``"2013_05_28_drive_0000_sync"``) or its number
            (``"0000"`` / ``0``).
        camera: ``"image_00"`` (left, default) or ``"image_01"`` (right).
    """

    def __init__(self, root: str | Path, sequence: str | int, camera: str = "image_00") -> None:
        if camera not in KITTI360_CAMERAS:
            raise ValueError(f"camera must be one of {', '.join(KITTI360_CAMERAS)}; got {camera!r}")
        self.root = require_dir(root, "KITTI-360 root")
        self.sequence = kitti360_sequence_name(sequence)
        calib_dir = require_dir(self.root / "calibration", "KITTI-360 calibration folder")
        self._K, self._T = self._read_calibration(calib_dir, camera)

        image_dir = self.root / "data_2d_raw" / self.sequence / camera / "data_rect"
        scan_dir = self.root / "data_3d_raw" / self.sequence / "velodyne_points" / "data"
        images = list_stems(require_dir(image_dir, f"{camera} rectified image folder"), ".png")
        scans = list_stems(require_dir(scan_dir, "Velodyne data folder"), ".bin")
        stems = pair_by_stem(scans, images, self.root / "data_2d_raw" / self.sequence)
        super().__init__(
            [f"{self.sequence}/{s}" for s in stems],
            [scans[s] for s in stems],
            [images[s] for s in stems],
            camera,
            self.root,
        )

    def _read_calibration(self, calib_dir: Path, camera: str) -> tuple[np.ndarray, np.ndarray]:
        n = camera[-2:]
        self._persp_path = calib_dir / "perspective.txt"
        persp = read_calib_text(self._persp_path)
        K, offset = split_projection(
            calib_values(persp, f"P_rect_{n}", (3, 4), self._persp_path), self._persp_path, f"P_rect_{n}"
        )
        R_rect = as_rigid_transform(
            homogeneous(calib_values(persp, f"R_rect_{n}", (3, 3), self._persp_path)),
            self._persp_path,
            f"key 'R_rect_{n}'",
            snap=False,
        )
        self._size_key = f"S_rect_{n}"
        self._size_wh = calib_values(persp, self._size_key, (2,), self._persp_path)
        velo_path = calib_dir / "calib_cam_to_velo.txt"
        cam0_to_velo = as_rigid_transform(
            read_matrix_text(velo_path, (3, 4)), velo_path, "the matrix", snap=False
        )
        if camera == "image_00":
            return K, offset @ R_rect @ np.linalg.inv(cam0_to_velo)

        pose_path = calib_dir / "calib_cam_to_pose.txt"
        if not pose_path.is_file():
            raise DataError(
                pose_path,
                "file does not exist; image_01 needs it to chain image_01 -> pose -> "
                "image_00 -> Velodyne (calib_cam_to_velo.txt only covers image_00)",
            )
        to_pose = read_calib_text(pose_path)
        cam0_to_pose = as_rigid_transform(
            calib_values(to_pose, "image_00", (3, 4), pose_path), pose_path, "key 'image_00'", snap=False
        )
        cam1_to_pose = as_rigid_transform(
            calib_values(to_pose, "image_01", (3, 4), pose_path), pose_path, "key 'image_01'", snap=False
        )
        cam1_to_velo = cam0_to_velo @ np.linalg.inv(cam0_to_pose) @ cam1_to_pose
        return K, R_rect @ np.linalg.inv(cam1_to_velo)

    def _calibration(self, index, image_size, image_path):
        check_image_size(image_size, self._size_wh, image_path, self._persp_path, self._size_key)
        return self._K.copy(), self._T.copy()


__all__ = ["KITTI360_CAMERAS", "Kitti360", "kitti360_sequence_name"]

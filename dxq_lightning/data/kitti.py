"""KITTI frame sources: odometry, 3D object and raw layouts, read as published.

All three are lazy sequences of :class:`~dxq_lightning.data.frame.Frame`: files are
listed (and sequence-wide calibration read) at construction, each scan and image is
read only when its index is asked for. ``T_cam_lidar`` maps LiDAR points into the
*rectified* frame of the chosen camera, with the camera's offset from the reference
camera (the stereo baseline, the 4th column of ``P``) included, so that
``K @ (T_cam_lidar @ X)[:3]`` reproduces the official projection ``P @ ...`` exactly.

Common policies:

- A frame is indexed when both its scan and its image exist; stems present in only
  one folder are skipped with one ``UserWarning`` giving their count.
- A frame whose points all fall outside the image is still returned (the dataset
  layer decides what to do with it).
- Bad files raise :class:`~dxq_lightning.data.errors.DataError` naming the path.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import numpy as np

from dxq_lightning.data.io import (
    PairedFrameReader,
    as_rigid_transform,
    calib_values,
    check_image_size,
    check_principal_point,
    homogeneous,
    list_stems,
    pair_by_stem,
    read_calib_text,
    require_dir,
    split_projection,
)

KITTI_ODOMETRY_TRAIN_SEQUENCES: list[str] = [f"{i:02d}" for i in range(1, 22)]
"""The paper's training sequences, 01-21 (a default; pass your own list)."""

KITTI_ODOMETRY_TEST_SEQUENCES: list[str] = ["00"]
"""The paper's test sequence, 00 (a default; pass your own list)."""

KITTI_CAMERAS = ("image_0", "image_1", "image_2", "image_3")
"""Odometry / object camera folders; ``image_N`` is projected with ``PN``. 2 and 3 are colour."""

KITTI_RAW_CAMERAS = ("image_00", "image_01", "image_02", "image_03")
"""Raw camera folders; ``image_0N`` uses ``P_rect_0N`` and ``S_rect_0N``. 02 and 03 are colour."""


def _rotation(R: np.ndarray, path: Path, key: str) -> np.ndarray:
    """A rectifying rotation ``(3, 3)`` as a checked ``(4, 4)`` (a scaled or sheared one is refused)."""
    return as_rigid_transform(homogeneous(R), path, f"key {key!r}", snap=False)


def _check_camera(camera: str, allowed: Sequence[str]) -> None:
    if camera not in allowed:
        raise ValueError(f"camera must be one of {', '.join(allowed)}; got {camera!r}")


class KittiOdometry(PairedFrameReader):
    """KITTI odometry sequences: ``root/sequences/XX/{velodyne, image_2, image_3, calib.txt}``.

    ``K`` and the camera offset come from ``P2`` / ``P3`` (``P = K [I | t]``) and
    ``T_cam_lidar = [[I, K^-1 p4], [0, 1]] @ Tr``, so the stereo baseline is kept.
    Frame ids are ``"<sequence>/<stem>"`` (e.g. ``"00/000123"``).

    The calibration holds no image size, so the image/calibration check is that the
    principal point ``(cx, cy)`` lies inside the image.

    Args:
        root: dataset root, the folder holding ``sequences/``.
        sequences: sequence ids (``"00"`` or ``0``), e.g.
            :data:`KITTI_ODOMETRY_TRAIN_SEQUENCES`; a single id is accepted too.
        camera: ``"image_2"`` (left colour, default) or ``"image_3"`` (right colour);
            ``"image_0"`` / ``"image_1"`` read the grey cameras as three equal channels.
    """

    def __init__(
        self,
        root: str | Path,
        sequences: Sequence[str | int] | str | int,
        camera: str = "image_2",
    ) -> None:
        _check_camera(camera, KITTI_CAMERAS)
        if isinstance(sequences, (str, int)):
            sequences = [sequences]
        if len(sequences) == 0:
            raise ValueError("sequences must name at least one sequence")
        self.root = require_dir(root, "KITTI odometry root (holding sequences/)")
        base = require_dir(self.root / "sequences", "KITTI odometry sequences folder")
        key = "P" + camera[-1]
        self._calib: dict[str, tuple[np.ndarray, np.ndarray, Path]] = {}
        self._sequence_of: list[str] = []
        ids, scans, images = [], [], []
        for seq in sequences:
            seq = f"{seq:02d}" if isinstance(seq, int) else str(seq)
            folder = require_dir(base / seq, f"odometry sequence {seq}")
            calib_path = folder / "calib.txt"
            calib = read_calib_text(calib_path)
            K, offset = split_projection(calib_values(calib, key, (3, 4), calib_path), calib_path, key)
            Tr = calib_values(calib, "Tr", (3, 4), calib_path)
            Tr = as_rigid_transform(Tr, calib_path, "key 'Tr'", snap=False)
            self._calib[seq] = (K, offset @ Tr, calib_path)
            seq_scans = list_stems(require_dir(folder / "velodyne", "Velodyne folder"), ".bin")
            seq_images = list_stems(require_dir(folder / camera, f"{camera} folder"), ".png")
            for stem in pair_by_stem(seq_scans, seq_images, folder):
                ids.append(f"{seq}/{stem}")
                scans.append(seq_scans[stem])
                images.append(seq_images[stem])
                self._sequence_of.append(seq)
        super().__init__(ids, scans, images, camera, base)

    def _calibration(self, index, image_size, image_path):
        K, T, calib_path = self._calib[self._sequence_of[index]]
        check_principal_point(K, image_size, image_path, calib_path)
        return K.copy(), T.copy()


class KittiObject(PairedFrameReader):
    """KITTI 3D object detection: ``root/<split>/{velodyne|velodyne_reduced, image_2, image_3, calib}``.

    Each frame has its own ``calib/<stem>.txt`` (read lazily with the frame):
    ``T_cam_lidar = offset(P) @ R0_rect @ Tr_velo_to_cam``, ``K`` from ``P2`` / ``P3``.
    Frame ids are ``"<split>/<stem>"``.

    The calibration holds no image size, so the image/calibration check is that the
    principal point ``(cx, cy)`` lies inside the image.

    Args:
        root: dataset root, the folder holding ``training/`` and ``testing/``.
        split: split folder, ``"training"`` (default), ``"testing"`` or any other.
        velodyne: ``"velodyne"`` (full scans) or ``"velodyne_reduced"`` (scans cropped
            to the camera-2 frustum, mmdetection3d's convention).
        camera: ``"image_2"`` (default) or ``"image_3"`` (or the grey ``image_0``/``image_1``).
    """

    def __init__(
        self,
        root: str | Path,
        split: str = "training",
        velodyne: str = "velodyne",
        camera: str = "image_2",
    ) -> None:
        _check_camera(camera, KITTI_CAMERAS)
        if velodyne not in ("velodyne", "velodyne_reduced"):
            raise ValueError(f"velodyne must be 'velodyne' or 'velodyne_reduced'; got {velodyne!r}")
        self.root = require_dir(root, "KITTI object root (holding training/, testing/)")
        folder = require_dir(self.root / split, f"KITTI object split {split!r}")
        scans = list_stems(require_dir(folder / velodyne, f"{velodyne} folder"), ".bin")
        images = list_stems(require_dir(folder / camera, f"{camera} folder"), ".png")
        self._calib_dir = require_dir(folder / "calib", "calibration folder")
        self._key = "P" + camera[-1]
        stems = pair_by_stem(scans, images, folder)
        self._stems = stems
        super().__init__(
            [f"{split}/{s}" for s in stems],
            [scans[s] for s in stems],
            [images[s] for s in stems],
            camera,
            folder,
        )

    def _calibration(self, index, image_size, image_path):
        calib_path = self._calib_dir / f"{self._stems[index]}.txt"
        calib = read_calib_text(calib_path)
        P = calib_values(calib, self._key, (3, 4), calib_path)
        K, offset = split_projection(P, calib_path, self._key)
        R0 = _rotation(calib_values(calib, "R0_rect", (3, 3), calib_path), calib_path, "R0_rect")
        Tr = calib_values(calib, "Tr_velo_to_cam", (3, 4), calib_path)
        Tr = as_rigid_transform(Tr, calib_path, "key 'Tr_velo_to_cam'", snap=False)
        check_principal_point(K, image_size, image_path, calib_path)
        return K, offset @ R0 @ Tr


class KittiRaw(PairedFrameReader):
    """KITTI raw, synced and rectified: one drive of one date.

    Layout: ``root/<date>/{calib_cam_to_cam.txt, calib_velo_to_cam.txt}`` and
    ``root/<date>/<date>_drive_<drive>_sync/{image_0X/data, velodyne_points/data}``.
    ``T_cam_lidar = offset(P_rect_0X) @ R_rect_00 @ [R | T]_velo_to_cam`` (every
    rectified camera shares ``R_rect_00``; ``P_rect_0X`` carries its offset), ``K`` from
    ``P_rect_0X``. Each image must be the calibration's ``S_rect_0X`` size.
    Frame ids are ``"<date>_drive_<drive>_sync/<stem>"``.

    Args:
        root: the folder holding the date folders.
        date: recording date, e.g. ``"2011_09_26"``.
        drive: drive number, e.g. ``"0001"`` or ``1`` (``"unknown"`` in the shared test data).
        camera: ``"image_02"`` (left colour, default), ``"image_03"`` (right colour),
            or the grey ``"image_00"`` / ``"image_01"``.
    """

    def __init__(
        self,
        root: str | Path,
        date: str,
        drive: str | int,
        camera: str = "image_02",
    ) -> None:
        _check_camera(camera, KITTI_RAW_CAMERAS)
        drive = f"{drive:04d}" if isinstance(drive, int) else str(drive)
        self.root = require_dir(root, "KITTI raw root (holding the date folders)")
        date_dir = require_dir(self.root / date, f"KITTI raw date folder {date}")
        cam_path = date_dir / "calib_cam_to_cam.txt"
        velo_path = date_dir / "calib_velo_to_cam.txt"
        cam_calib = read_calib_text(cam_path)
        velo_calib = read_calib_text(velo_path)
        n = camera[-2:]
        K, offset = split_projection(
            calib_values(cam_calib, f"P_rect_{n}", (3, 4), cam_path), cam_path, f"P_rect_{n}"
        )
        R_rect = _rotation(calib_values(cam_calib, "R_rect_00", (3, 3), cam_path), cam_path, "R_rect_00")
        velo_to_cam = as_rigid_transform(
            np.hstack(
                [
                    calib_values(velo_calib, "R", (3, 3), velo_path),
                    calib_values(velo_calib, "T", (3, 1), velo_path),
                ]
            ),
            velo_path,
            "keys 'R' + 'T'",
            snap=False,
        )
        self._K = K
        self._T = offset @ R_rect @ velo_to_cam
        self._size_key = f"S_rect_{n}"
        self._size_wh = calib_values(cam_calib, self._size_key, (2,), cam_path)
        self._cam_path = cam_path

        drive_name = f"{date}_drive_{drive}_sync"
        drive_dir = require_dir(date_dir / drive_name, f"KITTI raw drive folder (drive {drive!r})")
        scans = list_stems(
            require_dir(drive_dir / "velodyne_points" / "data", "Velodyne data folder"), ".bin"
        )
        images = list_stems(require_dir(drive_dir / camera / "data", f"{camera} data folder"), ".png")
        stems = pair_by_stem(scans, images, drive_dir)
        super().__init__(
            [f"{drive_name}/{s}" for s in stems],
            [scans[s] for s in stems],
            [images[s] for s in stems],
            camera,
            drive_dir,
        )

    def _calibration(self, index, image_size, image_path):
        check_image_size(image_size, self._size_wh, image_path, self._cam_path, self._size_key)
        return self._K.copy(), self._T.copy()


__all__ = [
    "KITTI_ODOMETRY_TEST_SEQUENCES",
    "KITTI_ODOMETRY_TRAIN_SEQUENCES",
    "KittiObject",
    "KittiOdometry",
    "KittiRaw",
]

"""An own rig's recordings as a frame source: ``images/`` + ``points/`` + ``calib.yaml``.

Layout::

    my_rig/
      calib.yaml
      images/   000000.png  000001.png ...      (.png, .jpg, .jpeg)
      points/   000000.pcd  000001.pcd ...      (.bin, .npy, .pcd)

Images and scans are paired by file stem. Point cloud formats:

- ``.bin``: KITTI Velodyne layout, float32 ``x y z intensity`` records;
- ``.npy``: a NumPy ``(N, 3)`` or ``(N, 4)`` array (intensity 0 when missing);
- ``.pcd``: Point Cloud Library files, ``DATA ascii`` or ``DATA binary``, fields ``x y z``
  and optionally ``intensity`` (also ``i`` or ``reflectance``); other fields are ignored;
  ``binary_compressed`` is refused with a message saying how to convert.
"""

from __future__ import annotations

import warnings
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from dxq_lightning.data.errors import DataError
from dxq_lightning.data.io import (
    PairedFrameReader,
    as_rigid_transform,
    read_text,
    require_dir,
    require_file,
)
from dxq_lightning.data.point_files import POINT_SUFFIXES, read_pcd, read_points, read_points_npy
from dxq_lightning.safe_yaml import load_yaml_text

IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg")
MAX_DISTORTION = 1e3
"""Largest absolute distortion coefficient read (a rational model's k4-k6 reach a few tens)."""
DISTORTION_COUNTS = (4, 5, 8, 12, 14)
"""Lengths OpenCV accepts for distortion coefficients ``(k1, k2, p1, p2[, k3[, k4, k5, k6 ...]])``."""


class RigFolder(PairedFrameReader):
    """Frames of an own LiDAR-camera rig, read lazily from a plain folder.

    ``calib.yaml`` (keys; ``#`` comments are fine)::

        image_width: 1920            # pixels of every image in images/
        image_height: 1080
        K: [[fx, 0, cx],             # 3x3 pinhole intrinsics (or 9 numbers, row-major)
            [0, fy, cy],
            [0, 0, 1]]
        distortion: [k1, k2, p1, p2, k3]   # optional, OpenCV order (4, 5, 8, 12 or 14 numbers)
        T_cam_lidar: [[r11, r12, r13, tx], # LiDAR -> camera (x_cam = R x_lidar + t), metres;
                      [r21, r22, r23, ty], # the extrinsic to start from (4x4, 3x4,
                      [r31, r32, r33, tz], # or 16/12 numbers row-major)
                      [0, 0, 0, 1]]

    ROS ``camera_info`` names are accepted too: ``camera_matrix`` for ``K`` and
    ``distortion_coefficients`` (or ``D``) for ``distortion``, each as a list or a
    ``{rows, cols, data}`` mapping. The camera frame is OpenCV's: x right, y down, z forward.

    **Distortion.** With non-zero ``distortion`` every image is undistorted with OpenCV
    (``cv2.initUndistortRectifyMap`` + ``cv2.remap``, the same result as ``cv2.undistort``)
    into a new pinhole camera from ``cv2.getOptimalNewCameraMatrix(..., alpha=0)``: the
    undistorted image has no black borders (the network never saw any in training), and the
    frames carry that new ``K`` (:attr:`K`), not the one in ``calib.yaml``. Without
    distortion, images and ``K`` are used as they are.

    **Pairing.** Every image needs a scan with the same stem and vice versa; otherwise the
    constructor raises a :class:`DataError` naming the folder and listing the unmatched
    stems (``allow_unmatched=True`` skips them with one warning instead). Each image must be
    ``image_width x image_height`` (checked when the frame is read).

    Attributes:
        root: the folder.
        frame_ids: the paired stems, sorted.
        K: ``(3, 3)`` intrinsics of the images the frames carry (after undistortion).
        T_cam_lidar: ``(4, 4)`` the extrinsic from ``calib.yaml``.
        image_size: ``(H, W)``.
        camera: the camera name every frame carries.

    Args:
        root: the rig folder.
        camera_name: the name frames carry as ``camera``.
        allow_unmatched: skip (with a warning) images without a scan and scans without an image.
    """

    def __init__(self, root: str | Path, camera_name: str = "camera", allow_unmatched: bool = False) -> None:
        self.root = require_dir(root, "rig folder (holding images/, points/ and calib.yaml)")
        self.calib_path = require_file(self.root / "calib.yaml", "rig calibration calib.yaml")
        calib = read_rig_calibration(self.calib_path)
        self.image_size: tuple[int, int] = calib["image_size"]
        self.T_cam_lidar: np.ndarray = calib["T_cam_lidar"]
        self.distortion: np.ndarray | None = calib["distortion"]
        self.K_original: np.ndarray = calib["K"]
        self.K, self._maps = _undistortion(self.K_original, self.distortion, self.image_size)

        images = _list_files(require_dir(self.root / "images", "images folder"), IMAGE_SUFFIXES, "image")
        scans = _list_files(
            require_dir(self.root / "points", "point cloud folder"), POINT_SUFFIXES, "point cloud"
        )
        if not images:
            raise DataError(self.root / "images", f"no image files ({', '.join(IMAGE_SUFFIXES)})")
        if not scans:
            raise DataError(self.root / "points", f"no point cloud files ({', '.join(POINT_SUFFIXES)})")
        stems = _pair(images, scans, self.root, allow_unmatched)
        super().__init__(stems, [scans[s] for s in stems], [images[s] for s in stems], camera_name, self.root)

    def _calibration(
        self, index: int, image_size: tuple[int, int], image_path: Path
    ) -> tuple[np.ndarray, np.ndarray]:
        H, W = self.image_size
        if tuple(image_size) != (H, W):
            raise DataError(
                image_path,
                f"image is {image_size[1]}x{image_size[0]} but {self.calib_path} says "
                f"image_width x image_height = {W}x{H}",
            )
        return self.K.copy(), self.T_cam_lidar.copy()

    def _read_scan(self, path: Path) -> np.ndarray:
        return read_points(path)

    def _rectify(self, image: np.ndarray) -> np.ndarray:
        if self._maps is None:
            return image
        return cv2.remap(image, self._maps[0], self._maps[1], interpolation=cv2.INTER_LINEAR)


# -- calib.yaml ----------------------------------------------------------------------------
def _first_key(calib: dict[str, Any], names: tuple[str, ...]) -> Any:
    for name in names:
        if name in calib:
            return calib[name]
    return None


def _numbers(value: Any, path: Path, key: str) -> np.ndarray:
    if isinstance(value, dict) and "data" in value:  # ROS camera_info {rows, cols, data}
        value = value["data"]
    try:
        array = np.asarray(value, dtype=np.float64).reshape(-1)
    except (TypeError, ValueError):
        raise DataError(path, f"key {key!r} must hold numbers, got {str(value)[:60]!r}") from None
    if not np.isfinite(array).all():
        raise DataError(path, f"key {key!r} holds a non-finite value")
    return array


def check_intrinsics(K: np.ndarray, image_size: tuple[int, int], path: Path) -> None:
    """Refuse intrinsics no camera of ``image_size`` has, at reading (not later, blamed on the extrinsic).

    Focal lengths within ``[side / 100, 100 * side]`` pixels (``side = max(H, W)``: fields of view
    from about 0.6 to 178 degrees), the principal point inside the image and a skew below ``fx``.

    Raises:
        DataError: naming ``path``, key ``K`` and the value.
    """
    H, W = image_size
    side = max(H, W)
    for name, value in (("fx", K[0, 0]), ("fy", K[1, 1])):
        if not side / 100 <= value <= 100 * side:
            raise DataError(
                path, f"key 'K': focal length {name} = {value:g} px is not that of a camera with {W}x{H} images "
                f"(expected {side / 100:g} to {100 * side:g})",
            )  # fmt: skip
    if not (0 <= K[0, 2] <= W and 0 <= K[1, 2] <= H):
        raise DataError(
            path, f"key 'K': principal point ({K[0, 2]:g}, {K[1, 2]:g}) lies outside the {W}x{H} image"
        )
    if abs(K[0, 1]) > K[0, 0]:
        raise DataError(path, f"key 'K': skew {K[0, 1]:g} exceeds the focal length fx = {K[0, 0]:g}")


def read_rig_calibration(path: str | Path) -> dict[str, Any]:
    """Parse and check a rig's ``calib.yaml`` (schema in :class:`RigFolder`).

    Returns:
        ``{"image_size": (H, W), "K": (3, 3), "distortion": (D,) or None, "T_cam_lidar": (4, 4)}``.

    Raises:
        DataError: the file is not YAML, or a key is missing or malformed (the message names it).
    """
    path = Path(path)
    calib = load_yaml_text(read_text(path, "a calib.yaml"), path)  # bounded: no alias bomb, no deep nesting
    if not isinstance(calib, dict):
        raise DataError(path, "expected a mapping with image_width, image_height, K, T_cam_lidar")

    def required(names: tuple[str, ...], meaning: str) -> Any:
        value = _first_key(calib, names)
        if value is None:
            raise DataError(path, f"missing key {names[0]!r} ({meaning}); has: {', '.join(map(str, calib))}")
        return value

    size = []
    for key in ("image_height", "image_width"):
        value = required((key,), "image size in pixels")
        if isinstance(value, bool) or not isinstance(value, int) or value <= 0:
            raise DataError(path, f"key {key!r} must be a positive integer, got {value!r}")
        size.append(value)
    K = _numbers(required(("K", "camera_matrix"), "3x3 camera intrinsics"), path, "K")
    if K.size != 9:
        raise DataError(path, f"key 'K' must hold 9 numbers (3x3), got {K.size}")
    K = K.reshape(3, 3)
    if K[0, 0] <= 0 or K[1, 1] <= 0 or not np.allclose(K[2], [0, 0, 1]) or K[1, 0] != 0:
        raise DataError(
            path, f"key 'K' is not a pinhole matrix [[fx, s, cx], [0, fy, cy], [0, 0, 1]]: {K.tolist()}"
        )
    check_intrinsics(K, (size[0], size[1]), path)
    distortion = _first_key(calib, ("distortion", "distortion_coefficients", "D"))
    if distortion is not None:
        distortion = _numbers(distortion, path, "distortion")
        if distortion.size not in DISTORTION_COUNTS:
            raise DataError(
                path,
                f"key 'distortion' has {distortion.size} numbers; OpenCV takes {DISTORTION_COUNTS} "
                "(k1, k2, p1, p2[, k3[, k4, k5, k6[, s1..s4[, tx, ty]]]])",
            )
        if np.abs(distortion).max() > MAX_DISTORTION:
            raise DataError(
                path, f"key 'distortion' holds {np.abs(distortion).max():g}; OpenCV coefficients of a real lens "
                f"are within +-{MAX_DISTORTION:g}",
            )  # fmt: skip
        if not distortion.any():
            distortion = None
    T = as_rigid_transform(
        required(("T_cam_lidar",), "initial LiDAR -> camera extrinsic, 4x4"), path, "key 'T_cam_lidar'"
    )
    return {"image_size": (size[0], size[1]), "K": K, "distortion": distortion, "T_cam_lidar": T}


def _undistortion(
    K: np.ndarray, distortion: np.ndarray | None, size: tuple[int, int]
) -> tuple[np.ndarray, tuple[np.ndarray, np.ndarray] | None]:
    """New ``K`` (alpha = 0: only valid pixels) and the remap tables, or ``(K, None)``."""
    if distortion is None:
        return K.copy(), None
    H, W = size
    new_K, _ = cv2.getOptimalNewCameraMatrix(K, distortion, (W, H), 0.0, (W, H))
    maps = cv2.initUndistortRectifyMap(K, distortion, None, new_K, (W, H), cv2.CV_32FC1)
    return np.asarray(new_K, dtype=np.float64), maps


# -- pairing -------------------------------------------------------------------------------
def _list_files(folder: Path, suffixes: tuple[str, ...], what: str) -> dict[str, Path]:
    files: dict[str, Path] = {}
    for p in sorted(folder.iterdir()):
        if p.name.startswith(".") or not p.is_file():
            continue  # .DS_Store, editor backups, sub-folders
        if p.suffix.lower() not in suffixes:
            raise DataError(
                p, f"unsupported {what} format {p.suffix or '(no suffix)'!r}; use {', '.join(suffixes)}"
            )
        if p.stem in files:
            raise DataError(
                p, f"two {what} files share the stem {p.stem!r}: {files[p.stem].name} and {p.name}"
            )
        files[p.stem] = p
    return files


def _pair(images: dict[str, Path], scans: dict[str, Path], root: Path, allow_unmatched: bool) -> list[str]:
    common = sorted(images.keys() & scans.keys())
    no_scan = sorted(images.keys() - scans.keys())
    no_image = sorted(scans.keys() - images.keys())
    if no_scan or no_image:

        def shown(stems: list[str]) -> str:
            return ", ".join(stems[:8]) + (f" ... ({len(stems)} in all)" if len(stems) > 8 else "")

        parts = []
        if no_scan:
            parts.append(f"{len(no_scan)} image(s) in images/ without a scan in points/: {shown(no_scan)}")
        if no_image:
            parts.append(f"{len(no_image)} scan(s) in points/ without an image in images/: {shown(no_image)}")
        message = (
            f"{len(images)} images and {len(scans)} point clouds do not pair up by file stem; "
            + "; ".join(parts)
        )
        if not allow_unmatched:
            raise DataError(root, message)
        warnings.warn(f"{root}: {message}; skipped", stacklevel=3)
    if not common:
        raise DataError(root, "no image has a point cloud with the same file stem")
    return common


__all__ = [
    "RigFolder",
    "as_rigid_transform",
    "read_pcd",
    "read_points",
    "read_points_npy",
    "read_rig_calibration",
]

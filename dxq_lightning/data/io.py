"""Low-level readers shared by the KITTI and KITTI-360 frame sources.

Every reader here turns a bad file into a :class:`~dxq_lightning.data.errors.DataError`
that names the path and the problem, instead of a bare NumPy or OpenCV traceback:

- :func:`read_velodyne_bin`: a KITTI ``.bin`` scan, ``(N, 4)`` float32.
- :func:`read_image_rgb`: any image OpenCV decodes, as ``(H, W, 3)`` uint8 RGB.
- :func:`read_calib_text` / :func:`calib_values`: ``key: v1 v2 ...`` calibration text.
- :func:`read_matrix_text`: a file holding one bare matrix (KITTI-360 ``calib_cam_to_velo.txt``).
- :func:`split_projection`: ``P = K [I | t]`` into ``K`` and the camera offset transform.
- :func:`as_rigid_transform`: numbers into a checked rigid ``(4, 4)`` (every reader's extrinsic).
- :func:`read_text`: a text file, or a ``DataError`` when it is binary or unreadable.
- :class:`PairedFrameReader`: the lazy "scan + image + calibration" sequence the readers share.
"""

from __future__ import annotations

import warnings
from abc import ABC, abstractmethod
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from dxq_lightning.data.errors import DataError
from dxq_lightning.data.files import (  # noqa: F401 -- read_text, require_dir, require_file: re-exported
    check_file_size,
    read_text,
    require_dir,
    require_file,
)
from dxq_lightning.data.frame import Frame

POINT_BYTES = 16
"""A KITTI scan stores each point as four little-endian float32: x, y, z, intensity."""
def list_stems(folder: Path, suffix: str) -> dict[str, Path]:
    """Files ``folder/*<suffix>`` keyed by stem (name without the suffix), sorted by stem."""
    return {p.stem: p for p in sorted(folder.glob(f"*{suffix}")) if p.is_file()}


def read_velodyne_bin(path: str | Path) -> np.ndarray:
    """Read a KITTI / KITTI-360 Velodyne scan.

    Points with a non-finite coordinate or intensity are dropped, with a
    ``UserWarning`` naming the file and how many were dropped.

    Args:
        path: ``.bin`` file of float32 records ``x, y, z, intensity``.

    Returns:
        ``(N, 4)`` float32 points in the LiDAR frame.

    Raises:
        DataError: the file is missing or its size is not a multiple of 16 bytes.
    """
    path = require_file(path, "Velodyne scan (.bin)")
    size = check_file_size(path, "a Velodyne scan (.bin)")
    if size == 0:
        warnings.warn(f"{path}: empty scan (0 bytes), the frame has no points", stacklevel=2)
    if size % POINT_BYTES != 0:
        raise DataError(
            path,
            f"size {size} bytes is not a multiple of {POINT_BYTES} "
            "(4 float32 per point: x, y, z, intensity); truncated or not a KITTI scan",
        )
    points = np.fromfile(path, dtype="<f4").reshape(-1, 4)
    finite = np.isfinite(points).all(axis=1)
    n_bad = int(points.shape[0] - finite.sum())
    if n_bad:
        warnings.warn(
            f"{path}: dropped {n_bad} of {points.shape[0]} points with non-finite values",
            stacklevel=2,
        )
        points = points[finite]
    return np.ascontiguousarray(points, dtype=np.float32)


def read_image_rgb(path: str | Path) -> np.ndarray:
    """Read an image as RGB.

    Grey images are expanded to three equal channels (OpenCV's ``IMREAD_COLOR``),
    so every camera yields the same layout.

    Args:
        path: any format OpenCV decodes (KITTI uses PNG).

    Returns:
        ``(H, W, 3)`` uint8 RGB.

    Raises:
        DataError: the file is missing or does not decode as an image.
    """
    path = require_file(path, "camera image")
    bgr = cv2.imread(str(path), cv2.IMREAD_COLOR)
    if bgr is None:
        raise DataError(path, "could not be decoded as an image (cv2.imread returned None)")
    return cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)


def read_calib_text(path: str | Path) -> dict[str, str]:
    """Read a ``key: value value ...`` calibration file (KITTI object, odometry, raw, KITTI-360).

    Values stay text because some keys are not numbers (``calib_time``); parse the ones
    you need with :func:`calib_values`. Blank lines are skipped.

    Returns:
        ``{key: value text}`` in file order.

    Raises:
        DataError: the file is missing or a non-blank line has no ``key:``.
    """
    path = require_file(path, "calibration file")
    entries: dict[str, str] = {}
    for number, line in enumerate(read_text(path, "a 'key: values' calibration file").splitlines(), start=1):
        if not line.strip():
            continue
        key, sep, value = line.partition(":")
        if not sep or not key.strip():
            raise DataError(path, f"line {number} is not 'key: values': {line[:60]!r}")
        entries[key.strip()] = value.strip()
    return entries


def _parse_floats(text: str, count: int, path: Path, what: str) -> np.ndarray:
    try:
        values = np.array([float(v) for v in text.split()], dtype=np.float64)
    except ValueError:
        raise DataError(path, f"{what} holds a value that is not a number: {text[:60]!r}") from None
    if values.size != count:
        raise DataError(path, f"{what} has {values.size} values, expected {count}")
    if not np.isfinite(values).all():
        raise DataError(path, f"{what} holds a non-finite value")
    return values


def calib_values(calib: dict[str, str], key: str, shape: tuple[int, ...], path: str | Path) -> np.ndarray:
    """Parse one calibration entry as a float64 array of ``shape``.

    Args:
        calib: the result of :func:`read_calib_text`.
        key: entry name (``"P2"``, ``"R_rect_00"`` ...).
        shape: expected shape, e.g. ``(3, 4)``; the entry must hold exactly that many values.
        path: the file ``calib`` came from, for the message.

    Raises:
        DataError: the key is missing or has the wrong number of values.
    """
    path = Path(path)
    if key not in calib:
        raise DataError(path, f"missing calibration key {key!r} (has: {', '.join(calib) or 'none'})")
    count = int(np.prod(shape))
    return _parse_floats(calib[key], count, path, f"key {key!r}").reshape(shape)


def read_matrix_text(path: str | Path, shape: tuple[int, ...]) -> np.ndarray:
    """Read a text file holding exactly one matrix of ``shape`` (whitespace-separated numbers).

    Raises:
        DataError: the file is missing or holds the wrong number of values.
    """
    path = require_file(path, "calibration file")
    text = read_text(path, "a calibration matrix")
    return _parse_floats(text, int(np.prod(shape)), path, "the file").reshape(shape)


def homogeneous(M: np.ndarray) -> np.ndarray:
    """Embed a ``(3, 3)`` rotation or ``(3, 4)`` ``[R | t]`` in a ``(4, 4)`` transform."""
    T = np.eye(4)
    T[: M.shape[0], : M.shape[1]] = M
    return T


def split_projection(
    P: np.ndarray, path: str | Path = "projection matrix", key: str = "P"
) -> tuple[np.ndarray, np.ndarray]:
    """Split a rectified projection ``P = K [I | t]`` into ``K`` and ``[[I, t], [0, 1]]``.

    ``t = K^-1 p4`` is the camera's offset from the rectified reference camera (the
    stereo baseline of KITTI's P1..P3); keeping it in the extrinsic makes
    ``K @ (offset @ X)[:3] == P @ X`` exactly.

    Args:
        P: ``(3, 4)`` with an upper-triangular, invertible left block.
        path, key: the file and entry ``P`` came from, for the message.

    Returns:
        ``K`` ``(3, 3)`` and the offset ``(4, 4)``, both float64.

    Raises:
        DataError: ``K`` is not a pinhole matrix (focal lengths > 0, last row ``0 0 1``).
    """
    K = np.array(P[:, :3], dtype=np.float64)
    if not (K[0, 0] > 0 and K[1, 1] > 0 and np.allclose(K[2], [0.0, 0.0, 1.0], atol=1e-6)):
        raise DataError(
            path,
            f"key {key!r}: the left 3x3 block is not a camera matrix (need fx, fy > 0 and a last row "
            f"0 0 1; got {np.round(K, 4).tolist()})",
        )
    offset = np.eye(4)
    offset[:3, 3] = np.linalg.solve(K, P[:, 3])
    return K, offset


ORTHONORMAL_TOLERANCE = 1e-3
"""Largest ``|R^T R - I|`` accepted in an extrinsic (which is then snapped to the nearest rotation)."""


def as_rigid_transform(
    values: Any, path: str | Path, what: str = "extrinsic", snap: bool = True
) -> np.ndarray:
    """Turn 16/12 numbers, a 4 x 4 or a 3 x 4 into a checked ``(4, 4)`` float64 rigid transform.

    ``snap=True`` replaces the 3x3 block by the nearest rotation (removing the rounding of
    7-digit files); the dataset readers pass ``False`` to keep the published values exactly.

    Raises:
        DataError: wrong count, non-numeric or non-finite values, or not a rotation + translation.
    """
    try:
        M = np.asarray(values, dtype=np.float64)
    except (TypeError, ValueError):
        raise DataError(path, f"{what}: expected numbers, got {str(values)[:80]!r}") from None
    if M.size == 16:
        M = M.reshape(4, 4)
    elif M.size == 12:
        M = homogeneous(M.reshape(3, 4))
    else:
        raise DataError(
            path, f"{what}: expected a 4x4 or 3x4 matrix (16 or 12 numbers), got {M.size} numbers"
        )
    if not np.isfinite(M).all():
        raise DataError(path, f"{what}: holds a non-finite value")
    if not np.allclose(M[3], [0.0, 0.0, 0.0, 1.0], atol=1e-9):
        raise DataError(path, f"{what}: last row must be 0 0 0 1, got {M[3].tolist()}")
    R = M[:3, :3]
    deviation = float(np.abs(R.T @ R - np.eye(3)).max())
    if deviation > ORTHONORMAL_TOLERANCE or np.linalg.det(R) <= 0:
        raise DataError(
            path,
            f"{what}: the 3x3 block is not a rotation (|R^T R - I| = {deviation:.2g}, "
            f"det = {np.linalg.det(R):.3g}); expected a rigid LiDAR -> camera transform",
        )
    if snap and deviation > 1e-12:  # nearest rotation: removes the rounding of 7-digit KITTI files
        U, _, Vt = np.linalg.svd(R)
        M[:3, :3] = U @ Vt
    return M


class PairedFrameReader(ABC):
    """A lazy sequence of :class:`Frame` built from paired scan and image files.

    Subclasses list the files at construction and implement :meth:`_calibration`
    (``K``, ``T_cam_lidar`` and a check of the image against the calibration); a reader
    of other scan formats or of distorted images overrides :meth:`_read_scan` or
    :meth:`_rectify`. Nothing is read from a scan or image until a frame is indexed.

    Attributes:
        frame_ids: one id per frame, in index order.
        camera: the camera name every frame carries.
    """

    def __init__(
        self,
        frame_ids: list[str],
        scan_paths: list[Path],
        image_paths: list[Path],
        camera: str,
        where: Path,
    ) -> None:
        if not frame_ids:
            raise DataError(where, "no frame has both a Velodyne scan and an image")
        self.frame_ids = list(frame_ids)
        self._scan_paths = list(scan_paths)
        self._image_paths = list(image_paths)
        self.camera = camera

    def __len__(self) -> int:
        return len(self.frame_ids)

    def paths(self, index: int) -> tuple[Path, Path]:
        """``(image path, scan path)`` of frame ``index``."""
        return self._image_paths[index], self._scan_paths[index]

    def __getitem__(self, index: int) -> Frame:
        if not isinstance(index, (int, np.integer)):
            raise TypeError(f"frame index must be an int, got {type(index).__name__}")
        n = len(self)
        if not -n <= index < n:
            raise IndexError(f"frame index {index} out of range for {n} frames")
        index = int(index) % n
        image_path, scan_path = self.paths(index)
        image = read_image_rgb(image_path)
        K, T_cam_lidar = self._calibration(index, image.shape[:2], image_path)
        return Frame(
            image=self._rectify(image),
            points=self._read_scan(scan_path),
            K=K,
            T_cam_lidar=T_cam_lidar,
            frame_id=self.frame_ids[index],
            camera=self.camera,
        )

    def _read_scan(self, path: Path) -> np.ndarray:
        """``(N, 4)`` float32 ``x y z intensity`` of one scan file (KITTI ``.bin`` here)."""
        return read_velodyne_bin(path)

    def _rectify(self, image: np.ndarray) -> np.ndarray:
        """The image the frame carries, ``(H, W, 3)`` uint8; as read unless overridden."""
        return image

    @abstractmethod
    def _calibration(
        self, index: int, image_size: tuple[int, int], image_path: Path
    ) -> tuple[np.ndarray, np.ndarray]:
        """``K (3, 3)`` and ``T_cam_lidar (4, 4)`` of frame ``index``, checked against its image."""


def pair_by_stem(scans: dict[str, Path], images: dict[str, Path], where: Path) -> list[str]:
    """Stems present in both ``scans`` and ``images``, sorted.

    Stems present in only one of them are left out with one ``UserWarning`` that gives
    their count and a few examples (KITTI-360, for one, lacks scans for some images).
    """
    common = sorted(scans.keys() & images.keys())
    no_image = sorted(scans.keys() - images.keys())
    no_scan = sorted(images.keys() - scans.keys())
    if no_image or no_scan:

        def examples(stems: list[str]) -> str:
            return ", ".join(stems[:3]) + (" ..." if len(stems) > 3 else "")

        parts = [f"{len(no_image)} scan(s) without an image ({examples(no_image)})"] if no_image else []
        if no_scan:
            parts.append(f"{len(no_scan)} image(s) without a scan ({examples(no_scan)})")
        warnings.warn(
            f"{where}: skipped {len(no_image) + len(no_scan)} unmatched stem(s): " + "; ".join(parts),
            stacklevel=3,
        )
    return common


def check_principal_point(
    K: np.ndarray, image_size: tuple[int, int], image_path: Path, calib_path: Path
) -> None:
    """Raise ``DataError`` unless the principal point ``(cx, cy)`` lies inside the image.

    The only image/calibration consistency check available where the calibration holds
    no image size (KITTI object, odometry). It catches a calibration meant for another
    sensor size or a cropped/resized image; it cannot catch a left/right swap, since
    KITTI's P2 and P3 share ``K``.
    """
    height, width = image_size
    cx, cy = K[0, 2], K[1, 2]
    if not (0 <= cx < width and 0 <= cy < height):
        raise DataError(
            image_path,
            f"image is {width}x{height} but the principal point ({cx:.1f}, {cy:.1f}) of "
            f"{calib_path} lies outside it: image and calibration of different cameras?",
        )


def check_image_size(
    image_size: tuple[int, int], expected_wh: np.ndarray, image_path: Path, calib_path: Path, key: str
) -> None:
    """Raise ``DataError`` unless the image is ``expected_wh = (W, H)`` (a calibration's ``S_rect``)."""
    height, width = image_size
    exp_w, exp_h = (round(float(v)) for v in expected_wh)
    if (width, height) != (exp_w, exp_h):
        raise DataError(
            image_path,
            f"image is {width}x{height} but {key} in {calib_path} is {exp_w}x{exp_h}: "
            "image and calibration of different cameras?",
        )

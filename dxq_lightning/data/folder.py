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
import yaml

from dxq_lightning.data.errors import DataError
from dxq_lightning.data.io import (
    PairedFrameReader,
    as_rigid_transform,
    read_text,
    read_velodyne_bin,
    require_dir,
    require_file,
)

IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg")
POINT_SUFFIXES = (".bin", ".npy", ".pcd")
INTENSITY_FIELDS = ("intensity", "i", "reflectance")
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


def read_rig_calibration(path: str | Path) -> dict[str, Any]:
    """Parse and check a rig's ``calib.yaml`` (schema in :class:`RigFolder`).

    Returns:
        ``{"image_size": (H, W), "K": (3, 3), "distortion": (D,) or None, "T_cam_lidar": (4, 4)}``.

    Raises:
        DataError: the file is not YAML, or a key is missing or malformed (the message names it).
    """
    path = Path(path)
    try:
        calib = yaml.safe_load(read_text(path, "a calib.yaml"))
    except yaml.YAMLError as err:
        raise DataError(path, f"not valid YAML: {str(err).splitlines()[0]}") from None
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
    distortion = _first_key(calib, ("distortion", "distortion_coefficients", "D"))
    if distortion is not None:
        distortion = _numbers(distortion, path, "distortion")
        if distortion.size not in DISTORTION_COUNTS:
            raise DataError(
                path,
                f"key 'distortion' has {distortion.size} numbers; OpenCV takes {DISTORTION_COUNTS} "
                "(k1, k2, p1, p2[, k3[, k4, k5, k6[, s1..s4[, tx, ty]]]])",
            )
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


# -- point clouds --------------------------------------------------------------------------
def read_points(path: str | Path) -> np.ndarray:
    """Read a point cloud as ``(N, 4)`` float32 ``x, y, z, intensity`` (``.bin``, ``.npy``, ``.pcd``).

    Points with a non-finite coordinate (e.g. the NaNs of an organised cloud) are dropped.

    Raises:
        DataError: unknown suffix or malformed file, naming the file.
    """
    path = require_file(path, "point cloud")
    suffix = path.suffix.lower()
    if suffix == ".bin":
        return read_velodyne_bin(path)
    if suffix == ".npy":
        points = read_points_npy(path)
    elif suffix == ".pcd":
        points = read_pcd(path)
    else:
        raise DataError(path, f"unsupported point cloud format {suffix!r}; use {', '.join(POINT_SUFFIXES)}")
    finite = np.isfinite(points[:, :3]).all(axis=1)
    points = points[finite]
    points[~np.isfinite(points[:, 3]), 3] = 0.0
    return np.ascontiguousarray(points, dtype=np.float32)


def read_points_npy(path: str | Path) -> np.ndarray:
    """A ``.npy`` ``(N, 3)`` or ``(N, 4)`` numeric array as ``(N, 4)`` float32 (intensity 0 if missing)."""
    path = Path(path)
    try:
        array = np.load(path, allow_pickle=False)
    except (ValueError, OSError) as err:
        raise DataError(path, f"not a readable .npy array ({err})") from None
    if array.dtype.kind not in "fiu" or array.ndim != 2 or array.shape[1] not in (3, 4):
        raise DataError(
            path,
            f"expected a numeric (N, 3) or (N, 4) array of x, y, z[, intensity], got {array.shape} {array.dtype}",
        )
    points = np.zeros((array.shape[0], 4), dtype=np.float32)
    points[:, : array.shape[1]] = array
    return points


PCD_TYPES = {("F", 4): "f4", ("F", 8): "f8", ("I", 1): "i1", ("I", 2): "i2", ("I", 4): "i4", ("I", 8): "i8",
             ("U", 1): "u1", ("U", 2): "u2", ("U", 4): "u4", ("U", 8): "u8"}  # fmt: skip


def read_pcd(path: str | Path) -> np.ndarray:
    """Read a PCD file (``DATA ascii`` or ``binary``) as ``(N, 4)`` float32 ``x, y, z, intensity``.

    The header's ``FIELDS / SIZE / TYPE / COUNT`` describe each point; ``x y z`` are
    required, the intensity is the first of ``intensity``, ``i``, ``reflectance`` present
    (else 0). ``VIEWPOINT`` is ignored: points are taken in the LiDAR frame as stored.

    Raises:
        DataError: a malformed header, missing ``x y z``, ``binary_compressed`` data, or a
            data block shorter than ``POINTS`` says.
    """
    path = Path(path)
    raw = path.read_bytes()
    header: dict[str, list[str]] = {}
    offset = 0
    while True:
        end = raw.find(b"\n", offset)
        if end < 0:
            raise DataError(path, "PCD header has no DATA line (not a PCD file?)")
        line = raw[offset:end].decode("ascii", errors="replace").strip()
        offset = end + 1
        if not line or line.startswith("#"):
            continue
        key, *values = line.split()
        header[key.upper()] = values
        if key.upper() == "DATA":
            break
    for key in ("FIELDS", "SIZE", "TYPE"):
        if key not in header:
            raise DataError(path, f"PCD header lacks {key}")
    fields = header["FIELDS"]
    counts = [int(c) for c in header.get("COUNT", ["1"] * len(fields))]
    sizes, types = [int(s) for s in header["SIZE"]], [t.upper() for t in header["TYPE"]]
    if not len(fields) == len(sizes) == len(types) == len(counts):
        raise DataError(path, "PCD header FIELDS, SIZE, TYPE and COUNT have different lengths")
    missing = [f for f in ("x", "y", "z") if f not in fields]
    if missing:
        raise DataError(path, f"PCD has no field(s) {missing} (FIELDS {' '.join(fields)})")
    try:
        n_points = int(header.get("POINTS", [""])[0] or int(header["WIDTH"][0]) * int(header["HEIGHT"][0]))
    except (KeyError, ValueError, IndexError):
        raise DataError(path, "PCD header lacks a valid POINTS (or WIDTH and HEIGHT)") from None
    data_kind = header["DATA"][0].lower() if header["DATA"] else ""
    intensity_field = next((f for f in INTENSITY_FIELDS if f in fields), None)
    wanted = ["x", "y", "z"] + ([intensity_field] if intensity_field else [])

    if data_kind == "ascii":
        columns, start = {}, 0
        for name, count in zip(fields, counts):
            columns[name] = start
            start += count
        try:
            table = np.loadtxt(raw[offset:].decode("ascii").splitlines(), dtype=np.float64, ndmin=2)
        except ValueError as err:
            raise DataError(path, f"PCD ascii data is not numeric ({err})") from None
        if table.shape[0] != n_points or (n_points and table.shape[1] != start):
            raise DataError(
                path,
                f"PCD ascii data is {table.shape[0]}x{table.shape[1]}, header says {n_points} points of {start} values",
            )
        values = [table[:, columns[name]] for name in wanted] if n_points else [np.zeros(0)] * len(wanted)
    elif data_kind == "binary":
        try:
            dtype = np.dtype(
                [(name, "<" + PCD_TYPES[(t, s)], (c,)) for name, t, s, c in zip(fields, types, sizes, counts)]
            )
        except KeyError:
            raise DataError(
                path, f"PCD has an unsupported TYPE/SIZE pair in {list(zip(types, sizes))}"
            ) from None
        needed = n_points * dtype.itemsize
        if len(raw) - offset < needed:
            raise DataError(
                path, f"PCD binary data has {len(raw) - offset} bytes, {n_points} points need {needed}"
            )
        records = np.frombuffer(raw, dtype=dtype, count=n_points, offset=offset)
        values = [records[name][:, 0].astype(np.float64) for name in wanted]
    elif data_kind == "binary_compressed":
        raise DataError(
            path,
            "PCD 'DATA binary_compressed' is not supported; convert it to binary, e.g. "
            "`pcl_convert_pcd_ascii_binary in.pcd out.pcd 1`",
        )
    else:
        raise DataError(path, f"unknown PCD DATA kind {data_kind!r} (expected ascii or binary)")
    points = np.zeros((n_points, 4), dtype=np.float32)
    for column, value in enumerate(values):
        points[:, column] = value
    return points


__all__ = [
    "RigFolder",
    "as_rigid_transform",
    "read_pcd",
    "read_points",
    "read_points_npy",
    "read_rig_calibration",
]

"""Reading and writing LiDAR -> camera extrinsics (``T_cam_lidar``, 4 x 4).

Accepted inputs of :func:`read_extrinsic`:

- **YAML / JSON** (``.yaml``, ``.yml``, ``.json``): a bare 4 x 4 (or 3 x 4) nested list, 16
  (or 12) numbers in row-major order, or a mapping holding one of those under
  ``T_cam_lidar`` (also ``extrinsic``, ``T``, ``Tr``). ``extrinsic.yaml`` written by
  ``dxq calibrate`` reads back this way.
- **KITTI calibration text** (any other suffix, ``key: values`` lines):

  - odometry ``calib.txt``: ``Tr`` (3 x 4, LiDAR -> camera 0);
  - object / tracking ``calib/*.txt``: ``Tr_velo_to_cam`` (or ``Tr_velo_cam``), times
    ``R0_rect`` (or ``R_rect``) when present;
  - raw ``calib_velo_to_cam.txt``: ``R`` (3 x 3) and ``T`` (3 x 1), times ``R_rect_00`` from a
    ``calib_cam_to_cam.txt`` next to it when that file exists;
  - a ``Tr`` line written by :func:`write_kitti_tr`.

  With ``camera`` given (``"image_2"``, ``"image_02"`` ...) and the file (or, for raw, the
  ``calib_cam_to_cam.txt`` beside it) holding that camera's projection ``P2`` /
  ``P_rect_02``, the camera's offset from camera 0 (the stereo baseline, ``K^-1 p4``) is
  applied too, so the result matches the ``T_cam_lidar`` of the project's KITTI readers.

Every matrix is checked to be rigid (orthonormal rotation with det +1, last row
``0 0 0 1``); values rounded to KITTI's 7 digits are re-orthonormalised.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import torch
import yaml
from scipy.spatial.transform import Rotation

from dxq_lightning.data.errors import DataError
from dxq_lightning.data.io import (
    as_rigid_transform,
    calib_values,
    homogeneous,
    read_calib_text,
    read_text,
    require_file,
    split_projection,
)
from dxq_lightning.geometry import matrix_to_euler
from dxq_lightning.safe_yaml import load_json_text, load_yaml_text

YAML_KEYS = ("T_cam_lidar", "extrinsic", "T", "Tr")
"""Keys of a YAML/JSON mapping that may hold the matrix, in the order they are tried."""


def read_extrinsic(path: str | Path, camera: str | None = None) -> np.ndarray:
    """Read a ``(4, 4)`` LiDAR -> camera extrinsic from YAML/JSON or a KITTI calibration file.

    Args:
        path: the file (see the module docstring for the forms).
        camera: KITTI camera folder name (``"image_2"``, ``"image_02"`` ...) whose offset from
            camera 0 is applied when the file holds its projection matrix; ``None``: none.

    Raises:
        DataError: missing file, unknown layout, or a matrix that is not a rigid transform.
    """
    path = require_file(path, "extrinsic (YAML/JSON 4x4 or KITTI calibration file)")
    if path.suffix.lower() in (".yaml", ".yml", ".json"):
        return _read_structured(path)
    return _read_kitti(path, camera)


def _read_structured(path: Path) -> np.ndarray:
    text = read_text(path, "a YAML/JSON extrinsic")
    # bounded loaders: no alias bomb, no nesting deep enough to exhaust the recursion
    data = load_json_text(text, path) if path.suffix.lower() == ".json" else load_yaml_text(text, path)
    if isinstance(data, dict):
        verdict = (data.get("quality") or {}).get("verdict") if isinstance(data.get("quality"), dict) else None
        if verdict == "failed":
            codes = ", ".join(str(r.get("code", r)) if isinstance(r, dict) else str(r) for r in data["quality"].get("reasons", []))
            raise DataError(
                path, f"holds a calibration that failed its quality check (quality.verdict: failed; {codes or 'no reasons'}); "
                "its transform, under 'rejected', is not read as an extrinsic: start from calib.yaml or a measured one",
            )  # fmt: skip
        for key in YAML_KEYS:
            if key in data:
                return as_rigid_transform(data[key], path, f"key {key!r}")
        raise DataError(path, f"no extrinsic found: expected a 4x4 list or one of the keys {list(YAML_KEYS)}")
    return as_rigid_transform(data, path)


def _camera_offset(calib: dict[str, str], key: str, path: Path) -> np.ndarray:
    if key not in calib:
        return np.eye(4)
    _, offset = split_projection(calib_values(calib, key, (3, 4), path), path, key)
    return offset


def _projection_key(camera: str | None, raw: bool) -> str | None:
    if camera is None or not camera[-1:].isdigit():
        return None
    return f"P_rect_0{camera[-1]}" if raw else f"P{camera[-1]}"


def _read_kitti(path: Path, camera: str | None) -> np.ndarray:
    try:
        calib = read_calib_text(path)
    except DataError as err:
        raise DataError(
            path, f"{err.problem}; expected YAML/JSON (.yaml, .yml, .json) or a KITTI calibration file"
        ) from None
    for key, rect_key in (("Tr_velo_to_cam", "R0_rect"), ("Tr_velo_cam", "R_rect"), ("Tr", None)):
        if key in calib:
            T = homogeneous(calib_values(calib, key, (3, 4), path))
            if rect_key is not None and rect_key in calib:
                T = homogeneous(calib_values(calib, rect_key, (3, 3), path)) @ T
            pkey = _projection_key(camera, raw=False)
            if pkey is not None:
                T = _camera_offset(calib, pkey, path) @ T
            return as_rigid_transform(T, path, key)
    if "R" in calib and "T" in calib:  # raw calib_velo_to_cam.txt
        T = homogeneous(
            np.hstack([calib_values(calib, "R", (3, 3), path), calib_values(calib, "T", (3, 1), path)])
        )
        cam_path = path.parent / "calib_cam_to_cam.txt"
        if cam_path.is_file():
            cam = read_calib_text(cam_path)
            if "R_rect_00" in cam:
                T = homogeneous(calib_values(cam, "R_rect_00", (3, 3), cam_path)) @ T
            pkey = _projection_key(camera, raw=True)
            if pkey is not None:
                T = _camera_offset(cam, pkey, cam_path) @ T
        return as_rigid_transform(T, path, "R|T")
    raise DataError(
        path,
        f"no extrinsic found (keys: {', '.join(calib) or 'none'}); expected 'Tr', 'Tr_velo_to_cam' "
        "or 'R' + 'T' (KITTI), or use a YAML/JSON file with a 4x4 'T_cam_lidar'",
    )


def translation_and_rpy(T: np.ndarray) -> tuple[list[float], list[float]]:
    """Translation ``[x, y, z]`` (m) and ``[roll, pitch, yaw]`` (deg, ``R = Rz Ry Rx``) of a ``(4, 4)``."""
    rpy = torch.rad2deg(matrix_to_euler(torch.as_tensor(T[None, :3, :3], dtype=torch.float64)))[0]
    return [float(v) for v in T[:3, 3]], [float(v) for v in rpy]


def rotation_fields(T: np.ndarray) -> dict[str, list[float]]:
    """The rotation of a ``(4, 4)`` without gimbal lock: unit quaternion and rotation vector.

    Returns:
        ``{"rotation_quaternion_wxyz": [w, x, y, z] (w >= 0), "rotation_vector_deg": axis * angle}``.
        Both are well defined for every rotation, unlike roll/pitch/yaw at pitch +-90 deg (a
        camera looking along the LiDAR's x axis, as on KITTI), where roll and yaw blur into one.
    """
    rotation = Rotation.from_matrix(np.asarray(T, dtype=np.float64)[:3, :3])
    x, y, z, w = rotation.as_quat()
    sign = -1.0 if w < 0 else 1.0
    return {
        "rotation_quaternion_wxyz": [float(sign * v) for v in (w, x, y, z)],
        "rotation_vector_deg": [float(v) for v in np.degrees(rotation.as_rotvec())],
    }


def correction_fields(T_start: np.ndarray, T: np.ndarray) -> dict[str, Any]:
    """The correction ``dT = inv(T_start) @ T`` from a start to a result, in small angles.

    ``T = T_start @ dT``: the convention of ``dxq calibrate --perturb`` (``start = T @ inv(dT)``),
    so a perfect result reports the ``--perturb`` values. A correction is a small rotation,
    where roll/pitch/yaw are well conditioned, whatever the rig's own orientation.

    Returns:
        ``{"translation_m", "rotation_rpy_deg", "rotation_vector_deg", "angle_deg"}`` of ``dT``.
    """
    dT = np.linalg.inv(np.asarray(T_start, dtype=np.float64)) @ np.asarray(T, dtype=np.float64)
    translation, rpy = translation_and_rpy(dT)
    rotvec = rotation_fields(dT)["rotation_vector_deg"]
    return {
        "translation_m": translation,
        "rotation_rpy_deg": rpy,
        "rotation_vector_deg": rotvec,
        "angle_deg": float(np.linalg.norm(rotvec)),
    }


CONVENTION = (
    "T_cam_lidar maps LiDAR points into the camera frame (x_cam = R x_lidar + t) and is the source "
    "of truth; rotation_quaternion_wxyz and rotation_vector_deg (axis times angle) describe R without "
    "gimbal lock; roll/pitch/yaw are intrinsic Z-Y-X Euler angles, R = Rz(yaw) Ry(pitch) Rx(roll), "
    "ill-conditioned near pitch +-90 deg; correction_from_initial is dT = inv(T_initial) @ T_cam_lidar"
)


def write_extrinsic_yaml(
    path: str | Path,
    T: np.ndarray,
    extra: dict[str, Any] | None = None,
    T_initial: np.ndarray | None = None,
    quality: dict[str, Any] | None = None,
) -> Path:
    """Write ``T_cam_lidar`` (4 x 4), its translation and rotation, and ``extra`` fields.

    The rotation is given as a quaternion, a rotation vector and roll/pitch/yaw; with
    ``T_initial``, also the correction from it (:func:`correction_fields`).
    :func:`read_extrinsic` reads the file back to the same matrix (17 significant digits).

    ``quality`` (``{"verdict", "reasons", "uncertainty_95"}``) goes first in the file. With the
    verdict ``failed`` there is no ``T_cam_lidar``: the transform and its fields go under
    ``rejected``, so a tool reading ``T_cam_lidar`` cannot take it for a calibration, and
    :func:`read_extrinsic` refuses the file.
    """
    path = Path(path)
    translation, rpy = translation_and_rpy(T)
    pose: dict[str, Any] = {
        "T_cam_lidar": [[float(v) for v in row] for row in np.asarray(T, dtype=np.float64)],
        "translation_m": translation,
        **rotation_fields(T),
        "rotation_rpy_deg": rpy,
    }
    if T_initial is not None:
        pose["correction_from_initial"] = correction_fields(T_initial, T)
    doc: dict[str, Any] = {} if quality is None else {"quality": quality}
    if quality is not None and quality.get("verdict") == "failed":
        doc["rejected"] = pose
    else:
        doc.update(pose)
    doc["convention"] = CONVENTION
    doc.update(extra or {})
    path.write_text(yaml.safe_dump(doc, sort_keys=False, width=120))
    return path


def kitti_tr_line(T: np.ndarray, key: str = "Tr") -> str:
    """``"Tr: r11 r12 r13 t1 r21 ... t3"``, the top 3 x 4 of ``T`` in KITTI's row-major layout."""
    values = np.asarray(T, dtype=np.float64)[:3].reshape(-1)
    return f"{key}: " + " ".join(f"{v:.12e}" for v in values)


def write_kitti_tr(path: str | Path, T: np.ndarray) -> Path:
    """Write :func:`kitti_tr_line` (one line) to ``path``; :func:`read_extrinsic` reads it back."""
    path = Path(path)
    path.write_text(kitti_tr_line(T) + "\n")
    return path


__all__ = [
    "as_rigid_transform",
    "correction_fields",
    "kitti_tr_line",
    "read_extrinsic",
    "rotation_fields",
    "translation_and_rpy",
    "write_extrinsic_yaml",
    "write_kitti_tr",
]

"""The paper's calibration error metrics (Evaluation Metrics section)."""

from __future__ import annotations

import torch

from dxq_lightning.geometry._checks import check_shape
from dxq_lightning.geometry.se3 import inverse_transform, matrix_to_euler

ERROR_KEYS = ("E_t", "E_x", "E_y", "E_z", "E_r", "E_roll", "E_pitch", "E_yaw", "geodesic_deg")
"""Columns of :func:`calibration_error`, in the order of the paper's Table 1 (+ geodesic)."""


def geodesic_angle(R: torch.Tensor) -> torch.Tensor:
    """Rotation angle of ``R`` in radians, ``atan2(|axis|, (tr - 1) / 2)``, stable near 0 and pi.

    Args:
        R: rotations ``(B, 3, 3)``.

    Returns:
        ``(B,)`` angles in ``[0, pi]``.
    """
    check_shape("R", R, "B", 3, 3)
    skew = torch.stack([R[:, 2, 1] - R[:, 1, 2], R[:, 0, 2] - R[:, 2, 0], R[:, 1, 0] - R[:, 0, 1]], dim=-1)
    cos = (R.diagonal(dim1=1, dim2=2).sum(-1) - 1.0) / 2.0
    return torch.atan2(skew.norm(dim=-1) / 2.0, cos)


def calibration_error(T_pred: torch.Tensor, T_gt: torch.Tensor) -> dict[str, torch.Tensor]:
    """Per-frame calibration errors as defined in the paper.

    ``dT = inv(T_pred) @ T_gt = [[dR, dt], [0, 1]]``;
    ``E_t = |dt|_2`` and ``E_x, E_y, E_z = |dt_x|, |dt_y|, |dt_z|`` in centimetres;
    ``E_roll, E_pitch, E_yaw`` are the absolute Euler angles of ``dR`` from
    :func:`~dxq_lightning.geometry.matrix_to_euler` (standard pitch formula
    ``atan2(-r31, sqrt(r32^2 + r33^2))``, not the paper's misprint) and
    ``E_r = |[E_roll, E_pitch, E_yaw]|_2``, all in degrees. ``geodesic_deg`` is the
    rotation angle of ``dR`` (a convention-free check on ``E_r``).

    Args:
        T_pred: predicted extrinsics ``(B, 4, 4)``.
        T_gt: true extrinsics ``(B, 4, 4)``.

    Returns:
        Dict of ``(B,)`` tensors keyed by :data:`ERROR_KEYS`.
    """
    check_shape("T_pred", T_pred, "B", 4, 4)
    check_shape("T_gt", T_gt, T_pred.shape[0], 4, 4)
    dT = inverse_transform(T_pred) @ T_gt
    dt_cm = dT[:, :3, 3] * 100.0
    euler_deg = torch.rad2deg(matrix_to_euler(dT[:, :3, :3])).abs()
    return {
        "E_t": dt_cm.norm(dim=-1),
        "E_x": dt_cm[:, 0].abs(),
        "E_y": dt_cm[:, 1].abs(),
        "E_z": dt_cm[:, 2].abs(),
        "E_r": euler_deg.norm(dim=-1),
        "E_roll": euler_deg[:, 0],
        "E_pitch": euler_deg[:, 1],
        "E_yaw": euler_deg[:, 2],
        "geodesic_deg": torch.rad2deg(geodesic_angle(dT[:, :3, :3])),
    }

"""Random extrinsic perturbations (the paper's Data Preparation)."""

from __future__ import annotations

import torch

from dxq_lightning.geometry._checks import check_shape
from dxq_lightning.geometry.se3 import euler_to_matrix, make_transform


def perturbation_from_parameters(params: torch.Tensor) -> torch.Tensor:
    """Build perturbations from explicit parameters.

    Args:
        params: ``(n, 6)`` as ``[tx, ty, tz]`` in metres and ``[roll, pitch, yaw]`` in degrees.

    Returns:
        ``(n, 4, 4)`` transforms ``[[Rz(yaw) Ry(pitch) Rx(roll), t], [0, 1]]``.
    """
    check_shape("params", params, "n", 6)
    return make_transform(euler_to_matrix(torch.deg2rad(params[:, 3:])), params[:, :3])


def scale_unit_parameters(
    unit: torch.Tensor, max_translation: float, max_rotation_deg: float
) -> torch.Tensor:
    """Map uniform draws in ``[-1, 1]`` to perturbation parameters.

    Args:
        unit: ``(n, 6)`` values in ``[-1, 1]``.
        max_translation: half-range of each translation component in metres.
        max_rotation_deg: half-range of each Euler angle in degrees.

    Returns:
        ``(n, 6)`` parameters as accepted by :func:`perturbation_from_parameters`.
    """
    if max_translation < 0 or max_rotation_deg < 0:
        raise ValueError(
            f"perturbation ranges must be >= 0, got max_translation={max_translation}, "
            f"max_rotation_deg={max_rotation_deg}"
        )
    check_shape("unit", unit, "n", 6)
    scale = unit.new_tensor([max_translation] * 3 + [max_rotation_deg] * 3)
    return unit * scale


def sample_perturbation(
    n: int,
    max_translation: float = 0.10,
    max_rotation_deg: float = 5.0,
    generator: torch.Generator | None = None,
    dtype: torch.dtype = torch.float64,
) -> torch.Tensor:
    """Sample perturbations ``dT`` uniformly per axis.

    Translation ``t_i ~ U(-max_translation, max_translation)`` metres and Euler angles
    ``[roll, pitch, yaw]_i ~ U(-max_rotation_deg, max_rotation_deg)`` degrees, composed
    as ``dT = [[R(euler), t], [0, 1]]``. The miscalibrated extrinsic is then
    ``T_init = T_gt @ inv(dT)`` so that ``T_gt = T_init @ dT``.

    Args:
        n: number of perturbations.
        max_translation: half-range of each translation component in metres.
        max_rotation_deg: half-range of each Euler angle in degrees.
        generator: optional ``torch.Generator`` (CPU) for reproducible draws.
        dtype: floating dtype of the result.

    Returns:
        ``(n, 4, 4)`` homogeneous transforms.
    """
    if n < 0:
        raise ValueError(f"n must be >= 0, got {n}")
    unit = torch.rand(n, 6, generator=generator, dtype=torch.float64) * 2.0 - 1.0
    params = scale_unit_parameters(unit, max_translation, max_rotation_deg)
    return perturbation_from_parameters(params).to(dtype)

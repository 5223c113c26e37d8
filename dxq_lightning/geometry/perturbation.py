"""Random extrinsic perturbations (the paper's Data Preparation)."""

from __future__ import annotations

import math

import torch

from dxq_lightning.geometry.se3 import euler_to_matrix, make_transform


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
    if max_translation < 0 or max_rotation_deg < 0:
        raise ValueError(
            f"perturbation ranges must be >= 0, got max_translation={max_translation}, "
            f"max_rotation_deg={max_rotation_deg}"
        )
    u = torch.rand(n, 6, generator=generator, dtype=torch.float64) * 2.0 - 1.0
    t = u[:, :3] * max_translation
    angles = u[:, 3:] * math.radians(max_rotation_deg)
    return make_transform(euler_to_matrix(angles), t).to(dtype)

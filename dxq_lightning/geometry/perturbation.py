"""Random extrinsic perturbations (the paper's Data Preparation)."""

from __future__ import annotations

from collections.abc import Sequence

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


AxisRange = float | Sequence[float]
"""A perturbation half-range: one value for all three axes, or one per axis."""


def axis_ranges(value: AxisRange, name: str) -> tuple[float, float, float]:
    """``value`` as three per-axis half-ranges, checked (finite, ``>= 0``, one or three values).

    ``name`` is the option the value came from, for the error message.
    """
    if isinstance(value, (int, float)) and not isinstance(value, bool):
        values = [float(value)] * 3
    else:
        try:
            values = [float(v) for v in value]  # type: ignore[union-attr]
        except (TypeError, ValueError):
            raise ValueError(f"{name}: expected a number or three numbers, got {value!r}") from None
        if len(values) != 3:
            raise ValueError(f"{name}: expected a number or three numbers (one per axis), got {len(values)}")
    if not all(v >= 0 and v < float("inf") for v in values):  # also refuses NaN
        raise ValueError(f"{name}: perturbation ranges must be >= 0 and finite, got {value!r}")
    return values[0], values[1], values[2]


def scale_unit_parameters(
    unit: torch.Tensor, max_translation: AxisRange, max_rotation_deg: AxisRange
) -> torch.Tensor:
    """Map uniform draws in ``[-1, 1]`` to perturbation parameters.

    Args:
        unit: ``(n, 6)`` values in ``[-1, 1]``.
        max_translation: half-range of each translation component in metres: one value, or
            ``[tx, ty, tz]`` (e.g. ``[0, 0, 0]`` when the translation is known from CAD).
        max_rotation_deg: half-range of each Euler angle in degrees: one value, or
            ``[roll, pitch, yaw]``.

    Returns:
        ``(n, 6)`` parameters as accepted by :func:`perturbation_from_parameters`.
    """
    t = axis_ranges(max_translation, "max_translation")
    r = axis_ranges(max_rotation_deg, "max_rotation_deg")
    check_shape("unit", unit, "n", 6)
    return unit * unit.new_tensor(t + r)


def sample_perturbation(
    n: int,
    max_translation: AxisRange = 0.10,
    max_rotation_deg: AxisRange = 5.0,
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
        max_translation: half-range of each translation component in metres (one or three values).
        max_rotation_deg: half-range of each Euler angle in degrees (one or three values).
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

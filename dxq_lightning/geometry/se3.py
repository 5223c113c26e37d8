"""SE(3) and SO(3) helpers: exp/log maps, rigid inverse, Euler angles.

Conventions:
    - A twist ``xi = [rho, omega]`` puts the translation part first, as Kornia's
      ``Se3.exp`` does.
    - Euler angles are ``[roll, pitch, yaw]`` with ``R = Rz(yaw) @ Ry(pitch) @ Rx(roll)``
      (intrinsic Z-Y-X, the convention of the paper's metric).

Kornia 0.9's ``Se3.exp``/``Se3.log`` pass ``gradcheck`` in float64 at the identity and
at 1e-6 rad (see ``tests/test_geometry_se3.py``); earlier releases returned NaN gradients
at the identity, which is why those tests exist.

Kornia stores an ``Se3`` translation that does not require grad as an ``nn.Parameter``
(kornia#3208), so its outputs would require grad even for constant inputs and keep a
stray autograd graph alive. :func:`_detach_if_constant` undoes that in one place.
"""

from __future__ import annotations

import torch
from kornia.geometry.conversions import quaternion_from_euler, quaternion_to_rotation_matrix
from kornia.geometry.liegroup import Se3

from dxq_lightning.geometry._checks import check_shape


def se3_exp(xi: torch.Tensor) -> torch.Tensor:
    """Exponential map of se(3).

    Args:
        xi: twists ``(B, 6)`` as ``[rho (translation), omega (rotation, axis-angle)]``.

    Returns:
        Homogeneous transforms ``(B, 4, 4)``.
    """
    check_shape("xi", xi, "B", 6)
    return _detach_if_constant(Se3.exp(xi).matrix(), xi)


def se3_log(T: torch.Tensor) -> torch.Tensor:
    """Logarithm map of SE(3), the inverse of :func:`se3_exp`.

    Args:
        T: homogeneous transforms ``(B, 4, 4)`` with a proper rotation block.

    Returns:
        Twists ``(B, 6)`` as ``[rho, omega]``.
    """
    check_shape("T", T, "B", 4, 4)
    return _detach_if_constant(Se3.from_matrix(T).log(), T)


def _detach_if_constant(result: torch.Tensor, source: torch.Tensor) -> torch.Tensor:
    """Drop the graph Kornia attaches to results of inputs that need no gradient."""
    return result if source.requires_grad else result.detach()


def make_transform(R: torch.Tensor, t: torch.Tensor) -> torch.Tensor:
    """Assemble homogeneous transforms.

    Args:
        R: rotations ``(B, 3, 3)``.
        t: translations ``(B, 3)``.

    Returns:
        ``(B, 4, 4)`` with ``[[R, t], [0, 1]]``.
    """
    check_shape("R", R, "B", 3, 3)
    check_shape("t", t, "B", 3)
    top = torch.cat([R, t.unsqueeze(-1)], dim=-1)
    bottom = torch.zeros_like(top[:, :1, :])
    bottom[:, 0, 3] = 1.0
    return torch.cat([top, bottom], dim=1)


def inverse_transform(T: torch.Tensor) -> torch.Tensor:
    """Rigid inverse ``[[R^T, -R^T t], [0, 1]]`` (exact, no general matrix inverse).

    Args:
        T: homogeneous rigid transforms ``(B, 4, 4)``.

    Returns:
        ``(B, 4, 4)``.
    """
    check_shape("T", T, "B", 4, 4)
    R_t = T[:, :3, :3].transpose(1, 2)
    t = -(R_t @ T[:, :3, 3:4]).squeeze(-1)
    return make_transform(R_t, t)


def euler_to_matrix(angles: torch.Tensor) -> torch.Tensor:
    """Rotation matrices from Euler angles.

    Args:
        angles: ``(B, 3)`` as ``[roll, pitch, yaw]`` in radians.

    Returns:
        ``(B, 3, 3)`` equal to ``Rz(yaw) @ Ry(pitch) @ Rx(roll)``.
    """
    check_shape("angles", angles, "B", 3)
    w, x, y, z = quaternion_from_euler(angles[:, 0], angles[:, 1], angles[:, 2])
    return quaternion_to_rotation_matrix(torch.stack([w, x, y, z], dim=-1))


def matrix_to_euler(R: torch.Tensor) -> torch.Tensor:
    """Euler angles of rotation matrices, the inverse of :func:`euler_to_matrix`.

    ``roll = atan2(r32, r33)``, ``pitch = atan2(-r31, sqrt(r32^2 + r33^2))``,
    ``yaw = atan2(r21, r11)``. This is the standard Z-Y-X pitch formula; the paper
    prints ``sqrt(r31^2 + r33^2)``, which we treat as a typo (docs/design.md §2).

    Args:
        R: rotations ``(B, 3, 3)``.

    Returns:
        ``(B, 3)`` as ``[roll, pitch, yaw]`` in radians, pitch in ``[-pi/2, pi/2]``.
    """
    check_shape("R", R, "B", 3, 3)
    roll = torch.atan2(R[:, 2, 1], R[:, 2, 2])
    pitch = torch.atan2(-R[:, 2, 0], torch.sqrt(R[:, 2, 1] ** 2 + R[:, 2, 2] ** 2))
    yaw = torch.atan2(R[:, 1, 0], R[:, 0, 0])
    return torch.stack([roll, pitch, yaw], dim=-1)

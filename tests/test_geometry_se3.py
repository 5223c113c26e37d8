"""SE(3)/SO(3) maps and Euler angles against closed forms and gradcheck (docs/design.md §4)."""

import math

import pytest
import torch

from dxq_lightning.geometry import (
    euler_to_matrix,
    inverse_transform,
    make_transform,
    matrix_to_euler,
    se3_exp,
    se3_log,
)


def _rot_x(a):
    c, s = math.cos(a), math.sin(a)
    return torch.tensor([[1, 0, 0], [0, c, -s], [0, s, c]], dtype=torch.float64)


def _rot_y(a):
    c, s = math.cos(a), math.sin(a)
    return torch.tensor([[c, 0, s], [0, 1, 0], [-s, 0, c]], dtype=torch.float64)


def _rot_z(a):
    c, s = math.cos(a), math.sin(a)
    return torch.tensor([[c, -s, 0], [s, c, 0], [0, 0, 1]], dtype=torch.float64)


def _rodrigues(omega: torch.Tensor) -> torch.Tensor:
    """Closed-form SO(3) exp for one axis-angle vector (float64 oracle)."""
    theta = omega.norm()
    k = omega / theta
    Kx = torch.tensor([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]], dtype=torch.float64)
    return torch.eye(3, dtype=torch.float64) + math.sin(theta) * Kx + (1 - math.cos(theta)) * Kx @ Kx


def test_exp_matches_closed_form_rotation_and_left_jacobian():
    xi = torch.tensor([[0.3, -0.2, 0.5, 0.4, -0.1, 0.7]], dtype=torch.float64)
    T = se3_exp(xi)[0]
    rho, omega = xi[0, :3], xi[0, 3:]
    theta = omega.norm()
    Kx = torch.tensor(
        [[0, -omega[2], omega[1]], [omega[2], 0, -omega[0]], [-omega[1], omega[0], 0]],
        dtype=torch.float64,
    )
    V = (
        torch.eye(3, dtype=torch.float64)
        + (1 - math.cos(theta)) / theta**2 * Kx
        + (theta - math.sin(theta)) / theta**3 * Kx @ Kx
    )
    torch.testing.assert_close(T[:3, :3], _rodrigues(omega), atol=1e-12, rtol=0)
    torch.testing.assert_close(T[:3, 3], V @ rho, atol=1e-12, rtol=0)
    torch.testing.assert_close(T[3], torch.tensor([0, 0, 0, 1.0], dtype=torch.float64))


@pytest.mark.parametrize("scale", [1e-7, 1e-3, 0.5, 2.0])
def test_exp_log_round_trip(scale):
    g = torch.Generator().manual_seed(1)
    xi = (torch.rand(16, 6, generator=g, dtype=torch.float64) * 2 - 1) * scale
    torch.testing.assert_close(se3_log(se3_exp(xi)), xi, atol=1e-9, rtol=1e-7)


def test_log_exp_round_trip_on_transforms():
    g = torch.Generator().manual_seed(2)
    xi = (torch.rand(16, 6, generator=g, dtype=torch.float64) * 2 - 1) * 0.8
    T = se3_exp(xi)
    torch.testing.assert_close(se3_exp(se3_log(T)), T, atol=1e-10, rtol=0)


def test_float32_small_angles_stay_accurate():
    """fp32 cancellation in (1 - cos t)/t^2 would show up at calibration-sized angles."""
    xi64 = torch.tensor([[0.05, -0.02, 0.01, 1e-5, -2e-5, 3e-6]], dtype=torch.float64)
    T32 = se3_exp(xi64.float())
    torch.testing.assert_close(T32.double(), se3_exp(xi64), atol=1e-6, rtol=0)
    torch.testing.assert_close(se3_log(T32).double(), xi64, atol=1e-6, rtol=0)


@pytest.mark.parametrize("angle", [0.0, 1e-6])
def test_gradcheck_exp_and_log_near_identity(angle):
    xi = torch.full((2, 6), angle, dtype=torch.float64)
    xi[:, :3] = torch.tensor([0.01, -0.02, 0.03], dtype=torch.float64)
    xi.requires_grad_(True)
    assert torch.autograd.gradcheck(lambda v: se3_exp(v), (xi,))
    T = se3_exp(xi.detach()).requires_grad_(True)
    assert torch.autograd.gradcheck(lambda m: se3_log(m), (T,))
    assert torch.isfinite(torch.autograd.functional.jacobian(lambda m: se3_log(m), T)).all()


def test_gradcheck_exp_and_log_generic():
    g = torch.Generator().manual_seed(3)
    xi = ((torch.rand(3, 6, generator=g, dtype=torch.float64) * 2 - 1) * 0.3).requires_grad_(True)
    assert torch.autograd.gradcheck(lambda v: se3_exp(v), (xi,))
    T = se3_exp(xi.detach()).requires_grad_(True)
    assert torch.autograd.gradcheck(lambda m: se3_log(m), (T,))


def test_euler_to_matrix_is_zyx_product():
    angles = torch.tensor([[0.1, -0.2, 0.3], [-1.0, 0.7, 2.5]], dtype=torch.float64)
    R = euler_to_matrix(angles)
    for i, (r, p, y) in enumerate(angles.tolist()):
        torch.testing.assert_close(R[i], _rot_z(y) @ _rot_y(p) @ _rot_x(r), atol=1e-12, rtol=0)


def test_matrix_to_euler_inverts_euler_to_matrix():
    g = torch.Generator().manual_seed(4)
    angles = torch.rand(64, 3, generator=g, dtype=torch.float64) * 2 - 1
    angles = angles * torch.tensor([math.pi, math.pi / 2 * 0.99, math.pi])
    torch.testing.assert_close(matrix_to_euler(euler_to_matrix(angles)), angles, atol=1e-10, rtol=0)


def test_matrix_to_euler_uses_standard_pitch_formula():
    # Hand-built: pitch alone.  R = Ry(0.3): r31 = -sin(0.3), r32 = 0, r33 = cos(0.3)
    R = (_rot_z(0.2) @ _rot_y(0.3) @ _rot_x(0.4)).unsqueeze(0)
    roll, pitch, yaw = matrix_to_euler(R)[0].tolist()
    assert pitch == pytest.approx(0.3, abs=1e-12)
    assert roll == pytest.approx(0.4, abs=1e-12)
    assert yaw == pytest.approx(0.2, abs=1e-12)


def test_inverse_transform_is_matrix_inverse():
    g = torch.Generator().manual_seed(5)
    T = se3_exp(torch.rand(8, 6, generator=g, dtype=torch.float64))
    torch.testing.assert_close(inverse_transform(T), torch.linalg.inv(T), atol=1e-12, rtol=0)
    eye = torch.eye(4, dtype=torch.float64).expand(8, 4, 4)
    torch.testing.assert_close(inverse_transform(T) @ T, eye, atol=1e-12, rtol=0)


def test_shape_errors_are_readable():
    with pytest.raises(ValueError, match=r"xi must have shape \(B, 6\)"):
        se3_exp(torch.zeros(6))
    with pytest.raises(ValueError, match=r"angles must have shape"):
        euler_to_matrix(torch.zeros(2, 4))
    with pytest.raises(ValueError, match=r"t must have shape"):
        make_transform(torch.eye(3)[None], torch.zeros(1, 4))


def test_constant_inputs_give_constant_outputs():
    """Kornia wraps the translation in an nn.Parameter (kornia#3208); we must not leak it."""
    xi = torch.tensor([[0.1, 0.2, 0.3, 0.01, 0.02, 0.03]])
    assert not se3_exp(xi).requires_grad
    assert not se3_log(se3_exp(xi)).requires_grad
    xi.requires_grad_(True)
    T = se3_exp(xi)
    T[:, :3, 3].sum().backward()
    assert xi.grad is not None and xi.grad[0, :3].abs().sum() > 0

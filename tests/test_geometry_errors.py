"""The paper's error metric on hand-built transforms with known answers."""

import math

import pytest
import torch

from dxq_lightning.geometry import calibration_error, euler_to_matrix, inverse_transform, make_transform

EYE = torch.eye(4, dtype=torch.float64)


def _T(roll=0.0, pitch=0.0, yaw=0.0, t=(0.0, 0.0, 0.0)):
    angles = torch.tensor([[math.radians(roll), math.radians(pitch), math.radians(yaw)]], dtype=torch.float64)
    return make_transform(euler_to_matrix(angles), torch.tensor([t], dtype=torch.float64))


def test_pure_translation_error_in_cm():
    T_gt = _T(t=(0.03, -0.04, 0.12))
    err = calibration_error(EYE[None], T_gt)
    assert err["E_t"].item() == pytest.approx(13.0)  # sqrt(3^2 + 4^2 + 12^2)
    assert err["E_x"].item() == pytest.approx(3.0)
    assert err["E_y"].item() == pytest.approx(4.0)
    assert err["E_z"].item() == pytest.approx(12.0)
    assert err["E_r"].item() == pytest.approx(0.0, abs=1e-12)


def test_single_axis_rotations():
    for axis, kwargs in (("E_roll", {"roll": -2.0}), ("E_pitch", {"pitch": 2.0}), ("E_yaw", {"yaw": -2.0})):
        err = calibration_error(EYE[None], _T(**kwargs))
        assert err[axis].item() == pytest.approx(2.0, abs=1e-10)
        assert err["E_r"].item() == pytest.approx(2.0, abs=1e-10)
        assert err["geodesic_deg"].item() == pytest.approx(2.0, abs=1e-10)
        others = [k for k in ("E_roll", "E_pitch", "E_yaw") if k != axis]
        assert all(err[k].item() == pytest.approx(0.0, abs=1e-10) for k in others)


def test_combined_rotation_uses_euler_vector_norm():
    err = calibration_error(EYE[None], _T(roll=3.0, pitch=-4.0, yaw=1.0))
    assert err["E_roll"].item() == pytest.approx(3.0, abs=1e-10)
    assert err["E_pitch"].item() == pytest.approx(4.0, abs=1e-10)
    assert err["E_yaw"].item() == pytest.approx(1.0, abs=1e-10)
    assert err["E_r"].item() == pytest.approx(math.sqrt(26.0), abs=1e-10)


def test_error_is_of_inv_pred_times_gt():
    """dT = inv(T_pred) @ T_gt: the translation error is expressed in T_pred's frame."""
    T_pred = _T(yaw=90.0)
    T_gt = T_pred @ _T(t=(0.10, 0.0, 0.0))
    err = calibration_error(T_pred, T_gt)
    assert err["E_x"].item() == pytest.approx(10.0) and err["E_y"].item() == pytest.approx(0.0, abs=1e-9)
    # swapping the roles changes the axis split but not the norms
    swapped = calibration_error(T_gt, T_pred)
    assert swapped["E_t"].item() == pytest.approx(10.0)


def test_batched_and_exact_at_zero():
    T = torch.cat([_T(roll=1.0, t=(0.01, 0, 0)), _T(), _T(yaw=-0.5)])
    err = calibration_error(T, T)
    for v in err.values():
        assert v.shape == (3,)
        assert torch.all(v.abs() < 1e-9)
    err = calibration_error(inverse_transform(T), EYE.expand(3, 4, 4))
    assert err["E_roll"][0].item() == pytest.approx(1.0, abs=1e-10)

"""``refine_extrinsic`` recovers a known perturbation, and bad frames give one-line errors.

Synthetic scenes have LiDAR intensity tied to the surface albedo the camera sees, so the
information term has a true optimum at the generator's extrinsic (known exactly).
"""

import numpy as np
import pytest
import torch

from dxq_lightning.calibration.direct import (
    DEFAULT_SCHEDULE,
    DirectInputError,
    DirectResult,
    prepare_view,
    refine_extrinsic,
)
from dxq_lightning.data.frame import Frame
from dxq_lightning.data.synthetic import SyntheticScenes
from dxq_lightning.geometry import calibration_error, inverse_transform, perturbation_from_parameters


@pytest.fixture(scope="module")
def scenes():
    source = SyntheticScenes(3, seed=5, image_size=(188, 621), scan="fov")
    return [source[i] for i in range(3)]


def perturbed(T, params):
    dT = perturbation_from_parameters(torch.tensor([params], dtype=torch.float64))
    return (torch.as_tensor(T)[None] @ inverse_transform(dT))[0].numpy()


def errors(T, T_truth):
    e = calibration_error(torch.as_tensor(T)[None], torch.as_tensor(T_truth)[None])
    return {k: float(v[0]) for k, v in e.items()}


def test_rotation_only_recovers_a_known_rotation_and_keeps_the_translation(scenes):
    truth = [f.T_cam_lidar for f in scenes]
    starts = [perturbed(T, [0.0, 0.0, 0.0, 1.5, -1.0, 2.0]) for T in truth]
    result = refine_extrinsic(scenes, starts, estimate="rotation")
    assert isinstance(result, DirectResult) and result.frames == 3
    for T, T_start, T_truth in zip(result.transforms(starts), starts, truth):
        e = errors(T, T_truth)
        assert e["E_r"] < 0.3, e  # from 2.7 degrees
        np.testing.assert_allclose(T[:3, 3], T_start[:3, 3], atol=1e-12)  # the start's translation is kept
    assert np.all(result.parameters[:3] == 0)
    assert result.objective_final < result.objective_start
    resolution = result.confidence.resolution
    assert np.isnan(resolution[:3]).all() and np.isfinite(resolution[3:]).all()


def test_six_dof_recovers_a_known_perturbation(scenes):
    truth = scenes[0].T_cam_lidar
    params = [0.04, -0.03, 0.03, 1.0, 1.5, -1.0]
    start = perturbed(truth, params)
    starts = [perturbed(f.T_cam_lidar, params) for f in scenes]
    e0 = errors(start, truth)
    # the edges branch alone estimates the translation too
    edges = refine_extrinsic(scenes, starts, schedule=DEFAULT_SCHEDULE[:1])
    e = errors(edges.T, truth)
    assert edges.branch == "edges"
    assert e["E_r"] < 0.3 and e["E_r"] < e0["E_r"] / 5, (e0, e)
    assert e["E_t"] < e0["E_t"], (e0, e)
    # both branches: the rotation is recovered whichever wins; the gradients branch keeps the translation
    result = refine_extrinsic(scenes, starts)
    e = errors(result.T, truth)
    assert e["E_r"] < 0.3, (e0, e)
    assert e["E_t"] < e0["E_t"] + 1e-9, (e0, e)
    if result.branch == "gradients":
        np.testing.assert_allclose(result.parameters[:3], 0.0)


def frame_like(frame, **changes):
    fields = dict(image=frame.image, points=frame.points, K=frame.K, T_cam_lidar=frame.T_cam_lidar,
                  frame_id="bad/7", camera="image_2")  # fmt: skip
    fields.update(changes)
    return Frame(**fields)


@pytest.mark.parametrize(
    ("change", "message"),
    [
        ("behind", "frame bad/7: no LiDAR points in view"),
        ("constant_image", "frame bad/7: the camera image is constant"),
        ("zero_intensity", "frame bad/7: every LiDAR intensity in view is 0"),
    ],
)
def test_bad_frames_give_one_line_errors(scenes, change, message):
    f = scenes[0]
    if change == "behind":  # the scan mirrored to behind the rig
        bad = frame_like(f, points=np.column_stack([f.points[:, :3] * [-1, -1, 1], f.points[:, 3]]))
    elif change == "constant_image":
        bad = frame_like(f, image=np.full_like(f.image, 128))
    else:
        bad = frame_like(f, points=np.column_stack([f.points[:, :3], np.zeros(len(f.points))]))
    with pytest.raises(DirectInputError) as info:
        prepare_view(bad, bad.T_cam_lidar)
    text = str(info.value)
    assert text.startswith(message) and "\n" not in text
    with pytest.raises(DirectInputError, match=message.split(": ")[1]):
        refine_extrinsic([scenes[1], bad], scenes[1].T_cam_lidar)


def test_powell_from_a_start_beyond_the_bound_searches_inside_it():
    # a grid cell can lie further beyond the bound than the stage's trust region reaches
    from dxq_lightning.calibration.direct.schedule import Stage
    from dxq_lightning.calibration.direct.search_pass import powell

    target = np.array([0.0, 0.04, 0.0, 0.0, np.deg2rad(1.0), 0.0])
    bounds = np.stack([-np.array([0.05] * 3 + [np.deg2rad(3.0)] * 3), np.array([0.05] * 3 + [np.deg2rad(3.0)] * 3)])
    stage = Stage(0, point_step=1, step_m=0.01, step_deg=0.25, translation=True, radius=2.0)
    start = np.array([0.0, 0.2, 0.0, 0.0, np.deg2rad(8.0), 0.0])  # 15 cm and 5 deg beyond the bound
    free = np.ones(6, dtype=bool)
    found = powell(lambda p: float(np.sum(((p - target) / 0.01) ** 2)), start, free, stage, bounds)
    assert np.all(found >= bounds[0] - 1e-12) and np.all(found <= bounds[1] + 1e-12)
    # from the clipped start (5 cm, 3 deg) within the trust region of 2 steps: y reaches the optimum,
    # the pitch the region's edge towards it (3 - 2 x 0.25 deg)
    assert found[1] == pytest.approx(0.04, abs=1e-4) and np.rad2deg(found[4]) == pytest.approx(2.5, abs=1e-3)

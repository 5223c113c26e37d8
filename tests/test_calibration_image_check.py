"""The image-swap check of ``dxq calibrate``: verdicts on hand-built poses, and end to end."""

import numpy as np
import pytest
import torch
from test_calibration_cli import save_checkpoint, write_rig
from stand_in_nets import stand_in_output
from test_experiments_image_swap_control import synthetic_samples

from dxq_lightning.cli.calibrate import calibrate_main
from dxq_lightning.calibration.image_check import (
    MIN_ROTATION_DEG,
    compare_estimates,
    swapped_samples,
)
from dxq_lightning.geometry import perturbation_from_parameters
from dxq_lightning.model import DXQCalibrator
from dxq_lightning.training.module import DXQNetModule


def _pose(tx, ty, tz, roll, pitch, yaw):
    """(4, 4) float64 from metres and degrees (the project's Euler convention)."""
    return perturbation_from_parameters(torch.tensor([[tx, ty, tz, roll, pitch, yaw]], dtype=torch.float64))[
        0
    ].numpy()


START = [np.eye(4) for _ in range(3)]
OWN = [_pose(0.0, 0.0, 0.0, 0.0, 0.0, 2.0) for _ in range(3)]  # every frame corrected by 2 deg of yaw


def test_same_answer_with_another_image_fails_the_check():
    check = compare_estimates(START, OWN, [T.copy() for T in OWN])
    assert check.passed is False
    assert check.rotation_correction_deg == pytest.approx(2.0, abs=1e-9)
    assert check.rotation_change_deg == pytest.approx(0.0, abs=1e-6)
    assert "hardly depends on the camera image" in check.message


def test_another_answer_with_another_image_passes():
    swapped = [_pose(0.0, 0.0, 0.0, 0.0, 0.0, -1.0) for _ in range(3)]  # 3 deg away from OWN
    check = compare_estimates(START, OWN, swapped)
    assert check.passed is True
    assert check.rotation_change_deg == pytest.approx(3.0, abs=1e-6)


def test_a_small_change_against_a_large_translation_correction_fails():
    own = [_pose(0.10, 0.0, 0.0, 0.0, 0.0, 0.0) for _ in range(3)]  # 10 cm, no rotation
    swapped = [_pose(0.09, 0.0, 0.0, 0.0, 0.0, 0.0) for _ in range(3)]  # 1 cm away: 10%
    check = compare_estimates(START, own, swapped)
    assert check.passed is False and check.translation_change_cm == pytest.approx(1.0, abs=1e-9)
    assert "translation" in check.message and "rotation" not in check.message  # 0 deg is not testable


def test_untestable_cases():
    tiny = [_pose(0.0, 0.0, 0.0, 0.0, 0.0, MIN_ROTATION_DEG / 2) for _ in range(3)]
    assert compare_estimates(START, tiny, tiny).passed is None
    assert compare_estimates(START[:1], OWN[:1], OWN[:1]).passed is None


def test_swapped_samples_take_the_image_half_the_set_away():
    samples = [{"image": torch.full((3, 2, 2), float(i)), "depth_id": i} for i in range(4)]
    swapped = swapped_samples(samples)
    assert [int(s["image"][0, 0, 0]) for s in swapped] == [2, 3, 0, 1]
    assert [s["depth_id"] for s in swapped] == [0, 1, 2, 3]  # everything else stays


@pytest.fixture(scope="module")
def image_blind_checkpoint(tmp_path_factory):
    """An untrained small model made blind to the image: zero RGB features, no image in the context."""
    torch.manual_seed(0)
    module = DXQNetModule.from_hparams(dict(size="small", iterations=2))
    with torch.no_grad():
        module.net.rgb_encoder.head.weight.zero_()
        module.net.rgb_encoder.head.bias.zero_()
        module.net.context_encoder.stem[0].weight[:, 1:].zero_()  # channels 1-3: the RGB image
    return save_checkpoint(module, tmp_path_factory.mktemp("ckpt") / "blind.ckpt")


def test_calibrate_fails_when_the_model_ignores_the_image(image_blind_checkpoint, tmp_path, capsys):
    rig = write_rig(tmp_path / "rig", n=4)
    out = tmp_path / "out"
    argv = ["--ckpt", str(image_blind_checkpoint), "--data", str(rig), "--out", str(out),
            "--perturb", "0.03", "-0.02", "0.02", "1.5", "-1.0", "2.0",
            "--image-size", "64", "256", "--min-points", "200", "--overlays", "0", "--no-progress", "--threads", "1"]  # fmt: skip
    assert calibrate_main(argv) == 3  # the verdict: failed
    captured = capsys.readouterr()
    assert "hardly depends on the camera image" in captured.err
    assert "image check FAILED" in captured.out
    assert "Image-swap check FAILED" in (out / "report.html").read_text()
    import yaml

    doc = yaml.safe_load((out / "extrinsic.yaml").read_text())
    assert doc["image_check"]["passed"] is False and doc["image_check"]["frames"] == 4
    assert doc["image_check"]["rotation_change_deg"] < 1e-6  # blind: exactly the same answer
    assert doc["quality"]["verdict"] == "failed" and "T_cam_lidar" not in doc
    assert "image_check_failed" in [r["code"] if isinstance(r, dict) else r for r in doc["quality"]["reasons"]]


def test_the_check_can_be_turned_off(image_blind_checkpoint, tmp_path, capsys):
    rig = write_rig(tmp_path / "rig", n=3)
    argv = ["--ckpt", str(image_blind_checkpoint), "--data", str(rig), "--out", str(tmp_path / "out"),
            "--image-size", "64", "256", "--min-points", "200", "--overlays", "0", "--no-progress",
            "--threads", "1", "--image-check-frames", "0", "--start-check", "off"]  # fmt: skip
    assert calibrate_main(argv) == 0  # uncertain at best (checks not run), not failed
    captured = capsys.readouterr()
    assert "image check" not in captured.out and "camera image" not in captured.err


class _ImageShiftNet(torch.nn.Module):
    """A stand-in network that reads its answer from the image: a horizontal flow set by brightness."""

    def forward(self, image, depth, iterations=None, return_features=False, rgb_features=None):
        shift = (image.mean(dim=(1, 2, 3)) - 0.5) * 100.0  # px
        flow = torch.zeros(image.shape[0], 2, *image.shape[-2:], dtype=image.dtype)
        flow[:, 0] = shift[:, None, None]
        return stand_in_output([flow], [torch.ones_like(flow)], image, depth, return_features)


def test_a_model_that_reads_the_image_passes():
    from dxq_lightning.calibration import image_swap_check, run_batch

    calibrator = DXQCalibrator(_ImageShiftNet()).eval()
    samples = synthetic_samples(4)
    for sample, brightness in zip(samples, (0.2, 0.4, 0.6, 0.8)):  # flows of -30, -10, +10, +30 px
        sample["image"] = torch.full_like(sample["image"], brightness)
    with torch.no_grad():
        T_own = list(run_batch(calibrator, samples).T_pred.double().numpy())
        check = image_swap_check(calibrator, samples, T_own, batch_size=3)
    assert check.passed is True, check.message
    assert check.rotation_change_deg > check.rotation_correction_deg  # 40 px changes against 10-30 px fixes


def test_frames_of_one_static_scene_give_no_verdict():
    from dxq_lightning.calibration import image_swap_check

    samples = [{"image": torch.full((3, 4, 4), 0.5)} for _ in range(3)]  # identical images
    check = image_swap_check(None, samples, OWN, batch_size=2)  # never reaches the model
    assert check.passed is None and "nearly the same" in check.message



class _CountingShiftNet(_ImageShiftNet):
    """:class:`_ImageShiftNet` that counts its forward passes."""

    def __init__(self):
        super().__init__()
        self.calls = 0

    def forward(self, *args, **kwargs):
        self.calls += 1
        return super().forward(*args, **kwargs)


def _rig_frames(tmp_path, n):
    from dxq_lightning.calibration.pipeline import CalibrateOptions, open_source

    rig = write_rig(tmp_path / "rig", n=n)
    source, _, _ = open_source(CalibrateOptions(data=str(rig), out=str(tmp_path / "out")))
    return source


def test_frame_estimates_keep_the_first_pass(tmp_path):
    """``T_first_pass`` is what a one-pass calibrator returns, ``T_pred`` what all passes return (bit for bit)."""
    from dxq_lightning.calibration.estimate import estimate_frames

    source = _rig_frames(tmp_path, 3)
    start = lambda index, frame: frame.T_cam_lidar @ _pose(0.03, -0.02, 0.01, 1.0, -0.5, 0.8)  # noqa: E731
    args = dict(image_size=(80, 256), batch_size=2, min_points=50, progress=False)
    three = DXQCalibrator(_ImageShiftNet(), refinement_rounds=3).eval()
    full = estimate_frames(three, source, range(3), start, **args)
    one = estimate_frames(three.with_settings(refinement_rounds=1), source, range(3), start, **args)
    for est_full, est_one in zip(full, one):
        np.testing.assert_array_equal(est_full.T_first_pass, est_one.T_pred)
        assert not np.array_equal(est_full.T_pred, est_one.T_pred)  # the refinement passes moved it on


def test_the_pipelines_check_runs_one_pass_per_swapped_frame(tmp_path):
    """``run_image_check`` compares first passes: one network pass per swapped batch, whatever the rounds."""
    from types import SimpleNamespace

    from dxq_lightning.calibration.estimate import estimate_frames
    from dxq_lightning.calibration.pipeline import select_frames
    from dxq_lightning.calibration.rounds import run_image_check

    source = _rig_frames(tmp_path, 4)
    start = lambda index, frame: frame.T_cam_lidar  # noqa: E731
    net = _CountingShiftNet()
    calibrator = DXQCalibrator(net, refinement_rounds=4).eval()
    estimates = estimate_frames(calibrator, source, range(4), start, (80, 256), 2, 50, progress=False)
    assert net.calls == 2 * 4  # two batches, four passes each
    args = SimpleNamespace(image_check_frames=16, min_points=50, max_points=None, batch_size=2)
    net.calls = 0
    check = run_image_check(args, calibrator, source, start, (80, 256), estimates, select_frames)
    assert net.calls == 2  # two batches of swapped images, one pass each
    assert check.frames == 4

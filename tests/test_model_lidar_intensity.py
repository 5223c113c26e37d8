"""The LiDAR intensity channel (``network.lidar_intensity``, off by default): its per-frame CDF normalisation,
the intensity image of the z-buffer, the depth max filter carrying the winner's intensity, weights trained
without it growing into a network with it (the same numbers), and every path that feeds the network."""

from __future__ import annotations

import logging
from pathlib import Path

import numpy as np
import pytest
import torch
import yaml
from scipy.stats import rankdata

from dxq_lightning.calibration.estimate import FrameEstimate, is_constant
from dxq_lightning.calibration.methods import constant_intensity_message
from dxq_lightning.calibration.pipeline import CalibrateOptions
from dxq_lightning.cli import main
from dxq_lightning.data.dataset import CalibrationDataset, collate_calibration, render_batch_targets
from dxq_lightning.data.synthetic import SyntheticScenes
from dxq_lightning.geometry import frame_intensity_cdf, lidar_input, render_calibration_targets
from dxq_lightning.model import DXQCalibrator, DXQNet
from dxq_lightning.model.config import NetworkConfig
from dxq_lightning.model.dxqnet import dilate_lidar
from dxq_lightning.training.module import DXQNetModule
from dxq_lightning.training.settings import OptimConfig

SIZE = (64, 208)


@pytest.fixture(scope="module")
def batch():
    frames = SyntheticScenes(2, seed=5, image_size=SIZE, scan="fov")
    ds = CalibrationDataset(frames, image_size=SIZE, split="test", seed=1, max_points=3000)
    return collate_calibration([ds[0], ds[1]])


def _cdf_reference(values: np.ndarray, frames: np.ndarray) -> np.ndarray:
    """scipy's ranks, frame by frame: (values <= each) / count."""
    out = np.zeros(len(values))
    for b in np.unique(frames):
        mine = frames == b
        out[mine] = rankdata(values[mine], method="max") / mine.sum()
    return out


# -- the normalisation ------------------------------------------------------------------------
def test_the_cdf_is_scipys_max_rank_over_the_frames_count_with_ties_alike():
    rng = np.random.default_rng(0)
    values = rng.integers(0, 40, 500).astype(np.float64)  # many ties
    frames = rng.integers(0, 3, 500)  # frames interleaved, one of them possibly small
    got = frame_intensity_cdf(torch.from_numpy(values), torch.from_numpy(frames), 4).numpy()
    np.testing.assert_array_equal(got, _cdf_reference(values, frames))
    assert got.min() > 0 and got.max() == 1.0
    for b in range(3):  # equal intensities of a frame, equal channel values
        mine = frames == b
        for v in np.unique(values[mine]):
            assert len(set(got[mine & (values == v)])) == 1
    assert frame_intensity_cdf(torch.zeros(0), torch.zeros(0, dtype=torch.long), 2).shape == (0,)
    odd = torch.tensor([float("nan"), 1.0, float("inf"), 2.0])  # NaN lowest, +inf highest
    assert frame_intensity_cdf(odd, torch.zeros(4, dtype=torch.long), 1).tolist() == [0.25, 0.5, 1.0, 0.75]


def _scan(n: int = 400, seed: int = 0):
    """``n`` points 4-30 m in front of an identity camera on a 48 x 64 image, intensities 0.01 ... 0.99."""
    g = torch.Generator().manual_seed(seed)
    K = torch.tensor([[[60.0, 0.0, 31.5], [0.0, 60.0, 23.5], [0.0, 0.0, 1.0]]])
    z = 4.0 + 26.0 * torch.rand(n, generator=g, dtype=torch.float64)
    u = torch.rand(n, generator=g, dtype=torch.float64) * 63
    v = torch.rand(n, generator=g, dtype=torch.float64) * 47
    points = torch.stack(((u - 31.5) * z / 60.0, (v - 23.5) * z / 60.0, z), -1)[None].float()
    intensity = (torch.randint(1, 100, (1, n), generator=g) / 100.0).double()  # a grid of values: ties
    return points, K, torch.eye(4)[None], intensity


def _render(points, K, T, intensity, point_mask=None, size=(48, 64)):
    return render_calibration_targets(points, K, T, T, *size, point_mask=point_mask, intensity=intensity)


def test_any_monotone_response_gives_the_same_channel():
    points, K, T, intensity = _scan()
    plain = _render(points, K, T, intensity).intensity
    for gain, gamma in ((255.0, 1.0), (3.0, 0.5), (0.01, 2.2)):
        assert torch.equal(_render(points, K, T, gain * intensity**gamma).intensity, plain)
    drawn = plain > 0
    assert torch.equal(drawn, _render(points, K, T, None).depth > 0)  # drawn where the depth is
    assert plain.max() == 1.0 and plain[drawn].unique().numel() > 20


def test_the_intensity_image_holds_the_owners_cdf_at_its_pixel_as_a_plain_z_buffer_says():
    """Reference: a Python loop over a few points (nearest wins, ties to the lowest index), then the CDF of
    the owners' intensities with scipy; a point outside the image and one behind the camera draw nothing."""
    fx, cx, cy, H, W = 50.0, 7.5, 5.5, 12, 16
    # (col, row, z, intensity): (3, 2) is hit three times, the nearest (z=4) at index 2 and 5: index 2 wins
    spots = [(3, 2, 9.0, 7.0), (10, 8, 5.0, 2.0), (3, 2, 4.0, 3.0), (15, 11, 20.0, 3.0), (3, 2, 12.0, 99.0),
             (3, 2, 4.0, 50.0), (0, 0, 6.0, 1.0), (40, 3, 5.0, 0.5), (5, 5, -3.0, 0.1)]  # fmt: skip
    points = torch.tensor([[((c + 0.1 - cx) * z / fx, (r - 0.2 - cy) * z / fx, z) for c, r, z, _ in spots]])
    intensity = torch.tensor([[i for *_, i in spots]])
    K = torch.tensor([[[fx, 0.0, cx], [0.0, fx, cy], [0.0, 0.0, 1.0]]])
    got = _render(points, K, torch.eye(4)[None], intensity, size=(H, W)).intensity[0, 0]

    owner: dict[tuple[int, int], int] = {}
    for n, (x, y, z) in enumerate(points[0].tolist()):
        if z <= 0.1:
            continue
        col, row = int(np.floor(fx * x / z + cx + 0.5)), int(np.floor(fx * y / z + cy + 0.5))
        if not (0 <= col < W and 0 <= row < H):
            continue
        best = owner.get((row, col))
        if best is None or 1 / z > 1 / points[0, best, 2].item():  # strictly nearer: the lowest index keeps ties
            owner[(row, col)] = n
    assert owner[(2, 3)] == 2 and len(owner) == 4
    pixels = list(owner)
    cdf = rankdata([intensity[0, owner[p]].item() for p in pixels], method="max") / len(pixels)
    expected = torch.zeros(H, W, dtype=got.dtype)
    for p, value in zip(pixels, cdf):
        expected[p] = float(value)
    torch.testing.assert_close(got, expected, rtol=0, atol=0)


def test_padding_points_are_ignored_and_the_rest_of_the_targets_do_not_change():
    points, K, T, intensity = _scan(300, seed=1)
    other, _, _, other_intensity = _scan(200, seed=2)
    padded = torch.cat((other, points[:, :100] * 0.5), 1)  # padding in view, with huge intensities
    pad_intensity = torch.cat((other_intensity, torch.full((1, 100), 1e6, dtype=torch.float64)), 1)
    both = torch.cat((points, padded), 0)
    mask = torch.ones(2, 300, dtype=torch.bool)
    mask[1, 200:] = False
    K2, T2 = K.expand(2, -1, -1), T.expand(2, -1, -1)
    together = _render(both, K2, T2, torch.cat((intensity, pad_intensity)), mask)
    assert torch.equal(together.intensity[0], _render(points, K, T, intensity).intensity[0])
    assert torch.equal(together.intensity[1], _render(other, K, T, other_intensity).intensity[0])
    without = _render(both, K2, T2, None, mask)
    assert without.intensity is None
    for name in ("depth", "flow", "mask", "pixel", "visible", "owner_key", "owner_point"):
        assert torch.equal(getattr(together, name), getattr(without, name)), name


def test_lidar_input_stacks_the_channels_or_refuses_targets_without_intensity():
    points, K, T, intensity = _scan()
    targets = _render(points, K, T, intensity)
    assert lidar_input(targets, False) is targets.depth
    both = lidar_input(targets, True)
    assert both.shape == (1, 2, 48, 64) and torch.equal(both[:, :1], targets.depth)
    with pytest.raises(ValueError, match="network.lidar_intensity"):
        lidar_input(_render(points, K, T, None), True)


# -- the network ------------------------------------------------------------------------------
def _sparse_lidar(batch: int, height: int, width: int, seed: int, dtype=torch.float32) -> torch.Tensor:
    """``(B, 2, H, W)``: inverse depth and intensity at a random 15 % of the pixels, 0 elsewhere."""
    g = torch.Generator().manual_seed(seed)
    drawn = torch.rand(batch, 1, height, width, generator=g) < 0.15
    depth = (0.03 + 0.3 * torch.rand(batch, 1, height, width, generator=g)) * drawn
    intensity = torch.rand(batch, 1, height, width, generator=g).clamp(min=0.01) * drawn
    return torch.cat((depth, intensity), 1).to(dtype)


def test_the_depth_max_filter_gives_each_pixel_the_intensity_of_the_depth_winner():
    lidar = _sparse_lidar(2, 16, 24, seed=3)
    out = dilate_lidar(lidar, 3)
    assert torch.equal(out[:, :1], dilate_lidar(lidar[:, :1], 3))  # the depth as without the intensity
    depth, intensity = lidar[:, 0], lidar[:, 1]
    for b in range(2):
        for r in range(16):
            for c in range(24):
                window = depth[b, max(r - 1, 0) : r + 2, max(c - 1, 0) : c + 2]
                if window.max() == 0:
                    assert out[b, 1, r, c] == 0
                    continue
                rr, cc = np.unravel_index(int(window.argmax()), tuple(window.shape))
                assert out[b, 0, r, c] == window.max()
                assert out[b, 1, r, c] == intensity[b, max(r - 1, 0) + rr, max(c - 1, 0) + cc]
    net = DXQNet("small", iterations=1, depth_dilation=3, lidar_intensity=True)
    image = torch.rand(2, 3, 16, 24)
    _, prepared = net._prepare_inputs(image, lidar)
    assert torch.equal(prepared[:, 1], out[:, 1]) and torch.equal(prepared[:, 0], out[:, 0] * 10.0)


def test_the_encoders_take_the_extra_channel_and_a_wrong_channel_count_is_named():
    for context_input, context_channels in (("depth_rgb", 5), ("depth", 2)):
        net = DXQNet("small", iterations=1, context_input=context_input, lidar_intensity=True)
        assert net.depth_encoder.in_channels == 2 and net.context_encoder.in_channels == context_channels
    image = torch.rand(1, 3, 64, 64)
    lidar = _sparse_lidar(1, 64, 64, seed=0)
    with pytest.raises(ValueError, match=r"depth must be \(B, 2, H, W\).*lidar_intensity=True"):
        DXQNet("small", iterations=1, lidar_intensity=True)(image, lidar[:, :1])
    with pytest.raises(ValueError, match=r"depth must be \(B, 1, H, W\).*lidar_intensity=False"):
        DXQNet("small", iterations=1)(image, lidar)
    with pytest.raises(ValueError, match=r"depth must be \(B, 2, H, W\)"):
        DXQNet("small", iterations=1, lidar_intensity=True).encode(image, lidar[:, :1])


@pytest.mark.parametrize("context_input", ["depth_rgb", "depth"])
def test_weights_without_intensity_grow_into_a_network_that_computes_the_same(tmp_path, caplog, context_input):
    """``--model.init_from`` a checkpoint trained without the intensity: the intensity's input columns start at
    zero, so the grown network's flow and sigma are the old network's at every iteration, bit for bit (fp64,
    random inputs, a 3 x 3 depth max filter), whatever the intensity; the zero columns get gradients."""
    old = NetworkConfig(size="small", iterations=3, depth_dilation=3, context_input=context_input)
    torch.manual_seed(0)
    source = DXQNetModule(network=old)
    ckpt = tmp_path / "source.ckpt"
    torch.save({"state_dict": source.state_dict(), "hyper_parameters": dict(source.hparams)}, ckpt)
    grown_config = NetworkConfig(size="small", iterations=3, depth_dilation=3, context_input=context_input,
                                 lidar_intensity=True)  # fmt: skip
    grown = DXQNetModule(network=grown_config, init_from=str(ckpt))
    with caplog.at_level(logging.INFO, logger="dxq_lightning.training.resume"):
        grown.setup("fit")
    assert "LiDAR intensity input added" in caplog.text and "source.ckpt" in caplog.text
    stems = (grown.net.depth_encoder.stem[0].weight, grown.net.context_encoder.stem[0].weight)
    assert all(torch.count_nonzero(w[:, 1]) == 0 for w in stems)
    source.net.double(), grown.net.double()
    image = torch.rand(2, 3, 64, 128, generator=torch.Generator().manual_seed(1), dtype=torch.float64)
    lidar = _sparse_lidar(2, 64, 128, seed=2, dtype=torch.float64)
    with torch.no_grad():
        old_flows, old_sigmas = source.net(image, lidar[:, :1], all_iterations=True)
        new_flows, new_sigmas = grown.net(image, lidar, all_iterations=True)
    assert len(new_flows) == 3
    for before, after in zip((*old_flows, *old_sigmas), (*new_flows, *new_sigmas)):
        assert torch.equal(before, after)
    grown.net(image, lidar)[0][-1].abs().mean().backward()
    assert all(torch.count_nonzero(w.grad[:, 1]) > 0 for w in stems)


# -- the calibrator, the training module, the data ---------------------------------------------
class _Recorder(torch.nn.Module):
    """A stand-in network that reads the intensity: zero flow, unit sigma; records what it is given."""

    lidar_intensity = True

    def __init__(self):
        super().__init__()
        self.inputs: list[torch.Tensor] = []

    def forward(self, image, depth, iterations=None, return_features=False, rgb_features=None):
        self.inputs.append(depth)
        zeros = torch.zeros(depth.shape[0], 2, *depth.shape[-2:])
        flows, sigmas = [zeros], [torch.ones_like(zeros)]
        if not return_features:
            return flows, sigmas
        return flows, sigmas, (depth[:, :1, ::8, ::8], image[:, :1, ::8, ::8])


def test_the_calibrator_feeds_the_intensity_every_round_mirrored_alike_and_refuses_none(batch):
    recorder = _Recorder()
    calibrator = DXQCalibrator(recorder, flip_averaging=True, refinement_rounds=2)
    image, points, K, T_init, mask = (batch[k] for k in ("image", "points", "K", "T_init", "point_mask"))
    with pytest.raises(ValueError, match=r"trained with LiDAR intensity \(network.lidar_intensity\)"):
        calibrator(image, points, K, T_init, point_mask=mask)
    with pytest.raises(ValueError, match="intensity"):
        calibrator.calibrate_batch({k: v for k, v in batch.items() if k != "intensity"})
    calibrator.calibrate_batch(batch)
    assert len(recorder.inputs) == 4  # two rounds, each with its mirror
    targets = calibrator.render(points, K, T_init, SIZE, mask, batch["intensity"])
    first, mirrored = recorder.inputs[:2]
    assert first.shape == (2, 2, *SIZE) and torch.equal(first, lidar_input(targets, True))
    assert torch.equal(mirrored, first.flip(-1)) and first[:, 1].max() == 1.0


def test_a_network_without_intensity_ignores_it(batch):
    torch.manual_seed(0)
    calibrator = DXQCalibrator(DXQNet("small", iterations=1)).eval()
    args = [batch[k] for k in ("image", "points", "K", "T_init")]
    with torch.no_grad():
        plain = calibrator(*args, point_mask=batch["point_mask"])
        given = calibrator(*args, point_mask=batch["point_mask"], intensity=batch["intensity"])
    assert torch.equal(plain.T_pred, given.T_pred) and torch.equal(plain.flow_map, given.flow_map)


def test_a_training_step_with_intensity_runs_and_its_loss_is_finite(batch):
    torch.manual_seed(0)
    network = NetworkConfig(size="small", iterations=2, depth_dilation=3, lidar_intensity=True)
    b = render_batch_targets(dict(batch))
    assert b["targets"].intensity.shape == (2, 1, *SIZE)
    module = DXQNetModule(network=network)
    loss = module.training_step(b, 0)["loss"]
    assert torch.isfinite(loss)
    loss.backward()
    assert torch.count_nonzero(module.net.depth_encoder.stem[0].weight.grad[:, 1]) > 0
    warmup = DXQNetModule(network=network, optim=OptimConfig(feature_warmup_steps=5))
    assert torch.isfinite(warmup.training_step(b, 0)["loss"])  # the encoders-only step
    with torch.no_grad():
        result = module.validation_step(b, 0)  # the calibrator, given the batch's intensity
    assert torch.isfinite(result.T_pred).all()


def test_a_config_turning_the_intensity_on_parses(tmp_path, capsys):
    extra = tmp_path / "intensity.yaml"
    extra.write_text(yaml.safe_dump({"model": {"network": {"lidar_intensity": True}}}))
    stacks = (["configs/synthetic_cpu.yaml", str(extra)],
              ["configs/synthetic_cpu.yaml", *[f"configs/recipe/{name}.yaml" for name in (
                  "stage4_resolution192", "stage7_resolution256", "stage8_pose_weight", "stage9_random_rigs",
                  "stage13_bf16", "stage14_wider_gru")], "configs/tried/lidar_intensity.yaml"])  # fmt: skip
    for stack in stacks:
        with pytest.raises(SystemExit) as exit_info:
            main(["fit", *[a for config in stack for a in ("--config", config)], "--print_config"])
        assert exit_info.value.code == 0
        config = yaml.safe_load(capsys.readouterr().out)
        assert config["model"]["network"]["lidar_intensity"] is True
    # the trial's own trainer settings win over stage 14's (bf16-mixed, more steps) in the stack
    trial, stage14 = (yaml.safe_load(Path(f"configs/{name}.yaml").read_text())["trainer"]
                      for name in ("tried/lidar_intensity", "recipe/stage14_wider_gru"))  # fmt: skip
    assert config["trainer"]["precision"] == trial["precision"] == "32-true"
    assert config["trainer"]["max_steps"] == trial["max_steps"] != stage14["max_steps"]
    assert NetworkConfig().lidar_intensity is False and "lidar_intensity" in NetworkConfig.WEIGHT_FIELDS


def test_dxq_calibrate_warns_once_naming_the_folder_when_a_model_with_intensity_sees_constant_intensities():
    assert is_constant(torch.zeros(5)) and not is_constant(torch.tensor([0.0, 0.5]))
    args = CalibrateOptions(data="rigs/no_intensity", out="out")
    estimates = [FrameEstimate(i, str(i), str(i), constant_intensity=i != 1) for i in range(3)]
    message = constant_intensity_message(args, estimates + estimates)  # two rounds: counted once
    assert message.startswith("--data rigs/no_intensity: 2 frame(s)") and "network.lidar_intensity" in message
    assert constant_intensity_message(args, [FrameEstimate(0, "0", "0")]) is None


def test_dxq_calibrate_passes_the_intensity_through_and_warns_once_of_a_scan_without_it(tmp_path):
    from test_calibration_cli import save_checkpoint, write_rig

    from dxq_lightning.calibration import calibrate

    torch.manual_seed(0)
    module = DXQNetModule(network=NetworkConfig(size="small", iterations=2, lidar_intensity=True))
    ckpt = save_checkpoint(module, tmp_path / "intensity.ckpt")
    rig = write_rig(tmp_path / "rig", n=2)
    scan = rig / "points" / "000000.bin"  # frame 0 without intensities: all 0
    points = np.fromfile(scan, dtype=np.float32).reshape(-1, 4)
    points[:, 3] = 0.0
    points.tofile(scan)
    warnings: list[str] = []
    options = dict(iterations=2, image_size=(64, 208), max_points=3000, overlays=0, progress=False,
                   image_check_frames=0, start_check=False)  # fmt: skip
    run = calibrate(rig, tmp_path / "out", ckpt, warn=warnings.append, **options)
    assert [r["status"] for r in run.rows].count("skipped") == 0 and len(run.rows) == 4
    said = [w for w in warnings if "intensity" in w]
    assert len(said) == 1 and said[0].startswith(f"--data {rig}: 1 frame(s)")

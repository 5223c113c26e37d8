"""DXQNetModule wiring, without a Trainer where possible."""

from __future__ import annotations

import math

import pytest
import torch

from dxq_lightning.data.dataset import CalibrationDataset, collate_calibration, render_batch_targets
from dxq_lightning.data.synthetic import SyntheticScenes
from dxq_lightning.geometry import calibration_error
from dxq_lightning.model import CalibratorSettings
from dxq_lightning.model.config import NetworkConfig
from dxq_lightning.training.checkpoints import load_network_weights
from dxq_lightning.training.losses import geodesic_loss
from dxq_lightning.training.module import DXQNetModule, warmup_fraction
from dxq_lightning.training.settings import LossConfig, OptimConfig

SMALL = NetworkConfig(size="small", iterations=2)


@pytest.fixture(scope="module")
def batch():
    frames = SyntheticScenes(2, seed=5, image_size=(64, 208), scan="fov")
    ds = CalibrationDataset(frames, image_size=(64, 208), split="test", seed=1, max_points=3000)
    return collate_calibration([ds[0], ds[1]])


def _prepared(module, batch):
    return render_batch_targets(dict(batch))


def test_ground_truth_flow_recovers_the_true_extrinsic(batch):
    """Oracle: feeding F_gt through the same gather + pose path must give T_gt (wiring check)."""
    torch.manual_seed(0)
    m = DXQNetModule(network=SMALL)
    b = _prepared(m, batch)
    t = b["targets"]
    sigma = torch.ones_like(t.flow)
    for mode in ("weighted", "gated"):
        T_pred, diagnostics, _, visible = m.solve_pose(b, t.flow, sigma, mode=mode)
        err = calibration_error(T_pred.double(), b["T_gt"].double())
        assert diagnostics["ok"].all() and visible.sum() > 500
        assert err["E_r"].max() < 1e-3 and err["E_t"].max() < 1e-2
    init = calibration_error(b["T_init"].double(), b["T_gt"].double())
    assert init["E_r"].min() > 0.1  # there was a real perturbation to undo


def test_geodesic_loss_trains_the_network_through_the_pose_layer(batch):
    torch.manual_seed(0)
    m = DXQNetModule(network=SMALL)
    b = _prepared(m, batch)
    flows, sigmas = m.net(b["image"], b["targets"].depth)
    T_pred, _, _, _ = m.solve_pose(b, flows[-1], sigmas[-1], mode="weighted")
    loss = geodesic_loss(T_pred.double(), b["T_gt"].double())
    loss.backward()
    for name in ("rgb_encoder", "depth_encoder", "context_encoder", "update_block"):
        grads = [p.grad for p in getattr(m.net, name).parameters() if p.grad is not None]
        assert grads and sum(float(g.abs().sum()) for g in grads) > 0, name
        assert all(torch.isfinite(g).all() for g in grads)


def test_gating_follows_the_uncertainty_option(batch):
    torch.manual_seed(0)
    b = _prepared(DXQNetModule(network=SMALL), batch)
    t = b["targets"]
    g = torch.Generator().manual_seed(3)
    sigma = torch.rand(t.flow.shape, generator=g) + 0.1
    for uncertainty, expected_fraction in (("laplace", 0.5), ("none", 1.0)):
        m = DXQNetModule(network=SMALL, inference=CalibratorSettings(uncertainty=uncertainty))
        _, diagnostics, _, visible = m.solve_pose(b, t.flow, sigma, mode="gated")
        kept = diagnostics["effective_points"] / visible.sum(1)
        assert torch.allclose(kept.float(), torch.full_like(kept.float(), expected_fraction), atol=0.01)


def test_inference_weighting_options(batch):
    """Per-axis gate and 1/sigma^2 weights at inference, against corrupted ground-truth flow."""
    torch.manual_seed(0)
    b = _prepared(DXQNetModule(network=SMALL), batch)
    t = b["targets"]
    g = torch.Generator().manual_seed(4)
    bad_u = torch.rand(t.mask.shape, generator=g) < 0.4
    bad_v = ~bad_u & (torch.rand(t.mask.shape, generator=g) < 0.6)
    flow = t.flow.clone()
    flow[:, :1] += 20.0 * bad_u  # u wrong where sigma_u says so, v wrong elsewhere
    flow[:, 1:] -= 20.0 * bad_v
    sigma = torch.cat((torch.where(bad_u, 8.0, 0.5), torch.where(bad_v, 8.0, 0.5)), dim=1)

    def error(module, mode="gated"):
        T_pred, _, _, _ = module.solve_pose(b, flow, sigma, mode=mode)
        return calibration_error(T_pred.double(), b["T_gt"].double())["E_r"].max().item()

    per_axis = DXQNetModule(network=SMALL, inference=CalibratorSettings(gate_per_axis=True))
    joint = DXQNetModule(network=SMALL)
    assert error(per_axis) < 0.05 < error(joint)
    weighted = DXQNetModule(network=SMALL, inference=CalibratorSettings(inference_weighting="weighted"))
    T_a, _, _, _ = weighted.solve_pose(b, flow, sigma, mode="gated")  # evaluation asks for "gated"
    T_b, _, _, _ = weighted.solve_pose(b, flow, sigma, mode="weighted")
    assert torch.equal(T_a, T_b)  # ... and gets the training weights
    assert error(weighted) < 0.05


@pytest.mark.parametrize(
    "variant",
    [
        ({"pose_loss": False}, {"uncertainty": "none", "pose_solver": "epnp_ransac"}),
        ({"pose_loss": True}, {"uncertainty": "none"}),
        ({"pose_loss": True}, {"uncertainty": "paper"}),
        ({"pose_loss": True}, {"uncertainty": "laplace"}),
    ],
)
def test_every_ablation_setting_trains_and_evaluates(tmp_path, variant):
    import lightning as L

    from dxq_lightning.data.datamodule import DXQDataModule
    from dxq_lightning.data.sources import SourceConfig

    src = SourceConfig(kind="synthetic", num_frames=2, seed=1, render_size=[64, 208])
    dm = DXQDataModule(
        train=src, val=src, test=src, image_size=(64, 208), batch_size=2, num_workers=0, max_points=2000
    )
    loss, inference = variant
    m = DXQNetModule(
        network=SMALL, inference=CalibratorSettings(**inference), loss=LossConfig(**loss),
        optim=OptimConfig(lr=1e-3), panel_every_n_steps=0,
    )  # fmt: skip
    before = [p.detach().clone() for p in m.net.parameters()]
    trainer = L.Trainer(
        accelerator="cpu",
        max_steps=1,
        logger=False,
        enable_checkpointing=False,
        enable_progress_bar=False,
        enable_model_summary=False,
        num_sanity_val_steps=0,
        default_root_dir=str(tmp_path),
    )
    trainer.fit(m, datamodule=dm)
    assert any(not torch.equal(a, p) for a, p in zip(before, m.net.parameters()))
    assert torch.isfinite(trainer.callback_metrics["train_loss"])
    assert ("train_geodesic_loss" in trainer.callback_metrics) == loss["pose_loss"]
    trainer.test(m, datamodule=dm, verbose=False)
    report = m.test_report
    assert report is not None and torch.isfinite(report.calibrated["E_r"]).all()
    assert (tmp_path / "test_frames.csv").is_file()


def test_init_from_copies_only_matching_network_weights(tmp_path):
    torch.manual_seed(0)
    source = DXQNetModule(network=SMALL)
    ckpt = tmp_path / "source.ckpt"
    torch.save({"state_dict": source.state_dict(), "hyper_parameters": dict(source.hparams)}, ckpt)
    target = DXQNetModule(network=SMALL, init_from=str(ckpt))
    assert not torch.equal(target.net.rgb_encoder.head.weight, source.net.rgb_encoder.head.weight)
    target.setup("fit")
    for a, b in zip(source.net.state_dict().values(), target.net.state_dict().values()):
        assert torch.equal(a, b)
    with pytest.raises(ValueError, match=r"source\.ckpt: network weights do not fit this model"):
        load_network_weights(DXQNetModule(network=NetworkConfig(size="paper", iterations=2)), ckpt)
    (tmp_path / "junk.ckpt").write_bytes(b"not a checkpoint")
    with pytest.raises(ValueError, match=r"junk\.ckpt: not a readable PyTorch checkpoint"):
        load_network_weights(target, tmp_path / "junk.ckpt")
    torch.save({"state_dict": {"encoder.weight": torch.zeros(1)}}, tmp_path / "other.ckpt")
    with pytest.raises(ValueError, match=r"other\.ckpt: not a DXQ-Net checkpoint"):
        load_network_weights(target, tmp_path / "other.ckpt")


@pytest.mark.parametrize("pct_start", [0.0, 0.05, 0.3, 0.9])
def test_one_cycle_warmup_works_for_short_runs(pct_start):
    # OneCycleLR divides by the warm-up length: 20 steps at pct_start 0.05 give a zero-step warm-up,
    # which raises ZeroDivisionError unless guarded (a short fine-tune). Every length must give a
    # finite schedule that peaks at max_lr and ends near zero.
    for total in range(2, 60):
        param = torch.nn.Parameter(torch.zeros(1))
        optimizer = torch.optim.AdamW([param], lr=1e-3)
        scheduler = torch.optim.lr_scheduler.OneCycleLR(
            optimizer,
            max_lr=1e-3,
            total_steps=total,
            pct_start=warmup_fraction(pct_start, total),
            cycle_momentum=False,
            anneal_strategy="linear",
        )
        lrs = [optimizer.param_groups[0]["lr"]]
        for _ in range(total - 1):
            optimizer.step()
            scheduler.step()
            lrs.append(optimizer.param_groups[0]["lr"])
        assert all(math.isfinite(x) and 0 < x <= 1e-3 * (1 + 1e-9) for x in lrs), (total, lrs)
        if total >= 6:  # with a few discrete steps the peak can fall between two steps
            assert max(lrs) > 0.5e-3 and lrs[-1] < max(lrs)


def test_feature_warmup_trains_only_the_encoders_then_everything(tmp_path, batch):
    import lightning as L

    from dxq_lightning.data.datamodule import DXQDataModule
    from dxq_lightning.data.sources import SourceConfig

    torch.manual_seed(0)
    probe = DXQNetModule(network=SMALL)
    b = _prepared(probe, batch)
    with torch.no_grad():
        _, _, features = probe.net(b["image"], b["targets"].depth, return_features=True)
        encoded = probe.net.encode(b["image"], b["targets"].depth)
    for a, c in zip(features, encoded):  # encode() gives exactly the features forward() correlates
        torch.testing.assert_close(a, c, rtol=0, atol=0)

    src = SourceConfig(kind="synthetic", num_frames=2, seed=1, render_size=[64, 208])
    dm = DXQDataModule(train=src, image_size=(64, 208), batch_size=2, num_workers=0, max_points=2000)
    parts = ("rgb_encoder", "depth_encoder", "context_encoder", "update_block")
    for max_steps, changed in ((2, {"rgb_encoder", "depth_encoder"}), (3, set(parts))):
        torch.manual_seed(0)
        m = DXQNetModule(network=SMALL, panel_every_n_steps=0, optim=OptimConfig(lr=1e-3, feature_warmup_steps=2))
        before = {n: [p.detach().clone() for p in getattr(m.net, n).parameters()] for n in parts}
        trainer = L.Trainer(
            accelerator="cpu", max_steps=max_steps, logger=False, enable_checkpointing=False,
            enable_progress_bar=False, enable_model_summary=False, limit_val_batches=0,
            default_root_dir=str(tmp_path),
        )  # fmt: skip
        trainer.fit(m, datamodule=dm)
        moved = {
            n
            for n in parts
            if any(not torch.equal(a, p) for a, p in zip(before[n], getattr(m.net, n).parameters()))
        }
        assert moved == changed, (max_steps, moved)
        assert ("train_geodesic_loss" in trainer.callback_metrics) == (max_steps > 2)
    with pytest.raises(ValueError, match="model.optim.feature_warmup_steps"):
        OptimConfig(feature_warmup_steps=-1)
    with pytest.raises(ValueError, match="model.loss.translation_weight"):
        DXQNetModule(network=SMALL, loss={"translation_weight": -1.0})  # a checkpoint's mapping


@pytest.mark.parametrize(("pose_loss", "translation_weight"), [(True, 1.0), (False, 1.0), (True, 4.0)])
def test_training_step_loss_is_the_hand_built_sum_of_its_terms(batch, pose_loss, translation_weight):
    """``training_step`` goes through ``DXQLoss``; its value equals the sum of its terms built by hand."""
    from dxq_lightning.training.losses import feature_matching_loss, flow_loss, geodesic_loss

    torch.manual_seed(0)
    loss_config = LossConfig(
        nll_beta=1.0, feature_weight=0.5, pose_loss=pose_loss, geodesic_weight=10.0, flow_weight=2.0,
        translation_weight=translation_weight,
    )  # fmt: skip
    m = DXQNetModule(network=SMALL, loss=loss_config, panel_every_n_steps=0)
    b = _prepared(m, batch)
    with pytest.warns(UserWarning, match="self.log"):  # no Trainer attached: logging is skipped
        loss = m.training_step(b, 0)["loss"]
    t = b["targets"]
    flows, sigmas, (f_depth, f_rgb) = m.net(b["image"], t.depth, return_features=True)
    loss_f, _ = flow_loss(flows, sigmas, t.flow, t.mask, gamma=0.8, uncertainty="laplace", nll_beta=1.0)
    expected = 2.0 * loss_f + 0.5 * feature_matching_loss(f_depth, f_rgb, t.flow, t.mask)
    if pose_loss:
        T_pred, _, _, _ = m.solve_pose(b, flows[-1], sigmas[-1], mode="weighted")
        expected = expected + 10.0 * geodesic_loss(T_pred.double(), b["T_gt"].double(), translation_weight).float()
    assert torch.equal(loss, expected)
    loss.backward()  # the step's loss trains the network
    assert all(p.grad is not None for p in m.net.update_block.parameters())


def test_the_probes_log_a_training_panel_every_n_steps(tmp_path):
    """The callback the module adds (DiagnosticProbes) draws the panel at steps 0, N, 2N ... into TensorBoard."""
    import lightning as L
    from lightning.pytorch.loggers import TensorBoardLogger
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    from dxq_lightning.data.datamodule import DXQDataModule
    from dxq_lightning.data.sources import SourceConfig

    torch.manual_seed(0)
    src = SourceConfig(kind="synthetic", num_frames=2, seed=1, render_size=[64, 208])
    dm = DXQDataModule(train=src, image_size=(64, 208), batch_size=1, num_workers=0, max_points=2000)
    m = DXQNetModule(network=SMALL, panel_every_n_steps=2)
    logger = TensorBoardLogger(str(tmp_path))
    trainer = L.Trainer(
        accelerator="cpu", max_steps=3, logger=logger, enable_checkpointing=False, enable_progress_bar=False,
        enable_model_summary=False, limit_val_batches=0, default_root_dir=str(tmp_path),
    )  # fmt: skip
    trainer.fit(m, datamodule=dm)
    logger.experiment.flush()
    events = EventAccumulator(logger.log_dir, size_guidance={"images": 0}).Reload()
    panels = events.Images("calibration_panel")
    assert [p.step for p in panels] == [0, 2]
    assert panels[0].height >= 4 * 64 and panels[0].width == 208  # four rows of the input image


def test_init_from_grows_the_global_motion_code_from_zero(tmp_path, batch):
    """A checkpoint trained without the global motion code initialises a network with it: the code
    starts at zero, so the grown network's flow is the old network's, bit for bit; a checkpoint with
    the code still refuses a network without it."""
    torch.manual_seed(0)
    source = DXQNetModule(network=SMALL)
    ckpt = tmp_path / "source.ckpt"
    torch.save({"state_dict": source.state_dict(), "hyper_parameters": dict(source.hparams)}, ckpt)
    grown_config = NetworkConfig(size="small", iterations=2, global_motion=True)
    grown = DXQNetModule(network=grown_config, init_from=str(ckpt))
    grown.setup("fit")
    code = grown.net.update_block.global_motion
    assert all(torch.count_nonzero(p) == 0 for p in code.parameters())
    b = _prepared(source, batch)
    with torch.no_grad():
        old_flows, old_sigmas = source.net(b["image"], b["targets"].depth)
        new_flows, new_sigmas = grown.net(b["image"], b["targets"].depth)
    assert torch.equal(old_flows[-1], new_flows[-1]) and torch.equal(old_sigmas[-1], new_sigmas[-1])
    # a non-zero code changes the flow (it is wired in), and its weights get gradients
    loss = grown.net(b["image"], b["targets"].depth)[0][-1].abs().mean()
    loss.backward()
    assert code.code.weight.grad is not None and torch.count_nonzero(code.code.weight.grad) > 0
    with torch.no_grad():
        code.code.weight.normal_(std=0.1)
        changed = grown.net(b["image"], b["targets"].depth)[0][-1]
    assert not torch.allclose(changed, old_flows[-1])
    with_code = tmp_path / "grown.ckpt"
    torch.save({"state_dict": grown.state_dict(), "hyper_parameters": dict(grown.hparams)}, with_code)
    with pytest.raises(ValueError, match=r"grown\.ckpt: network weights do not fit this model"):
        load_network_weights(DXQNetModule(network=SMALL), with_code)


def test_supervising_the_last_iterations_is_the_sequence_loss_without_its_earliest_terms(batch):
    """``loss.supervised_iterations=K``: the training loss is the criterion on the last K iterations'
    outputs of a full run (their sequence weights unchanged), and a bad value names its key."""
    config = NetworkConfig(size="small", iterations=3)
    torch.manual_seed(0)
    module = DXQNetModule(network=config, loss=LossConfig(pose_loss=False, supervised_iterations=2))
    b = _prepared(module, batch)
    t = b["targets"]
    loss = module.training_step(b, 0)["loss"]
    flows, sigmas = module.net(b["image"], t.depth, all_iterations=True)
    expected, _ = module.criterion(flows[-2:], sigmas[-2:], t.flow, t.mask, None, None, None)
    full, _ = module.criterion(flows, sigmas, t.flow, t.mask, None, None, None)
    assert loss.item() == pytest.approx(expected.item(), rel=1e-5) and full.item() > 1.01 * expected.item()
    with pytest.raises(ValueError, match=r"model\.loss\.supervised_iterations must be >= 1"):
        LossConfig(supervised_iterations=0)


def _assert_same_flows(source, wide, batch, atol: float):
    """Both networks in fp64 on the batch: the flow and uncertainty of every iteration agree within ``atol``.
    Returns the fp64 ``(image, depth)``."""
    b = _prepared(source, batch)
    source.net.double(), wide.net.double()
    image, depth = b["image"].double(), b["targets"].depth.double()
    with torch.no_grad():
        old_flows, old_sigmas = source.net(image, depth, all_iterations=True)
        new_flows, new_sigmas = wide.net(image, depth, all_iterations=True)
    for old, new in zip((*old_flows, *old_sigmas), (*new_flows, *new_sigmas)):
        torch.testing.assert_close(new, old, rtol=0, atol=atol)
    return image, depth


def test_init_from_widens_the_encoders_so_that_the_network_computes_the_same(tmp_path, batch):
    """A checkpoint with narrower encoders initialises a network with wider ones (every stage of the RGB, depth
    and context encoders): the old channels compute what they did, so the flow and uncertainty are the narrow
    network's at every iteration (fp64); the zero columns that read the new channels get gradients, and a
    narrower network or a different block structure is refused with the file's name."""
    torch.manual_seed(0)
    source = DXQNetModule(network=SMALL)
    ckpt = tmp_path / "source.ckpt"
    torch.save({"state_dict": source.state_dict(), "hyper_parameters": dict(source.hparams)}, ckpt)
    wider = {"encoder_dims": [48, 48, 64, 96]}  # small is (32, 32, 48, 64): the same skips (identity, then 1x1)
    wide = DXQNetModule(network=NetworkConfig(size="small", iterations=2, size_config=wider), init_from=str(ckpt))
    wide.setup("fit")
    assert wide.net.rgb_encoder.head.weight.shape[1] == 96 and wide.net.context_encoder.stem[0].weight.shape[0] == 48
    image, depth = _assert_same_flows(source, wide, batch, atol=1e-10)
    wide.net(image, depth)[0][-1].abs().mean().backward()
    for encoder in (wide.net.rgb_encoder, wide.net.depth_encoder, wide.net.context_encoder):
        head = encoder.head.weight
        assert torch.count_nonzero(head[:, 64:]) == 0 and torch.count_nonzero(head.grad[:, 64:]) > 0
    with pytest.raises(ValueError, match=r"source\.ckpt: network weights do not fit this model"):
        load_network_weights(DXQNetModule(network=NetworkConfig(size="small", size_config={"encoder_dims": [32, 32, 40, 56]})), ckpt)
    other = NetworkConfig(size="small", size_config={"encoder_dims": [32, 48, 48, 64]})  # block 0 gains a 1x1 skip
    with pytest.raises(ValueError, match=r"source\.ckpt: network weights do not fit this model"):
        load_network_weights(DXQNetModule(network=other), ckpt)


def test_init_from_widens_the_gru_state_so_that_the_network_computes_the_same(tmp_path, batch):
    """A checkpoint with a narrower GRU state initialises a wider network: the new channels start at
    zero and stay there, so the flow and uncertainty are the narrow network's at every iteration; the
    new parts get gradients (they can learn), and weights differing in more than the width are refused."""
    torch.manual_seed(0)
    source = DXQNetModule(network=SMALL)
    ckpt = tmp_path / "source.ckpt"
    torch.save({"state_dict": source.state_dict(), "hyper_parameters": dict(source.hparams)}, ckpt)
    wide_config = NetworkConfig(size="small", iterations=2, size_config={"hidden_dim": 80})
    wide = DXQNetModule(network=wide_config, init_from=str(ckpt))
    wide.setup("fit")
    assert wide.net.update_block.gru.candidate.bias.shape == (80,)
    image, depth = _assert_same_flows(source, wide, batch, atol=1e-12)
    # the zero rows that write the new state learn: their gradient is not zero
    wide.net(image, depth)[0][-1].abs().mean().backward()
    candidate = wide.net.update_block.gru.candidate.weight
    assert torch.count_nonzero(candidate[64:]) == 0 and torch.count_nonzero(candidate.grad[64:]) > 0
    assert torch.count_nonzero(wide.net.context_encoder.head.weight.grad[64:80]) > 0
    # narrower than the weights, or wider with other changes: refused with the file's name
    with pytest.raises(ValueError, match=r"source\.ckpt: network weights do not fit this model"):
        load_network_weights(DXQNetModule(network=NetworkConfig(size="small", size_config={"hidden_dim": 48})), ckpt)
    other = NetworkConfig(size="small", size_config={"hidden_dim": 80, "head_dim": 96})
    with pytest.raises(ValueError, match=r"source\.ckpt: network weights do not fit this model"):
        load_network_weights(DXQNetModule(network=other), ckpt)

"""Photometric augmentation (``data.augment``): each change against its closed form, the
geometry untouched, training batches only, and bad settings named in one line."""

from __future__ import annotations

from types import SimpleNamespace

import lightning as L
import pytest
import torch

from dxq_lightning.cli import main
from dxq_lightning.data.augment import PhotometricAugmentation
from dxq_lightning.data.datamodule import DXQDataModule
from dxq_lightning.data.dataset import collate_calibration
from dxq_lightning.data.sources import SourceConfig
from dxq_lightning.training import DXQNetModule

NOTHING = dict(
    brightness=0.0, contrast=0.0, saturation=0.0, hue=0.0, gamma=(1.0, 1.0), grayscale_p=0.0, noise_std=0.0,
    blur_sigma=(0.0, 0.0),
)  # fmt: skip


def _only(**change) -> torch.nn.Module:
    return PhotometricAugmentation(**{**NOTHING, "p": 1.0, **change}).build()


def _image(batch=4, seed=0):
    return torch.rand(batch, 3, 24, 40, generator=torch.Generator().manual_seed(seed))


def test_with_every_change_off_the_image_is_returned_unchanged():
    x = _image()
    assert torch.equal(_only()(x), x)


def test_gamma_is_the_power_law():
    x = _image()
    torch.testing.assert_close(_only(gamma=(2.0, 2.0))(x), x**2)


def test_grayscale_is_the_rec601_luma_on_all_three_channels():
    x = _image()
    y = _only(grayscale_p=1.0)(x)
    luma = 0.299 * x[:, 0] + 0.587 * x[:, 1] + 0.114 * x[:, 2]
    for c in range(3):
        torch.testing.assert_close(y[:, c], luma, atol=1e-3, rtol=0)


def test_noise_has_the_configured_spread_and_no_bias():
    torch.manual_seed(0)
    x = torch.full((8, 3, 64, 64), 0.5)  # mid-grey: the clamp to [0, 1] never bites at 0.05
    d = _only(noise_std=0.05, noise_p=1.0)(x) - x
    assert abs(d.mean().item()) < 2e-3 and abs(d.std().item() - 0.05) < 2e-3


def test_brightness_is_an_offset_within_its_range_and_the_output_stays_in_range():
    torch.manual_seed(1)
    x = torch.full((256, 3, 4, 4), 0.5)
    y = _only(brightness=0.2)(x)
    offset = (y - x)[:, :, 0, 0]  # one offset per sample, the same on every channel and pixel
    assert torch.allclose(y - x, offset[:, :, None, None].expand_as(y), atol=1e-6)
    assert offset.abs().max() <= 0.2 + 1e-6 and offset.std() > 0.08  # uniform on [-0.2, 0.2]: std 0.115
    y = _only(brightness=1.0, contrast=1.0, gamma=(0.2, 5.0), noise_std=0.5, noise_p=1.0)(_image(64))
    assert y.min() >= 0 and y.max() <= 1


def test_samples_are_changed_with_probability_p_each_on_its_own():
    torch.manual_seed(2)
    x = _image(400)
    y = PhotometricAugmentation(p=0.5).build()(x)
    changed = (y - x).flatten(1).abs().amax(1) > 0
    assert 0.4 < changed.float().mean() < 0.6
    first = (y - x)[changed]
    assert not torch.allclose(first[0], first[1])  # drawn per sample, not once per batch


@pytest.mark.parametrize(
    "field, value, message",
    [
        ("p", 1.5, "data.augment.p: must be a probability"),
        ("noise_p", -0.1, "data.augment.noise_p"),
        ("hue", 0.7, "data.augment.hue: must be in [0, 0.5]"),
        ("gamma", (2.0, 1.0), "data.augment.gamma: must be a range"),
        ("gamma", (0.0, 1.0), "data.augment.gamma: the exponents must be > 0"),
        ("blur_sigma", (0.5,), "data.augment.blur_sigma"),
        ("noise_std", float("nan"), "data.augment.noise_std"),
    ],
)
def test_bad_settings_name_the_field(field, value, message):
    with pytest.raises(ValueError, match=message.replace("[", r"\[").replace("]", r"\]")):
        PhotometricAugmentation(**{field: value})


def test_a_bad_setting_on_the_command_line_is_one_line(capsys):
    argv = ["fit", "--config", "configs/synthetic_cpu.yaml", "--data.augment.gamma", "[2, 1]"]
    assert main(argv) != 0
    err = capsys.readouterr().err
    assert "data.augment.gamma: must be a range" in err and "Traceback" not in err


def _datamodule(augment):
    src = SourceConfig(kind="synthetic", num_frames=2, seed=4, render_size=[64, 208])
    val = SourceConfig(kind="synthetic", num_frames=2, seed=5, render_size=[64, 208])
    return DXQDataModule(
        train=src, val=val, image_size=(64, 208), batch_size=2, num_workers=0, max_points=1500, augment=augment
    )


def test_the_geometry_is_untouched_and_only_training_batches_change():
    dm = _datamodule(PhotometricAugmentation(p=1.0))
    dm.setup("fit")
    batch = collate_calibration([dm.dataset("train")[i] for i in range(2)])
    dm.trainer = SimpleNamespace(training=False)
    plain = dm.on_after_batch_transfer(dict(batch), 0)
    assert torch.equal(plain["image"], batch["image"])
    dm.trainer = SimpleNamespace(training=True)
    torch.manual_seed(3)
    augmented = dm.on_after_batch_transfer(dict(batch), 0)
    assert not torch.equal(augmented["image"], batch["image"])
    for key in ("points", "K", "T_init", "T_gt"):
        assert torch.equal(augmented[key], plain[key])
    for field in ("depth", "flow", "mask"):
        assert torch.equal(getattr(augmented["targets"], field), getattr(plain["targets"], field))


def test_off_by_default_draws_nothing_from_the_random_generator():
    dm = _datamodule(None)
    dm.setup("fit")
    batch = collate_calibration([dm.dataset("train")[0]])
    dm.trainer = SimpleNamespace(training=True)
    state = torch.get_rng_state()
    out = dm.on_after_batch_transfer(dict(batch), 0)
    assert torch.equal(out["image"], batch["image"]) and torch.equal(torch.get_rng_state(), state)


class _ImageRecorder(L.Callback):
    def __init__(self):
        self.train, self.val = [], []

    def on_train_batch_start(self, trainer, pl_module, batch, batch_idx):
        self.train.append(batch["image"].clone())

    def on_validation_batch_start(self, trainer, pl_module, batch, batch_idx, dataloader_idx=0):
        self.val.append(batch["image"].clone())


def test_in_a_fit_the_network_sees_augmented_training_and_plain_validation_images(tmp_path):
    dm = _datamodule(PhotometricAugmentation(p=1.0))
    recorder = _ImageRecorder()
    torch.manual_seed(0)
    module = DXQNetModule.from_hparams(dict(size="small", iterations=2, panel_every_n_steps=0, feature_warmup_steps=100))
    trainer = L.Trainer(
        accelerator="cpu", max_steps=2, logger=False, enable_checkpointing=False, enable_progress_bar=False,
        enable_model_summary=False, limit_val_batches=1, num_sanity_val_steps=0,
        default_root_dir=str(tmp_path), callbacks=[recorder],
    )  # fmt: skip
    trainer.fit(module, datamodule=dm)
    raw_train = torch.stack([dm.dataset("train")[i]["image"] for i in range(2)])
    raw_val = torch.stack([dm.dataset("val")[i]["image"] for i in range(2)])
    assert len(recorder.train) == 2 and len(recorder.val) == 2  # one batch an epoch, validated after each
    for images in recorder.train:  # no training image is any frame's own image
        assert all(not torch.equal(im, raw) for im in images for raw in raw_train)
    for images in recorder.val:
        torch.testing.assert_close(images, raw_val, rtol=0, atol=0)

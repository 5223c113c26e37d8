"""Exact resume from last.ckpt, and DDP test metrics equal to one process."""

from __future__ import annotations

import csv
import os
import subprocess
import sys

import lightning as L
import pytest
import torch
from cli_helpers import synthetic_data, tiny_config, write_config

from dxq_lightning.cli import main
from dxq_lightning.cli.lightning_cli import run_lightning_cli


class Preempt(L.Callback):
    """Stop training after `epochs` epochs, as a killed job would (last.ckpt is written first)."""

    def __init__(self, epochs: int) -> None:
        self.epochs = epochs

    def on_train_epoch_end(self, trainer, pl_module):
        if trainer.current_epoch + 1 >= self.epochs:
            trainer.should_stop = True


def _weights(ckpt):
    return torch.load(ckpt, map_location="cpu", weights_only=False)["state_dict"]


def test_resume_gives_the_same_weights_as_one_run(tmp_path):
    data = synthetic_data(num_train=4, num_eval=2)
    straight = write_config(tmp_path / "a.yaml", tiny_config(tmp_path / "a", data, max_epochs=2))
    assert main(["fit", "--config", str(straight)]) == 0
    final = next((tmp_path / "a").rglob("last.ckpt"))

    broken = write_config(tmp_path / "b.yaml", tiny_config(tmp_path / "b", data, max_epochs=2))
    cli = run_lightning_cli(["--config", str(broken)], run=False)  # run=False: no subcommand
    cli.trainer.callbacks.append(Preempt(epochs=1))
    cli.trainer.fit(cli.model, datamodule=cli.datamodule)
    halfway = next((tmp_path / "b").rglob("last.ckpt"))
    assert torch.load(halfway, weights_only=False)["epoch"] == 0  # really stopped after epoch 1 of 2
    assert main(["fit", "--config", str(broken), "--ckpt_path", str(halfway)]) == 0
    resumed = max((tmp_path / "b").rglob("last.ckpt"), key=os.path.getmtime)
    assert resumed != halfway

    a, b = _weights(final), _weights(resumed)
    assert a.keys() == b.keys()
    changed = [k for k in a if not torch.equal(a[k], _weights(halfway)[k])]
    assert changed, "the resumed epoch did not train"
    for k in a:
        torch.testing.assert_close(b[k], a[k], rtol=0, atol=1e-6, msg=k)


def _frames_csv(root):
    path = max(root.rglob("test_frames.csv"), key=os.path.getmtime)
    return sorted(csv.DictReader(path.open()), key=lambda r: int(r["index"]))


@pytest.mark.slow
def test_ddp_test_metrics_equal_one_process(tmp_path, tiny_trained_run):
    cfg, ckpt = tiny_trained_run
    common = [
        sys.executable,
        "-m",
        "dxq_lightning.cli",
        "test",
        "--config",
        str(cfg),
        "--ckpt_path",
        str(ckpt),
        "--data.batch_size",
        "1",
    ]
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    single = subprocess.run(
        common + ["--trainer.default_root_dir", str(tmp_path / "one")],
        check=False,
        capture_output=True,
        text=True,
        timeout=600,
        env=env,
    )
    assert single.returncode == 0, single.stderr[-2000:]
    ddp = subprocess.run(
        common
        + [
            "--trainer.default_root_dir",
            str(tmp_path / "ddp"),
            "--trainer.strategy",
            "ddp",
            "--trainer.devices",
            "2",
            "--trainer.accelerator",
            "cpu",
        ],
        check=False,
        capture_output=True,
        text=True,
        timeout=600,
        env=env,
    )
    assert ddp.returncode == 0, ddp.stderr[-2000:]
    one, two = _frames_csv(tmp_path / "one"), _frames_csv(tmp_path / "ddp")
    assert len(one) == len(two) == 4 and [r["frame_id"] for r in one] == [r["frame_id"] for r in two]
    for r1, r2 in zip(one, two):
        for key in ("initial_E_r", "calibrated_E_r", "calibrated_E_t"):
            assert float(r1[key]) == pytest.approx(float(r2[key]), rel=1e-4, abs=1e-6)

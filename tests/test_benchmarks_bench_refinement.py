"""`benchmarks/bench_refinement.py`: it times both paths on real frames and checks they agree bit for bit."""

from __future__ import annotations

import torch
from cli_helpers import load_benchmark
from test_calibration_cli import save_checkpoint

from dxq_lightning.training.module import DXQNetModule


def test_both_paths_run_on_real_frames_and_give_the_same_estimates(data_root, tmp_path, capsys):
    bench = load_benchmark("bench_refinement")
    torch.manual_seed(0)
    module = DXQNetModule.from_hparams(dict(size="small", iterations=1, refinement_rounds=2))
    ckpt = save_checkpoint(module, tmp_path / "tiny.ckpt")
    argv = ["--ckpt", str(ckpt), "--data", str(data_root / "kitti_raw"), "--frames", "2", "--repeats", "1",
            "--threads", "1", "--image-size", "64", "208"]  # fmt: skip
    assert bench.main(argv) == 0
    out = capsys.readouterr().out
    assert "2 frames of" in out and "at 64 x 208" in out and "1 refinement passes" in out
    assert "estimates bit-identical: yes" in out
    assert "| RGB features of the first pass reused |" in out

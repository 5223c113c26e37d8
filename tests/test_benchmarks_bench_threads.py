"""`benchmarks/bench_threads.py`: its worker times every training step of a real `dxq fit` at the precision asked."""

from __future__ import annotations

import lightning.pytorch as pl
from cli_helpers import load_benchmark, synthetic_data, tiny_config, write_config


def test_the_worker_times_each_step_of_a_bf16_fit_and_leaves_the_trainer_as_it_was(tmp_path):
    bench = load_benchmark("bench_threads")
    config = write_config(tmp_path / "tiny.yaml", tiny_config(tmp_path / "runs", synthetic_data(num_train=4)))
    init = pl.Trainer.__init__
    result = bench.worker(str(config), steps=2, skip=1, precision="bf16-mixed")
    assert len(result["steps_s"]) == 2 and all(t > 0 for t in result["steps_s"])
    assert result["median_s"] == result["steps_s"][1]  # the first step dropped
    assert pl.Trainer.__init__ is init


def test_the_precision_reaches_the_trainer(tmp_path):
    bench = load_benchmark("bench_threads")
    config = write_config(tmp_path / "tiny.yaml", tiny_config(tmp_path / "runs", synthetic_data(num_train=4)))
    try:
        bench.worker(str(config), steps=1, skip=0, precision="not-a-precision")
    except SystemExit as exit_:
        assert "exit code" in str(exit_)
    else:
        raise AssertionError("an unknown precision ran")

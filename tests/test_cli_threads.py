"""The ``dxq`` thread default: the idle cores, never more threads than free cores."""

from __future__ import annotations

import pytest
import torch

from dxq_lightning.cli import main
from dxq_lightning.cli.threads import configure_threads, default_torch_threads


@pytest.mark.parametrize(
    "cores, load, expected",
    [(2, 0.05, 2), (2, 0.6, 1), (2, 1.2, 1), (2, 7.0, 1), (16, 3.6, 12), (1, 0.0, 1), (8, 0.4, 8)],
)
def test_the_default_leaves_the_busy_cores_alone(cores, load, expected):
    assert default_torch_threads(cores, load) == expected


def test_the_environment_decides_first():
    before = torch.get_num_threads()
    try:
        assert configure_threads({"OMP_NUM_THREADS": "2"}) is None  # torch already follows it
        assert configure_threads({"DXQ_THREADS": "1", "OMP_NUM_THREADS": "2"}) == 1
        assert torch.get_num_threads() == 1
        assert configure_threads({}) == default_torch_threads()
        with pytest.raises(ValueError, match="DXQ_THREADS"):
            configure_threads({"DXQ_THREADS": "many"})
        with pytest.raises(ValueError, match="DXQ_THREADS"):
            configure_threads({"DXQ_THREADS": "0"})
    finally:
        torch.set_num_threads(before)


def test_a_bad_thread_count_is_one_line(monkeypatch, capsys):
    monkeypatch.setenv("DXQ_THREADS", "-3")
    assert main(["test", "--help"]) == 2
    err = capsys.readouterr().err
    assert err.strip().count("\n") == 0 and "DXQ_THREADS" in err


def test_busy_cores_reads_the_share_of_non_idle_time(monkeypatch):
    import io

    import dxq_lightning.cli.threads as cli

    samples = iter(["cpu  100 0 100 800 0 0 0 0 0 0\n", "cpu  150 10 140 880 20 0 0 0 0 0\n"])
    monkeypatch.setattr(cli, "open", lambda path: io.StringIO(next(samples)), raising=False)
    monkeypatch.setattr(cli.time, "sleep", lambda s: None)
    monkeypatch.setattr(cli.os, "cpu_count", lambda: 4)
    # 200 jiffies passed, 100 of them idle or iowait: half of 4 cores were busy
    assert cli.busy_cores() == 2.0


def test_busy_cores_on_this_machine_is_a_share_of_its_cores():
    import os

    from dxq_lightning.cli.threads import busy_cores

    value = busy_cores(0.05)
    if value is None:  # no /proc/stat on this platform
        pytest.skip("no /proc/stat")
    assert 0.0 <= value <= (os.cpu_count() or 1) + 1e-9

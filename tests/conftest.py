"""Shared fixtures: where the real KITTI / KITTI-360 frames live.

The real frames are read from ``../shared/data`` next to the repository (never copied
into it: they are CC BY-NC-SA 3.0). ``DXQ_DATA_ROOT`` overrides the location. When
``DXQ_REQUIRE_DATA=1`` (set by ``.ci/run``) a missing folder is a test failure, not a skip.
"""

from __future__ import annotations

import os
from pathlib import Path

import pytest

REPO_ROOT = Path(__file__).resolve().parents[1]
DEFAULT_DATA_ROOT = REPO_ROOT.parent / "shared" / "data"


def pytest_configure(config):
    """Under pytest-xdist (``-n 2``) each worker process gets one core: one thread each, so that the
    workers do not oversubscribe the cores (OpenMP's spinning threads then slow every test several-fold)."""
    if int(os.environ.get("PYTEST_XDIST_WORKER_COUNT", "1")) > 1:
        for var in ("OMP_NUM_THREADS", "MKL_NUM_THREADS", "OPENBLAS_NUM_THREADS"):
            os.environ.setdefault(var, "1")
        import torch

        torch.set_num_threads(1)


def _data_root() -> Path:
    return Path(os.environ.get("DXQ_DATA_ROOT", DEFAULT_DATA_ROOT))


@pytest.fixture(scope="session")
def data_root() -> Path:
    """Root of the real frames (``kitti_object/``, ``kitti_raw/``, ``kitti360/`` ...)."""
    root = _data_root()
    if not (root / "SOURCES.md").is_file():
        message = (
            f"real test frames not found at {root} (set DXQ_DATA_ROOT to the folder "
            "holding kitti_object/, kitti_raw/, kitti360/ and SOURCES.md)"
        )
        if os.environ.get("DXQ_REQUIRE_DATA") == "1":
            pytest.fail(message)
        pytest.skip(message)
    return root


@pytest.fixture(scope="session")
def tiny_trained_run(tmp_path_factory):
    """A tiny config and the checkpoint of a few training steps on synthetic scenes.

    Shared by the tests that need *a* DXQ-Net checkpoint (DDP test, calibrate, notebook);
    the weights are barely trained, so those tests check plumbing, not accuracy.
    """
    import sys

    sys.path.insert(0, str(Path(__file__).parent))
    from cli_helpers import synthetic_data, tiny_config, write_config

    from dxq_lightning.cli import main

    root = tmp_path_factory.mktemp("tiny_run")
    data = synthetic_data(num_train=4, num_eval=4)
    cfg = write_config(root / "tiny.yaml", tiny_config(root / "run", data))
    assert main(["fit", "--config", str(cfg)]) == 0
    ckpt = next((root / "run").rglob("last.ckpt"))
    return cfg, ckpt

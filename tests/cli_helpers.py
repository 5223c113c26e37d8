"""Tiny `dxq` configs for the end-to-end tests (CPU, seconds per run), and the script loaders."""

from __future__ import annotations

import importlib.util
from pathlib import Path
from types import ModuleType

import yaml

from dxq_lightning.model.config import nested_hparams

TINY_SIZE = [64, 208]
BENCHMARKS = Path(__file__).resolve().parents[1] / "benchmarks"
EXPERIMENTS = Path(__file__).resolve().parents[1] / "experiments"


def load_benchmark(name: str, folder: Path = BENCHMARKS) -> ModuleType:
    """Import ``<folder>/<name>.py`` (``benchmarks/`` by default; not a package) as a module."""
    spec = importlib.util.spec_from_file_location(name, folder / f"{name}.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def load_experiment(name: str) -> ModuleType:
    """Import ``experiments/<name>.py`` (not a package) as a module."""
    return load_benchmark(name, EXPERIMENTS)


def tiny_config(root_dir: Path, data: dict, max_epochs: int = 1, extra_model: dict | None = None) -> dict:
    """A config that trains the small model for a handful of steps at 64x208."""
    return {
        "seed_everything": 0,
        "trainer": {
            "accelerator": "cpu",
            "devices": 1,
            "max_epochs": max_epochs,
            "log_every_n_steps": 1,
            "default_root_dir": str(root_dir),
            "enable_progress_bar": False,
            "enable_model_summary": False,
            "num_sanity_val_steps": 0,
            "gradient_clip_val": 1.0,
        },
        # extra_model may use the flat names of earlier checkpoints: the converter nests them
        "model": nested_hparams(
            {
                "network": {"size": "small", "iterations": 2},
                "optim": {"lr": 2.0e-4},
                "panel_every_n_steps": 2,
                **(extra_model or {}),
            }
        ),
        "data": {"image_size": TINY_SIZE, "batch_size": 2, "num_workers": 0, "max_points": 3000, **data},
    }


def synthetic_data(num_train: int = 4, num_eval: int = 2) -> dict:
    render = {"kind": "synthetic", "render_size": TINY_SIZE, "scan": "fov"}
    return {
        "train": {**render, "num_frames": num_train, "seed": 1},
        "val": {**render, "num_frames": num_eval, "seed": 2},
        "test": {**render, "num_frames": num_eval, "seed": 3},
    }


def write_config(path: Path, config: dict) -> Path:
    path.write_text(yaml.safe_dump(config, sort_keys=False))
    return path

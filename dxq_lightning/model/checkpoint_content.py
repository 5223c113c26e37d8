"""What a DXQ-Net checkpoint may hold, checked before anything of it is used.

``torch.load(weights_only=True)`` already refuses pickled objects; this module refuses the rest of
what a crafted file could carry: entries no ``dxq`` command restores, callback paths that point
outside their own checkpoint folder (a resumed ``ModelCheckpoint`` deletes its "previous" files),
random-generator states of the wrong shape, hyper-parameters that are not plain values, and
non-finite weights. Every refusal is one ``DataError`` naming the file and the key.
"""

from __future__ import annotations

import math
import os
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import torch

from dxq_lightning.data.errors import DataError
from dxq_lightning.model.config import SECTIONS, nested_hparams

__all__ = ["CALLBACK_PREFIXES", "CHECKPOINT_KEYS", "COUNT_BOUNDS", "check_checkpoint_content", "path_inside"]

CHECKPOINT_KEYS = frozenset(
    {
        "epoch",
        "global_step",
        "pytorch-lightning_version",
        "state_dict",
        "loops",
        "callbacks",
        "optimizer_states",
        "lr_schedulers",
        "hparams_name",
        "hyper_parameters",
        "datamodule_hparams_name",
        "datamodule_hyper_parameters",
        "dxq_rng_states",
        # precision plugins' states (the gradient scaler of 16-bit mixed precision)
        "MixedPrecision",
        "native_amp_scaling_state",
    }
)
"""Top-level entries a resume, a fine-tune or an inference reads; any other key is refused."""

CALLBACK_PREFIXES = ("ModelCheckpoint{", "LastCheckpoint{", "EarlyStopping{")
"""Callbacks whose state a resume restores (the ``dxq fit`` checkpoints and early stopping)."""

CHECKPOINT_STATE_KEYS = frozenset(
    {
        "monitor",
        "best_model_score",
        "best_model_path",
        "current_score",
        "dirpath",
        "best_k_models",
        "kth_best_model_path",
        "kth_value",
        "last_model_path",
    }
)
COUNT_BOUNDS = {
    "network.iterations": (1, 1000),
    "pose_layer.iterations": (0, 1000),
    "inference.refinement_rounds": (1, 100),
    "inference.refinement_iterations": (1, 1000),
    "network.radius": (1, 32),
    "network.depth_dilation": (1, 64),
}
"""Hyper-parameters a run loops over (nested names): a value beyond these would run for hours, not calibrate better."""
PATH_KEYS = ("best_model_path", "kth_best_model_path", "last_model_path")
MAX_DEPTH = 12
MAX_TEXT = 4096
INSTANTIATOR = "lightning.pytorch.cli.instantiate_module"
"""The only ``_instantiator`` LightningCLI records; another would be imported and called by Lightning."""


def path_inside(path: str | os.PathLike, folder: str | os.PathLike) -> bool:
    """Whether ``path``, with symbolic links and ``..`` resolved, lies inside ``folder`` (resolved too)."""
    return Path(os.path.realpath(folder)) in Path(os.path.realpath(path)).parents


def _refuse(path: Path, key: str, problem: str) -> DataError:
    shown = f"'{key}'" if key.isprintable() else repr(key)  # a crafted key may hold line breaks
    return DataError(path, f"refused: checkpoint entry {shown} {problem}")


def _check_plain(value: Any, path: Path, key: str, depth: int = 0, tensors: bool = True) -> None:
    """Numbers, strings, None, containers (and tensors where allowed), nested at most MAX_DEPTH."""
    if depth > MAX_DEPTH:
        raise _refuse(path, key, f"is nested deeper than {MAX_DEPTH} levels")
    if value is None or isinstance(value, (bool, int)):
        return
    if isinstance(value, float):
        return
    if isinstance(value, str):
        if len(value) > MAX_TEXT:
            raise _refuse(path, key, f"holds a text of {len(value)} characters")
        return
    if isinstance(value, torch.Tensor):
        if not tensors:
            raise _refuse(path, key, "holds a tensor where a plain value belongs")
        return
    if isinstance(value, Mapping):
        for k, v in value.items():
            if not isinstance(k, (str, int)):
                raise _refuse(path, key, f"has a key of type {type(k).__name__}")
            _check_plain(v, path, f"{key}.{k}", depth + 1, tensors)
        return
    if isinstance(value, (list, tuple)):
        for i, v in enumerate(value):
            _check_plain(v, path, f"{key}[{i}]", depth + 1, tensors)
        return
    raise _refuse(path, key, f"holds a {type(value).__name__}")


def _check_weights(state: Any, path: Path) -> None:
    if not isinstance(state, Mapping):
        raise _refuse(path, "state_dict", "is not a mapping of weights")
    for name, value in state.items():
        if not isinstance(name, str) or not isinstance(value, torch.Tensor):
            raise _refuse(path, f"state_dict.{name}", "is not a tensor")
        if value.is_floating_point() and value.numel() and not bool(torch.isfinite(value).all()):
            raise _refuse(path, f"state_dict.{name}", "holds NaN or infinite weights")


def _check_callback_paths(state: Mapping[str, Any], path: Path, key: str) -> None:
    """The paths of a ``ModelCheckpoint`` state: local, ``.ckpt`` files inside its ``dirpath``."""
    unknown = sorted(set(state) - CHECKPOINT_STATE_KEYS)
    if unknown:
        raise _refuse(path, f"{key}.{unknown[0]}", "is not part of a ModelCheckpoint state")
    dirpath = state.get("dirpath")
    if dirpath is not None and (
        not isinstance(dirpath, str) or "://" in dirpath or ".." in Path(dirpath).parts
    ):
        raise _refuse(path, f"{key}.dirpath", f"({dirpath!r}) is not a local folder without '..'")
    paths = [(f"{key}.{k}", state.get(k)) for k in PATH_KEYS]
    models = state.get("best_k_models") or {}
    if not isinstance(models, Mapping):
        raise _refuse(path, f"{key}.best_k_models", "is not a mapping")
    paths += [(f"{key}.best_k_models", k) for k in models]
    for where, value in paths:
        if value in (None, ""):
            continue
        if not isinstance(value, str) or "://" in value or ".." in Path(value).parts:
            raise _refuse(path, where, f"({value!r}) is not a local path without '..'")
        if not value.endswith(".ckpt") or dirpath is None or not path_inside(value, dirpath):
            raise _refuse(path, where, f"({value!r}) is not a .ckpt file inside its folder {dirpath!r}")


def _check_callbacks(callbacks: Any, path: Path) -> None:
    if not isinstance(callbacks, Mapping):
        raise _refuse(path, "callbacks", "is not a mapping")
    for name, state in callbacks.items():
        key = f"callbacks.{name}"
        if not isinstance(name, str) or not name.startswith(CALLBACK_PREFIXES):
            raise _refuse(path, key, "is the state of a callback no dxq command restores")
        if not isinstance(state, Mapping):
            raise _refuse(path, key, "is not a mapping")
        _check_plain(state, path, key)
        if not name.startswith("EarlyStopping{"):
            _check_callback_paths(state, path, key)


def _check_rng_states(states: Any, path: Path) -> None:
    """The layout :func:`~dxq_lightning.training.checkpoints.collect_rng_states` writes."""
    key = "dxq_rng_states"
    if not isinstance(states, Mapping):
        raise _refuse(path, key, "is not a mapping")
    try:
        version, internal, gauss = states["python"]
        assert isinstance(version, int) and (gauss is None or isinstance(gauss, float))
        assert isinstance(internal, tuple) and len(internal) == 625 and all(type(v) is int for v in internal)
        kind, keys, pos, has_gauss, cached = states["numpy"]
        assert kind == "MT19937" and isinstance(keys, torch.Tensor) and tuple(keys.shape) == (624,)
        assert all(type(v) in (int, float) for v in (pos, has_gauss, cached)) and 0 <= pos <= 624
        for name in ("torch", *(("torch_cuda",) if "torch_cuda" in states else ())):
            value = states[name]
            for t in value if isinstance(value, (list, tuple)) else [value]:
                assert isinstance(t, torch.Tensor) and t.dtype == torch.uint8 and t.dim() == 1
        assert set(states) <= {"python", "numpy", "torch", "torch_cuda"}
    except (AssertionError, KeyError, TypeError, ValueError, IndexError, RuntimeError):  # a tensor where a tuple goes
        raise _refuse(path, key, "is not the random-generator states dxq fit saves") from None


def _check_data_sizes(data: Mapping[str, Any], path: Path) -> None:
    """The training data sizes ``dxq calibrate`` runs the model at: a stored ``image_size`` of
    ``[10**6, 10**6]`` would otherwise surface as a memory error about ``--image_size``."""
    key = "datamodule_hyper_parameters"
    size = data.get("image_size")
    if size is not None and not (
        isinstance(size, (list, tuple))
        and len(size) == 2
        and all(type(v) is int and 8 <= v <= 16384 and v % 8 == 0 for v in size)
    ):
        raise _refuse(path, f"{key}.image_size", f"({size!r}) is not two multiples of 8 from 8 to 16384")
    budget = data.get("pixel_budget")
    if budget is not None:
        from dxq_lightning.data.sizing import check_pixel_budget

        try:
            check_pixel_budget(budget, "pixel_budget")
        except ValueError as err:
            raise _refuse(path, f"{key}.pixel_budget", f"({budget!r}) is not allowed: {err}") from None
    points = data.get("max_points")
    if points is not None and not (type(points) is int and 1 <= points <= 10**9):
        raise _refuse(path, f"{key}.max_points", f"({points!r}) is not a count from 1 to 10**9")


def _leaves(hparams: Mapping[str, Any]) -> list[tuple[str, Any]]:
    """``(name, value)`` of the top-level values and of one nested level (``"network.iterations"``)."""
    leaves: list[tuple[str, Any]] = []
    for k, v in hparams.items():
        if isinstance(v, Mapping) and k in SECTIONS:
            leaves += [(f"{k}.{field}", value) for field, value in v.items()]
        else:
            leaves.append((str(k), v))
    return leaves


def check_checkpoint_content(checkpoint: Mapping[str, Any], path: str | Path) -> None:
    """Refuse a checkpoint with anything beyond what a resume or an inference restores.

    Raises:
        DataError: naming ``path`` and the first offending key.
    """
    path = Path(path)
    unknown = sorted(str(k) for k in checkpoint if k not in CHECKPOINT_KEYS)
    if unknown:
        raise _refuse(path, unknown[0], "is not restored by any dxq command")
    _check_weights(checkpoint.get("state_dict"), path)
    for name in ("epoch", "global_step"):
        value = checkpoint.get(name, 0)
        if type(value) is not int or value < 0:
            raise _refuse(path, name, f"({value!r}) is not a count")
    for name in ("pytorch-lightning_version", "hparams_name", "datamodule_hparams_name"):
        if name in checkpoint and not (isinstance(checkpoint[name], str) and len(checkpoint[name]) < 256):
            raise _refuse(path, name, "is not a short text")
    for name in ("hyper_parameters", "datamodule_hyper_parameters"):
        hparams = checkpoint.get(name)
        hparams = {} if hparams is None else hparams  # not `or`: the truth of a tensor is an error
        if not isinstance(hparams, Mapping):
            raise _refuse(path, name, "is not a mapping")
        _check_plain(hparams, path, name, tensors=False)
        if name == "hyper_parameters":  # the nested layout, also for an earlier flat checkpoint
            hparams = nested_hparams(hparams)
        for k, v in _leaves(hparams):
            if isinstance(v, float) and not math.isfinite(v):
                raise _refuse(path, f"{name}.{k}", f"is {v}")
            low, high = COUNT_BOUNDS.get(k, (None, None)) if name == "hyper_parameters" else (None, None)
            if low is not None and v is not None and not (type(v) is int and low <= v <= high):
                raise _refuse(path, f"{name}.{k}", f"({v!r}) is not a count from {low} to {high}")
    _check_data_sizes(checkpoint.get("datamodule_hyper_parameters") or {}, path)
    instantiator = (checkpoint.get("hyper_parameters") or {}).get("_instantiator", INSTANTIATOR)
    if instantiator != INSTANTIATOR:
        raise _refuse(path, "hyper_parameters._instantiator", f"({instantiator!r}) names a function to call")
    if "callbacks" in checkpoint:
        _check_callbacks(checkpoint["callbacks"], path)
    if "dxq_rng_states" in checkpoint:
        _check_rng_states(checkpoint["dxq_rng_states"], path)
    for name in ("loops", "optimizer_states", "lr_schedulers", "MixedPrecision", "native_amp_scaling_state"):
        if name in checkpoint:
            _check_plain(checkpoint[name], path, name)

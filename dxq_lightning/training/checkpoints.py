"""Training checkpoints: exact resume (the random generators' states), fine-tuning (network
weights only) and release (``dxq export-checkpoint``: the weights and hyper-parameters alone).

Reading a checkpoint safely lives in :mod:`dxq_lightning.model.checkpoint` (inference needs it
without Lightning); this module builds on it.
"""

from __future__ import annotations

import logging
from pathlib import Path
from typing import Any

import torch

from dxq_lightning.data.errors import DataError
from dxq_lightning.model.checkpoint import read_checkpoint, run_data_config
from dxq_lightning.model.config import SECTIONS, nested_hparams
from dxq_lightning.safe_files import atomic_write
from dxq_lightning.safe_yaml import load_yaml_text
from dxq_lightning.training.resume import collect_rng_states, load_network_weights, restore_rng_states
from dxq_lightning.training.weight_dtypes import RELEASE_WEIGHT_DTYPES

logger = logging.getLogger(__name__)

__all__ = [
    "RELEASE_DATA_KEYS",
    "RELEASE_KEYS",
    "collect_rng_states",
    "export_release_checkpoint",
    "load_network_weights",
    "parse_set_options",
    "restore_rng_states",
]

RELEASE_KEYS = (
    "state_dict",
    "hyper_parameters",
    "hparams_name",
    "datamodule_hyper_parameters",
    "pytorch-lightning_version",
    "epoch",
    "global_step",
)
"""What a released checkpoint keeps: the weights and what ``dxq test`` / ``calibrate`` need."""

RELEASE_DATA_KEYS = ("image_size", "pixel_budget", "max_points", "max_translation", "max_rotation_deg")
"""The training data settings a release records (``dxq calibrate`` runs the model at ``image_size``)."""


WEIGHT_DTYPES = {name: getattr(torch, name) for name in RELEASE_WEIGHT_DTYPES}
"""How a release may store its floating-point weights; :func:`~dxq_lightning.model.checkpoint.read_checkpoint`
turns float16 back into float32, so every consumer computes in float32."""


def export_release_checkpoint(
    source: str | Path,
    target: str | Path,
    hparam_updates: dict[str, Any] | None = None,
    weights_dtype: str = "float32",
) -> dict[str, Any]:
    """Write the inference part of a training checkpoint: weights and hyper-parameters only.

    The optimizer state (twice the weights for AdamW), the loops, callbacks and random-generator
    states are dropped; the training data's image size (and point cap, perturbation ranges) are
    copied from the run's ``config.yaml`` into ``datamodule_hyper_parameters``, where ``dxq
    calibrate`` reads the size to run the model at. So the file is about the size of the weights and loads with
    ``torch.load(weights_only=True)``. It works with ``dxq test / validate / predict
    --ckpt_path``, ``dxq calibrate --ckpt`` and ``--model.init_from`` (training continues as a new
    stage with a fresh optimizer), not with ``dxq fit --ckpt_path`` (an exact resume needs the
    optimizer). The file is written under a temporary name and renamed: a full disk or an
    interrupt leaves ``target`` as it was.

    Args:
        source: a checkpoint written by ``dxq fit``.
        target: the file to write (its folder is created).
        hparam_updates: hyper-parameters to set in the copy, e.g. inference settings such as
            ``{"inference.refinement_rounds": 2}`` (dotted names of the nested groups; the flat
            names of earlier checkpoints, ``{"pose_prior_strength": 0.1}``, are read too); unknown
            names or values the module does not accept raise ``ValueError``.
        weights_dtype: ``"float32"`` (the weights as trained) or ``"float16"``: the floating-point weights
            rounded to half precision, half the file (a release under a size limit); read back as float32.
            A weight beyond float16's range (65504) is refused.

    The copy's ``hyper_parameters`` are in the nested layout, whichever layout ``source`` holds.

    Returns:
        The written dictionary.
    """
    from dxq_lightning.training.hparams_check import check_hyper_parameters

    if weights_dtype not in WEIGHT_DTYPES:
        raise ValueError(f"weights dtype {weights_dtype!r}: expected one of {', '.join(WEIGHT_DTYPES)}")
    checkpoint = read_checkpoint(source)
    released = {k: checkpoint[k] for k in RELEASE_KEYS if k in checkpoint}
    released["state_dict"] = _stored_as(released["state_dict"], WEIGHT_DTYPES[weights_dtype], source)
    if "datamodule_hyper_parameters" not in released:
        # Lightning stores no datamodule settings here; the run's config.yaml has them, and a
        # release travels without its run folder.
        data = run_data_config(source)
        recorded = {k: data[k] for k in RELEASE_DATA_KEYS if k in data}
        if recorded:
            released["datamodule_hyper_parameters"] = recorded
    hparams = nested_hparams(released.get("hyper_parameters", {}))  # a flat (earlier) checkpoint too
    check_hyper_parameters(hparams, str(source))
    updates = nested_hparams(hparam_updates or {})
    check_hyper_parameters(updates, "--set")
    for name, value in updates.items():
        if name in SECTIONS and isinstance(hparams.get(name), dict):
            hparams[name] = {**hparams[name], **value}
        else:
            hparams[name] = value
    hparams["init_from"] = None  # the weights are in the file; the training run's source may not exist
    released["hyper_parameters"] = hparams
    target = Path(target)
    target.parent.mkdir(parents=True, exist_ok=True)
    with atomic_write(target) as f:
        torch.save(released, f)
    return released


def _stored_as(state: dict[str, torch.Tensor], dtype: torch.dtype, source: str | Path) -> dict[str, torch.Tensor]:
    """``state`` with its floating-point tensors in ``dtype`` (integers, e.g. batch-norm counters, as they are)."""
    if dtype == torch.float32:
        return state
    limit = torch.finfo(dtype).max
    for name, tensor in state.items():
        if tensor.is_floating_point() and tensor.numel() and tensor.abs().max() > limit:
            raise ValueError(f"{source}: {name} holds a value beyond {dtype}'s range ({limit:g}): export it as float32")
    return {k: v.to(dtype) if v.is_floating_point() else v for k, v in state.items()}


def parse_set_options(items: list[str]) -> dict[str, Any]:
    """``["NAME=VALUE", ...]`` (YAML values) as a dict; ``ValueError`` naming the bad item."""
    updates: dict[str, Any] = {}
    for item in items:
        name, sep, value = item.partition("=")
        if not sep or not name.strip():
            raise ValueError(f"--set {item!r}: expected NAME=VALUE")
        try:
            updates[name.strip()] = load_yaml_text(value, f"--set {name.strip()}")
        except DataError as err:
            raise ValueError(str(err)) from None
    return updates

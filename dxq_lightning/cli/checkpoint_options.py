"""The model options of a Lightning command given ``--ckpt_path``: the checkpoint's, then the user's.

Lightning reads a checkpoint's hyper-parameters over the options the user gave; here the order
is the reverse (an inference option on the command line or in a config takes effect), except for
the options the trained weights are tied to (:data:`WEIGHT_OPTIONS`), which must agree. The
checkpoint is read with ``weights_only=True`` and checked before anything else runs.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

from dxq_lightning.model.config import NetworkConfig

__all__ = ["LIGHTNING_CKPT_ALIASES", "WEIGHT_OPTIONS", "checkpoint_model_options", "merge_checkpoint_hparams"]

WEIGHT_OPTIONS = tuple(f"network.{name}" for name in NetworkConfig.WEIGHT_FIELDS)
"""Model options the trained weights are tied to: with ``--ckpt_path`` they must match the checkpoint.

Every other ``--model.*`` option given on the command line or in a config (the pose solver, the
gate, Gauss-Newton iterations, the prior, GRU iterations, the correlation mode ...) overrides
the checkpoint's hyper-parameters.
"""

LIGHTNING_CKPT_ALIASES = ("best", "last", "hpc")
"""``--ckpt_path`` values Lightning resolves itself (no file of that name is read)."""


def _comparable(value: Any) -> str:
    """A canonical text of a hyper-parameter (tuples and lists alike, ``None`` and ``{}`` alike)."""
    return json.dumps(value or None, sort_keys=True, default=str)


def _deep_merge(base: dict[str, Any], update: dict[str, Any]) -> dict[str, Any]:
    """``base`` with ``update``'s values; nested dicts merged key by key (a nested config keeps its other keys)."""
    merged = dict(base)
    for key, value in update.items():
        if isinstance(value, dict) and isinstance(merged.get(key), dict) and value:
            merged[key] = _deep_merge(merged[key], value)
        else:
            merged[key] = value
    return merged


def _dotted(options: dict[str, Any]) -> dict[str, Any]:
    """``{"network": {"size": ...}}`` as ``{"network.size": ...}`` (one level, as the model's groups nest)."""
    return {
        f"{key}.{field}" if isinstance(value, dict) else key: field_value
        for key, value in options.items()
        for field, field_value in (value.items() if isinstance(value, dict) else [(None, value)])
    }


def merge_checkpoint_hparams(
    checkpoint_hparams: dict[str, Any], explicit: dict[str, Any], ckpt_path: str | Path
) -> dict[str, Any]:
    """The model options of a run from a checkpoint: its hyper-parameters, overridden by ``explicit``.

    Args:
        checkpoint_hparams: the checkpoint's ``hyper_parameters``.
        explicit: the ``--model.*`` options the user gave (command line and configs, no defaults).
        ckpt_path: the checkpoint, for the message.

    Raises:
        ValueError: an explicit option of :data:`WEIGHT_OPTIONS` differs from the checkpoint's.
    """
    given, stored = _dotted(explicit), _dotted(checkpoint_hparams)
    conflicts = [
        f"model.{key} {given[key]!r} (the checkpoint has {stored[key]!r})"
        for key in WEIGHT_OPTIONS
        if key in given and key in stored and _comparable(given[key]) != _comparable(stored[key])
    ]
    if conflicts:
        raise ValueError(
            f"--ckpt_path {ckpt_path}: {'; '.join(conflicts)} contradicts the trained weights; "
            "drop the option or set it to the checkpoint's value"
        )
    return _deep_merge(checkpoint_hparams, explicit)


def reads_a_file(ckpt_path: Any) -> bool:
    """Whether ``--ckpt_path`` names a file to read (not empty, not one of Lightning's aliases or registry names)."""
    name = str(ckpt_path or "")
    return bool(name) and name not in LIGHTNING_CKPT_ALIASES and not name.startswith("registry")


def checkpoint_model_options(ckpt_path: str | Path, explicit: dict[str, Any]) -> dict[str, Any] | None:
    """The ``model`` options of a run from ``ckpt_path``: the checkpoint's, overridden by ``explicit``.

    The file is read with ``weights_only=True`` and its content and hyper-parameters checked
    first. Returns None when the checkpoint has no hyper-parameters (the config's model stays).

    Raises:
        ValueError: the file is not a readable, safe DXQ-Net checkpoint, a hyper-parameter is not
            one the module takes, or an explicit option contradicts the weights; the message
            starts with ``--ckpt_path``.
    """
    from dxq_lightning.model.checkpoint import read_checkpoint
    from dxq_lightning.training.hparams_check import check_hyper_parameters

    try:
        checkpoint = read_checkpoint(ckpt_path)
        hparams = dict(checkpoint.get("hyper_parameters") or {})
        hparams.pop("_instantiator", None)
        check_hyper_parameters(hparams, str(ckpt_path))
        if not hparams:
            return None
        return merge_checkpoint_hparams(hparams, explicit, ckpt_path)
    except ValueError as err:
        message = str(err)
        raise ValueError(message if message.startswith("--ckpt_path") else f"--ckpt_path {message}") from None

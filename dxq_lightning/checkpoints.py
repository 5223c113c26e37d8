"""Reading DXQ-Net checkpoints safely, with errors a user can act on.

Checkpoints are read with ``torch.load(weights_only=True)``: tensors, numbers, strings and
containers only. A pickled object that would run code while loading is refused, never executed;
the project's own checkpoints need nothing more.
"""

from __future__ import annotations

import pickle
from pathlib import Path
from typing import Any

import torch

NETWORK_PREFIX = "net."


def read_checkpoint(path: str | Path) -> dict[str, Any]:
    """Load a Lightning checkpoint of :class:`~dxq_lightning.module.DXQNetModule` on the CPU.

    Raises:
        ValueError: the file is missing, needs more than ``weights_only=True`` loading (it holds
            pickled objects, which could run code), cannot be read by ``torch.load``, or is not a
            DXQ-Net checkpoint (no ``state_dict`` with ``net.*`` weights).
    """
    path = Path(path)
    if not path.is_file():
        raise ValueError(f"{path}: checkpoint file does not exist")
    try:
        checkpoint = torch.load(path, map_location="cpu", weights_only=True)
    except pickle.UnpicklingError as err:
        found = [line.strip() for line in str(err).splitlines() if "GLOBAL" in line]
        if not found:  # not a pickle at all, or a corrupt one
            problem = _weights_only_problem(err)
            raise ValueError(f"{path}: not a readable PyTorch checkpoint ({problem})") from None
        raise ValueError(
            f"{path}: refused: the checkpoint holds pickled objects beyond tensors and plain values, "
            f"which could run code when loaded ({found[0].rstrip('.')}); "
            "DXQ-Net checkpoints never need them"
        ) from None
    except Exception as err:  # noqa: BLE001 -- torch raises many types for a corrupt file
        raise ValueError(f"{path}: not a readable PyTorch checkpoint ({type(err).__name__}: {err})") from None
    state = checkpoint.get("state_dict") if isinstance(checkpoint, dict) else None
    if not isinstance(state, dict) or not any(k.startswith(NETWORK_PREFIX) for k in state):
        raise ValueError(
            f"{path}: not a DXQ-Net checkpoint (no 'state_dict' with '{NETWORK_PREFIX}*' weights)"
        )
    return checkpoint


def _weights_only_problem(err: Exception) -> str:
    """The line of torch's long ``weights_only`` message that says what is wrong."""
    lines = [line.strip() for line in str(err).splitlines() if line.strip()]
    marker = next((i for i, line in enumerate(lines) if "WeightsUnpickler error" in line), None)
    return lines[marker + 1] if marker is not None and marker + 1 < len(lines) else type(err).__name__


def read_network_state(path: str | Path) -> dict[str, torch.Tensor]:
    """The network's ``state_dict`` (keys without the ``net.`` prefix) from a checkpoint."""
    state = read_checkpoint(path)["state_dict"]
    return {k[len(NETWORK_PREFIX) :]: v for k, v in state.items() if k.startswith(NETWORK_PREFIX)}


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

RELEASE_DATA_KEYS = ("image_size", "max_points", "max_translation", "max_rotation_deg")
"""The training data settings a release records (``dxq calibrate`` runs the model at ``image_size``)."""


def run_data_config(checkpoint_path: str | Path) -> dict[str, Any]:
    """The ``data`` block of the ``config.yaml`` that ``dxq fit`` saved beside a checkpoint.

    Looks next to the checkpoint and one folder up (``version_0/{config.yaml, checkpoints/x.ckpt}``);
    an empty dict when there is none or it does not parse.
    """
    import yaml

    path = Path(checkpoint_path).resolve()
    for folder in (path.parent, path.parent.parent):
        config = folder / "config.yaml"
        if config.is_file():
            try:
                data = (yaml.safe_load(config.read_text()) or {}).get("data") or {}
            except yaml.YAMLError:
                return {}
            return data if isinstance(data, dict) else {}
    return {}


def export_release_checkpoint(
    source: str | Path, target: str | Path, hparam_updates: dict[str, Any] | None = None
) -> dict[str, Any]:
    """Write the inference part of a training checkpoint: weights and hyper-parameters only.

    The optimizer state (twice the weights for AdamW), the loops, callbacks and random-generator
    states are dropped; the training data's image size (and point cap, perturbation ranges) are
    copied from the run's ``config.yaml`` into ``datamodule_hyper_parameters``, where ``dxq
    calibrate`` reads the size to run the model at. So the file is about the size of the weights and loads with
    ``torch.load(weights_only=True)``. It works with ``dxq test / validate / predict
    --ckpt_path``, ``dxq calibrate --ckpt`` and ``--model.init_from`` (training continues as a new
    stage with a fresh optimizer), not with ``dxq fit --ckpt_path`` (an exact resume needs the
    optimizer).

    Args:
        source: a checkpoint written by ``dxq fit``.
        target: the file to write (its folder is created).
        hparam_updates: hyper-parameters to set in the copy, e.g. inference settings such as
            ``{"pose_prior_strength": 0.1}``; unknown names raise ``ValueError``.

    Returns:
        The written dictionary.
    """
    checkpoint = read_checkpoint(source)
    released = {k: checkpoint[k] for k in RELEASE_KEYS if k in checkpoint}
    if "datamodule_hyper_parameters" not in released:
        # Lightning stores no datamodule settings here; the run's config.yaml has them, and a
        # release travels without its run folder.
        data = run_data_config(source)
        recorded = {k: data[k] for k in RELEASE_DATA_KEYS if k in data}
        if recorded:
            released["datamodule_hyper_parameters"] = recorded
    hparams = dict(released.get("hyper_parameters", {}))
    # A run may predate an option: its module's constructor still defines what may be set.
    import inspect

    from dxq_lightning.module import DXQNetModule

    known = set(hparams) | (set(inspect.signature(DXQNetModule.__init__).parameters) - {"self"})
    unknown = sorted(set(hparam_updates or {}) - known)
    if unknown:
        raise ValueError(f"{source}: no hyper-parameters named {unknown}; known: {sorted(known - {'_instantiator'})}")
    hparams.update(hparam_updates or {})
    hparams["init_from"] = None  # the weights are in the file; the training run's source may not exist
    released["hyper_parameters"] = hparams
    target = Path(target)
    target.parent.mkdir(parents=True, exist_ok=True)
    torch.save(released, target)
    return released


def export_main(argv: list[str] | None = None) -> int:
    """``dxq export-checkpoint SRC DST [--set NAME=VALUE ...]``: see :func:`export_release_checkpoint`."""
    import argparse
    import sys

    import yaml

    parser = argparse.ArgumentParser(
        prog="dxq export-checkpoint",
        description="Write the weights and hyper-parameters of a training checkpoint (no optimizer state): "
        "small, loadable with torch.load(weights_only=True), for dxq test / calibrate and --model.init_from.",
    )
    parser.add_argument("source", type=Path, help="a checkpoint written by dxq fit")
    parser.add_argument("target", type=Path, help="the file to write")
    parser.add_argument(
        "--set", action="append", default=[], metavar="NAME=VALUE",
        help="set an (inference) hyper-parameter in the copy, e.g. --set gate_per_axis=true (YAML value)",
    )  # fmt: skip
    args = parser.parse_args(argv)
    updates = {}
    for item in args.set:
        name, sep, value = item.partition("=")
        if not sep or not name:
            parser.error(f"--set {item!r}: expected NAME=VALUE")
        updates[name.strip()] = yaml.safe_load(value)
    try:
        released = export_release_checkpoint(args.source, args.target, updates)
    except (ValueError, OSError) as err:
        sys.stderr.write(f"dxq export-checkpoint: error: {err}\n")
        return 2
    size_mb = args.target.stat().st_size / 1e6
    sys.stdout.write(f"wrote {args.target} ({size_mb:.1f} MB, step {released.get('global_step', '?')})\n")
    return 0

"""Reading DXQ-Net checkpoints safely, with errors a user can act on (no Lightning needed).

Checkpoints are read with ``torch.load(weights_only=True)``: tensors, numbers, strings and
containers only. A pickled object that would run code while loading is refused, never executed;
the project's own checkpoints need nothing more.
"""

from __future__ import annotations

import pickle
from pathlib import Path
from typing import Any

import torch

__all__ = ["NETWORK_PREFIX", "read_checkpoint", "read_network_state", "run_data_config"]

NETWORK_PREFIX = "net."


def read_checkpoint(path: str | Path) -> dict[str, Any]:
    """Load a Lightning checkpoint of :class:`~dxq_lightning.training.DXQNetModule` on the CPU.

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

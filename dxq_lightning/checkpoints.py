"""Reading DXQ-Net checkpoints with errors a user can act on."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import torch

NETWORK_PREFIX = "net."


def read_checkpoint(path: str | Path) -> dict[str, Any]:
    """Load a Lightning checkpoint of :class:`~dxq_lightning.module.DXQNetModule` on the CPU.

    Raises:
        ValueError: the file is missing, cannot be read by ``torch.load``, or is not a DXQ-Net
            checkpoint (no ``state_dict`` with ``net.*`` weights).
    """
    path = Path(path)
    if not path.is_file():
        raise ValueError(f"{path}: checkpoint file does not exist")
    try:
        checkpoint = torch.load(path, map_location="cpu", weights_only=False)
    except Exception as err:  # noqa: BLE001 -- torch raises many types for a corrupt file
        raise ValueError(f"{path}: not a readable PyTorch checkpoint ({type(err).__name__}: {err})") from None
    state = checkpoint.get("state_dict") if isinstance(checkpoint, dict) else None
    if not isinstance(state, dict) or not any(k.startswith(NETWORK_PREFIX) for k in state):
        raise ValueError(
            f"{path}: not a DXQ-Net checkpoint (no 'state_dict' with '{NETWORK_PREFIX}*' weights)"
        )
    return checkpoint


def read_network_state(path: str | Path) -> dict[str, torch.Tensor]:
    """The network's ``state_dict`` (keys without the ``net.`` prefix) from a checkpoint."""
    state = read_checkpoint(path)["state_dict"]
    return {k[len(NETWORK_PREFIX) :]: v for k, v in state.items() if k.startswith(NETWORK_PREFIX)}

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

from dxq_lightning.model.checkpoint_content import check_checkpoint_content
from dxq_lightning.model.config import NetworkConfig, PoseLayerConfig, nested_hparams

__all__ = ["NETWORK_PREFIX", "check_architecture", "read_checkpoint", "read_network_state", "run_data_config"]

NETWORK_PREFIX = "net."


def read_checkpoint(path: str | Path) -> dict[str, Any]:
    """Load a Lightning checkpoint of :class:`~dxq_lightning.training.DXQNetModule` on the CPU.

    Raises:
        ValueError: the file is missing, needs more than ``weights_only=True`` loading (it holds
            pickled objects, which could run code), cannot be read by ``torch.load``, is not a
            DXQ-Net checkpoint (no ``state_dict`` with ``net.*`` weights), or holds more than a
            resume or an inference restores (:func:`check_checkpoint_content`, a ``DataError``).

    Weights stored in float16 or bfloat16 come back in float32. The ``hyper_parameters`` come back in the
    nested layout (``network``, ``pose_layer``, ``inference``, ``loss``, ``optim`` ...), whichever layout
    the file holds (:func:`~dxq_lightning.model.config.nested_hparams`).
    """
    path = Path(path)
    if path.is_dir():
        raise ValueError(f"{path}: is a directory, not a checkpoint file")
    if not path.exists():
        raise ValueError(f"{path}: checkpoint file does not exist")
    if not path.is_file():
        raise ValueError(f"{path}: is not a regular file (a device or a pipe), not a checkpoint file")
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
    check_checkpoint_content(checkpoint, path)
    # a release may store its weights in float16 (half the file): every consumer computes in float32
    checkpoint["state_dict"] = {
        k: v.float() if v.dtype in (torch.float16, torch.bfloat16) else v for k, v in state.items()
    }
    if checkpoint.get("hyper_parameters"):  # the nested layout, also for an earlier flat checkpoint
        checkpoint["hyper_parameters"] = nested_hparams(checkpoint["hyper_parameters"])
    check_architecture(checkpoint, path)
    return checkpoint


def check_architecture(checkpoint: dict[str, Any], path: str | Path) -> None:
    """Refuse hyper-parameters that do not describe the stored weights, before building the network.

    The network is built on PyTorch's ``meta`` device (shapes, no memory), so a stored size such
    as ``size_config: {hidden_dim: 10**9}`` is named here instead of exhausting memory later.

    Raises:
        DataError: naming ``path``, the size hyper-parameters and the first weight that differs.
    """
    from dxq_lightning.data.errors import DataError

    hparams = checkpoint.get("hyper_parameters")
    if not hparams:
        return  # nothing claims a size: the weights are checked against the caller's model
    nested = nested_hparams(hparams)
    network = nested.get("network") if isinstance(nested.get("network"), dict) else {}
    sizes = {f"network.{k}": network.get(k) for k in ("size", "size_config") if k in network}
    try:
        with torch.device("meta"):
            parts = {
                "net.": NetworkConfig(**network).build(),
                "pose_layer.": PoseLayerConfig(**(nested.get("pose_layer") or {})).build(),
            }
            expected = {prefix + k: v for prefix, part in parts.items() for k, v in part.state_dict().items()}
    except Exception as err:  # noqa: BLE001 -- any constructor error is the stored values' fault
        raise DataError(
            path, f"its hyper-parameters {sizes} do not build a DXQ-Net ({type(err).__name__}: {err})"
        ) from None
    stored = {k: v for k, v in checkpoint["state_dict"].items() if k.startswith(("net.", "pose_layer."))}
    for key in sorted(set(expected) | set(stored)):
        want, have = expected.get(key), stored.get(key)
        if want is None or have is None or tuple(want.shape) != tuple(have.shape):
            raise DataError(
                path,
                f"its hyper-parameters {sizes} do not fit its weights: state_dict.{key} is "
                f"{_shape(have)}, the network they describe has {_shape(want)}",
            )


def _shape(tensor: torch.Tensor | None) -> str:
    return "missing" if tensor is None else str(list(tensor.shape))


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
    from dxq_lightning.data.errors import DataError
    from dxq_lightning.safe_yaml import load_yaml_file

    path = Path(checkpoint_path).resolve()
    for folder in (path.parent, path.parent.parent):
        config = folder / "config.yaml"
        if config.is_file():
            try:
                loaded = load_yaml_file(config, "a run's config.yaml")
            except DataError:
                return {}
            data = (loaded.get("data") if isinstance(loaded, dict) else None) or {}
            return data if isinstance(data, dict) else {}
    return {}

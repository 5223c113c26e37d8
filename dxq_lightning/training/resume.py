"""Exact resume and fine-tuning: the random generators' states and a checkpoint's network weights.

Both are what :class:`~dxq_lightning.training.DXQNetModule` itself needs; the release of a
checkpoint (``dxq export-checkpoint``) is in :mod:`dxq_lightning.training.checkpoints`.
"""

from __future__ import annotations

import logging
import random
from pathlib import Path
from typing import Any

import numpy as np
import torch

from dxq_lightning.model.checkpoint import read_network_state
from dxq_lightning.model.widen import GRU_STATE_KEY, hidden_width, widen_hidden_state
from dxq_lightning.model.widen_encoders import ENCODERS, encoder_dims_of, widen_encoders
from dxq_lightning.model.widen_inputs import add_intensity_input, lacks_intensity_input

logger = logging.getLogger(__name__)

__all__ = ["collect_rng_states", "load_network_weights", "restore_rng_states"]


def collect_rng_states() -> dict[str, Any]:
    """States of Python's, NumPy's and torch's (CPU and CUDA) global random generators."""
    # Plain types and tensors only, so that checkpoints still load with weights_only=True.
    kind, keys, pos, has_gauss, cached = np.random.get_state()
    states: dict[str, Any] = {
        "python": random.getstate(),
        "numpy": (kind, torch.from_numpy(keys.astype(np.int64)), int(pos), int(has_gauss), float(cached)),
        "torch": torch.get_rng_state(),
    }
    if torch.cuda.is_available():
        states["torch_cuda"] = torch.cuda.get_rng_state_all()
    return states


def restore_rng_states(states: dict[str, Any]) -> None:
    """Inverse of :func:`collect_rng_states`."""
    random.setstate(states["python"])
    kind, keys, pos, has_gauss, cached = states["numpy"]
    np.random.set_state((kind, keys.numpy().astype(np.uint32), pos, has_gauss, cached))
    torch.set_rng_state(states["torch"])
    if "torch_cuda" in states and torch.cuda.is_available():
        torch.cuda.set_rng_state_all(states["torch_cuda"])


#: Parts a network may grow after training that start at zero, so that weights without them still fit.
ZERO_START_PARTS = ("update_block.global_motion.",)


def _grown_parts(fresh: dict[str, torch.Tensor], state: dict[str, torch.Tensor]) -> tuple[str, ...]:
    """The :data:`ZERO_START_PARTS` the network (its ``state_dict`` ``fresh``) has and ``state`` lacks entirely."""
    names = fresh.keys()
    return tuple(
        part
        for part in ZERO_START_PARTS
        if any(k.startswith(part) for k in names) and not any(k.startswith(part) for k in state)
    )


def _widen(checkpoint, widen, state: dict, fresh: dict, what: str) -> dict:
    """``widen(state, fresh)``, its refusal naming ``checkpoint``; logs ``what`` was done."""
    try:
        state = widen(state, fresh)
    except ValueError as err:
        raise ValueError(f"{checkpoint}: network weights do not fit this model ({err})") from None
    logger.info("%s: %s", checkpoint, what)
    return state


def _encoders_narrower(state: dict, fresh: dict) -> bool:
    """Whether the checkpoint's encoders are narrower than the network's on some stage (and nowhere wider)."""
    key = f"{ENCODERS[0]}.stem.0.weight"
    if key not in state or key not in fresh or set(state) != set(fresh):
        return False
    old, new = encoder_dims_of(state), encoder_dims_of(fresh)
    return old != new and all(a <= b for a, b in zip(old, new))


def load_network_weights(module, checkpoint: str | Path) -> None:
    """Copy the network weights of a DXQ-Net checkpoint into ``module`` (no optimizer state).

    A network grown with a zero-start part (:data:`ZERO_START_PARTS`, e.g. ``network.global_motion``)
    takes the weights of a checkpoint trained without it; the part keeps its zero start. A network
    with a wider GRU state (``size_config.hidden_dim``) takes a narrower checkpoint's weights widened
    so that it computes the same (:func:`~dxq_lightning.model.widen.widen_hidden_state`), and one with wider
    encoders (``size_config.encoder_dims``) likewise (:func:`~dxq_lightning.model.widen_encoders.widen_encoders`).
    A network with ``network.lidar_intensity`` takes weights trained without it: the intensity's input
    columns start at zero (:func:`~dxq_lightning.model.widen_inputs.add_intensity_input`).

    Raises:
        ValueError: the file is missing, is not a DXQ-Net checkpoint, or its network has
            other shapes (a different ``size``/``size_config``).
    """
    state = read_network_state(checkpoint)
    fresh = module.net.state_dict()
    grown = _grown_parts(fresh, state)
    if grown:
        # a zero-initialised add-on the checkpoint predates: keep its fresh (zero) weights
        state = {**state, **{k: v for k, v in fresh.items() if k.startswith(grown)}}
        logger.info("%s has no %s; it starts at zero, as in a fresh network", checkpoint, ", ".join(grown))
    if lacks_intensity_input(state, fresh):
        what = "LiDAR intensity input added to the depth and context encoders (its weights start at zero)"
        state = _widen(checkpoint, add_intensity_input, state, fresh, what)
    if GRU_STATE_KEY in state and GRU_STATE_KEY in fresh and hidden_width(state) < hidden_width(fresh):
        what = f"GRU state widened from {hidden_width(state)} to {hidden_width(fresh)} channels (new ones start at zero)"
        state = _widen(checkpoint, widen_hidden_state, state, fresh, what)
    if _encoders_narrower(state, fresh):
        what = f"encoders widened from {encoder_dims_of(state)} to {encoder_dims_of(fresh)} (old channels unchanged)"
        state = _widen(checkpoint, widen_encoders, state, fresh, what)
    try:
        module.net.load_state_dict(state, strict=True)
    except RuntimeError as err:
        first = str(err).splitlines()[1:2] or [str(err)]
        raise ValueError(
            f"{checkpoint}: network weights do not fit this model ({first[0].strip()}); "
            "was it trained with another model.size / model.size_config?"
        ) from None
    logger.info("initialised the network from %s", checkpoint)

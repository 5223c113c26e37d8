"""Growing a trained network's LiDAR input by the intensity channel without changing what it computes.

A network with ``network.lidar_intensity`` reads (inverse depth, intensity) where the trained weights read
inverse depth alone. The first convolution of the depth encoder and of the context encoder (whose input is
depth, intensity, RGB) gains a column for the intensity that starts at zero, so the grown network computes
what the old one did, whatever the intensity. Its input is not zero (drawn pixels hold values in (0, 1]), so
the gradient reaches the zero column and it learns.
"""

from __future__ import annotations

import torch

__all__ = ["INTENSITY_CHANNEL", "INTENSITY_INPUTS", "add_intensity_input", "lacks_intensity_input"]

INTENSITY_INPUTS = ("depth_encoder.stem.0.weight", "context_encoder.stem.0.weight")
"""The first convolutions that read the LiDAR input (an :class:`~dxq_lightning.model.extractor.Encoder`'s stem)."""
INTENSITY_CHANNEL = 1
"""Where the intensity sits in their input: right after the inverse depth."""


def lacks_intensity_input(state: dict[str, torch.Tensor], fresh: dict[str, torch.Tensor]) -> bool:
    """Whether ``state`` reads inverse depth alone where the network (``fresh``) reads the intensity too."""
    key = INTENSITY_INPUTS[0]
    return key in state and key in fresh and state[key].shape[1] == 1 and fresh[key].shape[1] == 2


def add_intensity_input(
    state: dict[str, torch.Tensor], fresh: dict[str, torch.Tensor]
) -> dict[str, torch.Tensor]:
    """``state`` with a zero intensity column in the first convolutions of :data:`INTENSITY_INPUTS`.

    Args:
        state: a network ``state_dict`` trained without the intensity.
        fresh: the ``state_dict`` of the network with it (only its input widths are read).

    Returns:
        A new dict; every other entry is ``state``'s.

    Raises:
        ValueError: an encoder's input is not one channel narrower than the network's.
    """
    out = dict(state)
    for key in INTENSITY_INPUTS:
        old, new = state[key], fresh[key]  # (O, C, k, k)
        if new.shape[1] != old.shape[1] + 1:
            raise ValueError(
                f"{key} reads {old.shape[1]} channels and the network's {new.shape[1]}: "
                "not the intensity channel alone"
            )
        zeros = old.new_zeros((old.shape[0], 1, *old.shape[2:]))
        out[key] = torch.cat((old[:, :INTENSITY_CHANNEL], zeros, old[:, INTENSITY_CHANNEL:]), dim=1)
    return out

"""Shape checks that fail with a readable message instead of a broadcasting error."""

from __future__ import annotations

import torch


def check_shape(name: str, tensor: torch.Tensor, *shape: int | str) -> None:
    """Raise ``ValueError`` unless ``tensor`` matches ``shape``.

    ``shape`` entries are ints (that exact size) or strings (any size; a name such as
    ``"B"`` or ``"N"`` used only in the message).
    """
    if not isinstance(tensor, torch.Tensor):
        raise TypeError(f"{name} must be a torch.Tensor, got {type(tensor).__name__}")
    ok = tensor.dim() == len(shape) and all(
        isinstance(s, str) or tensor.shape[i] == s for i, s in enumerate(shape)
    )
    if not ok:
        expected = "(" + ", ".join(str(s) for s in shape) + ")"
        raise ValueError(f"{name} must have shape {expected}, got {tuple(tensor.shape)}")

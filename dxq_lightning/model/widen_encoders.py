"""Widening a trained network's encoders without changing what it computes.

A network with wider ``encoder_dims`` (the stem and the three stages of the RGB, depth and context
encoders) starts from a narrower one's weights: every new channel is computed from fresh random weights,
and nothing that existed before reads it (its columns in the next convolution are zero). The old
channels therefore compute what they did, and so does everything after the encoders; the new channels
carry non-zero activations from the first step, so the zero columns that read them receive gradients
and learn. (The GRU widening, :mod:`~dxq_lightning.model.widen`, is the other way round: a recurrent
state must start at zero, so there the new channels are zero and their readers random.)

Per-channel normalisations (instance norm, batch norm, none) keep the old channels' statistics apart
from the new ones; a group norm mixes channels within a group, so encoders that use it are refused.
The encoders' block structure must be the same (a block whose skip is the identity in one network and a
1x1 convolution in the other cannot compute the same), and so must their outputs (``feature_dim``,
``hidden_dim``, ``context_dim``).
"""

from __future__ import annotations

import torch

__all__ = ["ENCODERS", "encoder_dims_of", "widen_encoders"]

ENCODERS = ("rgb_encoder", "depth_encoder", "context_encoder")


def encoder_dims_of(state: dict[str, torch.Tensor], encoder: str = "rgb_encoder") -> tuple[int, ...]:
    """``(stem, stage1, stage2, stage3)`` widths of an encoder in a network ``state_dict``."""
    stem = state[f"{encoder}.stem.0.weight"].shape[0]
    stages = [state[f"{encoder}.blocks.{2 * k + 1}.conv2.weight"].shape[0] for k in range(3)]
    return (int(stem), *map(int, stages))


def _widened(old: torch.Tensor, fresh: torch.Tensor) -> torch.Tensor:
    """``old`` laid into ``fresh``'s shape: old entries where they exist, zero where an old output reads a new
    input, ``fresh``'s values for the new outputs.

    Args:
        old: ``(O, I, ...)`` a weight, or ``(O,)`` a bias / norm parameter / running statistic.
        fresh: the same kind of tensor, ``O' >= O`` and ``I' >= I``.
    """
    out = fresh.detach().clone().to(old)
    rows = old.shape[0]
    if old.dim() == 1:
        out[:rows] = old
        return out
    out[:rows] = 0.0  # old outputs: zero for the new inputs ...
    out[:rows, : old.shape[1]] = old  # ... and their own weights for the old ones
    return out


def widen_encoders(state: dict[str, torch.Tensor], fresh: dict[str, torch.Tensor]) -> dict[str, torch.Tensor]:
    """A narrower network's ``state`` laid out for a network whose fresh ``state_dict`` is ``fresh``.

    The two networks differ only in the encoders' widths (``fresh``'s at least as wide on every stage, wider on
    one). Parameters outside the encoders are ``state``'s.

    Raises:
        ValueError: ``fresh`` is narrower somewhere, the two differ in anything else (a parameter the other
            lacks, a parameter outside the encoders, an encoder's input or output), or an encoder uses a
            group norm.
    """
    if set(state) != set(fresh):
        missing = sorted(set(state) ^ set(fresh))[:2]
        raise ValueError(f"the weights and the network have different parameters ({', '.join(missing)} ...)")
    widened = {key.split(".", 1)[0] for key in state if state[key].shape != fresh[key].shape}
    for encoder in sorted(widened & set(ENCODERS)):
        if _uses_group_norm(state, encoder):
            raise ValueError(f"{encoder} uses a group norm, which mixes channels: it cannot be widened exactly")
    out = dict(state)
    for key, value in state.items():
        new = fresh[key]
        if value.shape == new.shape:
            continue
        if not key.startswith(ENCODERS):
            raise ValueError(_differ(key, value, new))
        if value.dim() != new.dim() or any(a > b for a, b in zip(value.shape, new.shape)):
            raise ValueError(_differ(key, value, new) + ": the network must be at least as wide everywhere")
        if value.dim() == 4 and value.shape[2:] != new.shape[2:]:
            raise ValueError(_differ(key, value, new))
        if key.endswith(".head.weight") and value.shape[0] != new.shape[0]:
            raise ValueError(_differ(key, value, new) + ": an encoder's output width differs")
        if key.endswith(".stem.0.weight") and value.shape[1] != new.shape[1]:
            raise ValueError(_differ(key, value, new) + ": an encoder's input differs")
        out[key] = _widened(value, new)
    return out


def _uses_group_norm(state: dict[str, torch.Tensor], encoder: str) -> bool:
    """Whether the encoder has a normalisation with an affine scale but no running statistics: a group norm
    (a batch norm also has running statistics, an instance norm no parameters at all)."""
    norms = {k.rsplit(".", 1)[0] for k in state if k.startswith(f"{encoder}.") and k.endswith("running_mean")}
    affine = {k.rsplit(".", 1)[0] for k in state if k.startswith(f"{encoder}.") and k.endswith(".bias")
              and state[k.rsplit(".", 1)[0] + ".weight"].dim() == 1}  # fmt: skip
    return bool(affine - norms)


def _differ(key: str, old: torch.Tensor, new: torch.Tensor) -> str:
    shapes = f"{tuple(old.shape)} against {tuple(new.shape)}"
    return f"the weights differ from the network in more than the encoders' widths ({key}: {shapes})"

"""The uncertainty gate: Gauss-Newton weights from the network's per-point sigma.

Training weighs every point by its normalised ``1 / sigma^2`` (differentiable); inference
keeps only the more certain points (a hard gate, the paper's ``S_q``). The pose layers
(:class:`~dxq_lightning.model.gauss_newton.GaussNewtonPose`, EPnP-RANSAC) take the result
as their per-point weights.
"""

from __future__ import annotations

import torch

from dxq_lightning.geometry._checks import check_shape

__all__ = ["weights_from_uncertainty"]


def weights_from_uncertainty(
    sigma: torch.Tensor,
    point_mask: torch.Tensor,
    mode: str = "weighted",
    threshold: float = 0.5,
    normalisation: str = "rank",
    weight_range: tuple[float, float] = (1e-3, 1e3),
    per_axis: bool = False,
) -> torch.Tensor:
    """Gauss-Newton weights from the network's per-point uncertainty.

    ``sigma`` is a positive scale (larger = less certain; docs/design.md §2), per point or per point and
    flow component.

    ``mode="weighted"`` (training): ``w = 1 / sigma^2`` per component, divided by its
    per-frame geometric mean over the valid points (and components) so that the overall
    scale of ``sigma`` does not matter (the geometric rather than the arithmetic mean, so
    that a few very small ``sigma`` do not set the scale for the whole frame), then clamped
    to ``weight_range`` (relative to that mean; default ``[1e-3, 1e3]``, i.e. ``sigma``
    within a factor ~31.6 of the typical one). Fully differentiable, the normalisation
    included; only the clamp stops gradients of weights that are out of range. Same shape
    as ``sigma``.

    ``mode="gated"`` (inference, the paper's ``S_q``): the per-point uncertainty
    ``s`` (the mean of the two components if ``sigma`` is ``(B, N, 2)``) is normalised per
    frame over the valid points, and points with normalised uncertainty strictly below
    ``threshold`` get weight 1, the others 0. Not differentiable (a hard gate). Normalisations:

    - ``"rank"`` (default): ``rank(s) / (n_valid - 1)`` in ``[0, 1]`` (ties broken by point
      index; a frame with a single valid point gives it 0). With ``threshold=0.5`` this keeps
      the more certain half (``ceil((n_valid - 1) / 2)`` points, the lower middle excluded
      for odd ``n_valid``, e.g. 5 of 10 and 5 of 11), independent of the scale and spread of ``sigma``.
    - ``"minmax"``: ``(s - min) / (max - min)`` per frame (0 for all points when
      ``max == min``). Keeps the points in the lower half of the uncertainty *range*, which
      depends on the extremes.

    The paper says "normalised uncertainty, threshold 0.5" without defining the
    normalisation; rank is the robust choice.

    Args:
        sigma: ``(B, N, 2)`` or ``(B, N)`` positive uncertainties.
        point_mask: ``(B, N)`` bool, valid points (padding is False).
        mode: ``"weighted"`` or ``"gated"``.
        threshold: gate on the normalised uncertainty (gated mode).
        normalisation: ``"rank"`` or ``"minmax"`` (gated mode).
        weight_range: ``(min, max)`` relative weights (weighted mode).
        per_axis: gated mode with ``sigma`` ``(B, N, 2)`` only: gate each flow component on
            the rank of its own ``sigma`` and return ``(B, N, 2)`` weights, so that the pose
            layer takes ``u`` from the points most certain in ``u`` and ``v`` from those most
            certain in ``v`` (the horizontal offset is seen at vertical edges, the vertical one
            almost everywhere: one joint gate keeps points for the wrong axis).

    Returns:
        ``weights``: weighted mode ``sigma``'s shape, gated mode ``(B, N)`` (``(B, N, 2)``
        with ``per_axis``); 0 where ``point_mask`` is False or ``sigma`` is not finite and positive.
    """
    if sigma.dim() == 2:
        check_shape("sigma", sigma, "B", "N")
    else:
        check_shape("sigma", sigma, "B", "N", 2)
    check_shape("point_mask", point_mask, sigma.shape[0], sigma.shape[1])
    good = torch.isfinite(sigma) & (sigma > 0)
    if sigma.dim() == 3:
        good = good.all(dim=-1)
    valid = point_mask.bool() & good

    if mode == "weighted":
        low, high = weight_range
        if not 0 < low <= 1 <= high:
            raise ValueError(f"weight_range must satisfy 0 < min <= 1 <= max, got {weight_range}")
        valid_c = valid.unsqueeze(-1).expand_as(sigma) if sigma.dim() == 3 else valid
        log_w = -2.0 * torch.log(torch.where(valid_c, sigma, torch.ones_like(sigma)))
        dims = tuple(range(1, sigma.dim()))
        count = valid_c.sum(dim=dims).clamp(min=1)
        log_ref = (log_w * valid_c).sum(dim=dims) / count
        log_ref = log_ref.view(-1, *([1] * (sigma.dim() - 1)))
        w = torch.exp(log_w - log_ref).clamp(low, high)
        return torch.where(valid_c, w, torch.zeros_like(w))

    if mode != "gated":
        raise ValueError(f"mode must be 'weighted' or 'gated', got {mode!r}")
    if per_axis:
        if sigma.dim() != 3:
            raise ValueError(f"per_axis gating needs sigma of shape (B, N, 2), got {tuple(sigma.shape)}")
        return torch.stack(
            [
                _gate(sigma[..., c].detach(), valid, threshold, normalisation).to(sigma.dtype)
                for c in range(sigma.shape[-1])
            ],
            dim=-1,
        )
    s = sigma.mean(dim=-1) if sigma.dim() == 3 else sigma
    return _gate(s.detach(), valid, threshold, normalisation).to(sigma.dtype)


def _gate(s: torch.Tensor, valid: torch.Tensor, threshold: float, normalisation: str) -> torch.Tensor:
    """``(B, N)`` bool: valid points whose per-frame normalised ``s`` (B, N) is below ``threshold``."""
    n_valid = valid.sum(dim=1, keepdim=True)
    if normalisation == "rank":
        filled = torch.where(valid, s, torch.full_like(s, float("inf")))
        order = torch.argsort(filled, dim=1, stable=True)
        rank = torch.empty_like(order)
        rank.scatter_(1, order, torch.arange(s.shape[1], device=s.device).expand_as(order))
        normalised = rank.to(s.dtype) / (n_valid - 1).clamp(min=1).to(s.dtype)
    elif normalisation == "minmax":
        lo = torch.where(valid, s, torch.full_like(s, float("inf"))).amin(dim=1, keepdim=True)
        hi = torch.where(valid, s, torch.full_like(s, float("-inf"))).amax(dim=1, keepdim=True)
        span = hi - lo
        spread = torch.isfinite(span) & (span > 0)
        normalised = torch.where(
            spread, (s - lo) / torch.where(spread, span, torch.ones_like(span)), torch.zeros_like(s)
        )
    else:
        raise ValueError(f"normalisation must be 'rank' or 'minmax', got {normalisation!r}")
    return valid & (normalised < threshold)

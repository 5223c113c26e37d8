"""Per-axis flow diagnostics: how well the network sees horizontal and vertical offsets.

A model can correct pitch and roll from the vertical flow alone while the horizontal flow,
which carries yaw and most of the translation, is still missing. These diagnostics say which
axis has been learnt, during training (logged on every validation) and in probes:

- :class:`FlowAxisMetrics`: at the points, the mean absolute error of the predicted ``u`` and
  ``v`` and their Pearson correlation with the true ``u`` and ``v`` (0: no information, 1: all).
- :func:`correlation_peak_flow`: where the encoders' level-0 correlation peaks within the
  lookup window (a soft-argmax), so the matching quality of the encoders is measured before the
  GRU has learnt to read it.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torchmetrics import Metric

AXES = ("u", "v")


class FlowAxisMetrics(Metric):
    """Mean absolute error and Pearson correlation of the predicted flow, per image axis.

    ``update(pred, target)`` takes per-point flows ``(M, 2)``; the states are sums, so the
    result is exact under DDP. ``compute()`` returns ``{"u_err", "v_err", "u_corr", "v_corr",
    "n"}``: errors in pixels, correlations in ``[-1, 1]`` (NaN when either side is constant or
    fewer than two points were seen).
    """

    full_state_update = False
    is_differentiable = False

    def __init__(self, **kwargs) -> None:
        super().__init__(**kwargs)
        for name in ("abs_err", "sum_p", "sum_t", "sum_pp", "sum_tt", "sum_pt"):
            self.add_state(name, default=torch.zeros(2, dtype=torch.float64), dist_reduce_fx="sum")
        self.add_state("n", default=torch.zeros((), dtype=torch.float64), dist_reduce_fx="sum")

    def update(self, pred: torch.Tensor, target: torch.Tensor) -> None:
        """pred, target: ``(M, 2)`` flows ``(u, v)`` in pixels at M points (non-finite rows dropped)."""
        if pred.shape != target.shape or pred.dim() != 2 or pred.shape[-1] != 2:
            raise ValueError(
                f"FlowAxisMetrics needs pred and target of shape (M, 2), got {tuple(pred.shape)} "
                f"and {tuple(target.shape)}"
            )
        p, t = pred.detach().double(), target.detach().double()
        keep = torch.isfinite(p).all(-1) & torch.isfinite(t).all(-1)
        p, t = p[keep], t[keep]
        self.abs_err += (p - t).abs().sum(0)
        self.sum_p += p.sum(0)
        self.sum_t += t.sum(0)
        self.sum_pp += (p * p).sum(0)
        self.sum_tt += (t * t).sum(0)
        self.sum_pt += (p * t).sum(0)
        self.n += p.shape[0]

    def compute(self) -> dict[str, torch.Tensor]:
        n = self.n.clamp(min=1)
        cov = self.sum_pt / n - self.sum_p * self.sum_t / n**2
        var_p = self.sum_pp / n - (self.sum_p / n) ** 2
        var_t = self.sum_tt / n - (self.sum_t / n) ** 2
        denom = (var_p * var_t).sqrt()
        nan = torch.full_like(denom, float("nan"))
        corr = torch.where((denom > 1e-12) & (self.n > 1), cov / denom.clamp(min=1e-300), nan)
        err = torch.where(self.n > 0, self.abs_err / n, nan)
        out = {f"{axis}_err": err[i] for i, axis in enumerate(AXES)}
        out.update({f"{axis}_corr": corr[i] for i, axis in enumerate(AXES)})
        out["n"] = self.n
        return out


def correlation_peak_flow(f_depth: torch.Tensor, f_rgb: torch.Tensor, radius: int = 4) -> torch.Tensor:
    """The offset at which each depth cell's correlation peaks, as a soft-argmax in its window.

    The correlation is the level-0 one the GRU reads, ``<f_depth, f_rgb> / sqrt(C)``, over the
    ``(2 r + 1)^2`` RGB cells around the same cell (cells outside the image do not take part).

    Args:
        f_depth: ``(B, C, h, w)`` depth features.
        f_rgb: ``(B, C, h, w)`` RGB features.
        radius: window radius ``r`` in cells.

    Returns:
        ``(B, 2, h, w)`` offset ``(u, v)`` in cells (multiply by the feature stride for pixels).
    """
    B, C, h, w = f_depth.shape
    if f_rgb.shape != f_depth.shape:
        raise ValueError(f"f_depth {tuple(f_depth.shape)} and f_rgb {tuple(f_rgb.shape)} must match")
    k = 2 * radius + 1
    windows = F.unfold(f_rgb, k, padding=radius).view(B, C, k * k, h * w)
    inside = F.unfold(torch.ones_like(f_rgb[:, :1]), k, padding=radius).view(B, 1, k * k, h * w) > 0
    logits = (windows * f_depth.view(B, C, 1, h * w)).sum(1, keepdim=True) / C**0.5
    weights = torch.softmax(logits.masked_fill(~inside, float("-inf")), dim=2)  # (B, 1, k k, h w)
    offsets = torch.arange(-radius, radius + 1, dtype=f_depth.dtype, device=f_depth.device)
    dy, dx = torch.meshgrid(offsets, offsets, indexing="ij")
    grid = torch.stack((dx.flatten(), dy.flatten())).view(1, 2, k * k, 1)
    return (weights * grid).sum(2).view(B, 2, h, w)


def cell_mean_flow(flow: torch.Tensor, mask: torch.Tensor, stride: int) -> tuple[torch.Tensor, torch.Tensor]:
    """Mean ground-truth flow of the pixels of each ``stride x stride`` cell that hold one.

    Args:
        flow: ``(B, 2, H, W)`` flow in pixels, ``H = stride h``, ``W = stride w``.
        mask: ``(B, 1, H, W)`` bool, pixels that hold a flow.
        stride: cell size.

    Returns:
        ``(cell_flow, has_flow)``: ``(B, 2, h, w)`` mean flow in pixels and ``(B, 1, h, w)`` bool.
    """
    m = mask.to(flow.dtype)
    count = F.avg_pool2d(m, stride) * stride**2
    total = F.avg_pool2d(torch.where(mask, flow, torch.zeros_like(flow)), stride) * stride**2
    return total / count.clamp(min=1), count > 0

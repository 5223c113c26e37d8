"""What a Gauss-Newton solve reports about itself: the weighted reprojection RMS, the effective number
of points and the condition of its normal equations (:class:`~dxq_lightning.model.GaussNewtonPose`)."""

from __future__ import annotations

import torch

from dxq_lightning.model.pose_jacobian import project
from dxq_lightning.model.pose_problem import PoseProblem

__all__ = ["solve_diagnostics"]


@torch.no_grad()
def solve_diagnostics(problem: PoseProblem, chunks, T, H, ok, min_depth: float) -> dict[str, torch.Tensor]:
    """The diagnostics of a solve (:meth:`~dxq_lightning.model.GaussNewtonPose.forward` lists them).

    Args:
        problem: the whole batch's problem; chunks: ``[(rows, sub-problem)]`` covering it.
        T: ``(B, 4, 4)`` the result; H: ``(B, 6, 6)`` the undamped ``J^T W J`` at the last
            linearisation point; ok: ``(B,)`` bool, frames with enough usable points.

    Returns:
        ``rms_px``, ``effective_points``, ``condition`` and ``ok``, each ``(B,)``.
    """
    # The weighted squared residuals and weights per frame, chunk by chunk (cache-sized).
    sums = []
    for rows, sub in chunks:
        *_, residual, front = project(sub, T[rows], min_depth)
        w = sub.weights.detach() * front.repeat(1, 2)
        sums.append(torch.stack([(w * residual * residual).sum(dim=1), w.sum(dim=1)], dim=1))
    r2_sum, w_sum = torch.cat(sums).unbind(dim=1)
    rms = torch.sqrt(r2_sum / (w_sum / 2).clamp(min=1e-300))
    rms = torch.where(w_sum > 0, rms, torch.zeros_like(rms))

    weights = problem.weights.detach()
    N = weights.shape[1] // 2
    w_point = (weights[:, :N] + weights[:, N:]) / 2
    s1, s2 = w_point.sum(dim=1), (w_point * w_point).sum(dim=1)
    effective = torch.where(s2 > 0, s1 * s1 / s2.clamp(min=1e-300), torch.zeros_like(s1))

    d = torch.diagonal(H, dim1=1, dim2=2)
    scale = torch.where(d > 0, d, torch.ones_like(d)).rsqrt()
    eig = torch.linalg.eigvalsh(scale.unsqueeze(-1) * H * scale.unsqueeze(-2))
    lo, hi = eig[:, 0], eig[:, -1]
    good = ok & (d > 0).all(dim=-1) & (lo > hi * 1e-15)
    inf = torch.full_like(lo, float("inf"))
    condition = torch.where(good, hi / torch.where(good, lo, torch.ones_like(lo)), inf)
    return {"rms_px": rms, "effective_points": effective, "condition": condition, "ok": ok}

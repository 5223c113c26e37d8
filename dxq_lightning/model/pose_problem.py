"""The linearised pose problem of :class:`~dxq_lightning.model.GaussNewtonPose`: its sanitised inputs,
the adjoint that maps camera-frame twists to LiDAR-frame ones, and the early-stop bound."""

from __future__ import annotations

from dataclasses import dataclass, field

import torch

def remaining_correction(step: torch.Tensor, previous_step: torch.Tensor | None) -> torch.Tensor:
    """Bound on what the steps after this one would still add, per frame ``(B,)``.

    ``step``, ``previous_step``: ``(B,)`` largest component of the last two steps. Once the steps
    contract by ``q = step / previous_step < 1``, the rest of a linearly converging sequence sums
    to at most ``step * q / (1 - q)``; Gauss-Newton here converges faster (about quadratically),
    so this over-estimates. Before two steps exist, or without contraction, it is the step itself.
    """
    if previous_step is None:
        return step
    q = step / previous_step.clamp(min=1e-300)
    bound = step * q / (1 - q).clamp(min=1e-300)
    return torch.where(q < 1, torch.minimum(step, bound), step)


def adjoint(T: torch.Tensor) -> torch.Tensor:
    """``Ad_T = [[R, [t]x R], [0, R]]`` ``(B, 6, 6)`` for twists ordered ``[rho, omega]``."""
    R, t = T[:, :3, :3], T[:, :3, 3]
    zero = torch.zeros_like(t[:, 0])
    t_x = torch.stack(
        [zero, -t[:, 2], t[:, 1], t[:, 2], zero, -t[:, 0], -t[:, 1], t[:, 0], zero], dim=-1
    ).view(-1, 3, 3)
    top = torch.cat([R, t_x @ R], dim=2)
    bottom = torch.cat([torch.zeros_like(R), R], dim=2)
    return torch.cat([top, bottom], dim=1)


@dataclass
class PoseProblem:
    """The sanitised float64 inputs of one solve, channel-first; ``u`` then ``v`` along 2N."""

    points: torch.Tensor  # (B, 3, N) LiDAR points
    targets_c: torch.Tensor  # (B, 2N) [u_1..u_N, v_1..v_N] minus (cx, cy)
    weights: torch.Tensor  # (B, 2N), 0 for unusable points
    K: torch.Tensor  # (B, 3, 3)
    jacobian_dtype: torch.dtype
    ones: torch.Tensor = field(init=False)  # (B, N) in jacobian_dtype
    zeros: torch.Tensor = field(init=False)  # (B, N) in jacobian_dtype
    row_map: torch.Tensor = field(init=False)  # (B, 6, 6)
    has_skew: bool = field(init=False)

    def narrow(self, start: int, length: int) -> PoseProblem:
        """Frames ``start:start + length`` (views, no copies)."""
        sub = PoseProblem.__new__(PoseProblem)
        for name in ("points", "targets_c", "weights", "K", "ones", "zeros", "row_map"):
            setattr(sub, name, getattr(self, name)[start : start + length])
        sub.jacobian_dtype, sub.has_skew = self.jacobian_dtype, self.has_skew
        return sub

    def __post_init__(self) -> None:
        B, N = self.points.shape[0], self.points.shape[2]
        K = self.K
        # Rows 0, 1 of the stored A are the constants [1 | 0] and [0 | 1] and rows 2, 3 are
        # negated, so a = L A with L = [[fx, 0], [s, fy]] (+) diag(-1, -1, 1, 1); `row_map`
        # is L^T (differentiable in K). Built on the device: no host-to-device copy per
        # iteration.
        self.ones = torch.ones(B, N, dtype=self.jacobian_dtype, device=K.device)
        self.zeros = torch.zeros(B, N, dtype=self.jacobian_dtype, device=K.device)
        one = torch.ones_like(K[:, 0, 0])
        diagonal = torch.stack([K[:, 0, 0], K[:, 1, 1], -one, -one, one, one], dim=-1)
        skew_at_01 = torch.zeros(6, 6, dtype=K.dtype, device=K.device)
        skew_at_01[0, 1] = 1.0
        self.row_map = torch.diag_embed(diagonal) + K[:, 0, 1, None, None] * skew_at_01
        # One host sync per solve: skip the skew terms for the usual s = 0.
        self.has_skew = bool((K[:, 0, 1] != 0).any())

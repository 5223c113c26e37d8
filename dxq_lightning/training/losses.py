"""Training losses: the sequence flow loss with uncertainty and the SE(3) geodesic loss.

Conventions (docs/design.md §2): the network predicts a positive scale ``sigma`` per pixel and flow
component (larger = less certain). The paper's ``Q`` is read as ``Q = 1 / sigma``.
"""

from __future__ import annotations

from collections.abc import Sequence

import torch
import torch.nn.functional as F
from torch import nn

from dxq_lightning.geometry import inverse_transform, se3_log
from dxq_lightning.geometry._checks import check_shape

__all__ = ["UNCERTAINTY_MODES", "DXQLoss", "feature_matching_loss", "flow_loss", "geodesic_loss"]

UNCERTAINTY_MODES = ("laplace", "paper", "none")


def flow_loss(
    flows: Sequence[torch.Tensor],
    uncertainties: Sequence[torch.Tensor] | None,
    flow_gt: torch.Tensor,
    mask: torch.Tensor,
    gamma: float = 0.8,
    uncertainty: str = "laplace",
    max_flow: float | None = None,
    min_sigma: float = 1e-3,
    nll_beta: float = 0.0,
) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
    """Sequence flow loss ``L_f = sum_i gamma^(N-i) l_i`` over the N GRU iterations.

    ``l_i`` is the mean, over the valid pixels of the whole batch, of the per-pixel loss
    summed over the two flow components (an L1 norm), with ``e = F_gt - F_i`` per component:

    - ``"laplace"`` (default): ``|e| / sigma + log(sigma)``, the Laplace negative
      log-likelihood up to a constant; minimised at ``sigma = |e|``.
    - ``"paper"``: the paper's literal ``Q |e| + 1/Q`` with ``Q = 1/sigma``, i.e.
      ``|e| / sigma + sigma``; minimised at ``sigma = sqrt(|e|)``.
    - ``"none"``: plain L1 ``|e|`` (the baseline); ``uncertainties`` is ignored.

    Valid pixels are ``mask`` and, if ``max_flow`` is set, ``|F_gt|_2 < max_flow`` (RAFT's
    exclusion of huge flows). A batch without valid pixels gives 0 (never NaN) and a zero
    gradient. ``sigma`` is clamped below at ``min_sigma`` (the Laplace term is unbounded as
    ``sigma -> 0``); the head should produce ``sigma >= min_sigma`` so the clamp never acts.

    Args:
        flows: N predictions ``(B, 2, H, W)``, the last one ``F_N``.
        uncertainties: N scales ``sigma`` ``(B, 2, H, W)`` (> 0), or None for ``"none"``.
        flow_gt: ``(B, 2, H, W)``.
        mask: ``(B, 1, H, W)`` bool, pixels with ground truth.
        gamma: weight decay towards earlier iterations (the paper: 0.8).
        uncertainty: ``"laplace"``, ``"paper"`` or ``"none"``.
        max_flow: optional exclusion threshold in pixels.
        min_sigma: lower clamp of ``sigma``.
        nll_beta: weight every pixel's uncertainty loss by ``sigma.detach() ** nll_beta``
            ("beta-NLL", Seitzer et al., ICLR 2022). The NLL divides the flow's gradient by
            ``sigma``, so a network can lower the loss by growing ``sigma`` instead of fixing
            the flow, which slows learning badly from scratch. With ``nll_beta = 1`` the flow
            gets exactly the L1 gradient while ``sigma`` is still fitted to ``|e|`` (``laplace``)
            or ``sqrt(|e|)`` (``paper``): the minimisers are unchanged. 0 (default) is the plain loss.

    Returns:
        ``(loss, parts)``: the scalar loss and detached diagnostics of the last iteration:
        ``flow_l1`` (mean L1 norm of ``e``), ``flow_epe`` (mean end-point error ``|e|_2``),
        ``sigma_mean`` (mean ``sigma`` over valid pixels and components, 0 for ``"none"``)
        and ``valid_pixels`` (count).
    """
    if uncertainty not in UNCERTAINTY_MODES:
        raise ValueError(f"uncertainty must be one of {UNCERTAINTY_MODES}, got {uncertainty!r}")
    if len(flows) == 0:
        raise ValueError("flows must hold at least one prediction")
    check_shape("flow_gt", flow_gt, "B", 2, "H", "W")
    B, _, H, W = flow_gt.shape
    check_shape("mask", mask, B, 1, H, W)
    use_sigma = uncertainty != "none"
    if use_sigma and (uncertainties is None or len(uncertainties) != len(flows)):
        got = None if uncertainties is None else len(uncertainties)
        raise ValueError(
            f"uncertainty={uncertainty!r} needs one uncertainty map per flow ({len(flows)}), got {got}"
        )

    valid = mask.bool() & torch.isfinite(flow_gt).all(dim=1, keepdim=True)
    if max_flow is not None:
        valid = valid & (flow_gt.norm(dim=1, keepdim=True) < max_flow)
    count = valid.sum()
    denom = count.clamp(min=1).to(flow_gt.dtype)
    gt = torch.where(valid, flow_gt, torch.zeros_like(flow_gt))

    n = len(flows)
    total = flow_gt.new_zeros(())
    for i, flow in enumerate(flows):
        check_shape(f"flows[{i}]", flow, B, 2, H, W)
        abs_err = (torch.where(valid, flow, torch.zeros_like(flow)) - gt).abs()
        if use_sigma:
            check_shape(f"uncertainties[{i}]", uncertainties[i], B, 2, H, W)
            sigma = torch.where(valid, uncertainties[i], torch.ones_like(uncertainties[i]))
            sigma = sigma.clamp(min=min_sigma)
            penalty = torch.log(sigma) if uncertainty == "laplace" else sigma
            per_pixel = abs_err / sigma + penalty
            if nll_beta:
                per_pixel = per_pixel * sigma.detach() ** nll_beta
        else:
            per_pixel = abs_err
        per_pixel = torch.where(valid, per_pixel, torch.zeros_like(per_pixel))
        total = total + gamma ** (n - 1 - i) * per_pixel.sum() / denom

    with torch.no_grad():
        err = torch.where(valid, flows[-1] - gt, torch.zeros_like(gt))
        parts = {
            "flow_l1": err.abs().sum() / denom,
            "flow_epe": err.norm(dim=1, keepdim=True).sum() / denom,
            "sigma_mean": (
                (torch.where(valid, uncertainties[-1], torch.zeros_like(gt)).sum() / (2 * denom))
                if use_sigma
                else flow_gt.new_zeros(())
            ),
            "valid_pixels": count,
        }
    return total, parts


def feature_matching_loss(
    f_depth: torch.Tensor,
    f_rgb: torch.Tensor,
    flow_gt: torch.Tensor,
    mask: torch.Tensor,
    max_queries: int = 1024,
    generator: torch.Generator | None = None,
) -> torch.Tensor:
    """Cross-entropy of the level-0 correlation at the ground-truth match (an auxiliary loss).

    Not in the paper. For every feature cell of the depth image that holds ground truth, the
    scaled dot products ``<f_depth, f_rgb> / sqrt(C)`` with all RGB cells (the correlation
    volume the GRU looks up) are read as logits of where the cell's points are in the image,
    and trained with a soft target: the bilinear weights of the cell index plus its mean
    ground-truth flow / stride. This teaches the two encoders to produce matching features
    directly, which the flow loss alone does only slowly from random weights (CPU-scale
    training); paper configs leave it off (``feature_loss_weight: 0``).

    Args:
        f_depth: depth features ``(B, C, h, w)``.
        f_rgb: RGB features ``(B, C, h, w)``.
        flow_gt: full-resolution ground-truth flow ``(B, 2, H, W)`` with ``H = s h``, ``W = s w``.
        mask: ``(B, 1, H, W)`` bool, pixels with ground truth.
        max_queries: at most this many depth cells per sample (random subset, for memory).
        generator: optional generator for that subset.

    Returns:
        Scalar loss (0 if no cell has ground truth).
    """
    check_shape("f_depth", f_depth, "B", "C", "h", "w")
    B, C, h, w = f_depth.shape
    check_shape("f_rgb", f_rgb, B, C, h, w)
    stride = flow_gt.shape[-1] // w
    check_shape("flow_gt", flow_gt, B, 2, h * stride, w * stride)
    m = mask.to(flow_gt.dtype)
    count = F.avg_pool2d(m, stride) * stride**2  # (B, 1, h, w)
    cell_flow = F.avg_pool2d(torch.where(mask, flow_gt, torch.zeros_like(flow_gt)), stride) * stride**2
    cell_flow = cell_flow / count.clamp(min=1) / stride  # in feature cells
    ys, xs = torch.meshgrid(
        torch.arange(h, device=f_depth.device, dtype=flow_gt.dtype),
        torch.arange(w, device=f_depth.device, dtype=flow_gt.dtype),
        indexing="ij",
    )
    tx, ty = xs + cell_flow[:, 0], ys + cell_flow[:, 1]  # (B, h, w) target cell coordinates
    x0, y0 = torch.floor(tx), torch.floor(ty)
    valid = (count[:, 0] > 0) & (x0 >= 0) & (y0 >= 0) & (x0 + 1 <= w - 1) & (y0 + 1 <= h - 1)

    total = f_depth.new_zeros(())
    used = 0
    for b in range(B):
        queries = torch.nonzero(valid[b].flatten()).squeeze(1)
        if queries.numel() == 0:
            continue
        if queries.numel() > max_queries:
            pick = torch.randperm(queries.numel(), generator=generator)[:max_queries]
            queries = queries[pick.to(queries.device)]
        fd = f_depth[b].flatten(1)[:, queries].T.float()  # (M, C)
        logits = fd @ f_rgb[b].flatten(1).float() / C**0.5  # (M, h w)
        log_p = torch.log_softmax(logits, dim=1)
        qx0, qy0 = x0[b].flatten()[queries], y0[b].flatten()[queries]
        ax, ay = tx[b].flatten()[queries] - qx0, ty[b].flatten()[queries] - qy0
        loss_b = f_depth.new_zeros(queries.shape[0])
        for dx, dy, weight in (
            (0, 0, (1 - ax) * (1 - ay)),
            (1, 0, ax * (1 - ay)),
            (0, 1, (1 - ax) * ay),
            (1, 1, ax * ay),
        ):
            index = ((qy0 + dy) * w + (qx0 + dx)).long()
            loss_b = loss_b - weight * log_p.gather(1, index[:, None])[:, 0]
        total = total + loss_b.sum()
        used += queries.numel()
    return total / max(used, 1)


def geodesic_loss(
    T_pred: torch.Tensor,
    T_gt: torch.Tensor,
    translation_weight: float = 1.0,
    rotation_weight: float = 1.0,
) -> torch.Tensor:
    """``L_g = || Log(T_pred^-1 T_gt) ||_1``, averaged over the batch (the paper's eq. 13).

    ``T_pred = T_init dT``. ``Log`` is :func:`~dxq_lightning.geometry.se3_log` (Kornia's
    ``Se3.log``), giving ``[rho, omega]``: ``omega`` is the rotation vector in radians and
    ``rho = V(omega)^-1 dt`` in metres (``~ dt`` for calibration-sized rotations). The loss is
    ``translation_weight * |rho|_1 + rotation_weight * |omega|_1`` per frame. Runs in float64
    with autocast disabled (small-angle cancellation, docs/design.md §4) and returns ``T_pred``'s
    dtype; finite gradients at ``T_pred == T_gt`` (``|x|`` has subgradient 0 at 0).

    Args:
        T_pred: predicted extrinsics ``(B, 4, 4)``.
        T_gt: true extrinsics ``(B, 4, 4)``.
        translation_weight: weight of the metre part.
        rotation_weight: weight of the radian part.

    Returns:
        Scalar loss.
    """
    check_shape("T_pred", T_pred, "B", 4, 4)
    check_shape("T_gt", T_gt, T_pred.shape[0], 4, 4)
    with torch.autocast(device_type=T_pred.device.type, enabled=False):
        dT = inverse_transform(T_pred.to(torch.float64)) @ T_gt.to(torch.float64)
        xi = se3_log(dT)
        per_frame = translation_weight * xi[:, :3].abs().sum(-1) + rotation_weight * xi[:, 3:].abs().sum(-1)
        loss = per_frame.mean() if per_frame.numel() else per_frame.sum()
    out_dtype = T_pred.dtype if T_pred.is_floating_point() else torch.float32
    return loss.to(out_dtype)


class DXQLoss(nn.Module):
    """``L = flow_weight * L_f [+ feature_weight * L_m] + geodesic_weight * L_g`` (the paper's eq. 14).

    The loss of ``DXQNetModule.training_step``. The paper gives neither lambda; both default to 1
    here (``dxq fit`` trains with ``lambda_g = 10``). Without ``T_pred`` (the flow-only baseline)
    the geodesic term is left out; without ``features`` (or with ``feature_weight=0``) the
    auxiliary correlation cross-entropy :func:`feature_matching_loss` (not in the paper) is.
    The geodesic term runs with autocast off, in ``T_pred``'s dtype.

    Args:
        flow_weight: ``lambda_f``.
        geodesic_weight: ``lambda_g``.
        gamma: sequence weight decay of :func:`flow_loss`.
        uncertainty: ``"laplace"``, ``"paper"`` or ``"none"`` (see :func:`flow_loss`).
        max_flow: optional flow exclusion threshold in pixels.
        min_sigma: lower clamp of ``sigma`` in the flow loss.
        translation_weight: weight of the metre part of :func:`geodesic_loss`.
        rotation_weight: weight of the radian part of :func:`geodesic_loss`.
        nll_beta: beta-NLL weighting of the uncertainty term (see :func:`flow_loss`).
        feature_weight: weight of :func:`feature_matching_loss` (0: off).
    """

    def __init__(
        self,
        flow_weight: float = 1.0,
        geodesic_weight: float = 1.0,
        gamma: float = 0.8,
        uncertainty: str = "laplace",
        max_flow: float | None = None,
        min_sigma: float = 1e-3,
        translation_weight: float = 1.0,
        rotation_weight: float = 1.0,
        nll_beta: float = 0.0,
        feature_weight: float = 0.0,
    ) -> None:
        super().__init__()
        if uncertainty not in UNCERTAINTY_MODES:
            raise ValueError(f"uncertainty must be one of {UNCERTAINTY_MODES}, got {uncertainty!r}")
        self.flow_weight = flow_weight
        self.geodesic_weight = geodesic_weight
        self.gamma = gamma
        self.uncertainty = uncertainty
        self.max_flow = max_flow
        self.min_sigma = min_sigma
        self.translation_weight = translation_weight
        self.rotation_weight = rotation_weight
        self.nll_beta = nll_beta
        self.feature_weight = feature_weight

    def forward(
        self,
        flows: Sequence[torch.Tensor],
        uncertainties: Sequence[torch.Tensor] | None,
        flow_gt: torch.Tensor,
        mask: torch.Tensor,
        T_pred: torch.Tensor | None = None,
        T_gt: torch.Tensor | None = None,
        features: tuple[torch.Tensor, torch.Tensor] | None = None,
    ) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
        """Total loss and its detached parts (``loss``, ``flow_loss``, ``feature_loss``,
        ``geodesic_loss`` and the :func:`flow_loss` diagnostics); names have no "/" (docs/design.md §7).

        Args:
            flows, uncertainties, flow_gt, mask: as in :func:`flow_loss`.
            T_pred, T_gt: ``(B, 4, 4)`` the pose layer's estimate and the truth (optional).
            features: ``(f_depth, f_rgb)`` ``(B, C, H/8, W/8)``, for :func:`feature_matching_loss`.
        """
        l_f, parts = flow_loss(
            flows, uncertainties, flow_gt, mask, self.gamma, self.uncertainty, self.max_flow, self.min_sigma,
            nll_beta=self.nll_beta,
        )  # fmt: skip
        total = self.flow_weight * l_f
        parts = {"flow_loss": l_f.detach(), **parts}
        if self.feature_weight and features is not None:
            l_m = feature_matching_loss(*features, flow_gt, mask)
            total = total + self.feature_weight * l_m
            parts["feature_loss"] = l_m.detach()
        if T_pred is not None:
            if T_gt is None:
                raise ValueError("T_gt is required when T_pred is given")
            with torch.autocast(device_type=T_pred.device.type, enabled=False):
                l_g = geodesic_loss(T_pred, T_gt, self.translation_weight, self.rotation_weight)
            total = total + self.geodesic_weight * l_g.to(total.dtype)
            parts["geodesic_loss"] = l_g.detach()
        parts["loss"] = total.detach()
        return total, parts

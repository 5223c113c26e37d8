"""Sparse inverse-depth images (a z-buffer) and the ground-truth calibration flow."""

from __future__ import annotations

import torch

from dxq_lightning.geometry._checks import check_shape
from dxq_lightning.geometry.projection import project_points


def pixel_indices(
    uv: torch.Tensor, valid: torch.Tensor, height: int, width: int
) -> tuple[torch.Tensor, torch.Tensor]:
    """Integer pixel of every projected point (nearest pixel centre).

    Args:
        uv: ``(B, N, 2)`` pixel coordinates, pixel centres at integers.
        valid: ``(B, N)`` bool, points that may be drawn.
        height: image height H.
        width: image width W.

    Returns:
        - ``flat`` ``(B, N)`` long: ``row * W + col`` (0 where not inside).
        - ``inside`` ``(B, N)`` bool: valid, finite and inside the ``H x W`` image.
    """
    check_shape("uv", uv, "B", "N", 2)
    check_shape("valid", valid, uv.shape[0], uv.shape[1])
    finite = torch.isfinite(uv).all(dim=-1)
    uv_safe = torch.where(finite.unsqueeze(-1), uv, torch.full_like(uv, -1.0)).detach()
    col = torch.floor(uv_safe[..., 0] + 0.5)
    row = torch.floor(uv_safe[..., 1] + 0.5)
    inside = valid & finite & (col >= 0) & (col < width) & (row >= 0) & (row < height)
    flat = torch.where(inside, row * width + col, torch.zeros_like(col)).long()
    return flat, inside


def render_inverse_depth(
    uv: torch.Tensor,
    inv_depth: torch.Tensor,
    valid: torch.Tensor,
    height: int,
    width: int,
) -> tuple[torch.Tensor, torch.Tensor]:
    """Rasterise points into a sparse inverse-depth image with a z-buffer.

    Each pixel keeps the point with the LARGEST inverse depth (the nearest surface);
    ties go to the lowest point index, so the result is deterministic. Vectorised with
    ``scatter_reduce``; no loop over points. Sparse depth is never resampled: render at
    the resolution you need with the matching K.

    Args:
        uv: ``(B, N, 2)`` pixel coordinates.
        inv_depth: ``(B, N)`` inverse depths (> 0 for valid points).
        valid: ``(B, N)`` bool.
        height: image height H.
        width: image width W.

    Returns:
        - ``depth`` ``(B, 1, H, W)``: inverse depth of the winning point, 0 where empty.
          Differentiable w.r.t. ``inv_depth``.
        - ``winner`` ``(B, H, W)`` long: index of the point that owns each pixel, -1 if none.
    """
    check_shape("inv_depth", inv_depth, uv.shape[0], uv.shape[1])
    B, N = inv_depth.shape
    flat, inside = pixel_indices(uv, valid, height, width)
    batch_offset = torch.arange(B, device=uv.device).unsqueeze(1) * (height * width)
    key = (flat + batch_offset)[inside]
    values = inv_depth.detach()[inside]

    zbuffer = torch.zeros(B * height * width, dtype=values.dtype, device=uv.device)
    zbuffer.scatter_reduce_(0, key, values, reduce="amax", include_self=True)

    point_index = torch.arange(N, device=uv.device).expand(B, N)[inside]
    is_nearest = values >= zbuffer[key]
    winner = torch.full((B * height * width,), N, dtype=torch.long, device=uv.device)
    winner.scatter_reduce_(0, key[is_nearest], point_index[is_nearest], reduce="amin")
    winner = torch.where(winner == N, torch.full_like(winner, -1), winner).view(B, height, width)

    owned = winner >= 0
    gathered = torch.gather(inv_depth, 1, winner.clamp(min=0).view(B, -1)).view(B, height, width)
    depth = torch.where(owned, gathered, torch.zeros_like(gathered)).unsqueeze(1)
    return depth, winner


def calibration_flow(
    points: torch.Tensor,
    K: torch.Tensor,
    T_gt: torch.Tensor,
    T_init: torch.Tensor,
    height: int,
    width: int,
) -> tuple[torch.Tensor, torch.Tensor]:
    """Ground-truth calibration flow ``F_gt(p~_i) = p_i - p~_i`` (the paper's eq. 3).

    The flow lives on the miscalibrated image: every pixel owned by a point when the
    scan is projected with ``T_init`` holds ``uv_gt - uv_init`` of that point.

    Args:
        points: LiDAR points ``(B, N, 3)``.
        K: intrinsics ``(B, 3, 3)``.
        T_gt: true extrinsics ``(B, 4, 4)``.
        T_init: miscalibrated extrinsics ``(B, 4, 4)``.
        height: image height H.
        width: image width W.

    Returns:
        - ``flow`` ``(B, 2, H, W)``: ``(du, dv)`` in pixels, 0 where the mask is False.
        - ``mask`` ``(B, 1, H, W)`` bool: pixel owned by a point that is also in front of
          the camera under ``T_gt``.
    """
    uv_init, inv_init, valid_init = project_points(points, T_init, K)
    uv_gt, _, valid_gt = project_points(points, T_gt, K)
    _, winner = render_inverse_depth(uv_init, inv_init, valid_init, height, width)
    B = points.shape[0]
    idx = winner.clamp(min=0).view(B, -1)
    per_point_flow = uv_gt - uv_init  # (B, N, 2)
    flow = torch.gather(per_point_flow, 1, idx.unsqueeze(-1).expand(-1, -1, 2))
    mask = (winner >= 0).view(B, -1) & torch.gather(valid_gt, 1, idx)
    flow = torch.where(mask.unsqueeze(-1), flow, torch.zeros_like(flow))
    flow = flow.view(B, height, width, 2).permute(0, 3, 1, 2)
    return flow, mask.view(B, 1, height, width)

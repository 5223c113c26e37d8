"""Sparse inverse-depth images (a z-buffer) and the ground-truth calibration flow."""

from __future__ import annotations

from typing import NamedTuple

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


class _ZBuffer(NamedTuple):
    """Winners of a z-buffer as a compact list (one entry per owned pixel)."""

    batch: torch.Tensor  # (M,) batch index of each owned pixel
    point: torch.Tensor  # (M,) index of the point that owns it
    key: torch.Tensor  # (M,) flat pixel index including the batch offset, b * H * W + row * W + col
    winner: torch.Tensor  # (B, H, W) point index per pixel, -1 where empty
    pixel: torch.Tensor  # (B, N) flat pixel index of every point (0 where not inside)


def _zbuffer(
    uv: torch.Tensor, inv_depth: torch.Tensor, valid: torch.Tensor, height: int, width: int
) -> _ZBuffer:
    B, N = inv_depth.shape
    pixel, inside = pixel_indices(uv, valid, height, width)
    # Work on the compact list of points inside the image only: a full scan has ~5x more
    # points outside the camera view than inside it.
    batch, point = torch.nonzero(inside, as_tuple=True)
    key = batch * (height * width) + pixel[batch, point]
    values = inv_depth.detach()[batch, point]

    zbuffer = torch.zeros(B * height * width, dtype=values.dtype, device=uv.device)
    zbuffer.scatter_reduce_(0, key, values, reduce="amax", include_self=True)
    nearest = values >= zbuffer[key]
    winner = torch.full((B * height * width,), N, dtype=torch.long, device=uv.device)
    winner.scatter_reduce_(0, key[nearest], point[nearest], reduce="amin")

    owns = winner[key] == point  # exactly one entry per owned pixel
    winner[winner == N] = -1
    return _ZBuffer(batch[owns], point[owns], key[owns], winner.view(B, height, width), pixel)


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
    zb = _zbuffer(uv, inv_depth, valid, height, width)
    return _depth_image(inv_depth, zb, height, width), zb.winner


def _depth_image(inv_depth: torch.Tensor, zb: _ZBuffer, height: int, width: int) -> torch.Tensor:
    B = inv_depth.shape[0]
    depth = inv_depth.new_zeros(B * height * width)
    depth = depth.index_put((zb.key,), inv_depth[zb.batch, zb.point])
    return depth.view(B, 1, height, width)


class CalibrationTargets(NamedTuple):
    """Everything a training step needs from one projection of the scan.

    Attributes:
        depth: ``(B, 1, H, W)`` sparse inverse depth under ``T_init`` (the network input).
        flow: ``(B, 2, H, W)`` ground-truth calibration flow, 0 outside ``mask``.
        mask: ``(B, 1, H, W)`` bool, pixels that hold a flow.
        winner: ``(B, H, W)`` index of the point owning each pixel, -1 if none.
        uv_init: ``(B, N, 2)`` pixels of the points under ``T_init``.
        uv_gt: ``(B, N, 2)`` pixels of the points under ``T_gt``.
        pixel: ``(B, N)`` flat pixel index ``row * W + col`` of every point under ``T_init``.
        visible: ``(B, N)`` bool, the point owns its pixel and is in front of the camera under
            ``T_gt`` (the set ``S_v`` of the paper's pose layer).
    """

    depth: torch.Tensor
    flow: torch.Tensor
    mask: torch.Tensor
    winner: torch.Tensor
    uv_init: torch.Tensor
    uv_gt: torch.Tensor
    pixel: torch.Tensor
    visible: torch.Tensor


def render_calibration_targets(
    points: torch.Tensor,
    K: torch.Tensor,
    T_gt: torch.Tensor,
    T_init: torch.Tensor,
    height: int,
    width: int,
    point_mask: torch.Tensor | None = None,
) -> CalibrationTargets:
    """Project a (padded) batch of scans once and derive depth image, flow and visibility.

    Args:
        points: LiDAR points ``(B, N, 3)``.
        K: intrinsics ``(B, 3, 3)``.
        T_gt: true extrinsics ``(B, 4, 4)``.
        T_init: miscalibrated extrinsics ``(B, 4, 4)``.
        height: image height H.
        width: image width W.
        point_mask: optional ``(B, N)`` bool, False for padding.

    Returns:
        A :class:`CalibrationTargets`.
    """
    uv_init, inv_init, valid_init = project_points(points, T_init, K)
    uv_gt, _, valid_gt = project_points(points, T_gt, K)
    if point_mask is not None:
        check_shape("point_mask", point_mask, points.shape[0], points.shape[1])
        valid_init = valid_init & point_mask
    zb = _zbuffer(uv_init, inv_init, valid_init, height, width)
    depth = _depth_image(inv_init, zb, height, width)

    # Flow only where the owning point is also in front of the camera under T_gt.
    B, N = valid_init.shape
    has_flow = valid_gt[zb.batch, zb.point]
    batch, point, key = zb.batch[has_flow], zb.point[has_flow], zb.key[has_flow]
    visible = torch.zeros(B, N, dtype=torch.bool, device=points.device)
    visible[batch, point] = True
    values = (uv_gt - uv_init)[batch, point]  # (M, 2)
    flow = uv_init.new_zeros(B * height * width, 2).index_put((key,), values)
    flow = flow.view(B, height, width, 2).permute(0, 3, 1, 2)
    mask = torch.zeros(B * height * width, dtype=torch.bool, device=points.device)
    mask[key] = True
    return CalibrationTargets(
        depth, flow, mask.view(B, 1, height, width), zb.winner, uv_init, uv_gt, zb.pixel, visible
    )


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
    targets = render_calibration_targets(points, K, T_gt, T_init, height, width)
    return targets.flow, targets.mask


def gather_pixels(image: torch.Tensor, pixel: torch.Tensor) -> torch.Tensor:
    """Read per-point values from an image at flat pixel indices.

    Args:
        image: ``(B, C, H, W)``.
        pixel: ``(B, N)`` long, ``row * W + col``.

    Returns:
        ``(B, N, C)``.
    """
    B, C = image.shape[:2]
    flat = image.reshape(B, C, -1)
    return torch.gather(flat, 2, pixel.unsqueeze(1).expand(-1, C, -1)).transpose(1, 2)

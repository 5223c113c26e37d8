"""Sparse inverse-depth images (a z-buffer) and the ground-truth calibration flow."""

from __future__ import annotations

from typing import NamedTuple

import torch

from dxq_lightning.geometry._checks import check_shape
from dxq_lightning.geometry.projection import MIN_DEPTH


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
    cr = torch.floor(uv.detach() + 0.5)
    col, row = cr[..., 0], cr[..., 1]
    # NaN compares False and +-inf fails a bound, so these tests also reject non-finite uv.
    inside = valid & (col >= 0) & (col < width) & (row >= 0) & (row < height)
    if cr.dtype != torch.float64 and height * width > 2**24:  # keep row * W + col exact
        col, row = col.double(), row.double()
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
    flat_index = torch.nonzero(inside.view(-1)).squeeze(1)  # b * N + n
    batch, point = flat_index // N, flat_index % N
    key = batch * (height * width) + pixel.view(-1).index_select(0, flat_index)
    values = inv_depth.detach().reshape(-1).index_select(0, flat_index)

    size = B * height * width
    if values.dtype == torch.float32:
        # One pass: pack (inverse depth, -point index) into an int64 and keep the maximum.
        # The bit pattern of a non-negative float32 orders like its value, so the largest
        # key is the nearest point, ties going to the lowest index.
        depth_bits = values.clamp(min=0).view(torch.int32).long()
        packed = (depth_bits << 32) | (N - 1 - point)
        best = torch.full((size,), -1, dtype=torch.long, device=uv.device)
        best.scatter_reduce_(0, key, packed, reduce="amax", include_self=True)
        owns = best[key] == packed
    else:  # float64 values do not fit next to an index in 64 bits: two passes
        zbuffer = torch.zeros(size, dtype=values.dtype, device=uv.device)
        zbuffer.scatter_reduce_(0, key, values, reduce="amax", include_self=True)
        nearest = values >= zbuffer[key]
        first = torch.full((size,), N, dtype=torch.long, device=uv.device)
        first.scatter_reduce_(0, key[nearest], point[nearest], reduce="amin")
        owns = first[key] == point  # exactly one entry per owned pixel
    batch, point, key = batch[owns], point[owns], key[owns]
    winner = torch.full((size,), -1, dtype=torch.long, device=uv.device)
    winner[key] = point
    return _ZBuffer(batch, point, key, winner.view(B, height, width), pixel)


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


def _take_points(per_point: torch.Tensor, batch: torch.Tensor, point: torch.Tensor) -> torch.Tensor:
    """``per_point[batch, point]`` for ``(B, N, ...)`` as one flat ``index_select`` (faster on the CPU
    than 2-D advanced indexing): ``(M, ...)``."""
    B, N = per_point.shape[:2]
    return per_point.reshape(B * N, *per_point.shape[2:]).index_select(0, batch * N + point)


def _depth_image(inv_depth: torch.Tensor, zb: _ZBuffer, height: int, width: int) -> torch.Tensor:
    B = inv_depth.shape[0]
    depth = inv_depth.new_zeros(B * height * width)
    depth.index_put_((zb.key,), _take_points(inv_depth, zb.batch, zb.point))  # in place: no copy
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
    check_shape("points", points, "B", "N", 3)
    B = points.shape[0]
    check_shape("K", K, B, 3, 3)
    check_shape("T_gt", T_gt, B, 4, 4)
    check_shape("T_init", T_init, B, 4, 4)
    (uv_init, uv_gt), (inv_init, _), (valid_init, valid_gt) = _project_pair(points, K, T_init, T_gt)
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
    values = _take_points(uv_gt, batch, point) - _take_points(uv_init, batch, point)  # (M, 2)
    flow = uv_init.new_zeros(B * height * width, 2)
    flow.index_put_((key,), values)
    flow = flow.view(B, height, width, 2).permute(0, 3, 1, 2)
    mask = torch.zeros(B * height * width, dtype=torch.bool, device=points.device)
    mask[key] = True
    return CalibrationTargets(
        depth, flow, mask.view(B, 1, height, width), zb.winner, uv_init, uv_gt, zb.pixel, visible
    )


def _project_pair(points: torch.Tensor, K: torch.Tensor, T_a: torch.Tensor, T_b: torch.Tensor):
    """:func:`~dxq_lightning.geometry.project_points` under two extrinsics in one pass.

    The same pinhole model (``uv = K X / Z``, invalid where ``Z <= MIN_DEPTH``, their ``uv``
    finite), with ``K [R | t]`` of both transforms stacked into one ``(B, 6, 4)`` matrix so that
    the ~120k points are read once by a single batched matrix product: the renderer's hot
    path (``benchmarks/bench_projection.py``). A test checks it against ``project_points``.

    Returns:
        ``(uv_a, uv_b)`` ``(B, N, 2)``, ``(inv_depth_a, inv_depth_b)`` ``(B, N)`` and
        ``(valid_a, valid_b)`` ``(B, N)`` bool.
    """
    P = torch.cat([K @ T_a[:, :3], K @ T_b[:, :3]], dim=1)  # (B, 6, 4)
    q = points @ P[:, :, :3].transpose(1, 2)  # (B, N, 6); the matmul alone is the fast kernel
    q = q + P[:, None, :, 3]
    q = q.view(*points.shape[:2], 2, 3)  # (B, N, transform, xyz): last row of K is [0, 0, 1]
    z = q[..., 2]
    valid = z > MIN_DEPTH
    inv = 1.0 / torch.where(valid, z, torch.full_like(z, MIN_DEPTH))  # finite behind the camera
    uv = q[..., :2] * inv.unsqueeze(-1)
    inv = torch.where(valid, inv, torch.zeros_like(inv))
    return (uv[:, :, 0], uv[:, :, 1]), (inv[:, :, 0], inv[:, :, 1]), (valid[:, :, 0], valid[:, :, 1])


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

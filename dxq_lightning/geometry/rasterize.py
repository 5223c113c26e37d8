"""Sparse inverse-depth images (a z-buffer), the ground-truth calibration flow and the LiDAR intensity image."""

from __future__ import annotations

import functools
from typing import NamedTuple

import torch

from dxq_lightning.geometry._checks import check_shape
from dxq_lightning.geometry.projection import project_rows, project_subset_rows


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
    return _pixel_rows(uv[..., 0], uv[..., 1], valid, height, width)


def _pixel_rows(
    u: torch.Tensor, v: torch.Tensor, valid: torch.Tensor, height: int, width: int
) -> tuple[torch.Tensor, torch.Tensor]:
    """:func:`pixel_indices` of ``uv = (u, v)`` given as two ``(B, N)`` rows: ``(flat, inside)``."""
    col, row = torch.floor(u.detach() + 0.5), torch.floor(v.detach() + 0.5)
    # NaN compares False and +-inf fails a bound, so these tests also reject non-finite uv.
    inside = valid & (col >= 0) & (col < width) & (row >= 0) & (row < height)
    if col.dtype != torch.float64 and height * width > 2**24:  # keep row * W + col exact
        col, row = col.double(), row.double()
    flat = torch.where(inside, row * width + col, 0.0).long()
    return flat, inside


class _ZBuffer(NamedTuple):
    """Winners of a z-buffer as a compact list (one entry per owned pixel)."""

    batch: torch.Tensor  # (M,) batch index of each owned pixel
    point: torch.Tensor  # (M,) index of the point that owns it
    key: torch.Tensor  # (M,) flat pixel index including the batch offset, b * H * W + row * W + col
    pixel: torch.Tensor  # (B, N) flat pixel index of every point (0 where not inside)


def _zbuffer(
    inv_depth: torch.Tensor,
    pixel: torch.Tensor,
    inside: torch.Tensor,
    height: int,
    width: int,
    scratch: torch.Tensor | None = None,
) -> _ZBuffer:
    """The z-buffer of points ``inv_depth (B, N)`` at their :func:`pixel_indices` ``(pixel, inside)``.

    ``scratch``: an optional all-zero int64 ``(B * H * W,)`` buffer for the z-buffer test (saves an
    allocation); the entries the test touched are zeroed again on return. The owner image is not
    built here: :func:`_winner_image` makes it from the returned lists where it is wanted.
    """
    B, N = inv_depth.shape
    # Work on the compact list of points inside the image only: a full scan has ~5x more
    # points outside the camera view than inside it.
    flat_index = torch.nonzero(inside.view(-1)).squeeze(1)  # b * N + n
    if B == 1:  # a single scan (the full-scan case): no division
        batch, point = torch.zeros_like(flat_index), flat_index
    else:
        batch, point = flat_index // N, flat_index % N
    key = batch * (height * width) + pixel.view(-1).index_select(0, flat_index)
    values = inv_depth.detach().reshape(-1).index_select(0, flat_index)

    size = B * height * width
    owns = _nearest_per_pixel(key, values, point, N, size, scratch)
    if scratch is not None:
        scratch.index_fill_(0, key, 0)
    kept = torch.nonzero(owns).squeeze(1)
    batch, point, key = batch.index_select(0, kept), point.index_select(0, kept), key.index_select(0, kept)
    return _ZBuffer(batch, point, key, pixel)


def _flow_as_scratch(flow: torch.Tensor) -> torch.Tensor | None:
    """A zeroed float32 flow image ``(B, 2, H, W)`` seen as an all-zero int64 ``(B * H * W,)`` z-buffer
    scratch (8 bytes per pixel, one allocation less); ``None`` for float64, which needs two passes."""
    return flow.view(-1).view(torch.int64) if flow.dtype == torch.float32 else None


def _winner_image(key: torch.Tensor, point: torch.Tensor, batch: int, height: int, width: int) -> torch.Tensor:
    """``(B, H, W)`` long owner image from a z-buffer's lists ``key`` / ``point`` ``(M,)``, -1 where empty."""
    winner = torch.full((batch * height * width,), -1, dtype=torch.long, device=key.device)
    winner[key] = point
    return winner.view(batch, height, width)


def _nearest_per_pixel(
    key: torch.Tensor,
    values: torch.Tensor,
    point: torch.Tensor,
    num_points: int,
    size: int,
    scratch: torch.Tensor | None = None,
) -> torch.Tensor:
    """The z-buffer test: which of M candidates owns its pixel.

    Args:
        key: ``(M,)`` flat pixel index (batch offset included) of each candidate, ``< size``.
        values: ``(M,)`` inverse depth, ``>= 0``.
        point: ``(M,)`` point index (``< num_points``), for the tie-break: lowest wins.
        num_points: N.
        size: number of pixels ``B * H * W``.
        scratch: optional int64 ``(size,)`` buffer for the float32 pass (saves an allocation),
            all 0 or all -1 (both lie below every packed key); the entries at ``key`` are
            overwritten.

    Returns:
        ``(M,)`` bool, exactly one True per occupied pixel: the largest inverse depth.
    """
    if values.dtype == torch.float32:
        # One pass: pack (inverse depth, -point index) into an int64 and keep the maximum.
        # The bit pattern of a non-negative float32 orders like its value, so the largest
        # key is the nearest point, ties going to the lowest index. Every packed key is >= 0,
        # so an all-zero buffer is a valid start.
        depth_bits = values.detach().clamp(min=0).view(torch.int32).long()
        packed = (depth_bits << 32) | (num_points - 1 - point)
        best = torch.zeros(size, dtype=torch.long, device=key.device) if scratch is None else scratch
        best.scatter_reduce_(0, key, packed, reduce="amax", include_self=True)
        return best.index_select(0, key) == packed
    # float64 values do not fit next to an index in 64 bits: two passes
    values = values.detach()
    zbuffer = torch.zeros(size, dtype=values.dtype, device=key.device)
    zbuffer.scatter_reduce_(0, key, values, reduce="amax", include_self=True)
    nearest = values >= zbuffer[key]
    first = torch.full((size,), num_points, dtype=torch.long, device=key.device)
    first.scatter_reduce_(0, key[nearest], point[nearest], reduce="amin")
    return first[key] == point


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


def frame_intensity_cdf(values: torch.Tensor, batch: torch.Tensor, num_frames: int) -> torch.Tensor:
    """Each value's empirical CDF within its frame: (the frame's values ``<=`` it) / (the frame's count).

    LiDARs report raw echo, calibrated reflectivity, 0-1 or 0-255; the CDF is the same for any monotone
    response (gain, gamma, scale), so the network sees one channel whatever the vendor. Ties get the same
    value; NaN counts as the lowest value. Vectorised: one padded row per frame, sorted, then searched.

    Args:
        values: ``(M,)`` intensities (here: of the pixel owners).
        batch: ``(M,)`` long, the frame of each value (``< num_frames``, any order).
        num_frames: B.

    Returns:
        ``(M,)`` float64 in ``(0, 1]``.
    """
    # NaN below everything; +-inf become the finite extremes, so the +inf padding below sorts after all
    values = torch.nan_to_num(values.detach().double(), nan=-torch.inf)
    M = values.shape[0]
    if M == 0:
        return values
    counts = torch.bincount(batch, minlength=num_frames)
    order = torch.argsort(batch, stable=True)
    starts = torch.cumsum(counts, 0) - counts
    slot = torch.empty_like(batch)
    slot[order] = torch.arange(M, device=batch.device) - starts.index_select(0, batch.index_select(0, order))
    rows = values.new_full((num_frames, int(counts.max())), torch.inf)  # padding sorts last
    rows[batch, slot] = values
    below = torch.searchsorted(rows.sort(dim=1).values, rows, right=True)[batch, slot]
    return below.double() / counts.index_select(0, batch)


def _intensity_image(
    intensity: torch.Tensor, key: torch.Tensor, point: torch.Tensor, height: int, width: int, dtype: torch.dtype
) -> torch.Tensor:
    """``(B, 1, H, W)``: each owned pixel's :func:`frame_intensity_cdf` of its owner's intensity, 0 elsewhere.

    ``intensity`` ``(B, N)``; ``key`` / ``point`` ``(M,)``: a z-buffer's owned pixels (batch offset included)
    and their owners.
    """
    B = intensity.shape[0]
    batch = torch.div(key, height * width, rounding_mode="floor")
    values = frame_intensity_cdf(_take_points(intensity, batch, point), batch, B)
    image = torch.zeros(B * height * width, dtype=dtype, device=intensity.device)
    image.index_put_((key,), values.to(dtype))
    return image.view(B, 1, height, width)


def _check_scan_inputs(points, K, T_gt, T_init, point_mask, intensity=None) -> None:
    check_shape("points", points, "B", "N", 3)
    B, N = points.shape[:2]
    check_shape("K", K, B, 3, 3)
    check_shape("T_gt", T_gt, B, 4, 4)
    check_shape("T_init", T_init, B, 4, 4)
    if point_mask is not None:
        check_shape("point_mask", point_mask, B, N)
    if intensity is not None:
        check_shape("intensity", intensity, B, N)


class CalibrationTargets(NamedTuple):
    """Everything a training step needs from one projection of the scan.

    Attributes:
        depth: ``(B, 1, H, W)`` sparse inverse depth under ``T_init`` (the network input).
        flow: ``(B, 2, H, W)`` ground-truth calibration flow, 0 outside ``mask``.
        mask: ``(B, 1, H, W)`` bool, pixels that hold a flow.
        uv_init: ``(B, N, 2)`` pixels of the points under ``T_init`` (a view of ``(B, 2, N)`` rows,
            as :func:`gather_pixels` returns; ``.contiguous()`` where a flat copy is needed).
        pixel: ``(B, N)`` flat pixel index ``row * W + col`` of every point under ``T_init``.
        visible: ``(B, N)`` bool, the point owns its pixel and is in front of the camera under
            ``T_gt`` (the set ``S_v`` of the paper's pose layer).
        owner_key: ``(M,)`` flat index ``b * H * W + row * W + col`` of every owned pixel.
        owner_point: ``(M,)`` the index of the point that owns it.
        points, K, T_gt: the inputs ``(B, N, 3)``, ``(B, 3, 3)``, ``(B, 4, 4)`` (references, no copy).
        point_intensity: ``(B, N)`` the points' intensities as given (a reference), or None.

    Outputs that training may not read are built on demand, since on a full scan they are a
    large part of the cost: :attr:`winner` (the owner image, ``B * H * W`` longs to fill),
    :attr:`uv_gt` (every point under ``T_gt``; the flow needs only the pixel owners) and
    :attr:`intensity` (a sort per frame; only a network with ``lidar_intensity`` reads it).
    """

    depth: torch.Tensor
    flow: torch.Tensor
    mask: torch.Tensor
    uv_init: torch.Tensor
    pixel: torch.Tensor
    visible: torch.Tensor
    owner_key: torch.Tensor
    owner_point: torch.Tensor
    points: torch.Tensor
    K: torch.Tensor
    T_gt: torch.Tensor
    point_intensity: torch.Tensor | None = None

    @property
    def intensity(self) -> torch.Tensor | None:
        """``(B, 1, H, W)`` each owned pixel's owner intensity, normalised per frame to its empirical CDF
        over the owned pixels (:func:`frame_intensity_cdf`, in ``(0, 1]``), 0 where no point; None when
        rendered without intensities. Built on each access: read it once."""
        if self.point_intensity is None:
            return None
        _, _, H, W = self.depth.shape
        return _intensity_image(self.point_intensity, self.owner_key, self.owner_point, H, W, self.depth.dtype)

    @property
    def uv_gt(self) -> torch.Tensor:
        """``(B, N, 2)`` pixels of the points under ``T_gt`` (the layout of :attr:`uv_init`)."""
        return project_rows(self.points, self.K, self.T_gt)[0].transpose(1, 2)

    @property
    def winner(self) -> torch.Tensor:
        """``(B, H, W)`` long: index of the point owning each pixel, -1 if none."""
        B, _, H, W = self.mask.shape
        return _winner_image(self.owner_key, self.owner_point, B, H, W)


def _autocast_off(render):
    """Run a renderer with autocast disabled: under mixed precision a float16 / bfloat16 matmul
    would move the projections by whole pixels (bfloat16 keeps 8 bits: at u = 600 a step is 4 px)
    and index pixels off the image. Rendering is pixel bookkeeping, not a learnt op."""

    @functools.wraps(render)
    def wrapped(points, *args, **kwargs):
        with torch.autocast(device_type=points.device.type, enabled=False):
            return render(points, *args, **kwargs)

    return wrapped


@_autocast_off
def render_calibration_targets(
    points: torch.Tensor,
    K: torch.Tensor,
    T_gt: torch.Tensor,
    T_init: torch.Tensor,
    height: int,
    width: int,
    point_mask: torch.Tensor | None = None,
    intensity: torch.Tensor | None = None,
) -> CalibrationTargets:
    """The renderer: project a (padded) batch of scans once and derive depth image, flow and visibility.

    Each pixel keeps the point with the largest inverse depth under ``T_init`` (the nearest
    surface), ties going to the lowest point index, so the result is deterministic; vectorised
    with ``scatter_reduce``, no loop over points. The flow is the ground-truth calibration flow
    ``F_gt(p~_i) = p_i - p~_i`` of the paper's eq. 3: every owned pixel of the miscalibrated image
    holds ``uv_gt - uv_init`` of its owner, where the owner is in front of the camera under
    ``T_gt`` too. Sparse depth is never resampled: render at the resolution you need with the
    matching K. Training, the datasets and inference all render through here.

    Args:
        points: LiDAR points ``(B, N, 3)``.
        K: intrinsics ``(B, 3, 3)``.
        T_gt: true extrinsics ``(B, 4, 4)``.
        T_init: miscalibrated extrinsics ``(B, 4, 4)``.
        height: image height H.
        width: image width W.
        point_mask: optional ``(B, N)`` bool, False for padding.
        intensity: optional ``(B, N)`` LiDAR intensities (any scale): the targets then give the
            intensity image (:attr:`CalibrationTargets.intensity`, built when read).

    Returns:
        A :class:`CalibrationTargets`.
    """
    _check_scan_inputs(points, K, T_gt, T_init, point_mask, intensity)
    B, N = points.shape[:2]
    # Per-point work on contiguous (B, N) rows; uv_init is returned as a (B, N, 2) view of them.
    uv_init, inv_init, valid_init = project_rows(points, K, T_init)
    u_init, v_init = uv_init.unbind(1)
    if point_mask is not None:
        valid_init = valid_init & point_mask
    pixel, inside = _pixel_rows(u_init, v_init, valid_init, height, width)
    flow = u_init.new_zeros(B, 2, height, width)
    zb = _zbuffer(inv_init, pixel, inside, height, width, _flow_as_scratch(flow))
    depth = _depth_image(inv_init, zb, height, width)

    # Only the pixel owners are projected under T_gt, and they get a flow where they are also in
    # front of the camera there.
    owner = zb.batch * N + zb.point
    uv_gt, _, valid_gt = project_subset_rows(points, K, T_gt, zb.batch, owner)
    has_flow = torch.nonzero(valid_gt).squeeze(1)
    owner, key = owner.index_select(0, has_flow), zb.key.index_select(0, has_flow)
    visible = torch.zeros(B * N, dtype=torch.bool, device=points.device)
    visible[owner] = True
    size, plane = B * height * width, height * width
    at_u = key + zb.batch.index_select(0, has_flow) * plane  # b * 2HW + pixel: sample b's u plane
    for offset, gt, init in ((0, uv_gt[0], u_init), (plane, uv_gt[1], v_init)):
        values = gt.index_select(0, has_flow) - init.reshape(-1).index_select(0, owner)
        flow.view(-1).index_put_((at_u + offset,), values)
    mask = torch.zeros(size, dtype=torch.bool, device=points.device)
    mask[key] = True
    return CalibrationTargets(
        depth, flow, mask.view(B, 1, height, width), uv_init.transpose(1, 2), zb.pixel, visible.view(B, N),
        zb.key, zb.point, points, K, T_gt, intensity,
    )  # fmt: skip


def lidar_input(targets: CalibrationTargets, with_intensity: bool) -> torch.Tensor:
    """The network's LiDAR input from rendered targets: every caller that feeds the network goes through here.

    Args:
        targets: a :class:`CalibrationTargets`.
        with_intensity: the network takes the intensity channel (``network.lidar_intensity``).

    Returns:
        ``(B, 1, H, W)`` inverse depth, or ``(B, 2, H, W)`` inverse depth and normalised intensity.

    Raises:
        ValueError: ``with_intensity`` and the targets were rendered without intensities.
    """
    if not with_intensity:
        return targets.depth
    intensity = targets.intensity
    if intensity is None:
        raise ValueError(
            "the network takes LiDAR intensity (network.lidar_intensity) but the targets were rendered "
            "without it: pass the points' intensity to the renderer"
        )
    return torch.cat((targets.depth, intensity), dim=1)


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

"""Correlation pyramid between depth features (queries) and RGB features (targets).

For every depth pixel ``i`` and RGB pixel ``j`` at 1/8 resolution the correlation is
``<f_depth[i], f_rgb[j]> / sqrt(C)``. Level ``k`` of the pyramid average-pools it ``k``
times (2x2) over the RGB dimensions, and the lookup samples each level bilinearly in a
``(2r+1)^2`` window around the depth pixel's current match ``coords / 2^k``.

Two implementations give the same numbers:

* :class:`AllPairsCorrelation` (RAFT): builds the ``(B*H*W, 1, H, W)`` volume once and
  samples it with ``grid_sample``; memory O((HW)^2) per sample.
* :class:`OnDemandCorrelation`: average pooling is linear, so level ``k`` equals
  ``<f_depth[i], avgpool_k(f_rgb)[j]> / sqrt(C)``; it gathers the pooled RGB features of
  each window, dots them with the depth feature, and interpolates -- chunked over query
  pixels. Its autograd function keeps only the inputs and recomputes a chunk's indices
  in the backward pass, so training memory stays O(HW) too. Pure PyTorch.

Window layout (both): ``levels * (2r+1)^2`` channels, level-major, then row-major
(``dy`` outer, ``dx`` inner) with offsets ``-r..r``. Coordinates are pixel positions
``(x, y)`` with pixel centres at integers; samples outside the map read zero. The
coordinates get no gradient (RAFT detaches them before every lookup).
"""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F

CORR_MODES = ("all_pairs", "on_demand")


def _check_inputs(f_query: torch.Tensor, f_target: torch.Tensor, levels: int, radius: int) -> None:
    if f_query.dim() != 4 or f_query.shape != f_target.shape:
        raise ValueError(
            "correlation features must both be (B, C, H, W) of equal shape, got "
            f"f_query {tuple(f_query.shape)} and f_target {tuple(f_target.shape)}"
        )
    if levels < 1 or radius < 0:
        raise ValueError(f"need levels >= 1 and radius >= 0, got levels={levels}, radius={radius}")
    height, width = f_query.shape[-2:]
    if height >> (levels - 1) < 1 or width >> (levels - 1) < 1:
        raise ValueError(
            f"a {height}x{width} feature map is too small for {levels} pyramid levels "
            f"(each level halves it; needs at least {2 ** (levels - 1)} pixels per side)"
        )


def _full_precision(tensor: torch.Tensor) -> torch.autocast:
    """Autocast off: correlation sums C products and is cheap; keep it in float32."""
    return torch.autocast(device_type=tensor.device.type, enabled=False)


def window_offsets(radius: int, device: torch.device, dtype: torch.dtype) -> torch.Tensor:
    """The window's ``(dx, dy)`` offsets, row-major: (2r+1)^2 x 2."""
    steps = torch.arange(-radius, radius + 1, device=device, dtype=dtype)
    dy, dx = torch.meshgrid(steps, steps, indexing="ij")
    return torch.stack((dx, dy), dim=-1).reshape(-1, 2)


def bilinear_sample(volume: torch.Tensor, coords: torch.Tensor) -> torch.Tensor:
    """Bilinear sampling at pixel coordinates with zero padding.

    Args:
        volume: (N, C, H, W).
        coords: (N, h, w, 2) pixel positions ``(x, y)``, pixel centres at integers.

    Returns:
        (N, C, h, w).

    Same mapping as RAFT's ``2x/(W-1) - 1`` with ``align_corners=True``, written as
    ``(2x+1)/W - 1`` with ``align_corners=False`` so that it stays defined when a pyramid
    level is a single pixel wide.
    """
    height, width = volume.shape[-2:]
    scale = coords.new_tensor([2.0 / width, 2.0 / height])
    grid = (coords + 0.5) * scale - 1.0
    return F.grid_sample(volume, grid, mode="bilinear", padding_mode="zeros", align_corners=False)


def _query_coords(coords: torch.Tensor) -> torch.Tensor:
    """coords: (B, 2, H, W) -> detached float32 (B, H*W, 2)."""
    if coords.dim() != 4 or coords.shape[1] != 2:
        raise ValueError(f"coords must be (B, 2, H, W), got {tuple(coords.shape)}")
    return coords.detach().float().flatten(2).transpose(1, 2)


class AllPairsCorrelation:
    """RAFT's correlation block: the full 4-D volume, pooled into a pyramid.

    Args:
        f_query: depth features, (B, C, H, W).
        f_target: RGB features, (B, C, H, W).
        levels: pyramid levels (level 0 is unpooled).
        radius: lookup radius r.
    """

    def __init__(self, f_query: torch.Tensor, f_target: torch.Tensor, levels: int = 4, radius: int = 4):
        _check_inputs(f_query, f_target, levels, radius)
        self.levels, self.radius = levels, radius
        batch, channels, height, width = f_query.shape
        # Scale the small operand, not the (HW)^2 product: no extra volume-sized temporary.
        query = (f_query.float() / math.sqrt(channels)).flatten(2).transpose(1, 2)  # (B, HW, C)
        with _full_precision(query):
            volume = torch.bmm(query, f_target.float().flatten(2))  # (B, HW, HW)
        volume = volume.reshape(batch * height * width, 1, height, width)
        self.pyramid = [volume]
        for _ in range(levels - 1):
            volume = F.avg_pool2d(volume, 2, stride=2)
            self.pyramid.append(volume)

    def __call__(self, coords: torch.Tensor) -> torch.Tensor:
        """coords: (B, 2, H, W) matches at level 0 -> (B, levels*(2r+1)^2, H, W)."""
        batch, _, height, width = coords.shape
        centres = _query_coords(coords).reshape(-1, 1, 1, 2)  # (BHW, 1, 1, 2)
        side = 2 * self.radius + 1
        offsets = window_offsets(self.radius, centres.device, centres.dtype).view(1, side, side, 2)
        samples = []
        for level, volume in enumerate(self.pyramid):
            window = bilinear_sample(volume, centres / 2**level + offsets)  # (BHW, 1, side, side)
            samples.append(window.view(batch, height * width, side * side))
        out = torch.cat(samples, dim=-1)  # (B, HW, levels * side^2)
        return out.transpose(1, 2).reshape(batch, -1, height, width)


def _window_geometry(
    coords: torch.Tensor, size: tuple[int, int], radius: int
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Integer support of each query's window.

    Args:
        coords: (B, n, 2) match positions ``(x, y)`` in the level's pixels.
        size: ``(Hk, Wk)`` of the level.

    Returns:
        ``index`` (B*n, S*S) rows of the batch-flattened table (clamped into range),
        ``valid`` (B, n, S, S) whether that support pixel lies inside the map, and
        ``frac`` (B, n, 2) the sub-pixel part; ``S = 2r + 2``.
    """
    height, width = size
    batch, count, _ = coords.shape
    # Far outside the map every sample is zero; clamping keeps floor() a sane integer.
    limit = coords.new_tensor([width + radius + 1.0, height + radius + 1.0])
    coords = torch.maximum(torch.minimum(coords, limit), coords.new_tensor(-radius - 3.0))
    base = coords.floor()
    steps = torch.arange(-radius, radius + 2, device=coords.device)
    xs = base[..., 0:1].long() + steps  # (B, n, S)
    ys = base[..., 1:2].long() + steps
    valid = ((ys >= 0) & (ys < height))[..., :, None] & ((xs >= 0) & (xs < width))[..., None, :]
    index = ys.clamp(0, height - 1)[..., :, None] * width + xs.clamp(0, width - 1)[..., None, :]
    index = index + (torch.arange(batch, device=coords.device) * (height * width)).view(-1, 1, 1, 1)
    return index.reshape(batch * count, -1), valid, coords - base


def _interpolate_window(dots: torch.Tensor, valid: torch.Tensor, frac: torch.Tensor) -> torch.Tensor:
    """dots: (B, n, S, S) on the integer support -> (B, n, (S-1)^2) bilinear samples."""
    dots = dots * valid.to(dots.dtype)  # zero padding outside the map
    fx = frac[..., 0, None, None].to(dots.dtype)
    fy = frac[..., 1, None, None].to(dots.dtype)
    top = dots[:, :, :-1, :-1] * (1 - fx) + dots[:, :, :-1, 1:] * fx
    bottom = dots[:, :, 1:, :-1] * (1 - fx) + dots[:, :, 1:, 1:] * fx
    return (top * (1 - fy) + bottom * fy).flatten(2)


def _gathered_dots(query: torch.Tensor, table: torch.Tensor, index: torch.Tensor) -> torch.Tensor:
    """query: (M, C), table: (T, C), index: (M, K) -> (M, K) with out[m, k] = <query[m], table[index[m, k]]>.

    One window position at a time: the gathered rows (M x C) stay in cache, which is
    about twice as fast on a CPU as gathering all K rows at once, and far smaller.
    """
    dots = query.new_empty(index.shape)
    for k in range(index.shape[1]):
        dots[:, k] = torch.linalg.vecdot(table.index_select(0, index[:, k]), query)
    return dots


def window_correlation(
    query: torch.Tensor, table: torch.Tensor, size: tuple[int, int], coords: torch.Tensor, radius: int
) -> torch.Tensor:
    """Bilinearly interpolated dot products in a window around each query's match.

    Args:
        query: (B, n, C) query features (already divided by sqrt(C)).
        table: (B, Hk*Wk, C) target features of one pyramid level, row-major.
        size: ``(Hk, Wk)``.
        coords: (B, n, 2) match positions ``(x, y)`` in that level's pixels.
        radius: window radius r.

    Returns:
        (B, n, (2r+1)^2), equal to sampling ``<query, table>`` with :func:`bilinear_sample`.
        Not differentiable by itself; :class:`OnDemandCorrelation` wraps it.
    """
    channels = query.shape[-1]
    index, valid, frac = _window_geometry(coords, size, radius)
    with _full_precision(query):
        dots = _gathered_dots(query.reshape(-1, channels), table.reshape(-1, channels), index)
    return _interpolate_window(dots.view(valid.shape), valid, frac)


class _ChunkedWindowCorrelation(torch.autograd.Function):
    """:func:`window_correlation` over query chunks, with a hand-written backward.

    Saves only its inputs (no gathered rows, no indices), so nothing volume-sized stays
    alive across the GRU iterations; the backward recomputes each chunk's indices and
    applies the (sparse) Jacobian of the dot products with two sparse-dense products.
    """

    @staticmethod
    def forward(ctx, query, table, coords, size, radius, chunk_size):
        ctx.save_for_backward(query, table, coords)
        ctx.size, ctx.radius, ctx.chunk_size = size, radius, chunk_size
        return torch.cat(
            [
                window_correlation(
                    query[:, s : s + chunk_size], table, size, coords[:, s : s + chunk_size], radius
                )
                for s in range(0, query.shape[1], chunk_size)
            ],
            dim=1,
        )

    @staticmethod
    @torch.autograd.function.once_differentiable
    def backward(ctx, grad_out):
        query, table, coords = ctx.saved_tensors
        need_query, need_table = ctx.needs_input_grad[:2]
        if not (need_query or need_table):
            return None, None, None, None, None, None
        channels = query.shape[-1]
        flat_table = table.reshape(-1, channels)
        grad_query = torch.zeros_like(query) if need_query else None
        grad_table = torch.zeros_like(flat_table) if need_table else None
        for s in range(0, query.shape[1], ctx.chunk_size):
            chunk = slice(s, s + ctx.chunk_size)
            index, valid, frac = _window_geometry(coords[:, chunk], ctx.size, ctx.radius)
            # The interpolation is linear in the dots: its transpose by autograd is cheap.
            with torch.enable_grad():
                dots = torch.zeros(
                    valid.shape, dtype=grad_out.dtype, device=grad_out.device, requires_grad=True
                )
                (grad_dots,) = torch.autograd.grad(
                    _interpolate_window(dots, valid, frac), dots, grad_out[:, chunk]
                )
            grad_dots = grad_dots.flatten(2).reshape(index.shape)  # (B*n, S*S)
            # d(dots)/d(features) as a sparse (B*n, B*Hk*Wk) matrix: one product per input.
            rows = torch.arange(index.shape[0], device=index.device).repeat_interleave(index.shape[1])
            jacobian = torch.sparse_coo_tensor(
                torch.stack((rows, index.flatten())),
                grad_dots.flatten(),
                (index.shape[0], flat_table.shape[0]),
                check_invariants=False,
            )
            if need_query:
                grad_query[:, chunk] = torch.sparse.mm(jacobian, flat_table).view(
                    query.shape[0], -1, channels
                )
            if need_table:
                chunk_query = query[:, chunk].reshape(-1, channels)
                grad_table += torch.sparse.mm(jacobian.t(), chunk_query)
        if need_table:
            grad_table = grad_table.view_as(table)
        return grad_query, grad_table, None, None, None, None


class OnDemandCorrelation:
    """Same lookup as :class:`AllPairsCorrelation` without the O((HW)^2) volume.

    Args:
        f_query: depth features, (B, C, H, W).
        f_target: RGB features, (B, C, H, W).
        levels: pyramid levels.
        radius: lookup radius r.
        chunk_size: query pixels per chunk; the transient memory of one chunk is about
            ``B * chunk_size * ((2r+2)^2 + 2 C) * 4`` bytes (11 MB for B=1, C=128, r=4 and
            the default 8192).
    """

    def __init__(
        self,
        f_query: torch.Tensor,
        f_target: torch.Tensor,
        levels: int = 4,
        radius: int = 4,
        chunk_size: int = 8192,
    ):
        _check_inputs(f_query, f_target, levels, radius)
        if chunk_size < 1:
            raise ValueError(f"chunk_size must be >= 1, got {chunk_size}")
        self.levels, self.radius, self.chunk_size = levels, radius, chunk_size
        channels = f_query.shape[1]
        self.query = (f_query.float() / math.sqrt(channels)).flatten(2).transpose(1, 2)  # (B, HW, C)
        target = f_target.float()
        self.tables: list[tuple[torch.Tensor, tuple[int, int]]] = []
        for level in range(levels):
            if level:
                target = F.avg_pool2d(target, 2, stride=2)
            size = (target.shape[-2], target.shape[-1])
            self.tables.append((target.flatten(2).transpose(1, 2).contiguous(), size))

    def __call__(self, coords: torch.Tensor) -> torch.Tensor:
        """coords: (B, 2, H, W) matches at level 0 -> (B, levels*(2r+1)^2, H, W)."""
        batch, _, height, width = coords.shape
        centres = _query_coords(coords)
        samples = [
            _ChunkedWindowCorrelation.apply(
                self.query, table, centres / 2**level, size, self.radius, self.chunk_size
            )
            for level, (table, size) in enumerate(self.tables)
        ]
        out = torch.cat(samples, dim=-1)
        return out.transpose(1, 2).reshape(batch, -1, height, width)


def build_correlation(
    mode: str,
    f_query: torch.Tensor,
    f_target: torch.Tensor,
    levels: int = 4,
    radius: int = 4,
    chunk_size: int = 8192,
) -> AllPairsCorrelation | OnDemandCorrelation:
    """The correlation block named by ``mode`` (``"all_pairs"`` | ``"on_demand"``)."""
    if mode == "all_pairs":
        return AllPairsCorrelation(f_query, f_target, levels, radius)
    if mode == "on_demand":
        return OnDemandCorrelation(f_query, f_target, levels, radius, chunk_size)
    raise ValueError(f"corr must be one of {CORR_MODES}, got {mode!r}")

"""DXQ-Net's probabilistic calibration-flow network (RAFT-derived), composed.

Data flow (docs/design.md §1): the sparse inverse-depth image rendered with ``T_init`` and the
RGB image go through separate encoders to 1/8 resolution; a correlation pyramid
relates every depth pixel to the RGB pixels; a 3x3 ConvGRU refines, for each depth
pixel, the calibration flow (where its point should land in the RGB image) and a
log-scale uncertainty, N times; both are convex-upsampled to full resolution.

Inputs are normalised inside the network: ``image * 2 - 1`` (RGB in [0, 1] to [-1, 1])
and ``depth * DEPTH_SCALE`` (inverse depth in 1/m times 10, i.e. ``10 m / Z``: 1.0 at
10 m, 0.125 at 80 m, 5 at 2 m; 0 stays "no point").

Uncertainty contract: ``sigma = exp(clamp(log_sigma, -LOG_SIGMA_MAX, LOG_SIGMA_MAX))``,
a per-pixel, per-component (u, v) scale in full-resolution pixels, always finite and
positive; larger is less certain. The GRU starts at ``log_sigma = 0`` (sigma = 1 px).

The context encoder sees the depth image and the RGB image concatenated (4 channels,
``context_input="depth_rgb"``): the flow lives on the depth image's pixels, so the depth
image plays RAFT's image1; adding the pixel-aligned RGB image gives the GRU and the
upsampling mask the image edges that the sparse depth lacks. ``"depth"`` feeds depth only.

LiDAR intensity (``lidar_intensity=True``, off by default and in the paper): the LiDAR input is
``(B, 2, H, W)``, inverse depth and the owner's intensity normalised per frame to its empirical CDF
over the drawn pixels (:func:`~dxq_lightning.geometry.rasterize.frame_intensity_cdf`: in (0, 1], 0 =
no point, the same for any vendor's monotone response). The depth and context encoders take one
more channel (the context encoder sees depth, intensity, RGB). Painted edges (lane markings, kerbs,
signs) are the same curve from every viewpoint, where a depth silhouette (a hedge) is not.
"""

from __future__ import annotations

import logging
from collections.abc import Mapping
from dataclasses import asdict, dataclass, fields, replace
from typing import Any

import torch
import torch.nn.functional as F
from torch import nn

from dxq_lightning.model.corr import CORR_MODES, build_correlation
from dxq_lightning.model.extractor import FEATURE_STRIDE, NORMS, Encoder
from dxq_lightning.model.update import UpdateBlock
from dxq_lightning.model.upsample import apply_convex_weights, convex_weights

log = logging.getLogger(__name__)

#: Bound of the log-scale uncertainty: sigma in [e^-6, e^6] px = [0.0025, 403] px.
LOG_SIGMA_MAX = 6.0
#: Inverse depth (1/m) is multiplied by this so that typical values are O(1).
DEPTH_SCALE = 10.0
CONTEXT_INPUTS = ("depth_rgb", "depth")


@dataclass(frozen=True)
class NetworkSize:
    """Channel counts (and normalisations) of one network size.

    Attributes:
        encoder_dims: ``(stem, stage1, stage2, stage3)`` widths of every encoder.
        feature_dim: correlation feature channels of the RGB and depth encoders.
        hidden_dim: GRU state width (context encoder's tanh part).
        context_dim: GRU context input width (context encoder's ReLU part).
        motion_corr_dims: motion encoder's correlation branch (1x1, 3x3).
        motion_state_dims: motion encoder's (flow, log-sigma) branch (7x7, 3x3).
        motion_dim: motion encoder output width.
        head_dim: hidden width of the flow and uncertainty heads.
        mask_dim: hidden width of the upsampling-mask head.
        feature_norm: normalisation of the RGB and depth encoders (RAFT: instance).
        context_norm: normalisation of the context encoder (RAFT: batch).
    """

    encoder_dims: tuple[int, int, int, int] = (64, 64, 96, 128)
    feature_dim: int = 128
    hidden_dim: int = 128
    context_dim: int = 128
    motion_corr_dims: tuple[int, int] = (256, 192)
    motion_state_dims: tuple[int, int] = (128, 64)
    motion_dim: int = 128
    head_dim: int = 256
    mask_dim: int = 256
    feature_norm: str = "instance"
    context_norm: str = "batch"

    def __post_init__(self) -> None:
        for name in ("encoder_dims", "motion_corr_dims", "motion_state_dims"):
            value = tuple(int(v) for v in getattr(self, name))
            if any(v < 1 for v in value):
                raise ValueError(f"NetworkSize.{name} must be positive, got {value}")
            object.__setattr__(self, name, value)  # lists from YAML become tuples
        if len(self.encoder_dims) != 4:
            raise ValueError(f"NetworkSize.encoder_dims needs 4 widths, got {self.encoder_dims}")
        for name in ("feature_dim", "hidden_dim", "context_dim", "head_dim", "mask_dim"):
            if int(getattr(self, name)) < 1:
                raise ValueError(f"NetworkSize.{name} must be positive, got {getattr(self, name)}")
        if self.motion_dim <= 4:
            raise ValueError(f"NetworkSize.motion_dim must exceed 4, got {self.motion_dim}")
        for name in ("feature_norm", "context_norm"):
            if getattr(self, name) not in NORMS:
                raise ValueError(f"NetworkSize.{name} must be one of {NORMS}, got {getattr(self, name)!r}")


#: The two named sizes. "paper": RAFT-like (128-d features, hidden 128, context 128).
#: "small": a CPU-trainable variant (64-d features, hidden 64, context 32).
SIZES: dict[str, NetworkSize] = {
    "paper": NetworkSize(),
    "small": NetworkSize(
        encoder_dims=(32, 32, 48, 64),
        feature_dim=64,
        hidden_dim=64,
        context_dim=32,
        motion_corr_dims=(96, 64),
        motion_state_dims=(32, 16),
        motion_dim=64,
        head_dim=128,
        mask_dim=128,
    ),
}


def resolve_size(
    size: str | NetworkSize = "paper", overrides: Mapping[str, Any] | None = None
) -> NetworkSize:
    """A named size (or a given one) with some fields overridden.

    Raises ``ValueError`` for an unknown size name or an unknown field.
    """
    if isinstance(size, str):
        if size not in SIZES:
            raise ValueError(f"size must be one of {sorted(SIZES)}, got {size!r}")
        size = SIZES[size]
    overrides = dict(overrides or {})
    unknown = set(overrides) - {f.name for f in fields(NetworkSize)}
    if unknown:
        raise ValueError(f"size_config has unknown fields {sorted(unknown)}; known: {sorted(asdict(size))}")
    return replace(size, **overrides)


def count_parameters(module: nn.Module, trainable_only: bool = True) -> int:
    """Number of (trainable) parameters of ``module``."""
    return sum(p.numel() for p in module.parameters() if p.requires_grad or not trainable_only)


def _lidar_layout(channels: int) -> str:
    return "inverse depth and LiDAR intensity" if channels == 2 else "inverse depth"


def check_inputs(image: torch.Tensor, depth: torch.Tensor, lidar_channels: int = 1) -> None:
    """Raise ``ValueError`` unless image is (B, 3, H, W), depth (B, lidar_channels, H, W), H, W divisible by 8.

    ``lidar_channels``: 1 (inverse depth) or 2 (inverse depth and intensity, ``lidar_intensity=True``).
    """
    for name, tensor, channels in (("image", image, 3), ("depth", depth, lidar_channels)):
        if not isinstance(tensor, torch.Tensor):
            raise TypeError(f"DXQNet {name} must be a torch.Tensor, got {type(tensor).__name__}")
        if name == "depth" and tensor.dim() == 4 and tensor.shape[1] in (1, 2) and tensor.shape[1] != channels:
            raise ValueError(
                f"DXQNet depth must be (B, {channels}, H, W) ({_lidar_layout(channels)}: the network has "
                f"lidar_intensity={channels == 2}), got {tuple(tensor.shape)} ({_lidar_layout(tensor.shape[1])})"
            )
        if tensor.dim() != 4 or tensor.shape[1] != channels:
            raise ValueError(f"DXQNet {name} must be (B, {channels}, H, W), got {tuple(tensor.shape)}")
        if not tensor.is_floating_point():
            raise ValueError(f"DXQNet {name} must be a floating-point tensor, got {tensor.dtype}")
    if image.shape[0] != depth.shape[0] or image.shape[-2:] != depth.shape[-2:]:
        raise ValueError(
            f"DXQNet image {tuple(image.shape)} and depth {tuple(depth.shape)} must share B, H and W"
        )
    height, width = image.shape[-2:]
    if height % FEATURE_STRIDE or width % FEATURE_STRIDE:
        raise ValueError(
            f"DXQNet input height and width must be divisible by {FEATURE_STRIDE}, got "
            f"{height}x{width} (crop or pad, e.g. to {height // FEATURE_STRIDE * FEATURE_STRIDE}x"
            f"{width // FEATURE_STRIDE * FEATURE_STRIDE})"
        )


def coordinate_grid(batch: int, height: int, width: int, device: torch.device) -> torch.Tensor:
    """Pixel coordinates ``(x, y)``: (B, 2, H, W) float32."""
    ys, xs = torch.meshgrid(
        torch.arange(height, device=device, dtype=torch.float32),
        torch.arange(width, device=device, dtype=torch.float32),
        indexing="ij",
    )
    return torch.stack((xs, ys)).unsqueeze(0).expand(batch, -1, -1, -1)


def mirror_encoder(source: Encoder, target: Encoder) -> None:
    """Copy ``source``'s weights into ``target``; the first convolution is summed over input channels."""
    state = source.state_dict()
    stem = "stem.0.weight"
    state[stem] = (
        state[stem].sum(dim=1, keepdim=True).expand(-1, target.in_channels, -1, -1) / target.in_channels
    )
    target.load_state_dict(state)


def dilate_lidar(lidar: torch.Tensor, k: int) -> torch.Tensor:
    """A ``k x k`` max filter on the inverse depth (channel 0): the nearest surface wins each window.

    Args:
        lidar: ``(B, C, H, W)``, channel 0 inverse depth, channel 1 (if any) intensity.
        k: odd kernel size > 1.

    Returns:
        ``(B, C, H, W)``; the intensity is the one of the pixel that won the depth max, so that both
        channels describe the same surface.
    """
    if lidar.shape[1] == 1:
        return F.max_pool2d(lidar, kernel_size=k, stride=1, padding=k // 2)
    depth, winner = F.max_pool2d(lidar[:, :1], kernel_size=k, stride=1, padding=k // 2, return_indices=True)
    others = lidar[:, 1:].flatten(2)
    taken = others.gather(2, winner.flatten(2).expand(-1, others.shape[1], -1))
    return torch.cat((depth, taken.view_as(lidar[:, 1:])), dim=1)


class DXQNet(nn.Module):
    """RAFT-derived network predicting calibration flow and its uncertainty.

    Args:
        size: ``"paper"`` | ``"small"`` (see :data:`SIZES`) or a :class:`NetworkSize`.
        iterations: default number of GRU iterations N (the paper: 12).
        corr: ``"all_pairs"`` (RAFT's volume) | ``"on_demand"`` (same numbers, O(HW) memory).
        radius: correlation lookup radius r.
        levels: correlation pyramid levels.
        size_config: overrides of :class:`NetworkSize` fields, e.g. ``{"hidden_dim": 96}``.
        context_input: ``"depth_rgb"`` | ``"depth"``, what the context encoder sees.
        corr_chunk_size: query pixels per chunk of the on-demand lookup.
        encoder_init: ``"independent"`` (two separately initialised encoders) or ``"mirrored"``:
            the depth encoder starts as a copy of the RGB encoder (its first convolution sums
            the RGB filters over the colour channels). The weights stay separate, as in the
            paper; only their starting point is shared, so that the correlation of the two
            feature maps is informative from the first step, as in RAFT's single shared encoder.
        depth_dilation: odd kernel size ``k`` of a ``k x k`` max filter applied to the sparse
            inverse depth before the encoders (1, the default and the paper: none). The max
            keeps the nearest surface, so the filtered image is a denser version of the same
            z-buffer (CalibNet and LCCNet densify their LiDAR input this way). The flow still
            lives on the original pixels.
        global_motion: the GRU also sees a code pooled from the whole image's motion features
            (:mod:`~dxq_lightning.model.global_motion`; off, the default and the paper). It starts
            at zero, so weights trained without it load and give the same numbers.
        lidar_intensity: the LiDAR input has a second channel, the per-frame normalised intensity
            (off, the default and the paper): the depth encoder takes 2 channels, the context encoder
            5 (``"depth_rgb"``) or 2 (``"depth"``). Weights trained without it load with zero weights
            on the new channel (:func:`~dxq_lightning.training.resume.load_network_weights`).
    """

    SIZES = SIZES

    def __init__(
        self,
        size: str | NetworkSize = "paper",
        iterations: int = 12,
        corr: str = "all_pairs",
        radius: int = 4,
        levels: int = 4,
        size_config: Mapping[str, Any] | None = None,
        context_input: str = "depth_rgb",
        corr_chunk_size: int = 8192,
        encoder_init: str = "independent",
        depth_dilation: int = 1,
        global_motion: bool = False,
        lidar_intensity: bool = False,
    ) -> None:
        super().__init__()
        if int(depth_dilation) < 1 or int(depth_dilation) % 2 == 0:
            raise ValueError(f"depth_dilation must be an odd kernel size >= 1, got {depth_dilation}")
        self.depth_dilation = int(depth_dilation)
        if corr not in CORR_MODES:
            raise ValueError(f"corr must be one of {CORR_MODES}, got {corr!r}")
        if context_input not in CONTEXT_INPUTS:
            raise ValueError(f"context_input must be one of {CONTEXT_INPUTS}, got {context_input!r}")
        if int(iterations) < 1 or int(radius) < 0 or int(levels) < 1 or int(corr_chunk_size) < 1:
            raise ValueError(
                "need iterations >= 1, radius >= 0, levels >= 1, corr_chunk_size >= 1; got "
                f"{iterations}, {radius}, {levels}, {corr_chunk_size}"
            )
        self.config = resolve_size(size, size_config)
        self.iterations, self.corr, self.radius, self.levels = int(iterations), corr, int(radius), int(levels)
        self.context_input, self.corr_chunk_size = context_input, int(corr_chunk_size)
        self.lidar_intensity = bool(lidar_intensity)
        cfg = self.config
        self.rgb_encoder = Encoder(3, cfg.feature_dim, cfg.encoder_dims, cfg.feature_norm)
        self.depth_encoder = Encoder(self.lidar_channels, cfg.feature_dim, cfg.encoder_dims, cfg.feature_norm)
        if encoder_init == "mirrored":
            mirror_encoder(self.rgb_encoder, self.depth_encoder)
        elif encoder_init != "independent":
            raise ValueError(f"encoder_init must be 'independent' or 'mirrored', got {encoder_init!r}")
        context_channels = self.lidar_channels + (3 if context_input == "depth_rgb" else 0)
        self.context_encoder = Encoder(
            context_channels, cfg.hidden_dim + cfg.context_dim, cfg.encoder_dims, cfg.context_norm
        )
        self.update_block = UpdateBlock(
            corr_channels=self.levels * (2 * self.radius + 1) ** 2,
            hidden_dim=cfg.hidden_dim,
            context_dim=cfg.context_dim,
            motion_corr_dims=cfg.motion_corr_dims,
            motion_state_dims=cfg.motion_state_dims,
            motion_dim=cfg.motion_dim,
            head_dim=cfg.head_dim,
            mask_dim=cfg.mask_dim,
            upsample_factor=FEATURE_STRIDE,
            global_motion=bool(global_motion),
        )

    @property
    def lidar_channels(self) -> int:
        """Channels of the LiDAR input: 1 (inverse depth) or 2 (and intensity, ``lidar_intensity``)."""
        return 2 if self.lidar_intensity else 1

    @property
    def smallest_input(self) -> int:
        """Smallest image side the network takes: the coarsest correlation level keeps one cell."""
        return FEATURE_STRIDE * 2 ** (self.levels - 1)

    @staticmethod
    def normalize_inputs(image: torch.Tensor, depth: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """image (B, 3, H, W) in [0, 1] -> [-1, 1]; depth (B, 1 or 2, H, W): inverse depth (1/m) times
        DEPTH_SCALE, the intensity channel (already in (0, 1], 0 = no point) as it is."""
        if depth.shape[1] == 1:
            return image * 2.0 - 1.0, depth * DEPTH_SCALE
        return image * 2.0 - 1.0, torch.cat((depth[:, :1] * DEPTH_SCALE, depth[:, 1:]), dim=1)

    def _prepare_inputs(self, image: torch.Tensor, depth: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        image, depth = self.normalize_inputs(image, depth)
        if self.depth_dilation > 1:
            depth = dilate_lidar(depth, self.depth_dilation)
        return image, depth

    def encode(self, image: torch.Tensor, depth: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """The correlation features alone (no context, no GRU): the cheap part of :meth:`forward`.

        Args:
            image: (B, 3, H, W) RGB in [0, 1]; H and W divisible by 8.
            depth: (B, 1, H, W) sparse inverse depth in 1/m; (B, 2, H, W) with the normalised
                intensity as channel 1 when ``lidar_intensity``
                (:func:`~dxq_lightning.geometry.lidar_input`).

        Returns:
            ``(f_depth, f_rgb)``, each (B, C, H/8, W/8), exactly those :meth:`forward` correlates.
        """
        check_inputs(image, depth, self.lidar_channels)
        image, depth = self._prepare_inputs(image, depth)
        return self.depth_encoder(depth), self.rgb_encoder(image)

    def forward(
        self,
        image: torch.Tensor,
        depth: torch.Tensor,
        iterations: int | None = None,
        return_features: bool = False,
        all_iterations: bool | None = None,
        rgb_features: torch.Tensor | None = None,
        upsampled_iterations: int | None = None,
    ):
        """Predict the calibration flow and its uncertainty, once per GRU iteration.

        Args:
            image: (B, 3, H, W) RGB in [0, 1]; H and W divisible by 8.
            depth: (B, 1, H, W) sparse inverse depth in 1/m, 0 where there is no point; with
                ``lidar_intensity`` (B, 2, H, W), channel 1 the normalised intensity in (0, 1], 0 where
                there is no point (:func:`~dxq_lightning.geometry.lidar_input` makes either from
                rendered targets).
            iterations: GRU iterations N (default: the constructor's).
            return_features: also return the correlation features ``(f_depth, f_rgb)``,
                each (B, C, H/8, W/8) (for a feature-matching loss).
            all_iterations: upsample every iteration's output (the loss supervises each one)
                or only the last. ``None`` (default): every iteration when autograd is on,
                only the last under ``torch.no_grad`` / ``inference_mode`` (inference reads
                ``flows[-1]``; the mask head and the upsampling are then skipped for the others,
                which changes nothing in the last output).
            rgb_features: (B, C, H/8, W/8) the RGB encoder's output for this ``image`` from an
                earlier call (``return_features``' second tensor): refinement passes see the same
                image with a new depth image, so its encoder need not run again (the same numbers).
            upsampled_iterations: with ``all_iterations``, upsample only the last this many
                iterations (None: all). The earlier ones then skip the mask head and the
                upsampling; what they compute for the next iteration is unchanged.

        Returns:
            ``(flows, sigmas)``: two lists of N tensors (B, 2, H, W) -- flow in pixels
            (u, v) from each depth pixel to its RGB match, and sigma > 0 in pixels; lists of
            one tensor, the last iteration's, when only the last is upsampled;
            ``(flows, sigmas, (f_depth, f_rgb))`` with ``return_features``.
        """
        check_inputs(image, depth, self.lidar_channels)
        steps = self.iterations if iterations is None else int(iterations)
        if steps < 1:
            raise ValueError(f"iterations must be >= 1, got {iterations}")
        smallest = self.smallest_input
        if min(image.shape[-2:]) < smallest:
            raise ValueError(
                f"DXQNet with levels={self.levels} needs inputs of at least {smallest}x{smallest}, "
                f"got {image.shape[-2]}x{image.shape[-1]}"
            )
        image, depth = self._prepare_inputs(image, depth)
        f_depth = self.depth_encoder(depth)
        f_rgb = self.rgb_encoder(image) if rgb_features is None else rgb_features
        corr_fn = build_correlation(
            self.corr,
            f_depth,
            f_rgb,
            self.levels,
            self.radius,
            self.corr_chunk_size,
        )
        context_in = torch.cat((depth, image), dim=1) if self.context_input == "depth_rgb" else depth
        split = [self.config.hidden_dim, self.config.context_dim]
        hidden, context = torch.split(self.context_encoder(context_in), split, dim=1)
        hidden, context = torch.tanh(hidden), torch.relu(context)

        batch, _, height, width = hidden.shape
        coords0 = coordinate_grid(batch, height, width, hidden.device)
        # The state accumulates over iterations: never in half precision (bf16 would round
        # coordinates of ~150 px to whole pixels).
        state_dtype = torch.promote_types(hidden.dtype, torch.float32)
        flow = torch.zeros(batch, 2, height, width, device=hidden.device, dtype=state_dtype)
        log_sigma = torch.zeros_like(flow)
        flows: list[torch.Tensor] = []
        sigmas: list[torch.Tensor] = []
        every = torch.is_grad_enabled() if all_iterations is None else bool(all_iterations)
        if upsampled_iterations is not None and int(upsampled_iterations) < 1:
            raise ValueError(f"upsampled_iterations must be >= 1, got {upsampled_iterations}")
        first_upsampled = 0 if upsampled_iterations is None else steps - int(upsampled_iterations)
        for step in range(steps):
            # RAFT: each step is supervised on its own; gradients never flow through
            # the state of earlier steps except via the GRU's hidden state.
            flow, log_sigma = flow.detach(), log_sigma.detach().clamp(-LOG_SIGMA_MAX, LOG_SIGMA_MAX)
            corr = corr_fn(coords0 + flow)
            upsample = (every and step >= first_upsampled) or step == steps - 1
            hidden, delta_flow, delta_log_sigma, mask = self.update_block(
                hidden, context, corr.to(hidden.dtype), flow, log_sigma, with_mask=upsample
            )
            flow = flow + delta_flow.to(state_dtype)
            log_sigma = log_sigma + delta_log_sigma.to(state_dtype)
            if upsample:
                # Both fields share one mask: its softmax is computed once.
                weights = convex_weights(mask.to(state_dtype), FEATURE_STRIDE)
                flows.append(apply_convex_weights(FEATURE_STRIDE * flow, weights))
                log_sigma_up = apply_convex_weights(log_sigma, weights)
                sigmas.append(torch.exp(log_sigma_up.clamp(-LOG_SIGMA_MAX, LOG_SIGMA_MAX)))
        if return_features:
            return flows, sigmas, (f_depth, f_rgb)
        return flows, sigmas

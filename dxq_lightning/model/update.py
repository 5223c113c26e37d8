"""The probabilistic update: motion encoder, one 3x3 ConvGRU, flow / uncertainty / mask heads.

One step reads the correlation window around the current match together with the
current flow and log-scale uncertainty, updates the GRU's hidden state, and predicts a
flow increment, a log-sigma increment and the convex-upsampling mask. Unlike RAFT's
pair of 1x5 and 5x1 GRUs, DXQ-Net uses a single 3x3 ConvGRU.

Convolutions keep PyTorch's default (Kaiming-uniform) initialisation, as RAFT's update
block does.
"""

from __future__ import annotations

from collections.abc import Sequence

import torch
from torch import nn

from dxq_lightning.model.global_motion import GlobalMotionCode

#: The mask head's output is scaled down (RAFT's 0.25) to balance its gradients.
MASK_SCALE = 0.25


class MotionEncoder(nn.Module):
    """Encodes correlation features and the current state (flow, log-sigma).

    Args:
        corr_channels: ``levels * (2r+1)^2``.
        corr_dims: widths of the 1x1 and 3x3 convolutions on the correlation.
        state_dims: widths of the 7x7 and 3x3 convolutions on (flow, log-sigma).
        out_dim: output channels; the last 4 are the raw flow and log-sigma.
    """

    def __init__(
        self,
        corr_channels: int,
        corr_dims: Sequence[int] = (256, 192),
        state_dims: Sequence[int] = (128, 64),
        out_dim: int = 128,
    ) -> None:
        super().__init__()
        if out_dim <= 4:
            raise ValueError(f"motion out_dim must exceed 4 (flow + log-sigma), got {out_dim}")
        c1, c2 = corr_dims
        s1, s2 = state_dims
        self.out_dim = out_dim
        self.corr1 = nn.Conv2d(corr_channels, c1, 1)
        self.corr2 = nn.Conv2d(c1, c2, 3, padding=1)
        self.state1 = nn.Conv2d(4, s1, 7, padding=3)
        self.state2 = nn.Conv2d(s1, s2, 3, padding=1)
        self.fuse = nn.Conv2d(c2 + s2, out_dim - 4, 3, padding=1)
        self.relu = nn.ReLU(inplace=True)

    def forward(self, corr: torch.Tensor, flow: torch.Tensor, log_sigma: torch.Tensor) -> torch.Tensor:
        """corr: (B, K, h, w), flow: (B, 2, h, w), log_sigma: (B, 2, h, w) -> (B, out_dim, h, w)."""
        state = torch.cat((flow, log_sigma), dim=1)
        c = self.relu(self.corr2(self.relu(self.corr1(corr))))
        s = self.relu(self.state2(self.relu(self.state1(state))))
        motion = self.relu(self.fuse(torch.cat((c, s), dim=1)))
        return torch.cat((motion, state), dim=1)


class ConvGRU(nn.Module):
    """A convolutional GRU cell with square kernels.

    ``z = sig(Wz [h, x])``, ``r = sig(Wr [h, x])``, ``q = tanh(Wq [r*h, x])``,
    ``h' = (1 - z) h + z q``.
    """

    def __init__(self, hidden_dim: int, input_dim: int, kernel_size: int = 3) -> None:
        super().__init__()
        padding = kernel_size // 2
        self.update_gate = nn.Conv2d(hidden_dim + input_dim, hidden_dim, kernel_size, padding=padding)
        self.reset_gate = nn.Conv2d(hidden_dim + input_dim, hidden_dim, kernel_size, padding=padding)
        self.candidate = nn.Conv2d(hidden_dim + input_dim, hidden_dim, kernel_size, padding=padding)

    def forward(self, hidden: torch.Tensor, x: torch.Tensor) -> torch.Tensor:
        """hidden: (B, D, h, w), x: (B, I, h, w) -> new hidden (B, D, h, w)."""
        hx = torch.cat((hidden, x), dim=1)
        z = torch.sigmoid(self.update_gate(hx))
        r = torch.sigmoid(self.reset_gate(hx))
        q = torch.tanh(self.candidate(torch.cat((r * hidden, x), dim=1)))
        return (1 - z) * hidden + z * q


class ConvHead(nn.Module):
    """3x3 conv, ReLU, then a final conv to ``out_channels`` (RAFT's flow head)."""

    def __init__(self, in_channels: int, mid_channels: int, out_channels: int, final_kernel: int = 3) -> None:
        super().__init__()
        self.conv1 = nn.Conv2d(in_channels, mid_channels, 3, padding=1)
        self.conv2 = nn.Conv2d(mid_channels, out_channels, final_kernel, padding=final_kernel // 2)
        self.relu = nn.ReLU(inplace=True)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """x: (B, in_channels, h, w) -> (B, out_channels, h, w)."""
        return self.conv2(self.relu(self.conv1(x)))


class UpdateBlock(nn.Module):
    """One probabilistic refinement step.

    Args:
        corr_channels: correlation features per pixel, ``levels * (2r+1)^2``.
        hidden_dim: GRU state width.
        context_dim: width of the context input (fed to the GRU at every step).
        motion_corr_dims, motion_state_dims, motion_dim: see :class:`MotionEncoder`.
        head_dim: hidden width of the flow and uncertainty heads.
        mask_dim: hidden width of the upsampling-mask head.
        upsample_factor: the mask has ``9 * factor^2`` channels.
        global_motion: add a :class:`~dxq_lightning.model.global_motion.GlobalMotionCode` of the
            motion features to the context at every step (off: the paper's update).
    """

    def __init__(
        self,
        corr_channels: int,
        hidden_dim: int = 128,
        context_dim: int = 128,
        motion_corr_dims: Sequence[int] = (256, 192),
        motion_state_dims: Sequence[int] = (128, 64),
        motion_dim: int = 128,
        head_dim: int = 256,
        mask_dim: int = 256,
        upsample_factor: int = 8,
        global_motion: bool = False,
    ) -> None:
        super().__init__()
        self.global_motion = GlobalMotionCode(motion_dim, context_dim) if global_motion else None
        self.motion_encoder = MotionEncoder(corr_channels, motion_corr_dims, motion_state_dims, motion_dim)
        self.gru = ConvGRU(hidden_dim, motion_dim + context_dim)
        self.flow_head = ConvHead(hidden_dim, head_dim, 2)
        self.uncertainty_head = ConvHead(hidden_dim, head_dim, 2)
        self.mask_head = ConvHead(hidden_dim, mask_dim, 9 * upsample_factor**2, final_kernel=1)

    def forward(
        self,
        hidden: torch.Tensor,
        context: torch.Tensor,
        corr: torch.Tensor,
        flow: torch.Tensor,
        log_sigma: torch.Tensor,
        with_mask: bool = True,
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor | None]:
        """One step.

        Args:
            hidden: (B, hidden_dim, h, w) GRU state.
            context: (B, context_dim, h, w).
            corr: (B, corr_channels, h, w) looked-up correlation.
            flow: (B, 2, h, w) current flow at 1/8 resolution (1/8-resolution pixels).
            log_sigma: (B, 2, h, w) current log-scale uncertainty.
            with_mask: run the mask head; ``False`` returns ``None`` for the mask (the mask
                only feeds the upsampling, never the next step).

        Returns:
            ``(hidden, delta_flow (B, 2, h, w), delta_log_sigma (B, 2, h, w),
            mask (B, 9 * factor^2, h, w) or None)``.
        """
        motion = self.motion_encoder(corr, flow, log_sigma)
        if self.global_motion is not None:
            context = context + self.global_motion(motion)
        hidden = self.gru(hidden, torch.cat((motion, context), dim=1))
        mask = MASK_SCALE * self.mask_head(hidden) if with_mask else None
        return hidden, self.flow_head(hidden), self.uncertainty_head(hidden), mask

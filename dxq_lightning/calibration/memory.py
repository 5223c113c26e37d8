"""How many frames fit in memory: the network's peak estimate and the batch size ``dxq calibrate`` picks."""

from __future__ import annotations

import logging
import os
from collections.abc import Callable

import torch

from dxq_lightning.calibration.errors import CalibrateError

logger = logging.getLogger(__name__)

__all__ = ["BYTES_PER_PIXEL", "available_memory_bytes", "estimate_peak_bytes", "fit_to_memory"]

BYTES_PER_PIXEL = 650
"""Activations of one inference pass per input pixel, besides the correlation volume (bytes).

Measured with ``benchmarks/calibrate_memory.py`` (peak RSS of the paper-size network on the CPU:
about 480 B/px with the on-demand correlation at 480 x 1536, 650 at 256 x 832): the larger one."""


def estimate_peak_bytes(image_size: tuple[int, int], batch_size: int, corr: str, levels: int = 4) -> int:
    """Peak memory (bytes) of one network call on ``batch_size`` frames of ``image_size``.

    ``all_pairs`` stores the correlation of every 1/8-resolution pixel with every other one,
    ``N^2`` float32 for ``N = HW / 64``, plus its pooled pyramid (``1 + 1/4 + 1/16 ...``): 4.2 GB
    for one 1080 x 1920 frame. ``on_demand`` computes the lookups as needed and leaves only the
    per-pixel activations.
    """
    H, W = image_size
    n = (H // 8) * (W // 8)
    volume = 4 * n * n * sum(4.0**-level for level in range(levels)) if corr == "all_pairs" else 0.0
    return int(batch_size * (volume + BYTES_PER_PIXEL * H * W))


def available_memory_bytes(device: torch.device) -> int | None:
    """Free memory of ``device``: CUDA's free memory, else the system's ``MemAvailable``."""
    if device.type == "cuda":
        return int(torch.cuda.mem_get_info(device)[0])
    try:
        with open("/proc/meminfo") as f:
            for line in f:
                if line.startswith("MemAvailable:"):
                    return int(line.split()[1]) * 1024
    except OSError:
        pass
    try:
        return int(os.sysconf("SC_AVPHYS_PAGES") * os.sysconf("SC_PAGE_SIZE"))
    except (ValueError, OSError, AttributeError):
        return None


def fit_to_memory(
    calibrator,
    image_size: tuple[int, int],
    batch_size: int,
    device,
    limit_gb: float | None,
    warn: Callable[[str], None] = logger.warning,
) -> int:
    """The batch size (and correlation mode, set on ``calibrator.net``) whose estimated peak fits in memory.

    Tries smaller batches with the network's correlation, then the on-demand correlation; says
    so through ``warn`` when it changes anything.

    Raises:
        CalibrateError: not even one frame with the on-demand correlation fits.
    """
    budget = limit_gb * 2**30 if limit_gb is not None else available_memory_bytes(device)
    if budget is None:
        return batch_size
    levels, corr = int(calibrator.net.levels), calibrator.net.corr
    modes = [corr] if corr == "on_demand" else [corr, "on_demand"]
    for mode in modes:
        for batch in range(batch_size, 0, -1):
            if estimate_peak_bytes(image_size, batch, mode, levels) <= budget:
                if (mode, batch) != (corr, batch_size):
                    calibrator.net.corr = mode
                    need = estimate_peak_bytes(image_size, batch_size, corr, levels) / 2**30
                    warn(
                        f"{image_size[0]}x{image_size[1]} at --batch-size {batch_size} "
                        f"with corr {corr} needs about {need:.1f} GiB, {budget / 2**30:.1f} GiB available: "
                        f"using --batch-size {batch} and corr {mode}"
                    )
                return batch
    need = estimate_peak_bytes(image_size, 1, "on_demand", levels) / 2**30
    raise CalibrateError(
        f"--image-size {image_size[0]} {image_size[1]}: one frame needs about {need:.1f} GiB even with the "
        f"on-demand correlation, {budget / 2**30:.1f} GiB available; pass a smaller --image-size "
        "(or --memory-limit-gb)"
    )


"""How many frames fit in memory: the network's peak estimate and the batch size ``dxq calibrate`` picks."""

from __future__ import annotations

import logging
import os
from collections.abc import Callable
from pathlib import Path

import torch

from dxq_lightning.calibration.errors import CalibrateError

logger = logging.getLogger(__name__)

__all__ = [
    "BYTES_PER_PIXEL",
    "available_memory_bytes",
    "cgroup_headroom",
    "check_batch_fits",
    "estimate_peak_bytes",
    "fit_to_memory",
    "rlimit_headroom",
]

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


def _meminfo_available(proc: Path) -> int | None:
    try:
        for line in (proc / "meminfo").read_text().splitlines():
            if line.startswith("MemAvailable:"):
                return int(line.split()[1]) * 1024
    except (OSError, ValueError, IndexError):
        pass
    try:
        return int(os.sysconf("SC_AVPHYS_PAGES") * os.sysconf("SC_PAGE_SIZE"))
    except (ValueError, OSError, AttributeError):
        return None


def _status_bytes(proc: Path, key: str) -> int:
    """``VmSize`` / ``VmData`` of this process from ``/proc/self/status`` (0 when unknown)."""
    try:
        for line in (proc / "self" / "status").read_text().splitlines():
            if line.startswith(key + ":"):
                return int(line.split()[1]) * 1024
    except (OSError, ValueError, IndexError):
        pass
    return 0


def rlimit_headroom(proc: Path = Path("/proc")) -> int | None:
    """Bytes this process may still allocate under its ``RLIMIT_AS`` / ``RLIMIT_DATA`` (``ulimit -v`` / ``-d``)."""
    try:
        import resource
    except ImportError:  # not on POSIX
        return None
    room = []
    for name, used_key in (("RLIMIT_AS", "VmSize"), ("RLIMIT_DATA", "VmData")):
        limit = getattr(resource, name, None)
        if limit is None:
            continue
        soft, _ = resource.getrlimit(limit)
        if soft != resource.RLIM_INFINITY and soft > 0:
            room.append(max(0, soft - _status_bytes(proc, used_key)))
    return min(room) if room else None


def _read_int(path: Path) -> int | None:
    try:
        text = path.read_text().strip()
    except OSError:
        return None
    return int(text) if text.isdigit() else None  # "max" (v2): no limit


V2_FILES = ("memory.max", "memory.current")
V1_FILES = ("memory.limit_in_bytes", "memory.usage_in_bytes")


def _cgroup_folders(cgroup: Path, proc: Path) -> list[tuple[Path, tuple[str, str]]]:
    """The memory cgroup folders of this process and their parents, each with its limit and usage files."""
    folders = [(cgroup, V2_FILES), (cgroup / "memory", V1_FILES)]  # the roots (a container's own view)
    try:
        lines = (proc / "self" / "cgroup").read_text().splitlines()
    except OSError:
        return folders
    for line in lines:
        hierarchy, _, rest = line.partition(":")
        controllers, _, where = rest.partition(":")
        if hierarchy == "0":
            base, files = cgroup, V2_FILES
        elif "memory" in controllers.split(","):
            base, files = cgroup / "memory", V1_FILES
        else:
            continue
        own = base / where.lstrip("/")
        folders += [
            (folder, files) for folder in (own, *own.parents) if folder == base or base in folder.parents
        ]
    return folders


def cgroup_headroom(cgroup: Path = Path("/sys/fs/cgroup"), proc: Path = Path("/proc")) -> int | None:
    """Bytes the memory cgroup of this process still allows (v2 ``memory.max``, v1 ``memory.limit_in_bytes``).

    The tightest of the process's own cgroup and its parents (a container's limit often sits one
    level up); None without a limit.
    """
    room = []
    for folder, (limit_name, used_name) in _cgroup_folders(cgroup, proc):
        limit = _read_int(folder / limit_name)
        if limit is not None and limit < 2**60:  # v1 writes about 2**63 for "no limit"
            room.append(max(0, limit - (_read_int(folder / used_name) or 0)))
    return min(room) if room else None


def available_memory_bytes(device: torch.device) -> int | None:
    """Free memory of ``device``: CUDA's free memory; on the CPU the least of the system's
    ``MemAvailable``, the process's rlimit headroom and its memory cgroup's headroom."""
    if device.type == "cuda":
        return int(torch.cuda.mem_get_info(device)[0])
    candidates = [
        v for v in (_meminfo_available(Path("/proc")), rlimit_headroom(), cgroup_headroom()) if v is not None
    ]
    return min(candidates) if candidates else None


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
                        f"{image_size[0]}x{image_size[1]} at --batch_size {batch_size} "
                        f"with corr {corr} needs about {need:.1f} GiB, {budget / 2**30:.1f} GiB available: "
                        f"using --batch_size {batch} and corr {mode}"
                    )
                return batch
    need = estimate_peak_bytes(image_size, 1, "on_demand", levels) / 2**30
    raise CalibrateError(
        f"--image_size {image_size[0]} {image_size[1]}: one frame needs about {need:.1f} GiB even with the "
        f"on-demand correlation, {budget / 2**30:.1f} GiB available; pass a smaller --image_size "
        "(or --memory_limit_gb)"
    )


def check_batch_fits(image_size: tuple[int, int], batch_size: int, net, device: torch.device) -> None:
    """Refuse a ``dxq fit`` / ``test`` batch whose network pass alone (a lower bound of a training
    step) cannot fit in the memory the device, the process's rlimit and its cgroup leave.

    Raises:
        ValueError: naming ``data.image_size`` and ``data.batch_size``, the estimate and what is available.
    """
    free = available_memory_bytes(device if device.type == "cuda" else torch.device("cpu"))
    need = estimate_peak_bytes(image_size, batch_size, net.corr, int(net.levels))
    if free is not None and need > free:
        raise ValueError(
            f"data.image_size {list(image_size)} at data.batch_size {batch_size}: one network pass needs about "
            f"{need / 2**30:.1f} GiB, {free / 2**30:.1f} GiB available (memory, ulimit or cgroup); lower "
            "data.batch_size or data.image_size, or use --model.network.corr on_demand"
        )

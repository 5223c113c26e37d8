"""Torch's thread count for a ``dxq`` command: ``DXQ_THREADS``, else the cores no other process keeps busy."""

from __future__ import annotations

import logging
import os
import time

logger = logging.getLogger(__name__)

__all__ = ["busy_cores", "configure_threads", "default_torch_threads"]


def busy_cores(interval: float = 0.1) -> float | None:
    """Cores other processes keep busy now: the machine's non-idle CPU time over ``interval``
    seconds, from ``/proc/stat`` (None where there is none). Unlike the load average it does not
    remember a job that ended a minute ago."""

    def sample() -> tuple[int, int]:
        with open("/proc/stat") as f:
            fields = [int(v) for v in f.readline().split()[1:]]
        idle = fields[3] + (fields[4] if len(fields) > 4 else 0)  # idle + iowait
        return sum(fields[:8]), idle  # user .. steal; guest time is already in user

    try:
        total0, idle0 = sample()
        time.sleep(interval)
        total1, idle1 = sample()
    except (OSError, ValueError, IndexError):
        return None
    elapsed = total1 - total0
    if elapsed <= 0:
        return None
    return (os.cpu_count() or 1) * (elapsed - (idle1 - idle0)) / elapsed


def default_torch_threads(cores: int | None = None, load: float | None = None) -> int:
    """Torch threads for a ``dxq`` command when the user has chosen none: the idle cores.

    ``cores`` minus the cores other processes keep busy (rounded), at least 1. Oversubscribed
    cores make every parallel op wait for a descheduled thread: a training step beside one busy
    process took 3.1x longer with 2 threads than with 1 on a 2-core machine (BENCHMARKS.md,
    ``benchmarks/bench_threads.py``).

    Args:
        cores: usable CPU cores (default: this process's affinity, else ``os.cpu_count()``).
        load: busy cores (default: :func:`busy_cores`, else the 1-minute load average; where
            neither exists, the machine is taken as idle).
    """
    if cores is None:
        cores = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else (os.cpu_count() or 1)
    if load is None:
        load = busy_cores()
    if load is None:
        try:
            load = os.getloadavg()[0]
        except (AttributeError, OSError):
            load = 0.0
    return max(1, min(int(cores), int(cores) - int(round(load))))


def configure_threads(environ: dict[str, str] | None = None) -> int | None:
    """Set torch's thread count from ``DXQ_THREADS``, else :func:`default_torch_threads`.

    Leaves torch alone when ``OMP_NUM_THREADS`` is set (torch already follows it). Returns the
    count set, or None. A ``DXQ_THREADS`` that is not a positive integer raises ``ValueError``.
    """
    environ = os.environ if environ is None else environ
    chosen = environ.get("DXQ_THREADS")
    if chosen is None and "OMP_NUM_THREADS" in environ:
        return None
    if chosen is not None:
        if not chosen.strip().isdigit() or int(chosen) < 1:
            raise ValueError(f"DXQ_THREADS must be a positive integer, got {chosen!r}")
        threads = int(chosen)
    else:
        threads = default_torch_threads()
    import torch

    torch.set_num_threads(threads)
    logger.info("torch threads: %d (DXQ_THREADS or OMP_NUM_THREADS choose another count)", threads)
    return threads

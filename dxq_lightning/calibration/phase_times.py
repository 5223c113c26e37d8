"""Where the time of one calibration goes: wall seconds per named phase (``dxq calibrate --verbose``)."""

from __future__ import annotations

import time
from collections.abc import Iterator
from contextlib import contextmanager

__all__ = ["PhaseTimes", "phase_line"]


class PhaseTimes:
    """Wall time of the phases of one run, in the order they first ran; a phase entered twice adds up."""

    def __init__(self) -> None:
        self.seconds: dict[str, float] = {}

    @contextmanager
    def phase(self, name: str) -> Iterator[None]:
        """Time the ``with`` block as phase ``name`` (also when it raises)."""
        start = time.perf_counter()
        try:
            yield
        finally:
            self.seconds[name] = self.seconds.get(name, 0.0) + time.perf_counter() - start


def phase_line(seconds: dict[str, float]) -> str:
    """``{"model": 1.2, "rounds": 8.4}`` -> ``"model 1.2 s, rounds 8.4 s (total 9.6 s)"``."""
    parts = [f"{name} {value:.1f} s" for name, value in seconds.items()]
    return ", ".join(parts) + f" (total {sum(seconds.values()):.1f} s)"

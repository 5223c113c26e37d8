"""Whether bfloat16 pays on this machine: a warning where it is emulated.

``bf16-mixed`` (training) and ``--precision bf16-mixed`` (``dxq calibrate``) run the network's convolutions in
bfloat16 through oneDNN. On a CPU with AVX-512 (and more so with AVX512-BF16 or AMX) that is faster than float32
(1.3x for a training step of the small network); on a CPU with AVX2 only, oneDNN has no bfloat16 kernels and the
fallback is far slower: a 3x3 convolution's forward and backward took 10.6 s against 0.5 s in float32 on an AMD
EPYC (Zen 3, AVX2) with one thread, and the first training step of the small network 5 min 19 s against 53 s.
"""

from __future__ import annotations

import torch

__all__ = ["bfloat16_is_slow", "slow_bfloat16_message"]


def bfloat16_is_slow(device_type: str) -> bool:
    """True on a CPU whose oneDNN has no bfloat16 kernels (AVX2 or older); False on other devices, or when unknown."""
    if device_type != "cpu":
        return False
    try:
        return not bool(torch.ops.mkldnn._is_mkldnn_bf16_supported())
    except (AttributeError, RuntimeError):  # a build without oneDNN's probe: no evidence either way
        return False


def slow_bfloat16_message(what: str, device_type: str = "cpu") -> str | None:
    """The warning for ``what`` (the option that asked for bfloat16), or None where bfloat16 is not slow."""
    if not bfloat16_is_slow(device_type):
        return None
    return (
        f"{what}: this CPU has no bfloat16 instructions that oneDNN uses (AVX-512 or newer), so bfloat16 is "
        "emulated and about 20x slower than float32 here; use 32-true instead"
    )

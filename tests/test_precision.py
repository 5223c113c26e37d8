"""Whether bfloat16 is emulated on this CPU (``dxq_lightning/precision.py``), against the CPU's own flags."""

import platform
from pathlib import Path

import pytest

from dxq_lightning import precision
from dxq_lightning.precision import bfloat16_is_slow, slow_bfloat16_message

AVX512_CORE = {"avx512f", "avx512bw", "avx512vl", "avx512dq"}
"""oneDNN's bfloat16 kernels need AVX-512 core (its avx512_core ISA); AVX2 has none."""


def cpu_flags() -> set[str]:
    cpuinfo = Path("/proc/cpuinfo")
    if platform.machine() not in ("x86_64", "AMD64") or not cpuinfo.exists():
        pytest.skip("the reference reads an x86 Linux CPU's flags")
    for line in cpuinfo.read_text().splitlines():
        if line.startswith("flags"):
            return set(line.split(":", 1)[1].split())
    pytest.skip("/proc/cpuinfo lists no flags")


def test_slow_exactly_where_the_cpu_lacks_avx512_core():
    assert bfloat16_is_slow("cpu") == (not AVX512_CORE <= cpu_flags())


def test_other_devices_and_a_build_without_the_probe_are_not_called_slow(monkeypatch):
    assert not bfloat16_is_slow("cuda") and slow_bfloat16_message("x", "cuda") is None

    class NoProbe:
        def __getattr__(self, name):
            raise AttributeError(name)

    monkeypatch.setattr(precision.torch.ops, "mkldnn", NoProbe())
    assert not bfloat16_is_slow("cpu") and slow_bfloat16_message("x") is None


def test_the_message_names_the_option_and_the_way_out(monkeypatch):
    monkeypatch.setattr(precision, "bfloat16_is_slow", lambda device_type: True)
    message = slow_bfloat16_message("--trainer.precision bf16-mixed")
    assert message.startswith("--trainer.precision bf16-mixed: ") and "use 32-true" in message

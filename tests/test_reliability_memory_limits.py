"""The memory guard honours the process's rlimit and its cgroup, not only ``MemAvailable``.

The limits are read from files and ``getrlimit``; here they come from fake ``/proc`` and
``/sys/fs/cgroup`` trees with hand-checked answers. ``dxq fit`` refuses a batch whose network pass
alone cannot fit, in one line naming the options, before any data is made.
"""

from __future__ import annotations

import resource

from cli_helpers import synthetic_data, tiny_config, write_config

import dxq_lightning.calibration.memory as memory
from dxq_lightning.cli import main

GiB = 2**30


def _proc(tmp_path, cgroup_line: str = "0::/\n", vm_size_gib: float = 2, vm_data_gib: float = 1):
    proc = tmp_path / "proc"
    (proc / "self").mkdir(parents=True, exist_ok=True)
    (proc / "self" / "status").write_text(
        f"Name:\tpython\nVmSize:\t{int(vm_size_gib * GiB / 1024)} kB\nVmData:\t{int(vm_data_gib * GiB / 1024)} kB\n"
    )
    (proc / "self" / "cgroup").write_text(cgroup_line)
    return proc


def test_rlimit_headroom_is_the_limit_less_what_is_used(tmp_path, monkeypatch):
    limits = {
        resource.RLIMIT_AS: (8 * GiB, resource.RLIM_INFINITY),
        resource.RLIMIT_DATA: (10 * GiB, 10 * GiB),
    }
    monkeypatch.setattr(resource, "getrlimit", lambda which: limits[which])
    # AS: 8 - 2 GiB used; DATA: 10 - 1 GiB used; the tighter one
    assert memory.rlimit_headroom(_proc(tmp_path)) == 6 * GiB
    limits[resource.RLIMIT_AS] = (resource.RLIM_INFINITY, resource.RLIM_INFINITY)
    assert memory.rlimit_headroom(_proc(tmp_path)) == 9 * GiB


def _write(folder, **files):
    folder.mkdir(parents=True, exist_ok=True)
    for name, text in files.items():
        (folder / name.replace("_", ".", 1)).write_text(text)


def test_cgroup_v2_takes_the_tightest_of_the_own_group_and_its_parents(tmp_path):
    cgroup = tmp_path / "cgroup"
    _write(cgroup / "box", memory_max=str(4 * GiB), memory_current=str(1 * GiB))
    _write(cgroup / "box" / "job", memory_max="max", memory_current=str(1 * GiB))
    proc = _proc(tmp_path, "0::/box/job\n")
    assert memory.cgroup_headroom(cgroup, proc) == 3 * GiB
    _write(cgroup / "box" / "job", memory_max=str(int(1.5 * GiB)), memory_current=str(1 * GiB))
    assert memory.cgroup_headroom(cgroup, proc) == GiB // 2


def test_cgroup_v1_and_no_limit(tmp_path):
    cgroup = tmp_path / "cgroup"
    _write(cgroup / "memory", memory_limit_in_bytes="9223372036854771712", memory_usage_in_bytes="5")
    proc = _proc(tmp_path, "4:memory:/job\n1:cpu:/\n")
    assert memory.cgroup_headroom(cgroup, proc) is None  # v1's "no limit" is a huge number
    _write(cgroup / "memory" / "job", memory_limit_in_bytes=str(2 * GiB), memory_usage_in_bytes=str(GiB // 4))
    assert memory.cgroup_headroom(cgroup, proc) == 2 * GiB - GiB // 4


def test_the_cpu_budget_is_the_least_of_the_three(monkeypatch):
    import torch

    monkeypatch.setattr(memory, "_meminfo_available", lambda proc: 20 * GiB)
    monkeypatch.setattr(memory, "rlimit_headroom", lambda: 5 * GiB)
    monkeypatch.setattr(memory, "cgroup_headroom", lambda: 7 * GiB)
    assert memory.available_memory_bytes(torch.device("cpu")) == 5 * GiB


def test_fit_refuses_a_batch_that_cannot_fit(tmp_path, capsys, monkeypatch):
    monkeypatch.setattr(memory, "cgroup_headroom", lambda: 1 * GiB)  # as in a 1 GiB container
    cfg = write_config(tmp_path / "tiny.yaml", tiny_config(tmp_path / "run", synthetic_data()))
    code = main(["fit", "--config", str(cfg), "--data.batch_size", "512"])
    line = capsys.readouterr().err.strip().splitlines()[-1]
    # 512 frames of 64 x 208, N = 8 * 26 = 208 cells: 512 * (4 * 208^2 * 1.328 + 650 * 64 * 208) B = 4.24 GiB
    assert code == 2 and "data.batch_size 512" in line and "about 4.2 GiB, 1.0 GiB available" in line
    assert not (tmp_path / "run").exists()

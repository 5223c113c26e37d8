"""Peak memory of one DXQ-Net inference batch against ``dxq calibrate``'s estimate.

Each configuration runs in a fresh process. The figure is the peak resident set size during the
forward pass minus the resident size before it, on the CPU: Linux's high-water mark (``VmHWM``) is
reset first (``/proc/self/clear_refs``), so what the process did earlier does not hide the pass.

    python benchmarks/calibrate_memory.py [--size small] [--iterations 2]
"""

from __future__ import annotations

import argparse
import json
import resource
import subprocess
import sys

CONFIGS = [
    # (H, W, batch, corr)
    (128, 416, 1, "all_pairs"),
    (192, 624, 1, "all_pairs"),
    (256, 832, 1, "all_pairs"),
    (256, 832, 2, "all_pairs"),
    (320, 1024, 1, "all_pairs"),
    (256, 832, 1, "on_demand"),
    (320, 1024, 1, "on_demand"),
]


def _status_kib(field: str) -> int:
    with open("/proc/self/status") as f:
        return next(int(line.split()[1]) for line in f if line.startswith(field + ":"))


def measure(H: int, W: int, batch: int, corr: str, size: str, iterations: int) -> int:
    """Peak bytes of the forward pass (run in this process: call it in a fresh one)."""
    import torch

    from dxq_lightning.model import DXQNet

    torch.set_num_threads(1)
    net = DXQNet(size=size, iterations=iterations, corr=corr).eval()
    image, depth = torch.rand(batch, 3, H, W), torch.rand(batch, 1, H, W)
    with torch.no_grad():  # warm up the allocator and kernels at a small size
        net(torch.rand(1, 3, 64, 64), torch.rand(1, 1, 64, 64))
    try:
        with open("/proc/self/clear_refs", "w") as f:
            f.write("5")  # reset VmHWM to the current resident size
        before = _status_kib("VmRSS")
        with torch.no_grad():
            net(image, depth)
        return (_status_kib("VmHWM") - before) * 1024
    except OSError:  # not Linux: the lifetime peak, which earlier work can hide
        before = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
        with torch.no_grad():
            net(image, depth)
        return (resource.getrusage(resource.RUSAGE_SELF).ru_maxrss - before) * 1024


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--size", default="small")
    parser.add_argument("--iterations", type=int, default=2)
    parser.add_argument("--one", nargs=4, help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.one:
        H, W, batch, corr = int(args.one[0]), int(args.one[1]), int(args.one[2]), args.one[3]
        print(json.dumps(measure(H, W, batch, corr, args.size, args.iterations)))
        return
    from dxq_lightning.calibration.memory import estimate_peak_bytes

    print(f"model size {args.size}, {args.iterations} GRU iterations, CPU, fresh process per row")
    print(f"{'H x W':>11} {'batch':>5} {'corr':>10} {'measured MiB':>13} {'estimate MiB':>13} {'ratio':>6}")
    for H, W, batch, corr in CONFIGS:
        out = subprocess.run(
            [sys.executable, __file__, "--size", args.size, "--iterations", str(args.iterations),
             "--one", str(H), str(W), str(batch), corr],
            check=True, capture_output=True, text=True,
        )  # fmt: skip
        measured = json.loads(out.stdout.strip().splitlines()[-1])
        estimate = estimate_peak_bytes((H, W), batch, corr)
        print(f"{H:>4} x {W:<4} {batch:>5} {corr:>10} {measured / 2**20:>13.0f} {estimate / 2**20:>13.0f} "
              f"{estimate / max(measured, 1):>6.2f}")  # fmt: skip


if __name__ == "__main__":
    main()

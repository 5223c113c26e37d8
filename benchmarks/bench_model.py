"""Benchmark DXQNet on the CPU: forward time and peak memory, all-pairs vs on-demand.

Every configuration runs in fresh subprocesses: one times both correlation modes with
their runs interleaved (median of ``--repeats`` after a warm-up each, so that load
changes on a shared machine hit both alike); others run each mode once to measure
memory as the peak resident set size (``resource.getrusage(RUSAGE_SELF).ru_maxrss``,
the process's high-water mark) with glibc's mmap threshold fixed at 64 KiB, so that
freed tensors go back to the OS and the peak follows the live tensors rather than
allocator slack. We report the peak and the
growth over the baseline taken once the model and the inputs exist, i.e. what the
forward (or training step) added: correlation volume, activations, autograd buffers. The
peer of each on-demand figure is the all-pairs figure of the same size and resolution
in the same run; the table gives the ratios.

    python benchmarks/bench_model.py                 # full table (several minutes)
    python benchmarks/bench_model.py --quick         # 256x832 forward, 128x416 train, 1 repeat
    python benchmarks/bench_model.py --peer raft     # against torchvision's RAFT (bench venv)

``--peer raft`` times, in one process with the runs interleaved, (a) the forward pass at
376 x 1248 with 12 iterations: ``paper`` against ``raft_large`` and ``small`` against
``raft_small`` (``weights=None``), plus each of ours with every iteration upsampled
(``all_iterations=True``, what inference did before) to show what upsampling only the last
iteration saves; (b) a training step (forward + backward of the sequence flow loss) at
128 x 416, batch 4: ``small`` against ``raft_small``. torchvision lives in the ``bench`` extra
and must not go into the test venv (its PyPI build breaks beside the CPU torch wheel); make a
separate venv, see BENCHMARKS.md.
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import subprocess
import sys
import time

FORWARD_SHAPES = [(376, 1248), (256, 832)]
TRAIN_SHAPES = [(128, 416), (256, 832), (376, 1248)]
SIZES = ("paper", "small")
CORRS = ("all_pairs", "on_demand")


# glibc otherwise keeps freed blocks of up to 32 MB in its heap, and the RSS high-water mark
# then measures allocator slack; with a fixed 64 KiB mmap threshold every tensor buffer is
# mmap'd and returned on free, so the peak RSS follows the peak of live tensors.
MEMORY_ENV = {"MALLOC_MMAP_THRESHOLD_": "65536"}


def all_pairs_bytes(height: int, width: int, levels: int = 4, batch: int = 1) -> float:
    """Size of RAFT's float32 correlation pyramid for an input of height x width."""
    pixels = (height // 8) * (width // 8)
    return batch * pixels**2 * 4 * sum(4.0**-k for k in range(levels))


def _max_rss_mb() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0  # Linux: kB


def _make_step(spec: dict, corr: str):
    """Build a network and inputs for ``spec``; return a callable running one step."""
    import torch

    from dxq_lightning.model import DXQNet

    torch.set_num_threads(spec["threads"])
    torch.manual_seed(0)
    height, width = spec["height"], spec["width"]
    net = DXQNet(size=spec["size"], corr=corr, iterations=spec["iterations"])
    image = torch.rand(1, 3, height, width)
    depth = torch.rand(1, 1, height, width) * 0.3 * (torch.rand(1, 1, height, width) < 0.05)
    target = torch.randn(1, 2, height, width)

    def forward() -> None:
        with torch.no_grad():
            net(image, depth)

    def train_step() -> None:
        flows, sigmas = net(image, depth)
        loss = sum(
            0.8 ** (len(flows) - 1 - i) * ((f - target).abs() / s + s.log()).mean()
            for i, (f, s) in enumerate(zip(flows, sigmas))
        )
        net.zero_grad(set_to_none=True)
        loss.backward()

    if spec["mode"] == "forward":
        net.eval()
        return forward
    net.train()
    return train_step


def _timed(step) -> float:
    start = time.perf_counter()
    step()
    return time.perf_counter() - start


def worker(spec: dict) -> dict:
    """``task == "time"``: both correlation modes, runs interleaved (ap, od, ap, od, ...)
    so that load changes on a shared machine hit both alike; median per mode after one
    warm-up each. ``task == "memory"``: one step of ``spec["corr"]``, peak RSS."""
    import torch

    if spec["task"] == "memory":
        step = _make_step(spec, spec["corr"])
        baseline = _max_rss_mb()
        step()
        return {"peak_mb": _max_rss_mb(), "added_mb": _max_rss_mb() - baseline}
    steps = {corr: _make_step(spec, corr) for corr in spec["corrs"]}
    times: dict[str, list[float]] = {corr: [] for corr in steps}
    for corr, step in steps.items():
        step()  # warm-up: oneDNN primitives, allocator
    for _ in range(spec["repeats"]):
        for corr, step in steps.items():
            times[corr].append(_timed(step))
    medians = {corr: sorted(t)[len(t) // 2] for corr, t in times.items()}
    return {"seconds": medians, "threads": torch.get_num_threads()}


BENCH_VENV_HINT = (
    "torchvision is missing: python3 -m venv .venv-bench && .venv-bench/bin/pip install "
    "torch==2.14.1 torchvision==0.29.1 && .venv-bench/bin/pip install -e '.[bench]', then run "
    "this script with .venv-bench/bin/python (never install torchvision into the test venv)"
)


def _median(values: list[float]) -> float:
    return sorted(values)[len(values) // 2]


def _sequence_loss(flows, target, sigmas=None, gamma: float = 0.8):
    """RAFT's gamma-weighted sequence loss; the Laplace NLL when sigmas are given (ours)."""
    total = 0.0
    for i, flow in enumerate(flows):
        error = (flow - target).abs()
        if sigmas is not None:
            error = error / sigmas[i] + sigmas[i].log()
        total = total + gamma ** (len(flows) - 1 - i) * error.mean()
    return total


def raft_peer(args) -> None:
    """Our sizes against torchvision's RAFT in one process, interleaved (see the module doc)."""
    try:
        from torchvision.models.optical_flow import raft_large, raft_small
    except Exception:  # ImportError, or torchvision's compiled ops failing to load
        print(BENCH_VENV_HINT)
        sys.exit(2)
    import platform

    import torch
    import torchvision

    from dxq_lightning.model import DXQNet, count_parameters

    torch.set_num_threads(args.threads)
    torch.manual_seed(0)
    print(
        f"torch {torch.__version__}, torchvision {torchvision.__version__}, {platform.machine()}, "
        f"threads {torch.get_num_threads()}, {args.iterations} iterations, repeats {args.repeats}, "
        "load average at start {:.2f}".format(os.getloadavg()[0]),
        flush=True,
    )
    nets = {
        "paper": DXQNet("paper", iterations=args.iterations),
        "small": DXQNet("small", iterations=args.iterations),
        "raft_large": raft_large(weights=None),
        "raft_small": raft_small(weights=None),
    }
    for name, net in nets.items():
        print(f"parameters {name}: {count_parameters(net):,}")

    def inputs(batch, height, width):
        g = torch.Generator().manual_seed(0)
        image = torch.rand(batch, 3, height, width, generator=g)
        keep = torch.rand(batch, 1, height, width, generator=g) < 0.05
        depth = torch.rand(batch, 1, height, width, generator=g) * 0.3 * keep
        # RAFT sees two RGB frames in [-1, 1]; ours an RGB image and a sparse depth image.
        return image, depth, image * 2 - 1, torch.roll(image, 3, dims=-1) * 2 - 1

    def forward_step(name, image, depth, rgb1, rgb2, **kw):
        net = nets[name]
        if name.startswith("raft"):
            return lambda: net(rgb1, rgb2, num_flow_updates=args.iterations)
        return lambda: net(image, depth, **kw)

    def run(steps: dict, grad: bool) -> dict[str, float]:
        times = {k: [] for k in steps}
        for _ in range(args.repeats + 1):  # the first round is the warm-up
            for name, step in steps.items():
                with torch.enable_grad() if grad else torch.no_grad():
                    start = time.perf_counter()
                    step()
                    times[name].append(time.perf_counter() - start)
        return {k: _median(v[1:]) for k, v in times.items()}

    # (a) forward, batch 1, eval mode
    height, width = args.peer_forward_shape
    image, depth, rgb1, rgb2 = inputs(1, height, width)
    for net in nets.values():
        net.eval()
    steps = {
        "paper": forward_step("paper", image, depth, rgb1, rgb2),
        "paper (every iteration upsampled)": forward_step(
            "paper", image, depth, rgb1, rgb2, all_iterations=True
        ),
        "raft_large": forward_step("raft_large", image, depth, rgb1, rgb2),
        "small": forward_step("small", image, depth, rgb1, rgb2),
        "small (every iteration upsampled)": forward_step(
            "small", image, depth, rgb1, rgb2, all_iterations=True
        ),
        "raft_small": forward_step("raft_small", image, depth, rgb1, rgb2),
    }
    forward = run(steps, grad=False)
    print(f"\n## forward, {height}x{width}, batch 1, {args.iterations} iterations, no_grad, eval mode")
    for name, seconds in forward.items():
        print(f"{name:38s} {seconds:8.2f} s")
    print(f"ratio paper / raft_large: {forward['paper'] / forward['raft_large']:.2f}  (goal <= 0.6)")
    print(f"ratio small / raft_small: {forward['small'] / forward['raft_small']:.2f}  (goal <= 1.0)")
    for size in ("paper", "small"):
        saved = forward[f"{size} (every iteration upsampled)"] / forward[size]
        print(f"speed-up of upsampling only the last iteration, {size}: {saved:.2f}x")

    # (b) training step, batch 4, train mode
    height, width = args.peer_train_shape
    batch = args.peer_train_batch
    image, depth, rgb1, rgb2 = inputs(batch, height, width)
    target = torch.randn(batch, 2, height, width, generator=torch.Generator().manual_seed(1))

    def train_step(name):
        net = nets[name]

        def step():
            if name.startswith("raft"):
                loss = _sequence_loss(net(rgb1, rgb2, num_flow_updates=args.iterations), target)
            else:
                flows, sigmas = net(image, depth)
                loss = _sequence_loss(flows, target, sigmas)
            net.zero_grad(set_to_none=True)
            loss.backward()

        return step

    nets["small"].train()
    nets["raft_small"].train()
    train = run({"small": train_step("small"), "raft_small": train_step("raft_small")}, grad=True)
    print(f"\n## training step, {height}x{width}, batch {batch}, {args.iterations} iterations")
    for name, seconds in train.items():
        print(f"{name:38s} {seconds:8.2f} s")
    print(f"ratio small / raft_small: {train['small'] / train['raft_small']:.2f}  (goal <= 1.0)")
    print("load average at end {:.2f}".format(os.getloadavg()[0]))


def run_isolated(spec: dict, env: dict[str, str] | None = None) -> dict:
    out = subprocess.run(
        [sys.executable, __file__, "--worker", json.dumps(spec)],
        capture_output=True,
        text=True,
        check=False,
        env={**os.environ, **(env or {})},
    )
    if out.returncode != 0:
        raise RuntimeError(f"worker {spec} failed:\n{out.stderr[-2000:]}")
    return json.loads(out.stdout.strip().splitlines()[-1])


def measure(spec: dict, corrs: list[str]) -> dict[str, dict]:
    """Time all ``corrs`` in one worker, then measure each one's memory in its own."""
    timing = run_isolated({**spec, "task": "time", "corrs": corrs})
    results = {}
    for corr in corrs:
        memory = run_isolated({**spec, "task": "memory", "corr": corr}, env=MEMORY_ENV)
        results[corr] = {"seconds": timing["seconds"][corr], "threads": timing["threads"], **memory}
    return results


def parameter_counts() -> dict[str, int]:
    from dxq_lightning.model import DXQNet, count_parameters

    return {size: count_parameters(DXQNet(size=size)) for size in SIZES}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=2, help="timed runs per configuration (median)")
    parser.add_argument("--iterations", type=int, default=12)
    parser.add_argument("--quick", action="store_true", help="256x832 forward, 128x416 training, 1 repeat")
    parser.add_argument(
        "--max-gb", type=float, default=8.0, help="skip all-pairs runs whose volume would exceed this"
    )
    parser.add_argument(
        "--threads",
        type=int,
        default=1,
        help="torch threads per worker (1: a shared machine's load cannot stall OpenMP barriers)",
    )
    parser.add_argument("--worker", help=argparse.SUPPRESS)
    parser.add_argument("--peer", choices=["raft"], help="compare against torchvision's RAFT instead")
    parser.add_argument("--peer-forward-shape", type=int, nargs=2, default=[376, 1248])
    parser.add_argument("--peer-train-shape", type=int, nargs=2, default=[128, 416])
    parser.add_argument("--peer-train-batch", type=int, default=4)
    args = parser.parse_args()
    if args.worker:
        print(json.dumps(worker(json.loads(args.worker))))
        return
    if args.peer == "raft":
        raft_peer(args)
        return

    repeats = 1 if args.quick else args.repeats
    forward_shapes = [(256, 832)] if args.quick else FORWARD_SHAPES
    train_shapes = [(128, 416)] if args.quick else TRAIN_SHAPES
    for size, count in parameter_counts().items():
        print(f"parameters {size}: {count:,}")
    print("load average at start: {:.2f} {:.2f} {:.2f}".format(*os.getloadavg()), flush=True)

    plan = [("forward", size, shape) for shape in forward_shapes for size in SIZES]
    plan += [("train", "small", shape) for shape in train_shapes]
    rows = []
    for mode, size, (height, width) in plan:
        corrs = list(CORRS)
        # Training keeps the volume, its gradient and the pooling's: about 3x.
        need = all_pairs_bytes(height, width) * (3 if mode == "train" else 1) / 2**30
        if need > args.max_gb:
            print(
                f"skip {mode} {size} {height}x{width} all_pairs: needs ~{need:.1f} GB > --max-gb {args.max_gb}"
            )
            corrs.remove("all_pairs")
        spec = {
            "mode": mode,
            "size": size,
            "height": height,
            "width": width,
            "iterations": args.iterations,
            "repeats": repeats,
            "threads": args.threads,
        }
        results = measure(spec, corrs)
        for corr, r in results.items():
            print(
                f"  {mode:7s} {size:5s} {height}x{width} {corr:9s} {r['seconds']:7.2f} s  "
                f"peak {r['peak_mb']:7.0f} MB  added {r['added_mb']:7.0f} MB",
                flush=True,
            )
        rows.append((mode, size, height, width, results))

    print()
    print(
        "| mode | size | input | all_pairs s | on_demand s | time ratio od/ap "
        "| all_pairs +MB | on_demand +MB | memory ratio od/ap | volume MB |"
    )
    print("|---|---|---|---|---|---|---|---|---|---|")
    for mode, size, height, width, results in rows:
        ap, od = results.get("all_pairs"), results.get("on_demand")
        cells = [mode, size, f"{height}x{width}"]
        cells += [f"{ap['seconds']:.2f}" if ap else "skipped", f"{od['seconds']:.2f}" if od else "-"]
        cells += [f"{od['seconds'] / ap['seconds']:.2f}" if ap and od else "-"]
        cells += [f"{ap['added_mb']:.0f}" if ap else "skipped", f"{od['added_mb']:.0f}" if od else "-"]
        cells += [f"{od['added_mb'] / ap['added_mb']:.2f}" if ap and od and ap["added_mb"] > 0 else "-"]
        cells += [f"{all_pairs_bytes(height, width) / 2**20:.0f}"]
        print("| " + " | ".join(cells) + " |")
    print("load average at end: {:.2f} {:.2f} {:.2f}".format(*os.getloadavg()))
    some = next(r for *_, res in rows for r in res.values())
    print(
        f"\n{args.iterations} iterations, batch 1, median of {repeats} interleaved run(s) after 1 warm-up, "
        f"torch threads {some['threads']}; train = forward + backward of the sequence NLL loss"
    )


if __name__ == "__main__":
    main()

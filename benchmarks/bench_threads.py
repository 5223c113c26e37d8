"""Training-step time of the synthetic CPU config at 1 and 2 torch threads, with and without a competing load.

Each measurement is a fresh ``dxq fit`` of ``--config`` (default:
configs/synthetic_cpu.yaml: small network, batch 4, pose loss; 128 x 416 when the figures in
BENCHMARKS.md were taken, 256 x 832 now) for ``--steps``
optimiser steps, no validation, no test, in a subprocess started with ``OMP_NUM_THREADS`` set
to the thread count (torch reads it at start). A callback times every training batch; the
first ``--skip`` steps (oneDNN set-up, allocator warm-up) are dropped and the median of the
rest is reported. Thread counts are run interleaved over ``--rounds`` so that load changes hit
all alike.

``--load`` starts a competing CPU load of its own: one busy process (a Python spin loop) that
runs for the whole measurement, standing for a second job on the same cores. On a 2-core
machine that already runs another job, measure without ``--load``: the load is already there
(the script prints the load average).

    python benchmarks/bench_threads.py [--threads 1 2 0] [--steps 8] [--rounds 1] [--load] \
        [--precision 32-true bf16-mixed]

``--threads 0`` sets nothing, so ``dxq`` picks its default (the idle cores, see
``dxq_lightning.cli.threads.default_torch_threads``).
"""

from __future__ import annotations

import argparse
import functools
import json
import multiprocessing
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent


def _spin() -> None:  # the competing load: one core kept busy
    while True:
        pass


def worker(config: str, steps: int, skip: int, precision: str = "32-true") -> dict:
    """Run ``dxq fit`` for ``steps`` steps at ``trainer.precision`` in this process; return the per-step times."""
    import lightning.pytorch as pl
    import torch

    from dxq_lightning import cli

    times: list[float] = []

    class StepTimer(pl.Callback):
        def on_train_batch_start(self, trainer, module, batch, batch_idx):
            self.start = time.perf_counter()

        def on_train_batch_end(self, trainer, module, outputs, batch, batch_idx):
            times.append(time.perf_counter() - self.start)

    # The callback is added through the trainer's constructor: the CLI builds the Trainer.
    original_init = pl.Trainer.__init__

    @functools.wraps(original_init)  # the CLI reads the Trainer's options off this signature
    def init_with_timer(self, *args, **kwargs):
        kwargs["callbacks"] = [*(kwargs.get("callbacks") or []), StepTimer()]
        original_init(self, *args, **kwargs)

    pl.Trainer.__init__ = init_with_timer
    try:
        with tempfile.TemporaryDirectory() as tmp:
            argv = ["fit", "--config", config]
            for key, value in (
                ("trainer.max_steps", steps),
                ("trainer.limit_val_batches", 0),
                ("trainer.num_sanity_val_steps", 0),
                ("trainer.enable_progress_bar", "false"),
                ("trainer.default_root_dir", tmp),
                ("test_after_fit", "false"),
                ("trainer.precision", precision),
            ):
                argv += [f"--{key}", str(value)]
            code = cli.main(argv)
    finally:
        pl.Trainer.__init__ = original_init  # a worker called in-process leaves the Trainer as it was
    if code:
        raise SystemExit(f"dxq fit failed with exit code {code}")
    kept = times[skip:] or times
    return {"threads": torch.get_num_threads(), "median_s": statistics.median(kept), "steps_s": times}


def measure(threads: int, args, precision: str = "32-true") -> dict:
    """One worker run; ``threads`` 0: no thread setting at all, so ``dxq`` picks its own default."""
    env = {k: v for k, v in os.environ.items() if k not in ("OMP_NUM_THREADS", "MKL_NUM_THREADS", "DXQ_THREADS")}
    if threads:
        env.update(OMP_NUM_THREADS=str(threads), MKL_NUM_THREADS=str(threads))
    spec = json.dumps({"config": args.config, "steps": args.steps, "skip": args.skip, "precision": precision})
    out = subprocess.run(
        [sys.executable, __file__, "--worker", spec], cwd=ROOT, env=env, capture_output=True, text=True
    )
    if out.returncode != 0:
        raise SystemExit(f"worker with {threads} thread(s) failed:\n{out.stderr[-3000:]}")
    return json.loads(out.stdout.strip().splitlines()[-1])


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--config", default="configs/synthetic_cpu.yaml")
    parser.add_argument(
        "--threads", type=int, nargs="+", default=[1, 2, 0],
        help="thread counts to compare; 0: dxq's own default (the idle cores)",
    )
    parser.add_argument("--steps", type=int, default=8, help="optimiser steps per run")
    parser.add_argument("--skip", type=int, default=2, help="first steps left out of the median")
    parser.add_argument("--rounds", type=int, default=1, help="interleaved runs per thread count")
    parser.add_argument("--load", action="store_true", help="start one busy process as a competing load")
    parser.add_argument("--precision", nargs="+", default=["32-true"], metavar="P",
                        help="trainer precisions to compare, interleaved with the thread counts (32-true, bf16-mixed)")
    parser.add_argument("--worker", help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.worker:
        spec = json.loads(args.worker)
        print(json.dumps(worker(spec["config"], spec["steps"], spec["skip"], spec.get("precision", "32-true"))))
        return

    load = None
    if args.load:
        load = multiprocessing.Process(target=_spin, daemon=True)
        load.start()
    try:
        print(
            f"config {args.config}, {args.steps} steps per run (first {args.skip} dropped), "
            f"rounds {args.rounds}, own load: {'one busy process' if load else 'none'}, "
            f"{os.cpu_count()} CPUs, load average at start {os.getloadavg()[0]:.2f}",
            flush=True,
        )
        runs = [(t, p) for t in args.threads for p in args.precision]
        results: dict[tuple[int, str], list[float]] = {run: [] for run in runs}
        for r_index in range(args.rounds):
            for threads, precision in runs if r_index % 2 == 0 else runs[::-1]:
                r = measure(threads, args, precision)
                results[(threads, precision)].append(r["median_s"])
                steps = " ".join(f"{s:.2f}" for s in r["steps_s"])
                print(f"threads {threads or 'auto'} (torch {r['threads']}), {precision}: median {r['median_s']:.2f} "
                      f"s/step; steps {steps}", flush=True)  # fmt: skip
    finally:
        if load is not None:
            load.terminate()
            load.join()
    print(f"load average at end {os.getloadavg()[0]:.2f}")
    first = runs[0]
    base = statistics.median(results[first])
    for (threads, precision), values in results.items():
        median = statistics.median(values)
        print(f"threads {threads or 'auto'}, {precision}: {median:.2f} s/step, ratio to {first[0] or 'auto'} "
              f"thread(s) {first[1]} {median / base:.2f}")  # fmt: skip


if __name__ == "__main__":
    main()

"""The paper's ablation (Table 3) and generalisation tests at CPU scale.

Trains the small DXQ-Net three ways with the same data, seed, step count and schedule:

- ``base``: flow loss only, EPnP + RANSAC at test time (CFNet);
- ``diff``: + the geodesic loss through the differentiable Gauss-Newton layer;
- ``full``: + quality-aware uncertainty (Laplace NLL, 1/sigma^2 weights, 0.5 gate) = DXQ-Net,

on procedural street scenes (optionally plus some real KITTI raw frames), and tests each
with fixed +-10 cm / +-5 deg perturbations on

- ``Exp.0 synthetic``: held-out synthetic scenes;
- ``Exp.2 KITTI (scene change)``: real KITTI raw frames 10-19 and the KITTI object frames;
- ``Exp.1 right camera``: the right image of the one KITTI stereo frame here;
- ``Exp.3 KITTI-360``: KITTI-360 frames 8-14, before and after fine-tuning the full model on
  frames 0-7 ("+short" and "+long", the paper's +1 / +10 epochs).

Small real sets are repeated under several fixed perturbations (``repeat``). The script
prints a markdown report and writes it, a JSON of every number, error CDF plots and
uncertainty-vs-error scatter plots to ``--out`` (the tables and plots: ``ablation_report.py``).

    python experiments/ablation_cpu.py --budget-minutes 8 --pose-prior 1   # the run in BENCHMARKS.md
    python experiments/ablation_cpu.py --quick                         # every path in a few minutes
"""

from __future__ import annotations

import argparse
import json
import math
import platform
import time
from dataclasses import dataclass, replace
from datetime import date
from pathlib import Path

import lightning as L
import torch

from dxq_lightning.data.datamodule import DXQDataModule
from dxq_lightning.data.sources import SourceConfig
from dxq_lightning.training.module import DXQNetModule

from ablation_report import markdown, plots

VARIANTS = {
    "base": {"pose_loss": False, "uncertainty": "none", "pose_solver": "epnp_ransac"},
    "diff": {"pose_loss": True, "uncertainty": "none", "pose_solver": "gauss_newton"},
    "full": {"pose_loss": True, "uncertainty": "laplace", "pose_solver": "gauss_newton"},
}
VARIANT_LABELS = {
    "base": "base (flow loss, EPnP-RANSAC)",
    "diff": "+ differentiable loss",
    "full": "+ quality aware (DXQ-Net)",
}


@dataclass
class Settings:
    image_size: tuple[int, int]
    kitti360_size: tuple[int, int]
    iterations: int
    batch_size: int
    lr: float
    train_frames: int
    test_frames: int
    repeat: int
    max_points: int
    pose_prior: float = 0.0  # --pose-prior: GN prior strength of the GN variants (0: the paper)


FULL = Settings((128, 416), (128, 480), 6, 4, 4e-4, 256, 32, 3, 6000)
QUICK = Settings((64, 208), (64, 240), 2, 2, 4e-4, 4, 2, 1, 2000)


def test_sets(data: Path, s: Settings, quick: bool) -> dict[str, list[SourceConfig]]:
    raw = {
        "kind": "kitti_raw",
        "root": str(data / "kitti_raw"),
        "date": "2011_09_26",
        "sequences": ["unknown"],
    }
    obj = {"kind": "kitti_object", "root": str(data / "kitti_object")}
    k360 = {
        "kind": "kitti360",
        "root": str(data / "kitti360"),
        "sequences": ["2013_05_28_drive_unknown_sync"],
    }
    synthetic = {"kind": "synthetic", "render_size": list(s.image_size), "scan": "fov"}
    n = 1 if quick else None
    return {
        "Exp.0 synthetic": [SourceConfig(**synthetic, num_frames=s.test_frames, seed=300)],
        "Exp.2 KITTI (scene change)": [
            SourceConfig(**raw, start=10, stop=11 if quick else None, repeat=s.repeat),
            SourceConfig(**obj, split="training", stop=n, repeat=s.repeat),
        ],
        "Exp.1 right camera": [
            SourceConfig(**obj, split="unknown_split", camera="image_3", repeat=2 if quick else 8 * s.repeat)
        ],
        "Exp.3 KITTI-360": [SourceConfig(**k360, start=8, stop=9 if quick else None, repeat=s.repeat)],
    }


def train_sources(data: Path, s: Settings, cache: Path, real_train: bool) -> list[SourceConfig]:
    sources = [
        SourceConfig(
            kind="synthetic",
            root=str(cache / f"synthetic_{s.image_size[0]}x{s.image_size[1]}_{s.train_frames}"),
            num_frames=s.train_frames,
            seed=100,
            render_size=list(s.image_size),
            scan="fov",
        )
    ]
    if real_train:
        sources.append(
            SourceConfig(
                kind="kitti_raw",
                root=str(data / "kitti_raw"),
                date="2011_09_26",
                sequences=["unknown"],
                stop=10,
            )
        )
    return sources


def make_trainer(max_steps: int, quick: bool) -> L.Trainer:
    return L.Trainer(
        accelerator="cpu",
        devices=1,
        max_steps=max_steps,
        logger=False,
        enable_checkpointing=False,
        enable_progress_bar=not quick,
        enable_model_summary=False,
        num_sanity_val_steps=0,
        limit_val_batches=0,
        gradient_clip_val=1.0,
    )


def make_module(
    variant: str, s: Settings, init_from: str | None = None, lr: float | None = None
) -> DXQNetModule:
    return DXQNetModule.from_hparams(dict(
        size="small",
        iterations=s.iterations,
        lr=lr or s.lr,
        panel_every_n_steps=0,
        init_from=init_from,
        nll_beta=1.0,  # as configs/synthetic_cpu.yaml: the plain NLL barely learns in CPU budgets
        pose_prior_strength=s.pose_prior,
        **VARIANTS[variant],
    ))


def seconds_per_step(s: Settings, train: list[SourceConfig], steps: int = 4) -> float:
    """Time a few training steps of the full variant (the slowest) after one warm-up step."""
    L.seed_everything(0, verbose=False)
    dm = DXQDataModule(
        train=train, image_size=s.image_size, batch_size=s.batch_size, num_workers=0, max_points=s.max_points
    )
    dm.prepare_data()
    make_trainer(1, quick=True).fit(make_module("full", s), datamodule=dm)
    t0 = time.perf_counter()
    make_trainer(steps, quick=True).fit(make_module("full", s), datamodule=dm)
    return (time.perf_counter() - t0) / steps


def fit(
    module: DXQNetModule,
    train: list[SourceConfig],
    s: Settings,
    steps: int,
    seed: int,
    quick: bool,
    image_size: tuple[int, int] | None = None,
) -> DXQNetModule:
    L.seed_everything(seed, verbose=False)
    dm = DXQDataModule(
        train=train,
        image_size=image_size or s.image_size,
        batch_size=s.batch_size,
        num_workers=0,
        max_points=s.max_points,
    )
    make_trainer(steps, quick).fit(module, datamodule=dm)
    return module


def evaluate(
    module: DXQNetModule, sources: list[SourceConfig], size: tuple[int, int], s: Settings, out: Path
) -> dict:
    dm = DXQDataModule(
        test=sources,
        image_size=size,
        batch_size=s.batch_size,
        num_workers=0,
        max_points=s.max_points,
        test_seed=7,
    )
    trainer = L.Trainer(
        accelerator="cpu",
        devices=1,
        logger=False,
        enable_progress_bar=False,
        enable_model_summary=False,
        default_root_dir=str(out / "test_runs"),
    )
    trainer.test(module, datamodule=dm, verbose=False)
    report = module.test_report
    u, e = report.uncertainty_samples
    fit_stats = {k: float(v) for k, v in report.uncertainty_fit.items()}
    return {
        "initial": {k: report.initial[k].numpy().tolist() for k in ("E_t", "E_r")},
        "calibrated": {k: report.calibrated[k].numpy().tolist() for k in ("E_t", "E_r")},
        "fit": fit_stats,
        "samples": (u.numpy().tolist(), e.numpy().tolist()),
        "frames": len(report.index),
    }


def main() -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--budget-minutes", type=float, default=40.0, help="training time per variant")
    parser.add_argument(
        "--quick", action="store_true", help="tiny sizes and a few steps: every path, minutes"
    )
    parser.add_argument("--data", type=Path, default=Path(__file__).resolve().parents[2] / "shared" / "data")
    parser.add_argument("--out", type=Path, default=Path("runs/ablation_cpu"))
    parser.add_argument(
        "--real-train", action="store_true", help="add KITTI raw frames 0-9 to the training set"
    )
    parser.add_argument(
        "--steps", type=int, default=None, help="training steps per variant (default: from the budget)"
    )
    parser.add_argument(
        "--finetune-fraction",
        type=float,
        nargs=2,
        default=(0.05, 0.2),
        help="fine-tune steps on KITTI-360 as fractions of the training steps (short, long)",
    )
    parser.add_argument(
        "--pose-prior",
        type=float,
        default=0.0,
        help="pose prior strength of the Gauss-Newton variants (model.pose_prior_strength; 0: the paper)",
    )
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()
    if not args.pose_prior >= 0:
        parser.error(f"--pose-prior must be >= 0, got {args.pose_prior}")
    torch.set_num_threads(args.threads)
    s = replace(QUICK if args.quick else FULL, pose_prior=args.pose_prior)
    args.out.mkdir(parents=True, exist_ok=True)
    started = time.time()

    train = train_sources(args.data, s, args.out / "cache", args.real_train)
    spp = seconds_per_step(s, train)
    steps = args.steps or (3 if args.quick else max(10, int(args.budget_minutes * 60 / spp)))
    tests = test_sets(args.data, s, args.quick)
    k360 = {
        "kind": "kitti360",
        "root": str(args.data / "kitti360"),
        "sequences": ["2013_05_28_drive_unknown_sync"],
    }
    finetune_train = [SourceConfig(**k360, stop=2 if args.quick else 8)]

    results: dict[str, dict[str, dict]] = {name: {} for name in tests}
    results["Exp.3 KITTI-360 after fine-tuning"] = {}
    for variant in VARIANTS:
        module = fit(make_module(variant, s), train, s, steps, args.seed, args.quick)
        for name, sources in tests.items():
            size = s.kitti360_size if "360" in name else s.image_size
            res = evaluate(module, sources, size, s, args.out)
            res.update(
                label=VARIANT_LABELS[variant], has_uncertainty=VARIANTS[variant]["uncertainty"] != "none"
            )
            results[name][variant] = res
        # Keep what is done if a later step fails: the numbers of every finished variant.
        (args.out / "ablation_partial.json").write_text(
            json.dumps({"results": results}, default=_json) + "\n"
        )
        if variant == "full":
            ckpt = args.out / "full.ckpt"
            torch.save({"state_dict": module.state_dict(), "hyper_parameters": dict(module.hparams)}, ckpt)
            for tag, fraction in zip(("short", "long"), args.finetune_fraction):
                ft_steps = max(2, int(steps * fraction))
                tuned = fit(
                    make_module("full", s, init_from=str(ckpt)),
                    finetune_train,
                    s,
                    ft_steps,
                    args.seed,
                    args.quick,
                    image_size=s.kitti360_size,
                )
                res = evaluate(tuned, tests["Exp.3 KITTI-360"], s.kitti360_size, s, args.out)
                res.update(label=f"+ fine-tune {ft_steps} steps ({tag})", has_uncertainty=True)
                results["Exp.3 KITTI-360 after fine-tuning"][f"full_{tag}"] = res

    meta = {
        "command": "python experiments/ablation_cpu.py "
        + ("--quick" if args.quick else f"--budget-minutes {args.budget_minutes:g}")
        + (" --real-train" if args.real_train else "")
        + (f" --steps {args.steps}" if args.steps else "")
        + (f" --pose-prior {args.pose_prior:g}" if args.pose_prior else ""),
        "machine": f"{platform.machine()} CPU, {torch.get_num_threads()} torch threads, torch {torch.__version__}",
        "date": date.today().isoformat(),
        "steps": steps,
        "seconds_per_step": spp,
        "budget_minutes": args.budget_minutes,
        "batch_size": s.batch_size,
        "image_size": s.image_size,
        "iterations": s.iterations,
        "lr": s.lr,
        "train_frames": s.train_frames,
        "real_train": args.real_train,
        "pose_prior": args.pose_prior,
        "nll_beta": 1.0,
        "wall_minutes": (time.time() - started) / 60,
    }
    report = markdown(results, meta)
    (args.out / "ablation.md").write_text(report + "\n")
    (args.out / "ablation.json").write_text(
        json.dumps({"meta": meta, "results": results}, default=_json) + "\n"
    )
    figures = plots(results, args.out)
    print(report)
    print(
        "\nwritten: "
        + ", ".join(str(p) for p in [args.out / "ablation.md", args.out / "ablation.json", *figures])
    )


def _json(value):
    if isinstance(value, float) and not math.isfinite(value):
        return None
    return str(value)


if __name__ == "__main__":
    main()

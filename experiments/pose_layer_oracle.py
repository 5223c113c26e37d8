"""How good must the flow be? The Gauss-Newton pose layer fed with known-quality correspondences.

Runs the pose layer on the held-out synthetic test frames of ``configs/synthetic_cpu.yaml`` (seed 300,
true rig turned by N(0, 3 deg) per axis, the fixed test perturbations of ``test_seed 0``) with correspondences of known
quality, for several strengths of the pose prior (``model.pose_prior_strength``):

- the ground-truth pixels plus independent Laplace noise of scale ``b`` px per component
  (uniform weights): what the layer recovers from unbiased flow of a given accuracy;
- with ``--ckpt``, the network's own flow (gated weights, as ``dxq test``), the ground-truth u
  with the network's v, and the ground truth plus the network's error vectors shuffled among the
  points of each frame (same error distribution and sigmas, spatial structure destroyed).

Separates the two ways a pose can stay wrong: flow that is too noisy (the noise rows), and flow
errors that are structured, i.e. shared by many points (network vs shuffled). It also shows what
the prior costs: it pulls the estimate towards ``T_init`` by an amount that does not shrink with
better flow, because its precision scales with the summed point weights.

    python experiments/pose_layer_oracle.py [--ckpt runs/synthetic_cpu/.../best.ckpt]

Prints a markdown table of mean errors (E_t cm, E_r and yaw degrees).
"""

from __future__ import annotations

import argparse
import platform
from datetime import date
from pathlib import Path

import torch

from dxq_lightning.data.datamodule import DXQDataModule
from dxq_lightning.data.dataset import render_batch_targets
from dxq_lightning.data.sources import SourceConfig
from dxq_lightning.geometry import calibration_error, gather_pixels
from dxq_lightning.model import DXQCalibrator, GaussNewtonPose, weights_from_uncertainty
from dxq_lightning.model.gauss_newton import DEFAULT_PRIOR_SIGMAS

PRIOR_STRENGTHS = (0.0, 0.1, 0.3, 1.0)
NOISE_SCALES_PX = (1.0, 3.0, 10.0)


def test_batches(
    frames: int,
    image_size: tuple[int, int],
    batch_size: int,
    calibrator=None,
    max_points: int | None = 6000,
    seed: int = 300,
) -> list[dict]:
    """The held-out synthetic test frames (scene ``seed`` 300) as device-ready batches (targets rendered;
    ``max_points`` None: all points in view)."""
    source = SourceConfig(
        kind="synthetic",
        num_frames=frames,
        seed=seed,
        render_size=list(image_size),
        scan="fov",
        rig_rotation_deg=3.0,
    )
    dm = DXQDataModule(
        test=source, image_size=image_size, batch_size=batch_size, max_points=max_points, test_seed=0
    )
    dm.setup("test")
    return [render_batch_targets(batch) for batch in dm.test_dataloader()]


def correspondence_sets(
    batch: dict, noise_scales: tuple[float, ...], generator: torch.Generator, calibrator=None
) -> dict[str, tuple[torch.Tensor, torch.Tensor]]:
    """``{label: (targets (B, N, 2), weights (B, N))}`` for one batch."""
    t = batch["targets"]
    visible = t.visible
    uniform = visible.to(t.uv_gt.dtype)
    sets = {}
    for b in noise_scales:
        noise = torch.distributions.Laplace(0.0, b).sample(t.uv_gt.shape) if b else 0.0
        sets[f"ground truth + Laplace noise b = {b:g} px"] = (t.uv_gt + noise, uniform)
    if calibrator is None:
        return sets
    hp = calibrator.settings
    with torch.no_grad():
        flows, sigmas = calibrator.net(batch["image"], calibrator.lidar_input(t))
    flow = gather_pixels(flows[-1], t.pixel)  # (B, N, 2)
    sigma = gather_pixels(sigmas[-1], t.pixel)

    def gated(s):
        return weights_from_uncertainty(
            s, visible, mode="gated", threshold=hp.gate_threshold, normalisation=hp.gate_normalisation
        )

    predicted = t.uv_init + flow
    sets["network flow (gated, as dxq test)"] = (predicted, gated(sigma))
    per_axis = weights_from_uncertainty(
        sigma, visible, mode="gated", threshold=hp.gate_threshold, normalisation=hp.gate_normalisation,
        per_axis=True,
    )
    sets["network flow (each axis gated on its own sigma)"] = (predicted, per_axis)
    sets["network flow (weights 1/sigma^2, as in training)"] = (
        predicted,
        weights_from_uncertainty(sigma, visible, mode="weighted"),
    )
    sets["ground-truth u + network v (gated)"] = (
        torch.stack((t.uv_gt[..., 0], predicted[..., 1]), -1),
        gated(sigma),
    )
    error = predicted - t.uv_gt
    shuffled_error, shuffled_sigma = error.clone(), sigma.clone()
    for i in range(error.shape[0]):
        idx = visible[i].nonzero().squeeze(1)
        perm = idx[torch.randperm(len(idx), generator=generator)]
        shuffled_error[i, idx], shuffled_sigma[i, idx] = error[i, perm], sigma[i, perm]
    sets["ground truth + network errors shuffled among points (gated)"] = (
        t.uv_gt + shuffled_error,
        gated(shuffled_sigma),
    )
    return sets


def run_oracle(
    batches: list[dict],
    calibrator: DXQCalibrator | None,
    noise_scales: tuple[float, ...],
    strengths: tuple[float, ...],
    gn_iterations: int,
    generator: torch.Generator,
) -> tuple[dict[tuple[str, float], list[dict]], list[dict]]:
    """Pose errors (:func:`calibration_error` dicts, one per batch) per ``(correspondences, prior
    strength)``, and those of ``T_init``."""
    errors: dict[tuple[str, float], list[dict]] = {}
    initial = []
    # the checkpoint's own layer settings where there is one, so its rows are what `dxq test` computes
    sigmas = DEFAULT_PRIOR_SIGMAS if calibrator is None else calibrator.pose_layer.prior_sigmas
    layers = {
        s: GaussNewtonPose(iterations=gn_iterations, prior_strength=s, prior_sigmas=sigmas) for s in strengths
    }
    for batch in batches:
        initial.append(calibration_error(batch["T_init"].double(), batch["T_gt"].double()))
        for label, (targets, weights) in correspondence_sets(batch, noise_scales, generator, calibrator).items():
            for strength, layer in layers.items():
                with torch.no_grad():
                    T_pred, _ = layer(
                        batch["points"],
                        targets,
                        weights,
                        batch["targets"].visible,
                        batch["K"],
                        batch["T_init"],
                    )
                errors.setdefault((label, strength), []).append(
                    calibration_error(T_pred.double(), batch["T_gt"].double())
                )
    return errors, initial


def mean_error(parts: list[dict], key: str) -> float:
    """Mean of one error (``"E_t"``, ``"E_r"`` ...) over the per-batch dicts of :func:`run_oracle`."""
    return torch.cat([p[key] for p in parts]).mean().item()


def main() -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--ckpt", type=Path, help="a DXQ-Net checkpoint (adds the network rows)")
    parser.add_argument("--frames", type=int, default=32)
    parser.add_argument("--image-size", type=int, nargs=2, default=(128, 416), metavar=("H", "W"))
    parser.add_argument("--batch-size", type=int, default=8)
    parser.add_argument(
        "--gn-iterations", type=int, help="Gauss-Newton iterations (default: the checkpoint's, else 10)"
    )
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument(
        "--max-points", type=int, default=6000, help="LiDAR points per frame (0: all in view, as the recipe)"
    )
    parser.add_argument("--seed", type=int, default=300, help="scene seed (300: the held-out test set of configs/synthetic_cpu.yaml; 200: its validation set)")
    args = parser.parse_args()
    if args.ckpt is not None and not args.ckpt.is_file():
        parser.error(f"--ckpt {args.ckpt}: no such file")
    if args.frames < 1:
        parser.error(f"--frames must be >= 1, got {args.frames}")
    torch.set_num_threads(args.threads)
    torch.manual_seed(0)
    generator = torch.Generator().manual_seed(0)
    calibrator = None if args.ckpt is None else DXQCalibrator.from_checkpoint(args.ckpt)
    size = tuple(args.image_size)
    batches = test_batches(args.frames, size, args.batch_size, calibrator, args.max_points or None, args.seed)
    gn_iterations = args.gn_iterations or (calibrator.pose_layer.iterations if calibrator is not None else 10)

    errors, initial = run_oracle(batches, calibrator, NOISE_SCALES_PX, PRIOR_STRENGTHS, gn_iterations, generator)

    print(f"checkpoint: {args.ckpt}")
    print(
        f"machine: {platform.machine()}, torch {torch.__version__}, threads {torch.get_num_threads()}, {date.today()}"
    )
    print(f"\n{args.frames} synthetic test frames (seed {args.seed}, rig spread 3 deg), {size[0]}x{size[1]}\n")
    print("| correspondences | prior strength | E_t (cm) | E_r (deg) | E_yaw (deg) |")
    print("|---|---:|---:|---:|---:|")
    print(
        f"| initial (no correction) | | {mean_error(initial, 'E_t'):.2f} | {mean_error(initial, 'E_r'):.2f} | "
        f"{mean_error(initial, 'E_yaw'):.2f} |"
    )
    for (label, strength), parts in errors.items():
        print(
            f"| {label} | {strength:g} | {mean_error(parts, 'E_t'):.2f} | {mean_error(parts, 'E_r'):.2f} | "
            f"{mean_error(parts, 'E_yaw'):.2f} |"
        )


if __name__ == "__main__":
    main()

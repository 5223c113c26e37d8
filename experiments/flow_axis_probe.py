"""Does the flow network learn a horizontal shift as fast as a vertical one? (an axis-bug probe)

A small model trained for a few hundred steps on the synthetic street scenes learns the vertical
calibration flow and not the horizontal one (docs/experiments.md). This probe rules out a bug that
favours one image axis (in the correlation lookup, the update block or the upsampling): it trains the
small DXQNet from scratch on a toy task with no street-scene structure at all. The "camera image" is a
smooth random texture, the "depth image" the same texture shifted by a random whole-pixel offset and
kept on every other row (like LiDAR beams), so the true flow is that offset at every pixel. ``--axis u``
shifts horizontally only, ``v`` vertically only, ``both`` both ways. Same optimiser and loss as
``configs/synthetic_cpu.yaml`` (AdamW 4e-4, Laplace NLL with beta 1, gradient clipping 1).

    python experiments/flow_axis_probe.py --axis u
    python experiments/flow_axis_probe.py --axis v

Prints the mean absolute flow error per axis at the sparse pixels every 25 steps.
"""

from __future__ import annotations

import argparse
import platform
import time
from datetime import date

import cv2
import numpy as np
import torch

from dxq_lightning.training.losses import flow_loss
from dxq_lightning.model.dxqnet import DXQNet

HEIGHT, WIDTH, MARGIN = 64, 192, 16


def toy_batch(rng: np.random.Generator, size: int, axis: str, max_shift: int):
    """``(image (B, 3, H, W), sparse depth (B, 1, H, W), flow (B, 2, H, W))``: depth(p) = texture(p + flow)."""
    images, depths, flows = [], [], []
    for _ in range(size):
        texture = cv2.GaussianBlur(
            rng.random((HEIGHT + 2 * MARGIN, WIDTH + 2 * MARGIN)).astype(np.float32), (0, 0), 2.0
        )
        texture = (texture - texture.min()) / (texture.max() - texture.min() + 1e-6)
        du = int(rng.integers(-max_shift, max_shift + 1)) if axis in ("u", "both") else 0
        dv = int(rng.integers(-max_shift, max_shift + 1)) if axis in ("v", "both") else 0
        image = texture[MARGIN : MARGIN + HEIGHT, MARGIN : MARGIN + WIDTH]
        shifted = texture[MARGIN + dv : MARGIN + dv + HEIGHT, MARGIN + du : MARGIN + du + WIDTH]
        sparse = np.zeros_like(shifted)
        sparse[::2] = shifted[::2] * 0.4 + 0.05  # inverse depth in 1/m, 0 = no point
        flow = np.zeros((2, HEIGHT, WIDTH), np.float32)
        flow[0], flow[1] = du, dv
        images.append(np.repeat(image[None], 3, 0))
        depths.append(sparse[None])
        flows.append(flow)
    return tuple(torch.from_numpy(np.stack(a)) for a in (images, depths, flows))


def main() -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--axis", choices=("u", "v", "both"), required=True)
    parser.add_argument("--steps", type=int, default=200)
    parser.add_argument("--max-shift", type=int, default=12, help="largest shift in pixels (uniform)")
    parser.add_argument("--batch-size", type=int, default=4)
    parser.add_argument("--threads", type=int, default=1)
    args = parser.parse_args()
    if args.max_shift >= MARGIN:
        parser.error(f"--max-shift must be below {MARGIN}")
    torch.set_num_threads(args.threads)
    torch.manual_seed(0)
    rng = np.random.default_rng(0)
    net = DXQNet("small", iterations=6)
    optimiser = torch.optim.AdamW(net.parameters(), lr=4e-4, weight_decay=4e-4)
    print(
        f"machine: {platform.machine()}, torch {torch.__version__}, threads {torch.get_num_threads()}, {date.today()}"
    )
    print(
        f"axis {args.axis}, shifts uniform in +-{args.max_shift} px, {HEIGHT}x{WIDTH}, batch {args.batch_size}"
    )
    start = time.perf_counter()
    for step in range(1, args.steps + 1):
        image, depth, flow_gt = toy_batch(rng, args.batch_size, args.axis, args.max_shift)
        flows, sigmas = net(image, depth)
        mask = depth > 0
        loss, _ = flow_loss(flows, sigmas, flow_gt, mask, nll_beta=1.0)
        optimiser.zero_grad()
        loss.backward()
        torch.nn.utils.clip_grad_norm_(net.parameters(), 1.0)
        optimiser.step()
        if step % 25 == 0:
            error = (flows[-1].detach() - flow_gt).abs() * mask
            n = mask.sum()
            print(
                f"step {step:4d}  flow error u {error[:, 0].sum() / n:5.2f} px  v {error[:, 1].sum() / n:5.2f} px"
                f"  ({time.perf_counter() - start:.0f} s)",
                flush=True,
            )


if __name__ == "__main__":
    main()

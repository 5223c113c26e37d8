"""Inference upsamples only the last GRU iteration; its output is the all-iterations path's."""

from __future__ import annotations

import torch

from dxq_lightning.model import DXQNet
from dxq_lightning.model.upsample import convex_upsample


def _net_and_inputs():
    torch.manual_seed(0)
    net = DXQNet(size="small", iterations=4).eval()
    generator = torch.Generator().manual_seed(1)
    image = torch.rand(2, 3, 64, 128, generator=generator)
    keep = torch.rand(2, 1, 64, 128, generator=generator) < 0.1
    depth = torch.rand(2, 1, 64, 128, generator=generator) * 0.3 * keep
    return net, image, depth


def test_no_grad_returns_only_the_last_iteration_identical_to_the_full_path():
    net, image, depth = _net_and_inputs()
    mask_calls = []
    net.update_block.mask_head.register_forward_hook(lambda *_: mask_calls.append(1))
    with torch.no_grad():
        flows_all, sigmas_all = net(image, depth, all_iterations=True)
        assert len(mask_calls) == 4
        mask_calls.clear()
        flows, sigmas = net(image, depth)
    assert len(mask_calls) == 1  # the mask head runs for the last iteration only
    assert len(flows_all) == len(sigmas_all) == 4 and len(flows) == len(sigmas) == 1
    assert torch.equal(flows[-1], flows_all[-1]) and torch.equal(sigmas[-1], sigmas_all[-1])


def test_autograd_keeps_every_iteration_and_the_shared_softmax_matches_two_upsamplings():
    net, image, depth = _net_and_inputs()
    captured = []
    net.update_block.register_forward_hook(lambda module, args, out: captured.append((args, out)))
    flows, sigmas = net(image, depth)
    assert len(flows) == len(sigmas) == 4 and flows[0].requires_grad
    # Rebuild the last outputs from the update block's raw outputs with the reference upsampler.
    flow = torch.zeros_like(captured[0][0][3])
    log_sigma = torch.zeros_like(flow)
    for args, (_, delta_flow, delta_log_sigma, mask) in captured:
        flow, log_sigma = args[3] + delta_flow, args[4] + delta_log_sigma
    torch.testing.assert_close(flows[-1], convex_upsample(8 * flow, mask, 8), rtol=0, atol=1e-5)
    expected = convex_upsample(log_sigma, mask, 8).clamp(-6, 6).exp()
    torch.testing.assert_close(sigmas[-1], expected, rtol=1e-6, atol=0)
    # A flow-only loss leaves the uncertainty head without gradient (None, not zeros).
    flows[-1].abs().sum().backward()
    assert net.update_block.uncertainty_head.conv1.weight.grad is None


def test_convex_upsample_equals_an_explicit_loop():
    """The contraction against the definition, pixel by pixel (replicate padding, row-major k)."""
    g = torch.Generator().manual_seed(3)
    batch, dim, height, width, factor = 2, 3, 3, 4, 2
    field = torch.randn(batch, dim, height, width, generator=g, dtype=torch.float64)
    mask = torch.randn(batch, 9 * factor**2, height, width, generator=g, dtype=torch.float64)
    fine = convex_upsample(field, mask, factor)
    expected = torch.zeros(batch, dim, height * factor, width * factor, dtype=torch.float64)
    for b in range(batch):
        for i in range(height):
            for j in range(width):
                for si in range(factor):
                    for sj in range(factor):
                        logits = [mask[b, k * factor**2 + si * factor + sj, i, j] for k in range(9)]
                        weights = torch.softmax(torch.stack(logits), dim=0)
                        for k in range(9):
                            y = min(max(i + k // 3 - 1, 0), height - 1)
                            x = min(max(j + k % 3 - 1, 0), width - 1)
                            expected[b, :, i * factor + si, j * factor + sj] += weights[k] * field[b, :, y, x]
    torch.testing.assert_close(fine, expected, rtol=1e-12, atol=1e-12)

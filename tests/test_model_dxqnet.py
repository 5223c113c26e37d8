"""DXQNet: shapes and contract, correlation against brute force, on-demand == all-pairs,
convex upsampling against bilinear interpolation, encoders, gradients, a tiny overfit."""

from __future__ import annotations

import math

import pytest
import torch
import torch.nn.functional as F

from dxq_lightning.model import (
    LOG_SIGMA_MAX,
    AllPairsCorrelation,
    DXQNet,
    Encoder,
    OnDemandCorrelation,
    convex_upsample,
    count_parameters,
)
from dxq_lightning.model.corr import _ChunkedWindowCorrelation, bilinear_sample


@pytest.fixture(autouse=True, scope="module")
def _one_thread():
    """One torch thread: on a shared 2-core machine, OpenMP threads waiting for a
    descheduled peer made these tests 10-30x slower under load."""
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(threads)


def _inputs(batch=2, height=64, width=128, seed=0):
    generator = torch.Generator().manual_seed(seed)
    image = torch.rand(batch, 3, height, width, generator=generator)
    hit = torch.rand(batch, 1, height, width, generator=generator) < 0.1
    depth = (0.02 + 0.3 * torch.rand(batch, 1, height, width, generator=generator)) * hit
    return image, depth


def _net(corr="all_pairs", seed=0, **kwargs):
    torch.manual_seed(seed)
    return DXQNet(size="small", iterations=3, corr=corr, **kwargs)


def _random_coords(batch, height, width, margin, seed):
    """(B, 2, H, W) fractional (x, y), some of them outside the map by up to ``margin``."""
    generator = torch.Generator().manual_seed(seed)
    x = torch.rand(batch, height, width, generator=generator) * (width + 2 * margin) - margin
    y = torch.rand(batch, height, width, generator=generator) * (height + 2 * margin) - margin
    return torch.stack((x, y), dim=1)


# --- network contract ------------------------------------------------------------------


def test_forward_shapes_lengths_and_uncertainty_contract():
    image, depth = _inputs()
    flows, sigmas = _net()(image, depth)
    assert len(flows) == len(sigmas) == 3
    for flow, sigma in zip(flows, sigmas):
        assert flow.shape == sigma.shape == (2, 2, 64, 128)
        assert torch.isfinite(flow).all() and torch.isfinite(sigma).all()
        assert (sigma > 0).all()
        assert (sigma >= math.exp(-LOG_SIGMA_MAX) * (1 - 1e-6)).all()
        assert (sigma <= math.exp(LOG_SIGMA_MAX) * (1 + 1e-6)).all()
    flows, sigmas = _net()(image, depth, iterations=2)
    assert len(flows) == len(sigmas) == 2


def test_upsampling_only_the_last_iterations_returns_the_same_last_outputs():
    """``upsampled_iterations=K`` skips the mask head and the upsampling of the earlier iterations:
    the K outputs it returns are the full run's last K, bit for bit, and their gradients reach the weights."""
    image, depth = _inputs()
    net = _net()
    with torch.no_grad():
        full_flows, full_sigmas = net(image, depth, iterations=4, all_iterations=True)
        flows, sigmas = net(image, depth, iterations=4, all_iterations=True, upsampled_iterations=2)
    assert len(full_flows) == 4 and len(flows) == len(sigmas) == 2
    for k in range(2):
        assert torch.equal(flows[k], full_flows[2 + k]) and torch.equal(sigmas[k], full_sigmas[2 + k])
    # more than the iterations run: all of them; under no_grad (all_iterations off): only the last
    assert len(net(image, depth, iterations=3, all_iterations=True, upsampled_iterations=9)[0]) == 3
    with torch.no_grad():
        assert len(net(image, depth, iterations=3, upsampled_iterations=2)[0]) == 1
    flows, _ = net(image, depth, iterations=3, upsampled_iterations=1)
    flows[0].abs().mean().backward()
    assert net.update_block.mask_head.conv2.weight.grad is not None
    with pytest.raises(ValueError, match="upsampled_iterations must be >= 1"):
        net(image, depth, upsampled_iterations=0)


def test_upsampled_outputs_are_flow_times_8_and_unscaled_log_sigma():
    """Capture the first update's raw outputs and rebuild the full-resolution results."""
    net = _net()
    captured = []
    net.update_block.register_forward_hook(lambda module, args, out: captured.append(out))
    image, depth = _inputs()
    flows, sigmas = net(image, depth, iterations=1)
    _, delta_flow, delta_log_sigma, mask = captured[0]  # state starts at zero
    torch.testing.assert_close(flows[0], convex_upsample(8 * delta_flow, mask, 8))
    expected = convex_upsample(delta_log_sigma, mask, 8).clamp(-LOG_SIGMA_MAX, LOG_SIGMA_MAX).exp()
    torch.testing.assert_close(sigmas[0], expected)


@pytest.mark.parametrize("height, width", [(60, 128), (64, 100)])
def test_size_not_divisible_by_8_raises(height, width):
    image, depth = _inputs(1, height, width)
    with pytest.raises(ValueError, match=rf"divisible by 8.*{height}x{width}"):
        _net()(image, depth)


def test_bad_inputs_raise():
    net = _net()
    image, depth = _inputs(1)
    with pytest.raises(ValueError, match=r"image must be \(B, 3, H, W\)"):
        net(image[:, :1], depth)
    with pytest.raises(ValueError, match=r"depth must be \(B, 1, H, W\)"):
        net(image, image)
    with pytest.raises(ValueError, match="share B, H and W"):
        net(image, depth[..., :64])
    with pytest.raises(ValueError, match="at least 64x64"):
        net(image[..., :32, :], depth[..., :32, :])
    with pytest.raises(ValueError, match="floating-point"):
        net((image * 255).to(torch.uint8), depth)
    with pytest.raises(ValueError, match="iterations"):
        net(image, depth, iterations=0)
    with pytest.raises(ValueError, match="size must be one of"):
        DXQNet(size="huge")
    with pytest.raises(ValueError, match="corr must be one of"):
        DXQNet(size="small", corr="sparse")
    with pytest.raises(ValueError, match="unknown fields"):
        DXQNet(size="small", size_config={"hiden_dim": 8})


def test_sizes_and_size_config_override():
    assert set(DXQNet.SIZES) == {"paper", "small"}
    paper, small = DXQNet(size="paper"), DXQNet(size="small")
    assert paper.rgb_encoder.output_dim == 128 and small.rgb_encoder.output_dim == 64
    assert count_parameters(small) < count_parameters(paper) / 3
    custom = DXQNet(size="small", size_config={"hidden_dim": 48, "encoder_dims": [16, 16, 24, 32]})
    assert custom.config.hidden_dim == 48 and custom.config.encoder_dims == (16, 16, 24, 32)
    assert custom.update_block.gru.candidate.out_channels == 48
    assert custom.context_encoder.output_dim == 48 + small.config.context_dim
    image, depth = _inputs(1)
    flows, _ = custom(image, depth, iterations=1)
    assert flows[0].shape == (1, 2, 64, 128)


# --- correlation -----------------------------------------------------------------------


def _reference_lookup(f_query, f_target, coords, levels, radius):
    """Brute force: explicit dot products, explicit block means, explicit bilinear weights."""
    _, channels, height, width = f_query.shape
    side = 2 * radius + 1
    out = torch.zeros(levels * side * side, height, width, dtype=torch.float64)
    fq, ft = f_query[0].double(), f_target[0].double()

    def pooled_corr(level, qy, qx, ty, tx):
        block = 2**level
        if not (0 <= ty < height // block and 0 <= tx < width // block):
            return 0.0
        dots = [
            torch.dot(fq[:, qy, qx], ft[:, ty * block + a, tx * block + b])
            for a in range(block)
            for b in range(block)
        ]
        return float(sum(dots) / len(dots)) / math.sqrt(channels)

    for qy in range(height):
        for qx in range(width):
            for level in range(levels):
                cx = float(coords[0, 0, qy, qx]) / 2**level
                cy = float(coords[0, 1, qy, qx]) / 2**level
                for j, dy in enumerate(range(-radius, radius + 1)):
                    for i, dx in enumerate(range(-radius, radius + 1)):
                        x, y = cx + dx, cy + dy
                        x0, y0 = math.floor(x), math.floor(y)
                        wx, wy = x - x0, y - y0
                        value = sum(
                            (wx if bx else 1 - wx)
                            * (wy if by else 1 - wy)
                            * pooled_corr(level, qy, qx, y0 + by, x0 + bx)
                            for bx in (0, 1)
                            for by in (0, 1)
                        )
                        out[level * side * side + j * side + i, qy, qx] = value
    return out.unsqueeze(0)


@pytest.mark.parametrize("block", [AllPairsCorrelation, OnDemandCorrelation])
@pytest.mark.parametrize("fractional", [False, True])
def test_correlation_lookup_matches_brute_force(block, fractional):
    torch.manual_seed(1)
    f_query, f_target = torch.randn(1, 5, 4, 6), torch.randn(1, 5, 4, 6)
    coords = _random_coords(1, 4, 6, margin=2, seed=2)
    if not fractional:
        coords = coords.round()
    got = block(f_query, f_target, levels=2, radius=1)(coords)
    expected = _reference_lookup(f_query, f_target, coords, levels=2, radius=1)
    torch.testing.assert_close(got.double(), expected, atol=1e-5, rtol=0)


def test_bilinear_sample_matches_raft_align_corners_mapping():
    torch.manual_seed(3)
    volume = torch.randn(3, 2, 5, 7)
    coords = _random_coords(3, 4, 4, margin=2, seed=4).permute(0, 2, 3, 1) * torch.tensor([7 / 4, 5 / 4])
    grid = torch.stack((2 * coords[..., 0] / (7 - 1) - 1, 2 * coords[..., 1] / (5 - 1) - 1), dim=-1)
    raft = F.grid_sample(volume, grid, align_corners=True)
    torch.testing.assert_close(bilinear_sample(volume, coords), raft, atol=1e-5, rtol=0)


@pytest.mark.parametrize("chunk_size", [7, 1024])
def test_on_demand_equals_all_pairs_values_and_gradients(chunk_size):
    torch.manual_seed(5)
    f_query = torch.randn(2, 16, 8, 12, requires_grad=True)
    f_target = torch.randn(2, 16, 8, 12, requires_grad=True)
    coords = _random_coords(2, 8, 12, margin=8, seed=6)  # includes far out-of-range matches
    dense = AllPairsCorrelation(f_query, f_target, levels=4, radius=3)(coords)
    lazy = OnDemandCorrelation(f_query, f_target, levels=4, radius=3, chunk_size=chunk_size)(coords)
    torch.testing.assert_close(lazy, dense, atol=1e-5, rtol=0)
    assert dense.abs().max() > 0.5 and (dense == 0).any()  # real values and zero padding
    weights = torch.randn_like(dense)
    grads_dense = torch.autograd.grad((dense * weights).sum(), (f_query, f_target))
    grads_lazy = torch.autograd.grad((lazy * weights).sum(), (f_query, f_target))
    for g_lazy, g_dense in zip(grads_lazy, grads_dense):
        torch.testing.assert_close(g_lazy, g_dense, atol=1e-4, rtol=1e-4)


def test_on_demand_backward_passes_gradcheck():
    generator = torch.Generator().manual_seed(7)
    query = torch.randn(2, 6, 3, dtype=torch.float64, generator=generator, requires_grad=True)
    table = torch.randn(2, 12, 3, dtype=torch.float64, generator=generator, requires_grad=True)
    coords = torch.rand(2, 6, 2, dtype=torch.float64, generator=generator) * 6 - 1.5
    assert torch.autograd.gradcheck(
        lambda q, t: _ChunkedWindowCorrelation.apply(q, t, coords, (3, 4), 1, 4), (query, table)
    )


def test_network_on_demand_equals_all_pairs():
    image, depth = _inputs()
    dense_net, lazy_net = _net("all_pairs"), _net("on_demand", corr_chunk_size=50)
    lazy_net.load_state_dict(dense_net.state_dict())
    dense_flows, dense_sigmas = dense_net(image, depth)
    lazy_flows, lazy_sigmas = lazy_net(image, depth)
    for a, b in zip(dense_flows + dense_sigmas, lazy_flows + lazy_sigmas):
        torch.testing.assert_close(b, a, atol=1e-5, rtol=1e-5)
    dense_flows[-1].abs().sum().backward()
    lazy_flows[-1].abs().sum().backward()
    for (name, p_dense), p_lazy in zip(dense_net.named_parameters(), lazy_net.parameters()):
        if p_dense.grad is None:  # the uncertainty head: no gradient from a flow loss
            assert p_lazy.grad is None, name
            continue
        # float32 sums in a different order: compare the whole gradient, relatively.
        error = (p_lazy.grad - p_dense.grad).norm() / p_dense.grad.norm()
        assert error < 1e-4, f"{name}: relative gradient difference {error:.2e}"


# --- convex upsampling -----------------------------------------------------------------


def _bilinear_mask(factor, height, width):
    """Mask logits whose softmax weights are bilinear interpolation weights (pixel centres)."""
    offsets = (torch.arange(factor, dtype=torch.float64) + 0.5) / factor - 0.5
    weights_1d = torch.stack((offsets.clamp(max=0).neg(), 1 - offsets.abs(), offsets.clamp(min=0)))
    weights = weights_1d[:, None, :, None] * weights_1d[None, :, None, :]  # (3, 3, f, f)
    logits = torch.where(weights > 0, weights.log(), torch.full_like(weights, -1e4))
    return logits.reshape(9 * factor * factor, 1, 1).expand(-1, height, width).unsqueeze(0).float()


def test_convex_upsampling_of_constant_is_constant_for_any_mask():
    torch.manual_seed(8)
    field = torch.tensor([1.5, -0.25]).view(1, 2, 1, 1).expand(2, 2, 5, 7)
    mask = 10 * torch.randn(2, 9 * 64, 5, 7)
    up = convex_upsample(8 * field, mask, 8)
    torch.testing.assert_close(up, (8 * field[:, :, :1, :1]).expand(2, 2, 40, 56))


def test_convex_upsampling_with_bilinear_mask_equals_bilinear_interpolation():
    torch.manual_seed(9)
    field = torch.randn(2, 2, 5, 7)
    up = convex_upsample(field, _bilinear_mask(8, 5, 7).expand(2, -1, -1, -1), 8)
    expected = F.interpolate(field, scale_factor=8, mode="bilinear", align_corners=False)
    torch.testing.assert_close(up, expected, atol=1e-5, rtol=0)
    # A linear field is reproduced exactly: 8 * (a x + b y + c) at fine pixel centres.
    ys, xs = torch.meshgrid(torch.arange(5.0), torch.arange(7.0), indexing="ij")
    linear = (0.3 * xs - 0.7 * ys + 2.0).view(1, 1, 5, 7)
    up = convex_upsample(8 * linear, _bilinear_mask(8, 5, 7), 8)
    fine_y, fine_x = torch.meshgrid(
        (torch.arange(40.0) + 0.5) / 8 - 0.5, (torch.arange(56.0) + 0.5) / 8 - 0.5, indexing="ij"
    )
    exact = 8 * (0.3 * fine_x - 0.7 * fine_y + 2.0)
    torch.testing.assert_close(up[0, 0, 4:-4, 4:-4], exact[4:-4, 4:-4], atol=1e-4, rtol=0)


# --- encoders --------------------------------------------------------------------------


def test_encoders_stride_channels_and_separate_weights():
    net = DXQNet(size="paper")
    image, depth = _inputs(2, 64, 96)
    assert net.rgb_encoder(image).shape == (2, 128, 8, 12)
    assert net.depth_encoder(depth).shape == (2, 128, 8, 12)
    assert net.context_encoder(torch.cat((depth, image), 1)).shape == (2, 256, 8, 12)
    with torch.no_grad():
        depth_before, rgb_before = net.depth_encoder(depth), net.rgb_encoder(image)
        for p in net.rgb_encoder.parameters():
            p.add_(0.1)
        torch.testing.assert_close(net.depth_encoder(depth), depth_before, rtol=0, atol=0)
        assert (net.rgb_encoder(image) - rgb_before).abs().max() > 1e-3
    assert net.rgb_encoder.stem[0].weight.data_ptr() != net.depth_encoder.stem[0].weight.data_ptr()


def test_encoder_kaiming_initialisation():
    torch.manual_seed(10)
    encoder = Encoder(3, 128)
    convs = [m for m in encoder.modules() if isinstance(m, torch.nn.Conv2d) and m.weight.numel() >= 4096]
    assert len(convs) >= 12
    for conv in convs:
        fan_out = conv.out_channels * conv.kernel_size[0] * conv.kernel_size[1]
        assert conv.weight.std().item() == pytest.approx(math.sqrt(2 / fan_out), rel=0.1)
        assert conv.weight.mean().abs().item() < 0.1 * math.sqrt(2 / fan_out)
        assert conv.bias is None or (conv.bias == 0).all()
    assert encoder.stem[0].bias is None and (encoder.head.bias == 0).all()


# --- gradients -------------------------------------------------------------------------


def _grad_norm(module):
    return sum(p.grad.abs().sum().item() for p in module.parameters() if p.grad is not None)


def test_gradients_reach_every_part():
    net = _net()
    image, depth = _inputs()
    flows, sigmas = net(image, depth)
    target = torch.ones_like(flows[-1])
    ((flows[-1] - target).abs().mean()).backward(retain_graph=True)
    parts = {
        "rgb encoder": net.rgb_encoder,
        "depth encoder": net.depth_encoder,
        "context encoder": net.context_encoder,
        "motion encoder": net.update_block.motion_encoder,
        "gru": net.update_block.gru,
        "flow head": net.update_block.flow_head,
        "mask head": net.update_block.mask_head,
    }
    for name, module in parts.items():
        assert _grad_norm(module) > 0, f"no gradient reaches the {name}"
    # The uncertainty only feeds later steps through its detached state: no gradient from flow.
    assert _grad_norm(net.update_block.uncertainty_head) == 0
    nll = ((flows[-1] - target).abs() / sigmas[-1] + sigmas[-1].log()).mean()
    nll.backward()
    assert _grad_norm(net.update_block.uncertainty_head) > 0


def test_state_is_detached_between_iterations():
    """A loss on step 2 reaches step 1 only through the GRU's hidden state."""
    net = _net()
    outputs = []

    def keep(module, args, out):
        for tensor in out:
            tensor.retain_grad()
        outputs.append(out)

    net.update_block.register_forward_hook(keep)
    image, depth = _inputs()
    flows, sigmas = net(image, depth, iterations=2)
    (flows[1].abs().sum() + sigmas[1].sum()).backward()
    hidden_1, delta_flow_1, delta_log_sigma_1, mask_1 = outputs[0]
    assert hidden_1.grad is not None and hidden_1.grad.abs().sum() > 0
    for tensor in (delta_flow_1, delta_log_sigma_1, mask_1):
        assert tensor.grad is None or (tensor.grad == 0).all()
    assert outputs[1][1].grad.abs().sum() > 0  # step 2's own increment does get a gradient


# --- learning --------------------------------------------------------------------------


def test_small_network_overfits_a_constant_flow():
    net = _net(seed=0)
    optimizer = torch.optim.Adam(net.parameters(), lr=1e-3)
    image, depth = _inputs(1, seed=3)
    target = torch.tensor([2.5, -1.5]).view(1, 2, 1, 1)
    losses = []
    for _ in range(60):
        flows, _ = net(image, depth)
        loss = sum(0.8 ** (len(flows) - 1 - i) * (f - target).abs().mean() for i, f in enumerate(flows))
        optimizer.zero_grad()
        loss.backward()
        optimizer.step()
        losses.append(loss.item())
    assert losses[-1] < 0.2 * losses[0], losses[::10]


def test_mirrored_encoder_init_gives_equal_features_for_equal_inputs():
    """encoder_init="mirrored": the depth encoder starts as the RGB encoder (weights still separate)."""
    torch.manual_seed(0)
    net = DXQNet("small", iterations=1, encoder_init="mirrored")
    grey = torch.rand(1, 1, 64, 128)
    # equal up to float32 rounding of the summed first-layer filters
    torch.testing.assert_close(
        net.depth_encoder(grey), net.rgb_encoder(grey.expand(-1, 3, -1, -1)), atol=1e-4, rtol=1e-3
    )
    other = DXQNet("small", iterations=1)
    assert (other.depth_encoder(grey) - other.rgb_encoder(grey.expand(-1, 3, -1, -1))).abs().max() > 0.1
    assert net.depth_encoder.head.weight.data_ptr() != net.rgb_encoder.head.weight.data_ptr()
    with pytest.raises(ValueError, match="encoder_init"):
        DXQNet("small", encoder_init="shared")


def test_depth_dilation_is_a_nearest_surface_max_filter_before_the_encoders():
    torch.manual_seed(0)
    net = DXQNet(size="small", iterations=1, depth_dilation=3)
    seen = {}
    net.depth_encoder.register_forward_pre_hook(lambda _m, args: seen.update(depth=args[0].clone()))
    net.context_encoder.register_forward_pre_hook(lambda _m, args: seen.update(context=args[0].clone()))
    H, W = 64, 72
    depth = torch.zeros(1, 1, H, W)
    depth[0, 0, 5, 5] = 0.5  # near point
    depth[0, 0, 5, 6] = 0.1  # farther neighbour: its 3x3 window overlaps the near one's
    depth[0, 0, 0, W - 1] = 0.2  # corner: the window is clipped at the border
    net(torch.rand(1, 3, H, W), depth)
    # brute-force reference: the largest inverse depth in each 3x3 window (0 outside the image)
    expected = torch.zeros(H, W)
    for r in range(H):
        for c in range(W):
            expected[r, c] = depth[0, 0, max(r - 1, 0) : r + 2, max(c - 1, 0) : c + 2].max()
    scale = net.normalize_inputs(torch.zeros(1, 3, 1, 1), torch.ones(1, 1, 1, 1))[1].item()
    torch.testing.assert_close(seen["depth"][0, 0], expected * scale)
    torch.testing.assert_close(seen["context"][0, 0], expected * scale)  # first channel is depth
    assert (expected > 0).sum() == 12 + 4 and expected[5, 7] == 0.1 and expected[5, 6] == 0.5


def test_depth_dilation_must_be_an_odd_size():
    for bad in (0, 2, -1):
        with pytest.raises(ValueError, match="depth_dilation"):
            DXQNet(size="small", depth_dilation=bad)


def test_depth_only_context_lets_the_image_in_through_the_correlation_alone():
    from dxq_lightning.training.module import DXQNetModule

    torch.manual_seed(0)
    depth = torch.rand(1, 1, 64, 72) * (torch.rand(1, 1, 64, 72) > 0.7)
    image_a, image_b = torch.rand(1, 3, 64, 72), torch.rand(1, 3, 64, 72)
    for context_input in ("depth_rgb", "depth"):
        net = DXQNet(size="small", iterations=2, context_input=context_input).eval()
        assert net.context_encoder.in_channels == (4 if context_input == "depth_rgb" else 1)
        # an RGB encoder blind to its input makes the correlation the same for any image
        with torch.no_grad():
            net.rgb_encoder.head.weight.zero_()
            flow_a = net(image_a, depth)[0][-1]
            flow_b = net(image_b, depth)[0][-1]
        if context_input == "depth":
            torch.testing.assert_close(flow_a, flow_b)
        else:
            assert (flow_a - flow_b).abs().max() > 1e-4
    module = DXQNetModule.from_hparams(dict(size="small", iterations=1, context_input="depth"))
    assert module.net.context_input == "depth" and module.hparams.network["context_input"] == "depth"
    with pytest.raises(ValueError, match="context_input"):
        DXQNet(size="small", context_input="rgb")


def test_cached_rgb_features_give_the_same_numbers():
    """Refinement passes hand the first pass's RGB features back in: with another depth image the
    outputs are exactly those of encoding the image again (eval and no-grad, as in inference)."""
    image, depth = _inputs()
    _, other_depth = _inputs(seed=1)
    net = _net().eval()
    with torch.no_grad():
        _, _, (_, f_rgb) = net(image, depth, return_features=True)
        flows, sigmas = net(image, other_depth)
        cached_flows, cached_sigmas = net(image, other_depth, rgb_features=f_rgb)
    assert torch.equal(flows[-1], cached_flows[-1]) and torch.equal(sigmas[-1], cached_sigmas[-1])

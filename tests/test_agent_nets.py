"""Networks of the world model: shapes, KL balancing, lambda-returns, straight-through samples."""
import math

import numpy as np
import pytest
import torch
import torch.nn.functional as F

from dreamer_peac.backbones.dreamer.behavior import lambda_return
from dreamer_peac.config import load_config
from dreamer_peac.backbones.dreamer.nets import (ConvDecoder, ConvEncoder, TruncNormal, kl_balanced, onehot_st_sample,
                                                unit_normal_nll)
from dreamer_peac.backbones.dreamer.nets.dists import _LOG_SQRT_2PI
from dreamer_peac.backbones.dreamer.nets.encoder import preprocess_image
from dreamer_peac.backbones.dreamer.world_model import WorldModel


def _batch(B, T, A, reward=True):
    g = torch.Generator().manual_seed(0)
    b = dict(image=torch.randint(0, 256, (B, T, 3, 64, 64), dtype=torch.uint8, generator=g),
             action=torch.rand(B, T, A, generator=g) * 2 - 1, is_first=torch.zeros(B, T, dtype=torch.bool),
             embodiment_id=torch.zeros(B, T, dtype=torch.long))
    b["is_first"][:, 0] = True
    if reward:
        b["reward"] = torch.rand(B, T, generator=g)
    return b


@pytest.mark.parametrize("preset", ["small", "paper"])
def test_world_model_shapes(preset):
    cfg = load_config([f"preset={preset}"])
    wm = WorldModel(cfg, {"image": ((3, 64, 64), np.uint8)}, 6)
    r = cfg.model.rssm
    B, T = 2, 3
    with torch.no_grad():
        loss, post, _ = wm.loss(_batch(B, T, 6), cfg.model.grad_heads)
        recon = wm.decode(post["feat"].flatten(0, 1))
    assert wm.encoder.out_dim == (1536 if preset == "paper" else 8 * 8 * 4)
    assert post["feat"].shape == (B, T, r.stoch * r.classes + r.deter)
    assert post["deter"].shape == (B, T, r.deter)
    assert post["stoch"].shape == (B, T, r.stoch, r.classes)
    assert post["prior_logits"].shape == post["post_logits"].shape == (B, T, r.stoch, r.classes)
    assert torch.all(post["stoch"].sum(-1) == 1)
    assert recon.shape == (B * T, 3, 64, 64)
    assert loss.dim() == 0 and torch.isfinite(loss)
    if preset == "paper":
        assert wm.feat_dim == 1224


def test_state_obs_world_model():
    cfg = load_config(["preset=small", "model.obs=state"])
    wm = WorldModel(cfg, {"state": ((24,), np.float32)}, 6)
    b = _batch(2, 5, 6)
    b["state"] = torch.randn(2, 5, 24)
    loss, post, m = wm.loss(b, ["decoder", "reward"])
    loss.backward()
    assert post["feat"].shape == (2, 5, wm.feat_dim) and torch.isfinite(loss)


def test_decoder_first_layer_is_the_transposed_conv():
    dec = ConvDecoder(20, depth=4)
    f = torch.randn(3, 20)
    ref = dec.net(dec.embed(f)[:, :, None, None])
    assert torch.allclose(dec(f), ref, atol=1e-5)
    assert dec(f).shape == (3, 3, 64, 64)


def test_encoder_matches_plain_convs():
    enc = ConvEncoder(depth=4)
    x = torch.rand(3, 3, 64, 64) - 0.5
    assert torch.allclose(enc(x), enc.net(x).flatten(1), atol=1e-5)


def test_kl_balancing_against_hand_computation():
    torch.manual_seed(0)
    post = torch.randn(4, 3, 2, 5, requires_grad=True)   # B=4, T=3, S=2, C=5
    prior = torch.randn(4, 3, 2, 5, requires_grad=True)
    loss, kl = kl_balanced(post, prior, balance=0.8, free=0.0)
    p, q = post.softmax(-1), prior.softmax(-1)
    hand = (p * (p.log() - q.log())).sum((-2, -1))             # KL summed over latents, (B,T)
    assert torch.allclose(kl, hand, atol=1e-5)
    assert torch.allclose(loss, hand.mean(), atol=1e-5)        # both terms have the same value
    # gradients: 0.2 of the KL gradient reaches the posterior, 0.8 the prior
    g_post, g_prior = torch.autograd.grad(loss, [post, prior])
    g_post_full, g_prior_full = torch.autograd.grad(hand.mean(), [post, prior])
    assert torch.allclose(g_post, 0.2 * g_post_full, atol=1e-6)
    assert torch.allclose(g_prior, 0.8 * g_prior_full, atol=1e-6)
    # free nats: clamp of the averaged KL at 1.0 removes the gradient when below
    small = torch.zeros(4, 3, 2, 5, requires_grad=True)
    loss2, _ = kl_balanced(small, small.detach() + 0.01 * torch.randn(4, 3, 2, 5), 0.8, 1.0)
    assert loss2.item() == pytest.approx(1.0)


def test_lambda_return_hand_worked():
    # H=2, N=1, lam=0.5, gamma=0.9; r=[1,2], V=[10,20], bootstrap V_2=30
    r = torch.tensor([[1.0], [2.0]]); v = torch.tensor([[10.0], [20.0]]); d = torch.full((2, 1), 0.9)
    out = lambda_return(r, v, d, torch.tensor([30.0]), lam=0.5)
    R1 = 2 + 0.9 * 30                                  # = 29.0 (last step bootstraps fully)
    R0 = 1 + 0.9 * (0.5 * 20 + 0.5 * R1)               # = 1 + 0.9 * 24.5 = 23.05
    assert torch.allclose(out, torch.tensor([[R0], [R1]]))
    # lam = 1: discounted Monte-Carlo return with bootstrap
    out1 = lambda_return(r, v, d, torch.tensor([30.0]), lam=1.0)
    assert out1[0, 0].item() == pytest.approx(1 + 0.9 * 2 + 0.81 * 30)


def test_straight_through_sample_has_gradient():
    logits = torch.randn(6, 4, 8, requires_grad=True)
    s = onehot_st_sample(logits)
    assert torch.allclose(s.detach().sum(-1), torch.ones(6, 4))
    assert set(s.detach().unique().tolist()) <= {0.0, 1.0}
    (s * torch.randn_like(s)).sum().backward()
    assert logits.grad is not None and logits.grad.abs().sum() > 0


def test_onehot_sample_frequencies():
    logits = torch.log(torch.tensor([0.1, 0.2, 0.7])).expand(20000, 3)
    freq = onehot_st_sample(logits).detach().mean(0)
    assert torch.allclose(freq, torch.tensor([0.1, 0.2, 0.7]), atol=0.02)


def test_trunc_normal():
    loc = torch.tensor([[0.9, -0.5, 0.0]], requires_grad=True).expand(50000, 3)
    scale = torch.tensor([0.5, 1.0, 2.0]).expand(50000, 3)
    d = TruncNormal(loc, scale)
    x = d.rsample()
    assert x.min() >= -1 and x.max() <= 1
    x.sum().backward()                                       # reparameterised
    # entropy by Monte Carlo: -E[log p]
    mc = -d.log_prob(x.detach()).mean()
    assert d.entropy()[0].item() == pytest.approx(mc.item(), abs=0.03)
    # density integrates to one on [-1, 1] (1-D check)
    grid = torch.linspace(-1, 1, 20001)[:, None]
    d1 = TruncNormal(torch.full_like(grid, 0.3), torch.full_like(grid, 0.4))
    integral = d1.log_prob(grid).exp().mean() * 2
    assert integral.item() == pytest.approx(1.0, abs=1e-3)


@pytest.mark.parametrize("shape,event,channels_last", [((6, 3, 8, 8), 3, True), ((6, 3, 8, 8), 3, False),
                                                       ((2, 5, 3, 7, 9), 3, False), ((4, 5, 11), 1, False)])
@pytest.mark.parametrize("target_grad", [False, True])
def test_unit_normal_nll_gradient_is_autograds_bit_for_bit(shape, event, channels_last, target_grad):
    """The event NLL's own backward (-(g d), in the layout of d) equals autograd's chain through the same
    forward exactly, for a non-uniform incoming gradient; a channels_last mean gets a channels_last
    gradient; the forward is -log N(target; mean, 1) summed over the event."""
    torch.manual_seed(len(shape) + event)
    fmt = torch.channels_last if channels_last else torch.contiguous_format
    mean0 = torch.randn(shape).contiguous(memory_format=fmt)
    target0 = (torch.rand(shape) - 0.5).contiguous(memory_format=fmt)
    weight = torch.rand(shape[:-event])
    dims = tuple(range(-event, 0))

    def run(nll):
        mean, target = mean0.clone().requires_grad_(), target0.clone().requires_grad_(target_grad)
        out = nll(mean, target)
        (out * weight).sum().backward()
        return out.detach(), mean.grad, target.grad

    ref = run(lambda m, t: (0.5 * (t - m).square() + _LOG_SQRT_2PI).sum(dims))
    ours = run(lambda m, t: unit_normal_nll(m, t, event))
    for a, b in zip(ref, ours):
        assert (a is None and b is None) or torch.equal(a, b)
    assert ours[1].is_contiguous(memory_format=fmt)
    normal = torch.distributions.Normal(mean0.double(), 1.0)
    torch.testing.assert_close(ours[0].double(), -normal.log_prob(target0.double()).sum(dims), rtol=1e-5, atol=1e-5)


def test_preprocess_image_values_and_a_float_input_left_as_it_is():
    frames = torch.randint(0, 256, (4, 3, 8, 8), dtype=torch.uint8)
    assert torch.equal(preprocess_image(frames), frames.float() / 255.0 - 0.5)
    assert preprocess_image(frames).min() >= -0.5 and preprocess_image(frames).max() <= 0.5
    floats = frames.float()
    kept = floats.clone()
    assert torch.equal(preprocess_image(floats), kept / 255.0 - 0.5)
    assert torch.equal(floats, kept)                  # the in-place form only touches its own copy

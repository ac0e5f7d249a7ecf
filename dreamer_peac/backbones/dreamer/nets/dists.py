"""Distributions used by the world model and the actor (pure torch, no state)."""
from __future__ import annotations

import math

import torch
import torch.nn.functional as F

Tensor = torch.Tensor
_LOG_SQRT_2PI = 0.5 * math.log(2 * math.pi)


def unit_normal_nll(mean: Tensor, target: Tensor, event_dims: int) -> Tensor:
    """-log N(target; mean, 1), summed over the last `event_dims` dims. Returns the batch shape.

    The sum reads the elements in memory order: a channels_last image (N,3,64,64) is reduced where it lies,
    with no NCHW copy (on a contiguous tensor this is the flattened sum; channels_last adds the 12,288 pixels
    in HWC order, which rounds otherwise: fp32, ~1e-7 relative). With equal shapes and an event, the
    gradient is `_EventNLL`'s, the same numbers as autograd's chain, in the layout of `mean`."""
    if event_dims and mean.shape == target.shape and torch.is_grad_enabled() and (
            mean.requires_grad or target.requires_grad):
        return _EventNLL.apply(mean, target, event_dims)
    nll = 0.5 * (target - mean).square() + _LOG_SQRT_2PI
    return nll.sum(tuple(range(-event_dims, 0))) if event_dims else nll


class _EventNLL(torch.autograd.Function):
    """sum over the last k dims of 0.5 (target - mean)^2 + log sqrt(2 pi), mean and target of one shape.

    Backward, with d = target - mean and g the incoming gradient (batch shape, broadcast over the event):
        d nll / d mean = -(g d),   d nll / d target = g d.
    Autograd's chain through the same forward computes ((g * 0.5) * (2 d)) then a negation: scaling by 0.5
    and by 2 is exact in floating point, so the two agree bit for bit (tests/test_agent_nets.py). Autograd's
    chain broadcasts g over the event with stride 0, so its products come out NCHW while d is
    channels_last; the mixed layouts then run every later backward op (the decoder's last ELU, the
    subtraction) on strided loops, ~10% of a cpu-preset update. Here g d takes the layout of d."""

    @staticmethod
    def forward(ctx, mean: Tensor, target: Tensor, event_dims: int) -> Tensor:
        d = target - mean                                     # (..., *event), the layout of the inputs
        ctx.save_for_backward(d)
        ctx.event_dims = event_dims
        return (0.5 * d.square() + _LOG_SQRT_2PI).sum(tuple(range(-event_dims, 0)))

    @staticmethod
    def backward(ctx, g: Tensor):
        (d,) = ctx.saved_tensors
        g = g.reshape(g.shape + (1,) * ctx.event_dims)        # (..., 1, ...): broadcast over the event
        # -(g d) = (-g) d exactly (rounding is symmetric in sign): the negation on the batch-shaped g
        grad_mean = d * g.neg() if ctx.needs_input_grad[0] else None
        grad_target = d * g if ctx.needs_input_grad[1] else None
        return grad_mean, grad_target, None


def onehot_st_sample(logits: Tensor) -> Tensor:
    """One-hot sample of a categorical per row of the last dim, with straight-through gradients:
    sample + probs - sg(probs) (DreamerV2 OneHotDist). logits (..., C) -> (..., C)."""
    logits = logits.float()
    probs = logits.softmax(-1)
    # Inverse-CDF sampling: one uniform per latent, index = #{classes whose cumulative prob < u}. An exact
    # categorical sample needing C times fewer random numbers than Gumbel-max (multinomial is slow on CPU).
    u = torch.rand(probs.shape[:-1] + (1,), device=probs.device)
    index = (probs.detach().cumsum(-1) < u).sum(-1).clamp_(max=probs.shape[-1] - 1)
    sample = F.one_hot(index, probs.shape[-1]).to(probs.dtype)
    return sample + (probs - probs.detach())          # value exactly one-hot, gradient of probs


def onehot_mode(logits: Tensor) -> Tensor:
    return F.one_hot(logits.argmax(-1), logits.shape[-1]).to(logits.dtype)


def categorical_kl(lhs_logits: Tensor, rhs_logits: Tensor) -> Tensor:
    """KL(lhs || rhs) of independent categoricals (..., S, C), summed over the S latents -> (...)."""
    lhs_logp = lhs_logits.float().log_softmax(-1)
    rhs_logp = rhs_logits.float().log_softmax(-1)
    return (lhs_logp.exp() * (lhs_logp - rhs_logp)).sum((-2, -1))


def kl_balanced(post_logits: Tensor, prior_logits: Tensor, balance: float, free: float):
    """DreamerV2 KL balancing with free nats averaged over the batch (forward=False, free_avg):
        (1-balance) * max(mean KL(post || sg(prior)), free) + balance * max(mean KL(sg(post) || prior), free)
    Returns (loss 0-d, per-step KL(post || prior) with gradient, shape (B,T))."""
    kl_lhs = categorical_kl(post_logits, prior_logits.detach())
    kl_rhs = categorical_kl(post_logits.detach(), prior_logits)
    loss = (1 - balance) * kl_lhs.mean().clamp(min=free) + balance * kl_rhs.mean().clamp(min=free)
    return loss, kl_lhs


class ClampedNormal:
    """The official actor distribution (model.actor_dist=clamped_normal, the default).

    mastering-urlb utils.py:128 `TruncatedNormal` (used by CEURL DMC_image/agent/dreamer_utils.py:601) is
    despite its name a plain Normal(loc, scale) whose SAMPLE is clamped to [-1 + 1e-6, 1 - 1e-6] with a
    straight-through gradient:
        a = clamp(loc + scale * eps) + (x - sg(x)),  x = loc + scale * eps,  eps ~ N(0, 1)
    log_prob and entropy are those of the untruncated Normal (summed over the action dim):
        H = sum_a 0.5 * log(2 pi e) + log(scale_a)
    so the entropy bonus pulls on sigma with d H / d log sigma = 1 per dim, however wide sigma is.
    The eval action is the mean `loc` (dreamer.py:49 `actor.mean`).
    """

    def __init__(self, loc: Tensor, scale: Tensor, low: float = -1.0, high: float = 1.0):
        self.loc, self.scale, self.low, self.high = loc, scale, low, high

    def rsample(self) -> Tensor:
        eps = 1e-6
        x = self.loc + self.scale * torch.randn_like(self.loc)
        clipped = x.clamp(self.low + eps, self.high - eps)
        return x + (clipped - x).detach()

    def mode(self) -> Tensor:
        return self.loc

    def log_prob(self, x: Tensor) -> Tensor:
        """Summed over the action dim -> (...)."""
        z = (x - self.loc) / self.scale
        return (-0.5 * z * z - self.scale.log() - _LOG_SQRT_2PI).sum(-1)

    def entropy(self) -> Tensor:
        """Summed over the action dim -> (...)."""
        return (_LOG_SQRT_2PI + 0.5 + self.scale.log()).sum(-1)


class TruncNormal:
    """model.actor_dist=trunc_normal (an option, not the official behaviour). Normal(loc, scale) truncated to [-1, 1] with reparameterised samples (inverse-CDF method).

    DreamerV2's actor: loc = tanh(x_mean), scale = 2 * sigmoid(x_std / 2) + min_std. Samples are clipped
    to [-1 + 1e-6, 1 - 1e-6] with a straight-through gradient (as DreamerV2's SafeTruncatedNormal).
    """

    def __init__(self, loc: Tensor, scale: Tensor, low: float = -1.0, high: float = 1.0):
        self.loc, self.scale, self.low, self.high = loc, scale, low, high
        normal = torch.distributions.Normal(torch.zeros_like(loc), torch.ones_like(loc))
        self._normal = normal
        self.alpha = (low - loc) / scale
        self.beta = (high - loc) / scale
        self.cdf_a = normal.cdf(self.alpha)
        self.cdf_b = normal.cdf(self.beta)
        self.z = (self.cdf_b - self.cdf_a).clamp(min=1e-8)

    def rsample(self) -> Tensor:
        eps = 1e-6
        u = torch.rand_like(self.loc)
        p = (self.cdf_a + u * self.z).clamp(eps, 1 - eps)
        x = self.loc + self.scale * math.sqrt(2) * torch.erfinv(2 * p - 1)
        clipped = x.clamp(self.low + eps, self.high - eps)
        return x + (clipped - x).detach()

    def mode(self) -> Tensor:
        return self.loc.clamp(self.low, self.high)

    def log_prob(self, x: Tensor) -> Tensor:
        """Summed over the action dim -> (...)."""
        logp = self._normal.log_prob((x - self.loc) / self.scale) - self.scale.log() - self.z.log()
        return logp.sum(-1)

    def entropy(self) -> Tensor:
        """Summed over the action dim -> (...). H = log(sqrt(2 pi e) sigma Z) + (a phi(a) - b phi(b)) / 2Z."""
        pdf = lambda v: torch.exp(-0.5 * v * v) / math.sqrt(2 * math.pi)
        ent = (_LOG_SQRT_2PI + 0.5 + self.scale.log() + self.z.log()
               + (self.alpha * pdf(self.alpha) - self.beta * pdf(self.beta)) / (2 * self.z))
        return ent.sum(-1)

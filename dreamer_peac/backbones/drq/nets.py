"""The pixel parts of DrQ (facts: RL-ViGen algos/drq.py; robosuite-drq-facts.md sections 1.2-1.5).

Shapes (dreamer_peac/SHAPES.md, model-free table): B batch, k frames per stack (3k channels), P frame side,
R the encoder's output size, A action dims, W width (ddpg.hidden).

    Encoder:  uint8-valued (B,3k,P,P) -> x / 255 - 0.5 -> 4 x [Conv 3x3, ReLU], strides 2,1,1,1, no padding,
              `conv_channels` each -> flatten (B,R), R = ch * s^2 with s = (P - 3) // 2 + 1 - 6 (84 -> 35,
              R = 39200; RL-ViGen hard-codes that 84x84 size, drq.py:53). No projection: the critic's trunk
              holds the only Linear -> LayerNorm -> tanh (to drq.feature_dim).
    Actor:    (B,R) -> MLP [Linear R->W, ReLU] x layers -> Linear W->2A -> (mu, log_std);
              log_std = lo + (hi - lo) (tanh(log_std) + 1) / 2 ; the policy is tanh(Normal(mu, exp(log_std)))
              (no LayerNorm trunk: the actor reads the raw conv features, drq.py:131-156); its mean is tanh(mu).
    Shift:    replicate-pad by `pad`, then crop P x P at an integer offset (dx, dy) in [0, 2 pad] drawn per
              sample; the same offset for every channel of a sample (drq.py:14-45, there with grid_sample,
              which at integer offsets reads the same pixels).
Init: Linear orthogonal (gain 1), Conv orthogonal (gain calculate_gain('relu')), zero biases (utils.py:52-61).
"""
from __future__ import annotations

from typing import Optional

import torch
import torch.nn.functional as F
from torch import nn
from torch.distributions import Normal, TanhTransform, TransformedDistribution

from ..ddpg.nets import mlp
from ..dreamer.nets.heads import orthogonal_init

Tensor = torch.Tensor


def conv_out(size: int) -> int:
    """The side of the encoder's last feature map for an S x S input (84 -> 35)."""
    side = (size - 3) // 2 + 1 - 6
    if side < 1:
        raise ValueError(f"a {size}x{size} frame is too small for the DrQ encoder (needs >= 16)")
    return side


class Encoder(nn.Module):
    def __init__(self, channels: int, size: int, width: int = 32):
        super().__init__()
        self.convnet = nn.Sequential(nn.Conv2d(channels, width, 3, stride=2), nn.ReLU(),
                                     nn.Conv2d(width, width, 3, stride=1), nn.ReLU(),
                                     nn.Conv2d(width, width, 3, stride=1), nn.ReLU(),
                                     nn.Conv2d(width, width, 3, stride=1), nn.ReLU())
        self.repr_dim = width * conv_out(size) ** 2
        orthogonal_init(self)

    def forward(self, obs: Tensor) -> Tensor:
        """obs (B,3k,P,P) with values in [0, 255] (uint8 or float) -> (B,R)."""
        h = self.convnet(obs.float() / 255.0 - 0.5)
        return h.flatten(1)


def draw_shifts(n: int, pad: int, device=None) -> Tensor:
    """(n, 2) integer offsets (dx, dy), each uniform in [0, 2 pad]."""
    return torch.randint(0, 2 * pad + 1, (n, 2), device=device)


def random_shift(x: Tensor, pad: int, shifts: Optional[Tensor] = None) -> Tensor:
    """x (B,c,P,P), any dtype (the uint8 frames) -> (B,c,P,P) of x's dtype: replicate-padded by `pad`, cropped
    at `shifts` (B,2) = (dx, dy) (drawn when None). Output pixel (i, j) of sample b is
    padded[b, :, i + dy_b, j + dx_b] = x[b, :, clamp(i + dy_b - pad), clamp(j + dx_b - pad)] (replicate
    padding is the clamp of the crop index), so one gather with clamped indices reads the frame itself;
    casting after it gives the numbers of padding and cropping the float frame."""
    n, c, h, w = x.shape
    if h != w:
        raise ValueError(f"random_shift needs square frames, got {h}x{w}")
    if pad == 0:
        return x
    if shifts is None:
        shifts = draw_shifts(n, pad, x.device)
    shifts = shifts.to(x.device)
    ar = torch.arange(h, device=x.device)
    rows = (ar[None, :] + shifts[:, 1:2] - pad).clamp_(0, h - 1)                  # (B,P)
    cols = (ar[None, :] + shifts[:, 0:1] - pad).clamp_(0, w - 1)                  # (B,P)
    index = (rows[:, :, None] * w + cols[:, None, :]).view(n, 1, h * w).expand(n, c, h * w)
    return x.reshape(n, c, h * w).gather(2, index).view(n, c, h, w)


class Actor(nn.Module):
    def __init__(self, repr_dim: int, act_dim: int, hidden: int, layers: int, log_std_min: float,
                 log_std_max: float):
        super().__init__()
        self.trunk = mlp(repr_dim, hidden, 2 * act_dim, layers=layers)
        self.log_std_min, self.log_std_max = float(log_std_min), float(log_std_max)
        orthogonal_init(self)

    def forward(self, feat: Tensor) -> TransformedDistribution:
        """feat (B,R) -> the tanh-Gaussian policy over (B,A)."""
        mu, log_std = self.trunk(feat).chunk(2, dim=-1)
        lo, hi = self.log_std_min, self.log_std_max
        log_std = lo + 0.5 * (hi - lo) * (torch.tanh(log_std) + 1)
        return squashed_normal(mu, log_std.exp())


def squashed_normal(mu: Tensor, std: Tensor) -> TransformedDistribution:
    """tanh(Normal(mu, std)): torch's TanhTransform (log|det| = 2 (log 2 - x - softplus(-2x)), the form of
    drq.py:113-116), cached so the log-prob of a sample uses its pre-tanh value."""
    return TransformedDistribution(Normal(mu, std), [TanhTransform(cache_size=1)])


def dist_mean(dist: TransformedDistribution) -> Tensor:
    """tanh(mu): the evaluation action (drq.py:122-127)."""
    return torch.tanh(dist.base_dist.loc)

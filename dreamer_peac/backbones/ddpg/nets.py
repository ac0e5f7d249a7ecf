"""Actor and critic of the state-based DDPG (facts: CEURL DMC_state agent/ddpg.py, utils.py).

Shapes (dreamer_peac/SHAPES.md): B batch, D state dims (+ the method's meta dims), A action dims,
W width (ddpg.hidden).

    Actor:  obs (B,D) -> trunk [Linear D->W, LayerNorm, tanh] -> [Linear W->W, ReLU, Linear W->A] -> tanh
            = mu (B,A); the policy is mu + std * eps with a constant std (ddpg.py:34-68; the state
            actor's trunk width is the hidden width, ddpg.py:38)
    Critic: cat(obs, action) (B,D+A) -> trunk [Linear, LayerNorm, tanh] (B,W) -> two heads
            [Linear W->W, ReLU, Linear W->1] = (Q1, Q2) (B,1) each: the double Q shares its trunk
            (ddpg.py:71-117)
Every Linear starts orthogonal (gain 1) with a zero bias; LayerNorm keeps torch's defaults
(utils.py:59-69).
"""
from __future__ import annotations

from typing import Optional, Tuple

import torch
from torch import nn

from ..dreamer.nets.heads import orthogonal_init, relu_mlp

Tensor = torch.Tensor


def mlp(inp: int, hidden: int, out: int, layers: int = 2) -> nn.Sequential:
    """`layers` hidden ReLU layers of width `hidden`, then a Linear to `out` (nets.heads.relu_mlp)."""
    return relu_mlp(inp, out, hidden, layers)


def trunk(inp: int, width: int) -> nn.Sequential:
    return nn.Sequential(nn.Linear(inp, width), nn.LayerNorm(width), nn.Tanh())


class Actor(nn.Module):
    def __init__(self, obs_dim: int, act_dim: int, hidden: int):
        super().__init__()
        self.trunk = trunk(obs_dim, hidden)
        self.policy = mlp(hidden, hidden, act_dim, layers=1)
        orthogonal_init(self)

    def forward(self, obs: Tensor) -> Tensor:
        """obs (B,D) -> mu (B,A) in (-1, 1)."""
        return torch.tanh(self.policy(self.trunk(obs)))


class Critic(nn.Module):
    """The double-Q critic of the model-free family. DDPG (feature=0): the trunk reads cat(obs, action) ->
    W and each head has `layers` = 1 hidden layer. DrQ (feature=F > 0, RL-ViGen drq.py:159-184): the trunk
    reads the obs alone -> F, each head reads cat(trunk, action) through `layers` = 2 hidden layers."""

    def __init__(self, obs_dim: int, act_dim: int, hidden: int, out: int = 1, feature: int = 0, layers: int = 1):
        super().__init__()
        self.action_in_trunk = feature <= 0
        if self.action_in_trunk:
            self.trunk, head_in = trunk(obs_dim + act_dim, hidden), hidden
        else:
            self.trunk, head_in = trunk(obs_dim, feature), feature + act_dim
        self.q1 = mlp(head_in, hidden, out, layers=layers)
        self.q2 = mlp(head_in, hidden, out, layers=layers)
        orthogonal_init(self)

    def forward(self, obs: Tensor, action: Tensor) -> Tuple[Tensor, Tensor]:
        """obs (B,D), action (B,A) -> (Q1, Q2), each (B,out)."""
        if self.action_in_trunk:
            h = self.trunk(torch.cat([obs, action], -1))
        else:
            h = torch.cat([self.trunk(obs), action], -1)
        return self.q1(h), self.q2(h)


def noisy_action(mu: Tensor, std: float, clip: Optional[float], eps: Optional[Tensor] = None) -> Tensor:
    """mu + clamp(std * eps, -clip, clip) (no clamp when clip is None), then clamped to [-1+1e-6, 1-1e-6]
    with a straight-through gradient (utils.py:128-149 TruncatedNormal.sample). `eps` (B,A) standard
    normal; drawn here when not given."""
    if eps is None:
        eps = torch.randn_like(mu)
    noise = eps * std
    if clip is not None:
        noise = noise.clamp(-clip, clip)
    x = mu + noise
    bounded = x.clamp(-1.0 + 1e-6, 1.0 - 1e-6)
    return x - x.detach() + bounded.detach()

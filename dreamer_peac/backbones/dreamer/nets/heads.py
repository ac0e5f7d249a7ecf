"""MLP heads: reward / critic / LBS (4x400 ELU), the actor and the PEAC discriminator."""
from __future__ import annotations

from typing import Type

import torch
import torch.nn.functional as F
from torch import nn

from .dists import ClampedNormal, TruncNormal

ACTOR_DISTS = {"clamped_normal": ClampedNormal, "trunc_normal": TruncNormal}


def mlp(inp: int, out: int, layers: int, units: int, act: Type[nn.Module] = nn.ELU) -> nn.Sequential:
    """`layers` hidden Linear+act layers of `units`, then Linear(units -> out)."""
    mods, dim = [], inp
    for _ in range(layers):
        mods += [nn.Linear(dim, units), act()]
        dim = units
    mods.append(nn.Linear(dim, out))
    return nn.Sequential(*mods)


def fp32_linear(x: torch.Tensor, layer: nn.Linear) -> torch.Tensor:
    """layer(x) in fp32, also under autocast: the output layer of a value or reward head. From a bf16 Linear
    a value of 50-100 comes out rounded to a multiple of 0.25-0.5 (8 significant bits), coarser than the
    differences between the lambda-returns the critic regresses."""
    with torch.autocast(device_type=x.device.type, enabled=False):
        return F.linear(x.float(), layer.weight.float(), None if layer.bias is None else layer.bias.float())


class ScalarHead(nn.Module):
    """MLP(inp -> 1): the mean of a unit-variance Normal (reward, critic, LBS). (..., inp) -> (...) float32;
    the hidden layers follow autocast, the output layer runs in fp32 (`fp32_linear`)."""

    def __init__(self, inp: int, layers: int, units: int):
        super().__init__()
        self.net = mlp(inp, 1, layers, units)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return fp32_linear(self.net[:-1](x), self.net[-1]).squeeze(-1)


class Actor(nn.Module):
    """DreamerV2 actor: MLP(inp -> 2A) -> loc = tanh(mean), std = init*sigmoid(s/2) + min, as the official
    `trunc_normal` head (CEURL dreamer_utils.py:601-605 with init_std 0 inside the sigmoid: 2*sigmoid(s/2)+0.1).
    dist: "clamped_normal" (official: a Normal with clamped straight-through samples) or "trunc_normal"
    (a true truncated normal, an option)."""

    def __init__(self, inp: int, act_dim: int, layers: int, units: int, init_std: float = 2.0,
                 min_std: float = 0.1, dist: str = "clamped_normal"):
        super().__init__()
        if dist not in ACTOR_DISTS:
            raise ValueError(f"actor dist {dist!r} is not one of {sorted(ACTOR_DISTS)}")
        self.net = mlp(inp, 2 * act_dim, layers, units)
        self.init_std, self.min_std = init_std, min_std
        self.dist_cls = ACTOR_DISTS[dist]

    def forward(self, x: torch.Tensor):
        mean, std = self.net(x).float().chunk(2, -1)
        return self.dist_cls(torch.tanh(mean), self.init_std * torch.sigmoid(std / 2) + self.min_std)


def orthogonal_init(module: nn.Module) -> nn.Module:
    """The official `utils.weight_init` (CEURL utils.py:60-69, RL-ViGen utils.py:52-61) on every layer inside
    `module`: Linear orthogonal (gain 1), Conv orthogonal with calculate_gain('relu'), zero biases. The one
    init of every model-free network and of the URL baselines' modules. -> module."""
    for m in module.modules():
        if isinstance(m, nn.Linear):
            nn.init.orthogonal_(m.weight)
        elif isinstance(m, (nn.Conv2d, nn.ConvTranspose2d)):
            nn.init.orthogonal_(m.weight, nn.init.calculate_gain("relu"))
        else:
            continue
        if m.bias is not None:
            nn.init.zeros_(m.bias)
    return module


def relu_mlp(inp: int, out: int, hidden: int, layers: int) -> nn.Sequential:
    """`layers` hidden Linear+ReLU layers of `hidden` units, then Linear(hidden -> out) (the URL / DDPG /
    DrQ MLP; layers = 0 is one Linear)."""
    mods, dim = [], inp
    for _ in range(layers):
        mods += [nn.Linear(dim, hidden), nn.ReLU()]
        dim = hidden
    mods.append(nn.Linear(dim, out))
    return nn.Sequential(*mods)


class Discriminator(nn.Module):
    """PEAC embodiment discriminator q(e | h, s): MLP F -> units -> units -> N, ReLU, orthogonal init
    (CEURL agent/peac.py:35). (..., F) -> logits."""

    def __init__(self, inp: int, num_classes: int, units: int):
        super().__init__()
        self.net = orthogonal_init(mlp(inp, num_classes, 2, units, act=nn.ReLU))

    def forward(self, feat: torch.Tensor) -> torch.Tensor:
        return self.net(feat)

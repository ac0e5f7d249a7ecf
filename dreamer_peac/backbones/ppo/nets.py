"""The PPO actor-critic: two separate MLPs and a state-independent Gaussian policy whose std is a parameter.

As the fork's `rsl_rl/modules/actor_critic.py` `ActorCritic` (github:ZiwenZhuang/parkour at 96317ac):
    actor   Linear(S, h0) act Linear(h0, h1) act ... Linear(h_last, A) [tanh]   (actor_critic.py:59-70)
    critic  Linear(S, h0) act ... Linear(h_last, 1)                            (:73-82)
    std     nn.Parameter(init_std * ones(A)), the std itself, not its log      (:88)
with PyTorch's default Linear initialisation (the fork's orthogonal init_weights is "not used", :98-101).
pi(a | s) = Normal(actor(s), std), independent per action dim: log-prob and entropy are summed over the
A dims (:119-131). The parameter names are the fork's (actor.0.weight, ..., critic.6.bias, std), so a
state dict moves either way unchanged. No observation normaliser (the fork has none; the env clips
observations at +-100 itself, legged_robot.py:100-108).

The minimum std is applied as the fork applies it: after each PPO update the std parameter is clamped
in place to >= min_std (`clip_std`, called by ppo.py:159-160), not at every use; within an update the
std may dip below it by the last update's steps.

Shapes: S obs dim, A action dim, B batch (any leading dims).
"""
from __future__ import annotations

from typing import Optional, Sequence

import torch
from torch import nn
from torch.distributions import Normal

Tensor = torch.Tensor

_ACTIVATIONS = {"elu": nn.ELU, "selu": nn.SELU, "relu": nn.ReLU, "lrelu": nn.LeakyReLU, "tanh": nn.Tanh,
                "sigmoid": nn.Sigmoid}


def activation(name: str) -> nn.Module:
    if name not in _ACTIVATIONS:
        raise ValueError(f"unknown activation {name!r}; choices: {sorted(_ACTIVATIONS)}")
    return _ACTIVATIONS[name]()


def mlp(in_dim: int, hidden: Sequence[int], out_dim: int, act: str, out_act: str = "") -> nn.Sequential:
    """Linear, act, ..., Linear(out) [, out_act]: the fork's layer order and so its state-dict indices."""
    dims = [in_dim, *[int(h) for h in hidden]]
    layers = []
    for i in range(len(dims) - 1):
        layers += [nn.Linear(dims[i], dims[i + 1]), activation(act)]
    layers.append(nn.Linear(dims[-1], out_dim))
    if out_act:
        layers.append(activation(out_act))
    return nn.Sequential(*layers)


class ActorCritic(nn.Module):
    """Separate actor and critic MLPs over the same observation (the fork's A1 tasks feed both the same
    obs: no privileged critic set), and the std parameter."""

    def __init__(self, obs_dim: int, act_dim: int, actor_hidden: Sequence[int] = (512, 256, 128),
                 critic_hidden: Sequence[int] = (512, 256, 128), act: str = "elu", init_std: float = 1.0,
                 mu_activation: str = "tanh"):
        super().__init__()
        if obs_dim <= 0 or act_dim <= 0:
            raise ValueError(f"obs_dim and act_dim must be > 0, got {obs_dim}, {act_dim}")
        self.obs_dim, self.act_dim = obs_dim, act_dim
        # the fork's structure, so parameters() runs in its order (std first, as a direct parameter, then
        # actor, critic): the order of the optimiser's parameter list and of the grad-norm clip
        self.actor = mlp(obs_dim, actor_hidden, act_dim, act, mu_activation)
        self.critic = mlp(obs_dim, critic_hidden, 1, act)
        self.std = nn.Parameter(init_std * torch.ones(act_dim))

    @classmethod
    def from_config(cls, ppo, obs_dim: int, act_dim: int) -> "ActorCritic":
        return cls(obs_dim, act_dim, ppo.actor_hidden, ppo.critic_hidden, ppo.activation, ppo.init_std,
                   ppo.mu_activation)

    def distribution(self, obs: Tensor) -> Normal:
        """pi(. | obs): Normal(actor(obs), std) with the std broadcast over the batch."""
        mean = self.actor(obs)
        return Normal(mean, self.std.expand_as(mean), validate_args=False)

    def value(self, obs: Tensor) -> Tensor:
        """V(obs) (B,)."""
        return self.critic(obs).squeeze(-1)

    @torch.no_grad()
    def act(self, obs: Tensor, generator: Optional[torch.Generator] = None):
        """A sample of pi(. | obs) -> (action (B,A), mean (B,A), std (B,A), log_prob (B,)); with a generator
        the sample is reproducible (mean + std * N(0, 1) drawn from it)."""
        dist = self.distribution(obs)
        action = torch.normal(dist.mean, dist.stddev, generator=generator)
        return action, dist.mean, dist.stddev, dist.log_prob(action).sum(-1)

    @torch.no_grad()
    def act_inference(self, obs: Tensor) -> Tensor:
        """The deterministic action: the mean (evaluation)."""
        return self.actor(obs)

    @torch.no_grad()
    def clip_std(self, min_std: float) -> None:
        """Clamp the std parameter in place to >= min_std (the fork's clip_std, after each update)."""
        self.std.copy_(self.std.clamp(min=min_std))

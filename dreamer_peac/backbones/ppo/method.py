"""A method on PPO: the state-based adapter of its maths (backbones/ddpg/method.py StateMethod, whose
`losses(batch)` and `intrinsic_reward(batch)` are written once in dreamer_peac/methods/<name>.py), fed
from PPO's rollout instead of a replay sample, and the hook PPO reads (hook.py IntrinsicReward).

    class ICMPPO(RolloutMethod, ICMState)      # methods/icm.py: the same forward model, error and reward

After each rollout the PPO agent calls, in this order (hook.py):

    r_int = method.reward(view)      # (T, N), no grad, the method's nets before this rollout's steps
    ... PPO's returns and update ...
    method.train_rollout(view, gen)  # its own Adam steps on the same rollout (pre-training; fine-tuning
                                     # only where the method keeps training, train_in_finetune)

A batch is the flat rollout steps of a slice of envs (all T steps of each):
    obs (B,S) s_t, action (B,A) a_t, next_obs (B,S) s_{t+1} (the terminal obs where the episode ended),
    embodiment_id (B,) the true id (a label, never a policy input), and, for a method with `history` H > 0,
    his_obs (B,H,S), his_action (B,H,A): the H pairs before s_t, zeros where they belong to an earlier
    episode. The slices hold N / ppo.mini_batches envs, so a history of 4096 envs x 24 steps x 24 pairs is
    never built at once.

Widths and learning rates: ppo.method_hidden and ppo.method_lr (the DDPG adapters read ddpg.hidden, ddpg.lr).
The policy stays Markovian: the method adds nothing to the actor's or the critic's input.
"""
from __future__ import annotations

from typing import Dict, Iterator, List, Optional

import torch

from ..ddpg.method import StateMethod

Tensor = torch.Tensor


class RolloutMethod:
    """Mixin before a StateMethod adapter (module doc)."""

    @property
    def width(self) -> int:
        return self.cfg.ppo.method_hidden

    def lr(self) -> float:
        return self.cfg.ppo.method_lr

    @property
    def history(self) -> int:
        return 0

    def transfer_modules(self) -> List[str]:
        return ["actor_critic"]

    @property
    def has_reward(self) -> bool:
        return bool(getattr(self, "pretrains", False))

    # ---- rollout -> batches ---------------------------------------------------------------------
    def env_slices(self, num_envs: int, order: Optional[Tensor] = None) -> List[Tensor]:
        k = max(1, int(self.cfg.ppo.mini_batches))
        order = torch.arange(num_envs) if order is None else order
        size = max(1, -(-num_envs // k))
        return [order[i:i + size] for i in range(0, num_envs, size)]

    def batch_of(self, view, envs: Tensor) -> Dict[str, Tensor]:
        """The flat steps (T * len(envs)) of the envs `envs` (module doc)."""
        dev = view.obs.device
        envs = envs.to(dev)
        out = {"obs": view.obs[:, envs].flatten(0, 1), "action": view.actions[:, envs].flatten(0, 1),
               "embodiment_id": view.embodiment_id[:, envs].flatten(0, 1)}
        if view.next_obs is not None:
            out["next_obs"] = view.next_obs[:, envs].flatten(0, 1)
        H = self.history
        if H:
            pairs, _ = view.history_for(H, envs)                       # (T, n, H, S+A), zeros where invalid
            pairs = pairs.flatten(0, 1)
            S = view.obs.shape[-1]
            out["his_obs"], out["his_action"] = pairs[..., :S], pairs[..., S:]
        return out

    @torch.no_grad()
    def reward(self, view) -> Tensor:
        """(T, N) r_int of every step of the rollout."""
        T, N = view.obs.shape[:2]
        out = torch.zeros(T, N, device=view.obs.device)
        # one batch unless the method reads a history (its running statistics see the whole rollout)
        for envs in (self.env_slices(N) if self.history else [torch.arange(N)]):
            r, _ = self.intrinsic_reward(self.batch_of(view, envs))
            out[:, envs.to(out.device)] = r.reshape(T, len(envs)).to(out.dtype)
        return out

    def rollout_batches(self, view, generator: torch.Generator) -> Iterator[Dict[str, Tensor]]:
        """ppo.method_epochs passes over the rollout in env slices, in an order drawn from `generator`."""
        N = view.obs.shape[1]
        for _ in range(int(self.cfg.ppo.method_epochs)):
            order = torch.randperm(N, generator=generator)
            for envs in self.env_slices(N, order):
                yield self.batch_of(view, envs)


class PlainPPO(RolloutMethod, StateMethod):
    """PPO on the extrinsic reward alone (the from-scratch run; fine-tuning of every method)."""

    name = "ppo"
    paper_name = "PPO"
    group = "other"
    summary = "PPO on the extrinsic reward"
    reference = "Schulman et al. 2017, Proximal Policy Optimization Algorithms"
    pretrains = False

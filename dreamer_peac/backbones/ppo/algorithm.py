"""PPO's algorithm core: acting into the rollout, GAE with a method's intrinsic reward, the clipped update.

The update is the one of the reference's rsl_rl fork, `rsl_rl/rsl_rl/algorithms/ppo.py` at 96317ac
(github:ZiwenZhuang/parkour; benchmarks/parity_ppo.py checks it number by number against that file):
for `epochs` (5) passes over ONE permutation of the T*N samples cut into `mini_batches` (4) slices, each
mini-batch (ppo.py:127-151, 164-213):

    ratio   = exp(log pi(a|s) - log pi_old(a|s))
    L_surr  = mean max(-A ratio, -A clamp(ratio, 1 - clip, 1 + clip))
    L_value = mean max((V - R)^2, (V_old + clamp(V - V_old, -clip, clip) - R)^2)   (clipped_value_loss)
    loss    = L_surr + value_coef L_value + entropy_coef (-mean H[pi(.|s)])
    Adam step after one global grad-norm clip (max_grad_norm, over actor, critic and std together);
with schedule=adaptive, before each step the learning rate follows the KL of the mini-batch,
    KL = sum_a log(sigma / sigma_old + 1e-5) + (sigma_old^2 + (mu_old - mu)^2) / (2 sigma^2) - 1/2
(KL(pi_old || pi) but for the fork's 1e-5 inside the log), mean over the mini-batch:
    KL > 2 desired_kl -> lr = max(1e-5, lr / 1.5);   0 < KL < desired_kl / 2 -> lr = min(1e-2, lr * 1.5)
set on the optimiser for this very step (ppo.py:176-188). After the update the std parameter is clamped
to >= min_std (ppo.py:159-160). The permutation comes from this object's own torch.Generator (the fork
calls torch.randperm on the global RNG: on CPU with equal seeds the two draw the same permutation), so a
run is reproducible and its checkpoint holds the generator's state.

Why a PPO written here and not rsl-rl-lib: rsl-rl-lib (PyPI, BSD-3; 6.1.0 checked, the maintained
library the reference forks) installs beside this project's pins (`pip install --dry-run` with torch
2.13.0 and numpy 1.26.4 as constraints resolves them unchanged, adding tensordict 0.15.7, onnx,
onnxscript, tensorboard and GitPython), but it cannot host the method modules without being rewritten
around them: its one reward hook is its built-in RND extension (a reward of the next observation alone,
scaled by the env's step_dt, inside process_env_step), not a reward of (s, a, s', history) computed once
per rollout, its rollout storage keeps no (s, a) history for a discriminator trained beside PPO, and its
PPO takes TensorDict observation groups through its own MLPModel and runner. Nor is its update the
fork's: it clips the actor's and the critic's gradients separately (algorithms/ppo.py, two
clip_grad_norm_ calls) where the fork clips one global norm over actor, critic and std, and it clamps
the std where the distribution is built (std_range, on use) where the fork clamps the std parameter
after the update; the two agree while the global norm stays under max_grad_norm and the std above its
minimum, and part once either binds (the paper's minimum std 0.2 binds once the policy's std has
shrunk to it; benchmarks/parity_ppo.py at --size tiny, where the norm clip binds, measured max_rel 3.2
with the actor's and the critic's norms clipped apart).
So this core is the fork's algorithm, written here, with the hook (backbones/ppo/hook.py) and a seeded
permutation; it matches the fork's ppo.py exactly (benchmarks/parity_ppo.py).
"""
from __future__ import annotations

import copy
from collections import defaultdict
from typing import Dict, List, Optional

import torch
from torch import nn

from ..contract import NonFiniteLossError, load_keeping_impl
from .checks import check_ppo
from .hook import RolloutView, view_of
from .nets import ActorCritic
from .storage import RolloutStorage

Tensor = torch.Tensor

LR_MIN, LR_MAX, LR_FACTOR = 1e-5, 1e-2, 1.5   # the adaptive rule's bounds and factor (ppo.py:183-185)


def adaptive_lr(lr: float, kl_mean: float, desired_kl: float) -> float:
    """The fork's KL rule for one mini-batch (ppo.py:182-185)."""
    if kl_mean > desired_kl * 2.0:
        return max(LR_MIN, lr / LR_FACTOR)
    if kl_mean < desired_kl / 2.0 and kl_mean > 0.0:
        return min(LR_MAX, lr * LR_FACTOR)
    return lr


def gaussian_kl(mu: Tensor, sigma: Tensor, old_mu: Tensor, old_sigma: Tensor) -> Tensor:
    """The fork's per-sample KL(pi_old || pi) with its 1e-5 inside the log (ppo.py:178-179), (M,)."""
    return torch.sum(torch.log(sigma / old_sigma + 1.e-5)
                     + (torch.square(old_sigma) + torch.square(old_mu - mu)) / (2.0 * torch.square(sigma))
                     - 0.5, dim=-1)


class PPO:
    """The rollout, GAE and the update for one ActorCritic. `ppo` is a PPOConfig (backbones/ppo/config.py).

        out = ppo.act(obs)                        # {action, value, log_prob, mu, sigma}, no grad
        obs2, r, done, info = env.step(out["action"])
        ppo.record(obs, out, r, done, time_outs=..., next_obs=..., embodiment_id=...)
        ... T times; then
        ppo.compute_returns(obs_T, intrinsic=None | (T,N) reward of a method, see hook.py)
        metrics = ppo.update()
    """

    def __init__(self, actor_critic: ActorCritic, ppo, device="cpu", seed: int = 0,
                 keep_next_obs: bool = False, history: int = 0, adam: Optional[dict] = None):
        problem = check_ppo(ppo)
        if problem:
            raise ValueError(problem)
        self.cfg = ppo
        self.device = torch.device(device)
        self.actor_critic = actor_critic.to(self.device)
        self.learning_rate = float(ppo.lr)
        # adam: extra torch.optim.Adam options (train.adam, precision.adam_choice); none = torch's default
        self.optimizer = torch.optim.Adam(self.actor_critic.parameters(), lr=self.learning_rate, **(adam or {}))
        self.storage = RolloutStorage(ppo.num_envs, ppo.steps_per_env, actor_critic.obs_dim,
                                      actor_critic.act_dim, self.device, keep_next_obs, history)
        # two streams: the mini-batch permutation (CPU, as torch.randperm draws it on the CPU RNG) and the
        # action noise (on the device)
        self.perm_generator = torch.Generator(device="cpu")
        self.perm_generator.manual_seed(int(seed))
        self.action_generator = torch.Generator(device=self.device)
        self.action_generator.manual_seed(int(seed) + 1_000_003)
        self.updates = 0

    # ------------------------------------------------------------------ rollout
    @torch.no_grad()
    def act(self, obs: Tensor) -> Dict[str, Tensor]:
        """pi_old's sample for obs (N,S) with what the update needs of it."""
        obs = obs.to(self.device)
        action, mu, sigma, log_prob = self.actor_critic.act(obs, self.action_generator)
        return {"action": action, "value": self.actor_critic.value(obs), "log_prob": log_prob,
                "mu": mu, "sigma": sigma}

    def record(self, obs: Tensor, out: Dict[str, Tensor], rewards: Tensor, dones: Tensor,
               time_outs: Optional[Tensor] = None, next_obs: Optional[Tensor] = None,
               embodiment_id: Optional[Tensor] = None, successor_obs: Optional[Tensor] = None) -> None:
        """Store the step s_t -> s_{t+1} of all envs. dones: any end (termination or time-out), as the
        fork's envs report it; time_outs: the ends by time limit, bootstrapped. With
        ppo.timeout_bootstrap=successor, `successor_obs` (N,S) is the truncated successor s_{t+1} (before
        the env's reset) whose value is bootstrapped; by default (the fork) V(s_t) is."""
        d = self.device
        successor_values = None
        if self.cfg.timeout_bootstrap == "successor" and time_outs is not None:
            if successor_obs is None:
                raise ValueError("ppo.timeout_bootstrap=successor needs successor_obs, the truncated s_{t+1}")
            with torch.no_grad():
                successor_values = self.actor_critic.value(successor_obs.to(d))
        self.storage.add(obs.to(d), out["action"], rewards.to(d, torch.float32), dones.to(d), out["value"],
                         out["log_prob"], out["mu"], out["sigma"], self.cfg.gamma,
                         time_outs=None if time_outs is None else time_outs.to(d),
                         next_obs=None if next_obs is None else next_obs.to(d),
                         embodiment_id=None if embodiment_id is None else embodiment_id.to(d),
                         successor_values=successor_values)

    def rollout_view(self, history: int = 0, build_history: bool = True) -> RolloutView:
        """The full rollout as a method reads it (hook.py)."""
        return view_of(self.storage, history, build_history)

    @torch.no_grad()
    def compute_returns(self, last_obs: Tensor, intrinsic: Optional[Tensor] = None) -> None:
        """GAE from V(s_T) = V(last_obs); `intrinsic` (T,N), a method's reward, enters per
        ppo.intrinsic_mode / ppo.intrinsic_scale (hook.py)."""
        last_values = self.actor_critic.value(last_obs.to(self.device))
        self.storage.compute_returns(last_values, self.cfg.gamma, self.cfg.lam, intrinsic,
                                     self.cfg.intrinsic_mode, self.cfg.intrinsic_scale)

    # ------------------------------------------------------------------ update
    def permutation(self) -> Tensor:
        """The update's one permutation of the T*N samples, from perm_generator (CPU)."""
        n = self.storage.steps * self.storage.num_envs
        return torch.randperm(n, generator=self.perm_generator)

    def losses(self, mb: Dict[str, Tensor]) -> Dict[str, Tensor]:
        """The mini-batch's loss terms (with the KL and the clip fraction as detached statistics)."""
        cfg = self.cfg
        dist = self.actor_critic.distribution(mb["obs"])
        log_prob = dist.log_prob(mb["actions"]).sum(-1)
        value = self.actor_critic.value(mb["obs"])
        entropy = dist.entropy().sum(-1)
        mu, sigma = dist.mean, dist.stddev

        ratio = torch.exp(log_prob - mb["log_probs"])
        adv = mb["advantages"]
        surrogate = -adv * ratio
        surrogate_clipped = -adv * torch.clamp(ratio, 1.0 - cfg.clip, 1.0 + cfg.clip)
        surrogate_loss = torch.max(surrogate, surrogate_clipped).mean()
        if cfg.clipped_value_loss:
            value_clipped = mb["values"] + (value - mb["values"]).clamp(-cfg.clip, cfg.clip)
            value_loss = torch.max((value - mb["returns"]).pow(2), (value_clipped - mb["returns"]).pow(2)).mean()
        else:
            value_loss = (mb["returns"] - value).pow(2).mean()
        with torch.no_grad():
            kl = gaussian_kl(mu, sigma, mb["mu"], mb["sigma"]).mean()
            clip_fraction = ((ratio - 1.0).abs() > cfg.clip).float().mean()
        return {"surrogate_loss": surrogate_loss, "value_loss": value_loss, "entropy": -entropy.mean(),
                "kl": kl, "clip_fraction": clip_fraction}

    def update(self, perm: Optional[Tensor] = None, trace: Optional[List[dict]] = None) -> Dict[str, Tensor]:
        """One PPO update on the full rollout with returns computed: epochs x mini_batches Adam steps.
        `perm` overrides the generator's permutation (the parity harness passes the fork's); `trace`, a
        list, gets one dict per mini-batch (its losses, KL and the lr of its step). Returns the means over
        the mini-batches: surrogate_loss, value_loss, entropy (the loss term, -H), total_loss, kl,
        clip_fraction, and the learning_rate and mean std after the update."""
        cfg = self.cfg
        if perm is None:
            perm = self.permutation()
        sums: Dict[str, Tensor] = defaultdict(lambda: 0.0)
        params = list(self.actor_critic.parameters())
        for mb in self.storage.mini_batches(cfg.mini_batches, cfg.epochs, perm):
            terms = self.losses(mb)
            if cfg.schedule == "adaptive":
                self.learning_rate = adaptive_lr(self.learning_rate, float(terms["kl"]), cfg.desired_kl)
                for group in self.optimizer.param_groups:
                    group["lr"] = self.learning_rate
            # the fork's sum, in its order: surrogate, value_coef * value, entropy_coef * (-H) (ppo.py:139-141)
            loss = terms["surrogate_loss"] + cfg.value_coef * terms["value_loss"] + cfg.entropy_coef * terms["entropy"]
            if not torch.isfinite(loss):
                raise NonFiniteLossError(f"PPO loss is {float(loss)} at update {self.updates}: "
                                         + ", ".join(f"{k}={float(v):.4g}" for k, v in terms.items()))
            self.optimizer.zero_grad()
            loss.backward()
            nn.utils.clip_grad_norm_(params, cfg.max_grad_norm)
            self.optimizer.step()
            for k, v in terms.items():
                sums[k] = sums[k] + v.detach()
            sums["total_loss"] = sums["total_loss"] + loss.detach()
            if trace is not None:
                trace.append({**{k: v.detach().clone() for k, v in terms.items()},
                              "total_loss": loss.detach().clone(), "lr": self.learning_rate})
        n = cfg.epochs * cfg.mini_batches
        metrics = {k: v / n for k, v in sums.items()}
        self.storage.clear()
        self.actor_critic.clip_std(cfg.min_std)
        self.updates += 1
        metrics["learning_rate"] = torch.tensor(self.learning_rate)
        metrics["std_mean"] = self.actor_critic.std.detach().mean()
        return metrics

    # ------------------------------------------------------------------ checkpoint
    def state_dict(self) -> dict:
        s = self.storage
        return {"actor_critic": self.actor_critic.state_dict(), "optimizer": self.optimizer.state_dict(),
                "learning_rate": self.learning_rate, "updates": self.updates,
                "perm_generator": self.perm_generator.get_state(),
                "action_generator": self.action_generator.get_state(),
                "history": {"obs": s.prev_obs, "actions": s.prev_actions, "dones": s.prev_dones}}

    def load_state_dict(self, sd: dict) -> None:
        self.actor_critic.load_state_dict(sd["actor_critic"])
        # a copy: Adam's load keeps same-device tensors as they are, which would tie this optimiser's moments
        # to those of the object the state came from
        load_keeping_impl(self.optimizer, copy.deepcopy(sd["optimizer"]))
        self.learning_rate = float(sd["learning_rate"])
        for group in self.optimizer.param_groups:
            group["lr"] = self.learning_rate
        self.updates = int(sd["updates"])
        self.perm_generator.set_state(sd["perm_generator"])
        self.action_generator.set_state(sd["action_generator"])
        h, s = sd["history"], self.storage
        s.prev_obs, s.prev_actions, s.prev_dones = (h["obs"].to(s.device).clone(), h["actions"].to(s.device).clone(),
                                                    h["dones"].to(s.device).clone())

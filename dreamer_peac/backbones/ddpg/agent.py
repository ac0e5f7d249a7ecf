"""DDPGAgent: the state-based DDPG of the official code behind the agent contract (backbones/contract.py).

update(batch), in order (CEURL DMC_state agent/ddpg.py:292-323, agent/peac.py:78-127):
    0. the method's `prepare_update` (APS fine-tuning: its least-squares task)
    1. the method's losses and Adam steps (pre-training; fine-tuning only where it keeps training), one
       round per batch of `method.loss_batches` (BeCL: 3), with the intrinsic reward taken before its
       step (PEAC, SMM) or after it (the curiosity and skill baselines)
    2. critic: y = r + discount * min(Q1', Q2')(s', a'), a' = clip-noised mu(s') of the ONLINE actor
       (there is no actor target); loss = MSE(Q1, y) + MSE(Q2, y); Adam step
    3. actor: -mean(min(Q1, Q2)(s, a~)), a~ = clip-noised mu(s), through the stepped critic; Adam step
    4. critic target <- tau * critic + (1 - tau) * target; then `method.after_update()`
    r is the intrinsic reward in pre-training and the replay's n-step extrinsic sum otherwise;
    discount = gamma^n (the env discount is 1 through the time limit, 0 after a terminal state).
    The actor and critic see cat(s, meta) where the method has a meta (a skill, `method.batch_meta`).
Batches (`batches`): one item per update from the n-step sampler, update u's own batch from the next shard
in turn; a method's `batch_plan(u)` adds extra batches drawn just before / after it from the following
shards (stacked under before/<key>, after/<key>), as the official agents pull them from one loader.
Acting: explore = mu + std * eps (no clip), eval = mu, random = U(-1, 1); the actor input carries the
method's meta (`method.policy_inputs`). An evaluation call is told apart by the agent's update count and
loads: the first eval-mode episode start after any update or load calls `method.new_eval_call` (one skill
for every episode of the call, as the official eval). Nothing here touches files or envs.
"""
from __future__ import annotations

from typing import Any, Dict, List, Optional, Tuple

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

from ...precision import adam_choice
from ..contract import NonFiniteLossError, copy_modules, load_optimisers
from .method import StateMethod
from .method_table import make_method
from .nets import Actor, Critic, noisy_action

Tensor = torch.Tensor


class DDPGAgent:
    backbone = "ddpg"

    def __init__(self, cfg, obs_spec: Dict[str, Tuple[tuple, Any]], act_dim: int, num_embodiments: int,
                 device):
        self.cfg = cfg
        self.device = torch.device(device)
        d = cfg.ddpg
        if "state" not in obs_spec:
            raise ValueError(f"backbone=ddpg needs the state vector; the observation has {list(obs_spec)}")
        (obs_dim,) = obs_spec["state"][0]
        self.obs_key, self.obs_dim, self.act_dim = "state", int(obs_dim), int(act_dim)
        self.num_embodiments = num_embodiments
        method = make_method(cfg, self.obs_dim, act_dim, num_embodiments)
        inp = self.obs_dim + method.meta_dim
        actor = Actor(inp, act_dim, d.hidden)
        critic = getattr(method, "make_critic", lambda: Critic(inp, act_dim, d.hidden))()
        target = getattr(method, "make_critic", lambda: Critic(inp, act_dim, d.hidden))()
        target.load_state_dict(critic.state_dict())
        target.requires_grad_(False)
        self.nets = nn.ModuleDict(dict(actor=actor, critic=critic, critic_target=target, method=method)).to(self.device)
        self.actor, self.critic, self.critic_target, self.method = actor, critic, target, method
        adam = adam_choice(cfg.train.adam, {})      # default: torch's, as the official
        self.optims = {"actor": torch.optim.Adam(actor.parameters(), lr=d.lr, **adam),
                       "critic": torch.optim.Adam(critic.parameters(), lr=d.lr, **adam)}
        for g, (names, lr) in method.groups().items():
            params = [p for n in names for p in method.get_submodule(n).parameters()]
            self.optims[f"method/{g}"] = torch.optim.Adam(params, lr=lr, **adam)
        self.updates = 0
        self.precision = "fp32"
        self._loads = 0            # load_state_dict / load_pretrained calls: a new evaluation call after any
        self._eval_key = None      # (updates, loads) of the last evaluation call

    # ---- the sampler this backbone trains on -------------------------------------------------------
    @property
    def replay_spec(self) -> Dict[str, Tuple[tuple, Any]]:
        return dict(self.method.replay_spec)

    def _sample_args(self) -> dict:
        d = self.cfg.ddpg
        return dict(batch=self.cfg.train.batch_size, nstep=d.nstep, discount=d.discount,
                    history=self.method.history, obs_key=self.obs_key, shards=d.shards,
                    extra_keys=list(self.method.replay_spec))

    def ready(self, replay) -> bool:
        a = self._sample_args()
        return replay.nstep_ready(a["nstep"], a["history"], a["shards"])

    def _plan(self, update: int) -> Tuple[int, int]:
        before, after = self.method.batch_plan(update)
        return int(before), int(after)

    def batches(self, replay, start: int = 0, prefetch: int = 2):
        """Batches for updates start, start+1, ...: with ddpg.shards = K, the j-th sampler batch of the run
        comes from shard j % K; update u takes 1 + before + after of them (`method.batch_plan(u)`, (0, 0)
        by default: update u samples shard u % K)."""
        if type(self.method).batch_plan is StateMethod.batch_plan:
            return replay.nstep_dataset(start=start, device=self.device, prefetch=prefetch, **self._sample_args())
        a = self._sample_args()
        shards = a.pop("shards")
        first = sum(1 + sum(self._plan(u)) for u in range(start))     # sampler batches before update `start`
        memo = {"u": start, "pos": first}

        def sample(i: int) -> Dict[str, np.ndarray]:
            u = start + i
            if u < memo["u"]:
                memo.update(u=start, pos=first)
            while memo["u"] < u:
                memo["pos"] += 1 + sum(self._plan(memo["u"]))
                memo["u"] += 1
            before, after = self._plan(u)
            subs = [replay.sample_nstep(shards=shards, shard=(memo["pos"] + j) % shards, **a)
                    for j in range(before + 1 + after)]
            out = dict(subs[before])
            for tag, part in (("before", subs[:before]), ("after", subs[before + 1:])):
                if part:
                    out.update({f"{tag}/{k}": np.stack([b[k] for b in part]) for k in part[0]})
            return out

        return replay.stream(sample, lambda: replay.nstep_ready(a["nstep"], a["history"], shards),
                             device=self.device, prefetch=prefetch)

    # ---- acting --------------------------------------------------------------------------------------
    def initial_state(self, batch_size: int):
        return dict(method=self.method.init_policy_state(batch_size, self.device))

    def _inputs(self, obs: Tensor, meta: Optional[Tensor]) -> Tensor:
        return obs if meta is None else torch.cat([obs, meta], -1)

    @torch.no_grad()
    def policy(self, obs: Dict[str, Tensor], state: Optional[Dict[str, Any]] = None, mode: str = "explore"):
        """obs: state (B,D) float, is_first (B,), embodiment_id (B,) (unused) -> ({"action": (B,A), ...}, state)."""
        if mode not in ("explore", "eval", "random"):
            raise ValueError(f"mode={mode!r} is not one of explore|eval|random")
        x = obs[self.obs_key].to(self.device).float()
        if state is None:
            state = self.initial_state(x.shape[0])
            if mode == "eval" and self._eval_key != (self.updates, self._loads):
                self._eval_key = (self.updates, self._loads)
                self.method.new_eval_call(self.device)
        mobs = {**obs, "is_first": obs["is_first"].to(self.device)}
        meta, out, mstate = self.method.policy_inputs(mobs, state["method"], mode)
        mu = self.actor(self._inputs(x, meta))
        if mode == "random":
            action = torch.rand_like(mu) * 2 - 1
        elif mode == "explore":
            action = noisy_action(mu, self.cfg.ddpg.stddev, None)
        else:
            action = mu
        return {"action": action.clamp(-1, 1), **out}, dict(method=mstate)

    # ---- learning ------------------------------------------------------------------------------------
    def update(self, batch: Dict[str, Tensor], noise: Optional[Tuple[Tensor, Tensor]] = None) -> Dict[str, Tensor]:
        """One update (see the module docstring). `noise` = (eps_critic, eps_actor), standard normal (B,A)
        draws for the target smoothing and the actor's sample (drawn here when not given)."""
        batch = {k: v.to(self.device, non_blocking=True) for k, v in batch.items()}
        d, m = self.cfg.ddpg, self.method
        pretrain = self.cfg.phase == "pretrain"
        if pretrain and "reward" in batch:
            raise ValueError("phase=pretrain batches must not carry an env reward")
        m.prepare_update(batch, self)
        metrics: Dict[str, Tensor] = {}
        checks: List[Tensor] = []
        reward = self.step_method(batch, metrics, checks) if m.trains_now else None
        if pretrain:
            if reward is None:
                reward, rmetrics = m.intrinsic_reward(batch)
                metrics.update(rmetrics)
            reward = reward.detach()
            metrics["intrinsic_reward"] = reward.mean()
        else:
            reward = batch["reward"]
        meta = m.batch_meta(batch)
        obs = self._inputs(batch["obs"], meta)
        next_obs = self._inputs(batch["next_obs"], meta)
        eps_c, eps_a = noise if noise is not None else (None, None)

        with torch.no_grad():
            next_action = noisy_action(self.actor(next_obs), d.stddev, d.stddev_clip, eps_c)
            tq1, tq2 = self.critic_target(next_obs, next_action)
            target = reward[:, None] + batch["discount"][:, None] * torch.min(tq1, tq2)
        q1, q2 = self.critic(obs, batch["action"])
        critic_loss = F.mse_loss(q1, target) + F.mse_loss(q2, target)
        self.optims["critic"].zero_grad(set_to_none=True)
        critic_loss.backward()
        self.optims["critic"].step()

        action = noisy_action(self.actor(obs), d.stddev, d.stddev_clip, eps_a)
        aq1, aq2 = self.critic(obs, action)
        actor_loss = -torch.min(aq1, aq2).mean()
        self.optims["actor"].zero_grad(set_to_none=True)
        actor_loss.backward()   # the critic's grads are cleared before its next step
        self.optims["actor"].step()

        with torch.no_grad():
            torch._foreach_lerp_(list(self.critic_target.parameters()), list(self.critic.parameters()), d.critic_tau)
        checks += [critic_loss.detach(), actor_loss.detach()]
        if not bool(torch.stack(checks).isfinite().all()):   # the one host sync of an update
            raise NonFiniteLossError(f"non-finite loss at update {self.updates} (critic {float(critic_loss):.3g}, "
                                     f"actor {float(actor_loss):.3g}); the run's last checkpoint holds the "
                                     f"state before it")
        m.after_update()
        self.updates += 1
        metrics.update(critic_loss=critic_loss.detach(), actor_loss=actor_loss.detach(),
                       critic_q1=q1.detach().mean(), critic_target_q=target.mean(), batch_reward=reward.mean())
        return metrics

    def step_method(self, batch: Dict[str, Tensor], metrics: dict, checks: List[Tensor], also=()) -> Optional[Tensor]:
        """Step 1 of the update: the method's losses, one round per batch of `method.loss_batches`, each
        loss stepped by its group's Adam and by the optimisers in `also` (DrQ: the encoder's, where the
        method trains it). -> the reward the method took before its step, or None."""
        reward = None
        for part in self.method.loss_batches(batch):
            losses, mmetrics, reward = self.method.losses(part)
            metrics.update(mmetrics)
            for g, loss in losses.items():
                opts = [self.optims[f"method/{g}"], *also]
                for opt in opts:
                    opt.zero_grad(set_to_none=True)
                loss.backward()
                for opt in opts:
                    opt.step()
                metrics[f"{g}_loss"] = loss.detach()
                checks.append(loss.detach())
        return reward

    # ---- checkpoints and the hand-over ---------------------------------------------------------------
    def state_dict(self) -> Dict[str, Any]:
        return dict(nets=self.nets.state_dict(), optims={k: o.state_dict() for k, o in self.optims.items()},
                    updates=self.updates)

    def load_state_dict(self, sd: Dict[str, Any]) -> None:
        self.nets.load_state_dict(sd["nets"])
        load_optimisers(self.optims, sd["optims"])
        self.updates = int(sd["updates"])
        self._loads += 1

    def transfer_modules(self) -> List[str]:
        """The modules fine-tuning copies: `method.transfer_modules()` (DrQ adds its encoder)."""
        return list(self.method.transfer_modules())

    def load_pretrained(self, snapshot_state: Dict[str, Any]) -> List[str]:
        """Copy `transfer_modules()` (the actor and the critic trunk by default) from a pre-training
        snapshot. The Q heads, the critic target (not re-synced: it keeps its own fresh weights and meets
        the copied trunk only through the Polyak updates, CEURL ddpg.py:176-178 vs 199-204), the
        optimisers and every method module stay fresh. -> the copied module names."""
        copied = copy_modules(self.nets, snapshot_state, self.transfer_modules(), self.method.name)
        self._loads += 1
        return copied

    @torch.no_grad()
    def features(self, batch: Dict[str, Tensor]) -> Tensor:
        """The actor trunk's features of states (B,T,D) -> (B,T,W), for t-SNE."""
        return self.actor.trunk(batch[self.obs_key].to(self.device).float())

"""DrQAgent: RL-ViGen's DrQ (SAC + random shifts, algos/drq.py) behind the agent contract (backbones/contract.py).

It is a `DDPGAgent` for everything the model-free family shares: the replay's n-step sampler (here with
frame stacking), the shards, the method contract (`ddpg.method.StateMethod`), the checkpoint, the evaluation
calls and the hand-over. What differs is acting and the update (robosuite-drq-facts.md section 1.4):

update(batch), with x = stacked frames (B,3k,P,P) (dreamer_peac/SHAPES.md), aug = random_shift (one draw per view), enc = the encoder:
    0. the method (pre-training; fine-tuning where it keeps training) on encoder features: obs = enc(aug(x)),
       next_obs = enc(aug(x')) and each history frame enc(stack) un-augmented (no grad). Where the method's
       `encoder_grad` is set (ICM, as URLB's pixel agents step their encoder_opt with the module) its loss
       reaches the encoder and the encoder's Adam steps after the method's, before the critic encodes;
       otherwise the method reads the critic's own f_a and f'_a below, detached (the encoder is the same).
       Its intrinsic reward r replaces the extrinsic one in pre-training.
    1. critic: with f = enc(x), f_a = enc(aug(x)) (grad) and f' = enc(x'), f'_a = enc(aug(x')) (no grad; the
       ONLINE encoder, there is no target encoder):
         y = mean over v in {f', f'_a} of  r + discount (min(Q1', Q2')(v, a'_v) - alpha log pi(a'_v | v)),
             a'_v ~ pi(. | v) (a fresh sample per view)
         loss = sum over u in {f, f_a} of MSE(Q1(u, a), y) + MSE(Q2(u, a), y); Adam steps critic and encoder
    2. actor on f.detach() (un-augmented, detached): loss = mean(alpha.detach() log pi(a~) - min(Q1, Q2)(f, a~));
       temperature: loss = mean(alpha (-log pi(a~) - target_entropy).detach()), target_entropy = -|A|
    3. critic target <- tau critic + (1 - tau) target (the whole critic, trunk included)
Acting: the agent keeps the last k frames (reset: the first frame k times); explore = a sample of pi,
eval = tanh(mu), random = U(-1, 1) (train.random_frames). Nothing here touches files or envs.
"""
from __future__ import annotations

from typing import Any, Dict, List, Optional, Tuple

import math

import torch
import torch.nn.functional as F
from torch import nn

from ...precision import adam_choice
from ..contract import NonFiniteLossError
from ..ddpg.agent import DDPGAgent
from ..ddpg.nets import Critic
from .method_table import make_method
from .nets import Actor, Encoder, dist_mean, draw_shifts, random_shift

Tensor = torch.Tensor

NOISE_KEYS = ("shift_obs", "shift_next", "eps_next", "eps_next_aug", "eps_actor")


class Temperature(nn.Module):
    def __init__(self, init: float):
        super().__init__()
        self.log_alpha = nn.Parameter(torch.tensor(math.log(init), dtype=torch.float32))

    def forward(self) -> Tensor:
        return self.log_alpha.exp()


def sample_with_logp(dist, eps: Tensor) -> Tuple[Tensor, Tensor]:
    """The reparameterised sample tanh(mu + std eps) of a squashed normal and its log-prob summed over the
    action dims -> ((B,A), (B,1))."""
    base = dist.base_dist
    x = base.loc + eps * base.scale                    # Normal.rsample's own expression
    a = dist.transforms[0](x)                          # tanh, cached: log_prob(a) reads this x back
    return a, dist.log_prob(a).sum(-1, keepdim=True)


class DrQAgent(DDPGAgent):
    backbone = "drq"

    def __init__(self, cfg, obs_spec: Dict[str, Tuple[tuple, Any]], act_dim: int, num_embodiments: int, device):
        self.cfg = cfg
        self.device = torch.device(device)
        d, q = cfg.ddpg, cfg.drq
        if "image" not in obs_spec:
            raise ValueError(f"backbone=drq learns from frames (obs key 'image'); the observation has {list(obs_spec)}")
        shape = tuple(obs_spec["image"][0])
        if len(shape) != 3 or shape[1] != shape[2]:
            raise ValueError(f"backbone=drq needs square CHW frames, got shape {shape}")
        self.frame_channels, self.size, self.stack = int(shape[0]), int(shape[1]), int(q.frame_stack)
        self.obs_key, self.act_dim, self.num_embodiments = "image", int(act_dim), num_embodiments
        encoder = Encoder(self.frame_channels * self.stack, self.size, q.conv_channels)
        self.obs_dim = encoder.repr_dim                     # R: what the actor, critic and method read
        method = make_method(cfg, self.obs_dim, act_dim, num_embodiments)
        if method.meta_dim:
            raise ValueError(f"method {method.name!r} has a skill input, which backbone=drq does not take")
        actor = Actor(self.obs_dim, act_dim, d.hidden, q.actor_layers, q.log_std_min, q.log_std_max)

        def critic():
            return Critic(self.obs_dim, act_dim, d.hidden, feature=q.feature_dim, layers=q.critic_layers)

        crit, target = critic(), critic()
        target.load_state_dict(crit.state_dict())
        target.requires_grad_(False)
        alpha = Temperature(q.init_temperature)
        self.nets = nn.ModuleDict(dict(encoder=encoder, actor=actor, critic=crit, critic_target=target,
                                       alpha=alpha, method=method)).to(self.device)
        self.encoder, self.actor, self.critic, self.critic_target = encoder, actor, crit, target
        self.alpha, self.method = alpha, method
        self.target_entropy = q.target_entropy if q.target_entropy else -float(act_dim)
        adam = adam_choice(cfg.train.adam, {})      # default: torch's, as RL-ViGen
        self.optims = {k: torch.optim.Adam(self.nets[k].parameters(), lr=d.lr, **adam)
                       for k in ("encoder", "actor", "critic", "alpha")}
        for g, (names, lr) in method.groups().items():
            params = [p for n in names for p in method.get_submodule(n).parameters()]
            self.optims[f"method/{g}"] = torch.optim.Adam(params, lr=lr, **adam)
        self.updates = 0
        self.precision = "fp32"
        self._loads = 0
        self._eval_key = None

    def _sample_args(self) -> dict:
        return dict(super()._sample_args(), frame_stack=self.stack)

    # ---- acting --------------------------------------------------------------------------------------
    def initial_state(self, batch_size: int):
        return dict(method=self.method.init_policy_state(batch_size, self.device), frames=None)

    def stack_frames(self, frame: Tensor, first: Tensor, frames: Optional[Tensor]) -> Tensor:
        """frame (B,3,P,P), first (B,) bool, frames (B,3k,P,P) or None -> the new stack, oldest frame first;
        where `first` (or at the start) the frame is repeated k times."""
        fresh = frame.repeat(1, self.stack, 1, 1)
        if frames is None:
            return fresh
        rolled = torch.cat([frames[:, self.frame_channels:], frame], 1)
        return torch.where(first.view(-1, 1, 1, 1), fresh, rolled)

    @torch.no_grad()
    def policy(self, obs: Dict[str, Tensor], state: Optional[Dict[str, Any]] = None, mode: str = "explore"):
        """obs: image (B,3,P,P) uint8, is_first (B,), embodiment_id (B,) (unused) -> ({"action": (B,A)}, state)."""
        if mode not in ("explore", "eval", "random"):
            raise ValueError(f"mode={mode!r} is not one of explore|eval|random")
        x = obs[self.obs_key].to(self.device)
        if state is None:
            state = self.initial_state(x.shape[0])
            if mode == "eval" and self._eval_key != (self.updates, self._loads):
                self._eval_key = (self.updates, self._loads)
                self.method.new_eval_call(self.device)
        first = obs["is_first"].to(self.device).bool()
        frames = self.stack_frames(x, first, state["frames"])
        _, out, mstate = self.method.policy_inputs({**obs, "is_first": first}, state["method"], mode)
        dist = self.actor(self.encoder(frames))
        if mode == "random":
            action = torch.rand_like(dist.base_dist.loc) * 2 - 1
        elif mode == "explore":
            action = dist.sample()
        else:
            action = dist_mean(dist)
        return {"action": action.clamp(-1, 1), **out}, dict(method=mstate, frames=frames)

    # ---- learning ------------------------------------------------------------------------------------
    def draw_noise(self, batch_size: int) -> Dict[str, Tensor]:
        """The random numbers of one update: a shift (B,2) per augmented view, a standard normal (B,A) per
        policy sample (the two target views and the actor)."""
        pad, dev, a = self.cfg.drq.pad, self.device, self.act_dim
        return dict(shift_obs=draw_shifts(batch_size, pad, dev), shift_next=draw_shifts(batch_size, pad, dev),
                    eps_next=torch.randn(batch_size, a, device=dev), eps_next_aug=torch.randn(batch_size, a, device=dev),
                    eps_actor=torch.randn(batch_size, a, device=dev))

    def _encode_history(self, his: Tensor) -> Tensor:
        """his (B,H,3k,P,P) -> (B,H,R), un-augmented, no grad."""
        with torch.no_grad():
            return self.encoder(his.flatten(0, 1)).view(his.shape[0], his.shape[1], -1)

    def _method_inputs(self, batch: Dict[str, Tensor], obs_feat: Tensor, next_feat: Tensor) -> Dict[str, Tensor]:
        """The method's batch: encoder features in place of the obs, next_obs and history stacks."""
        feats = {**batch, "obs": obs_feat, "next_obs": next_feat}
        if "his_obs" in batch:
            feats["his_obs"] = self._encode_history(batch["his_obs"])
        return feats

    def update(self, batch: Dict[str, Tensor], noise: Optional[Dict[str, Tensor]] = None) -> Dict[str, Tensor]:
        """One update (module docstring). `noise`: draw_noise's dict, drawn here when not given."""
        batch = {k: v.to(self.device, non_blocking=True) for k, v in batch.items()}
        m, pad = self.method, self.cfg.drq.pad
        pretrain = self.cfg.phase == "pretrain"
        if pretrain and "reward" in batch:
            raise ValueError("phase=pretrain batches must not carry an env reward")
        obs, next_obs = batch["obs"].float(), batch["next_obs"].float()       # (B,3k,P,P) in [0, 255]
        n = noise if noise is not None else self.draw_noise(obs.shape[0])
        obs_aug = random_shift(batch["obs"], pad, n["shift_obs"]).float()     # the crop on the stored frames,
        next_aug = random_shift(batch["next_obs"], pad, n["shift_next"]).float()   # then the cast
        m.prepare_update(batch, self)
        metrics: Dict[str, Tensor] = {}
        checks: List[Tensor] = []
        reward, feats = None, None
        if m.trains_now and m.encoder_grad:   # its loss trains the encoder: its own encodings, stepped first
            with torch.no_grad():
                next_feat = self.encoder(next_aug)
            feats = self._method_inputs(batch, self.encoder(obs_aug), next_feat)
            reward = self.step_method(feats, metrics, checks, also=[self.optims["encoder"]])
            feats["obs"] = feats["obs"].detach()   # the reward reads them without a graph
        f, f_aug = self.encoder(obs), self.encoder(obs_aug)
        with torch.no_grad():
            f_next, f_next_aug = self.encoder(next_obs), self.encoder(next_aug)
        if m.trains_now and not m.encoder_grad:   # the encoder stays as it is: the critic's encodings, detached
            feats = self._method_inputs(batch, f_aug.detach(), f_next_aug)
            reward = self.step_method(feats, metrics, checks)
        if pretrain:
            if reward is None:
                reward, rmetrics = m.intrinsic_reward(feats)
                metrics.update(rmetrics)
            reward = reward.detach()
            metrics["intrinsic_reward"] = reward.mean()
        else:
            reward = batch["reward"]
        r, disc = reward[:, None], batch["discount"][:, None]

        alpha = self.alpha()
        with torch.no_grad():
            ys = []
            # one call per view (docs/performance.md, issue 31): batched, the policy's log, exp and tanh and the
            # small critic GEMMs are not bit-equal, and the batched encoder call measured no faster
            for view, eps in ((f_next, n["eps_next"]), (f_next_aug, n["eps_next_aug"])):
                a_next, logp = sample_with_logp(self.actor(view), eps)
                tq1, tq2 = self.critic_target(view, a_next)
                ys.append(r + disc * (torch.min(tq1, tq2) - alpha * logp))
            target = (ys[0] + ys[1]) / 2
        q1, q2 = self.critic(f, batch["action"])
        q1a, q2a = self.critic(f_aug, batch["action"])
        critic_loss = (F.mse_loss(q1, target) + F.mse_loss(q2, target)
                       + F.mse_loss(q1a, target) + F.mse_loss(q2a, target))
        self.optims["encoder"].zero_grad(set_to_none=True)
        self.optims["critic"].zero_grad(set_to_none=True)
        critic_loss.backward()
        self.optims["critic"].step()
        self.optims["encoder"].step()

        fd = f.detach()
        action, logp = sample_with_logp(self.actor(fd), n["eps_actor"])
        aq1, aq2 = self.critic(fd, action)
        actor_loss = (alpha.detach() * logp - torch.min(aq1, aq2)).mean()
        alpha_loss = (alpha * (-logp - self.target_entropy).detach()).mean()
        self.optims["actor"].zero_grad(set_to_none=True)
        self.optims["alpha"].zero_grad(set_to_none=True)
        actor_loss.backward()   # the critic's grads are cleared before its next step
        self.optims["actor"].step()
        alpha_loss.backward()
        self.optims["alpha"].step()

        with torch.no_grad():
            torch._foreach_lerp_(list(self.critic_target.parameters()), list(self.critic.parameters()),
                                 self.cfg.ddpg.critic_tau)
        checks += [critic_loss.detach(), actor_loss.detach(), alpha_loss.detach()]
        if not bool(torch.stack(checks).isfinite().all()):
            raise NonFiniteLossError(f"non-finite loss at update {self.updates} (critic {float(critic_loss):.3g}, "
                                     f"actor {float(actor_loss):.3g}, alpha {float(alpha_loss):.3g}); the run's "
                                     f"last checkpoint holds the state before it")
        m.after_update()
        self.updates += 1
        metrics.update(critic_loss=critic_loss.detach(), actor_loss=actor_loss.detach(),
                       alpha_loss=alpha_loss.detach(), alpha=alpha.detach(), actor_logprob=logp.detach().mean(),
                       critic_q1=q1.detach().mean(), critic_target_q=target.mean(), batch_reward=reward.mean())
        return metrics

    # ---- the hand-over and features --------------------------------------------------------------------
    def transfer_modules(self) -> List[str]:
        """The encoder, then the method's choice (the actor and the critic trunk, as CEURL init_from); the Q
        heads, the critic target, the temperature, the optimisers and every method module stay fresh."""
        return ["encoder"] + list(self.method.transfer_modules())

    @torch.no_grad()
    def features(self, batch: Dict[str, Tensor]) -> Tensor:
        """Frames (B,T,3,P,P) -> the critic trunk's features (B,T,feature_dim) of each step's stack (the
        frames t-k+1 .. t of the sequence, clamped at its start), for t-SNE."""
        x = batch[self.obs_key].to(self.device)
        b, t = x.shape[:2]
        idx = (torch.arange(t, device=x.device)[:, None] - torch.arange(self.stack - 1, -1, -1, device=x.device)).clamp(min=0)
        stacks = x[:, idx].flatten(2, 3)                                     # (B,T,3k,P,P)
        return self.critic.trunk(self.encoder(stacks.flatten(0, 1))).view(b, t, -1)

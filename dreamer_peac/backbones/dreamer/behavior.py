"""Behaviour learning in imagination (DreamerV2): rollout, lambda-returns, actor and critic.

A Behavior is an nn.Module with
    param_groups() -> {group: (params, lr)}        one Adam per group, built by the agent
    losses(wm, method, start) -> ({group: loss}, metrics)
    act(feat, extras, state, mode) -> (action (B,A), replay outputs {key: (B,...)}, state)
    before_update(updates) / after_update(updates)
    replay_spec -> {key: (shape, dtype)}
`ActorCritic` is the default; a method may return another one from `Method.make_behavior`.

Trajectory convention (DreamerV2): feat[0] is the start state, action[t] (t >= 1) led to feat[t] and is
chosen by the actor at feat[t-1]; reward[t] = r(feat[t]). The lambda-return
    R_t = r_t + d_t * ((1 - lam) * V(feat_{t+1}) + lam * R_{t+1}),   R_H = V(feat_H)
is computed for t = 0..H-1 with the slow critic; the actor at feat[t] is scored by R_{t+1}.
"""
from __future__ import annotations

import copy
from typing import Callable, Dict, Tuple

import torch
from torch import nn

from .nets import Actor, ScalarHead, StreamNorm, region, unit_normal_nll

Tensor = torch.Tensor


def lambda_return(reward: Tensor, value: Tensor, discount: Tensor, bootstrap: Tensor, lam: float) -> Tensor:
    """reward, value, discount (H, N); bootstrap (N,) = V(feat_H) -> returns (H, N), float32: the arithmetic
    runs in fp32 whatever the inputs' dtype (bf16 returns of 50-100 would be rounded to 0.25-0.5)."""
    reward, value, discount, bootstrap = (x.float() for x in (reward, value, discount, bootstrap))
    next_value = torch.cat([value[1:], bootstrap[None]], 0)
    inputs = reward + discount * next_value * (1 - lam)
    out, last = [], bootstrap
    for t in reversed(range(reward.shape[0])):
        last = inputs[t] + discount[t] * lam * last
        out.append(last)
    return torch.stack(out[::-1], 0)


def cat_inputs(feat: Tensor, extras: Dict[str, Tensor], order) -> Tensor:
    """cat(feat, *extras in `order`) along the last dim; extras broadcast over leading time dims."""
    if not order:
        return feat
    parts = [feat] + [extras[k].to(feat.dtype).expand(*feat.shape[:-1], extras[k].shape[-1]) for k in order]
    return torch.cat(parts, -1)


def imagine(wm, policy: Callable[[Tensor, int], Tuple[Tensor, Dict[str, Tensor]]], start: Dict[str, Tensor],
            horizon: int) -> Dict[str, Tensor]:
    """Roll the RSSM prior forward from N start states.

    policy(sg(feat_t) (N,F), t) -> (action (N,A) with gradient, {name: (N,) per-step stats such as entropy})
    start: stoch (N,S,C), deter (N,D), feat (N,F) (detached posterior states).
    -> feat (H+1,N,F), stoch, deter, action (H+1,N,A) (action[0] = 0), and each policy stat (H,N)
       (stat[t] belongs to the actor at feat[t]).
    Under train.compile, `wm.compiled_imagine` (WorldModel.compile_update) is torch.compile of this function:
    the H-step rollout (RSSM prior and actor) runs as one graph, forward and backward, with static shapes;
    without grad (nothing trains on it) the eager loop runs."""
    compiled = region(None, getattr(wm, "compiled_imagine", None))
    if compiled is not None:
        return compiled(wm, policy, start, horizon)
    stoch, deter, feat = start["stoch"], start["deter"], start["feat"]
    feats, stochs, deters, actions, stats = [feat], [stoch], [deter], [], {}
    for t in range(horizon):
        action, stat = policy(feat.detach(), t)
        stoch, deter, _ = wm.rssm.img_step(stoch, deter, action)
        feat = wm.rssm.feat(stoch, deter)
        feats.append(feat), stochs.append(stoch), deters.append(deter), actions.append(action)
        for k, v in stat.items():
            stats.setdefault(k, []).append(v)
    actions.insert(0, torch.zeros_like(actions[0]))
    traj = dict(feat=torch.stack(feats), stoch=torch.stack(stochs), deter=torch.stack(deters),
                action=torch.stack(actions))
    traj.update({k: torch.stack(v) for k, v in stats.items()})
    return traj


class SlowCritic:
    """Mixin for behaviours with a `critic` and a `slow_critic`: the slow copy is refreshed every
    `model.slow_critic_every` updates, at the start of the update (as DreamerV2). `self.cfg` is the
    model config."""

    def before_update(self, updates: int) -> None:
        if updates % self.cfg.slow_critic_every == 0:
            self.slow_critic.load_state_dict(self.critic.state_dict())

    def after_update(self, updates: int) -> None:
        pass


class ActorCritic(SlowCritic, nn.Module):
    """DreamerV2 actor-critic over cat(feat, extras). Groups: "actor", "critic". Slow critic copied every
    `model.slow_critic_every` updates (at the start of the update, as DreamerV2)."""

    def __init__(self, cfg, feat_dim: int, act_dim: int, extra_inputs: Dict[str, int], actor_entropy: float):
        super().__init__()
        m = cfg.model
        self.cfg = m
        self.extra_order = list(extra_inputs)
        inp = feat_dim + sum(extra_inputs.values())
        self.act_dim = act_dim
        self.actor_entropy = actor_entropy
        self.actor = Actor(inp, act_dim, m.head_layers, m.head_units, m.actor_init_std, m.actor_min_std,
                           m.actor_dist)
        self.critic = ScalarHead(inp, m.head_layers, m.head_units)
        self.slow_critic = copy.deepcopy(self.critic).requires_grad_(False)
        self.return_norm = StreamNorm(m.return_norm_momentum, enabled=m.return_norm)
        self.compiled_score = None      # torch.compile(self.score) under train.compile (compile_regions)

    replay_spec: Dict = {}

    def param_groups(self):
        return {"actor": (list(self.actor.parameters()), self.cfg.actor_lr),
                "critic": (list(self.critic.parameters()), self.cfg.critic_lr)}

    # ---- acting ----------------------------------------------------------------------------------
    def act(self, feat: Tensor, extras: Dict[str, Tensor], state, mode: str):
        dist = self.actor(cat_inputs(feat, extras, self.extra_order))
        action = dist.mode() if mode == "eval" else dist.rsample()
        return action, {}, state

    # ---- learning --------------------------------------------------------------------------------
    def losses(self, wm, method, start: Dict[str, Tensor]):
        if not getattr(method, "behavior_ready", True):     # the method holds back behaviour training
            return {}, {}
        m = self.cfg
        extras = method.start_inputs(start)                                # {name: (N, dim)}, fixed
        extras = {k: v.detach() for k, v in extras.items()}
        reinforce = m.actor_grad == "reinforce"

        def policy(feat, t):
            dist = self.actor(cat_inputs(feat, extras, self.extra_order))
            action = dist.rsample()
            stat = dict(entropy=dist.entropy())
            if reinforce:
                action = action.detach()
                stat["logp"] = dist.log_prob(action)
            return action, stat

        traj = imagine(wm, policy, start, m.horizon)
        traj["extras"], traj["embodiment_id"] = extras, start["embodiment_id"]
        return region(self.score, self.compiled_score)(wm, method, traj, extras)

    def compile_regions(self, opts) -> None:
        """train.compile: `score` (reward, returns, actor and critic losses) as a compiled region."""
        self.compiled_score = torch.compile(self.score, **opts)

    def score(self, wm, method, traj: Dict[str, Tensor], extras: Dict[str, Tensor]):
        """The imagined trajectory's reward (the method's), lambda-returns and the actor and critic losses
        -> ({"actor", "critic"}, metrics)."""
        m = self.cfg
        reinforce = m.actor_grad == "reinforce"
        reward, metrics = method.reward(traj, wm)                           # (H+1, N)
        reward = self.return_norm(reward.float())
        inp = cat_inputs(traj["feat"], extras, self.extra_order)           # (H+1, N, F+X)
        value = self.slow_critic(inp).float()                              # (H+1, N)
        disc = wm.predict_discount(traj["feat"])                            # (H+1, N)
        weight = torch.cumprod(torch.cat([torch.ones_like(disc[:1]), disc[:-1]], 0), 0).detach()
        target = lambda_return(reward[:-1], value[:-1], disc[:-1], value[-1], m.lam)   # (H, N)

        ent = traj["entropy"][:-1]                                          # actor at feat[0..H-2]
        if reinforce:
            advantage = (target[1:] - value[:-2]).detach()
            objective = traj["logp"][:-1] * advantage
        else:
            objective = target[1:]
        bonus = self.actor_entropy * ent                                    # (H-1, N)
        actor_loss = -(weight[:-2] * (objective + bonus)).mean()

        value_target = target.detach()
        if m.critic_target_entropy and not reinforce:   # the official in-place side effect (config.py)
            value_target = torch.cat([value_target[:1], value_target[1:] + bonus.detach()], 0)
        value_pred = self.critic(inp[:-1].detach()).float()                 # (H, N)
        critic_loss = (weight[:-1] * unit_normal_nll(value_pred, value_target, 0)).mean()
        metrics = {**metrics, "actor_loss": actor_loss.detach(), "critic_loss": critic_loss.detach(),
                   "actor_entropy": ent.detach().mean(), "imag_reward": reward.detach().mean(),
                   "imag_return": target.detach().mean(), "imag_value": value_pred.detach().mean()}
        return {"actor": actor_loss, "critic": critic_loss}, metrics

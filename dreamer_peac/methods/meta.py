"""The fine-tuning meta-controller of the skill methods (PEAC-DIAYN, DIAYN, DIAYN-Context).

PEAC (NeurIPS 2024) Sec. 4: "an embodiment-aware meta-controller pi(z | e, tau), which inputs the state and
predicted context and then outputs the skill", extending Choreographer's (Mazzaglia et al. 2022) skill
selector. Official code facts (CEURL `ContextMetaCtrlAC`):

    meta-controller  pi(z | feat [, c]): MLP model.head_layers x model.head_units (4 x 400, ELU) -> K logits,
                     a one-hot categorical over the K skills; a skill is chosen at EVERY step (sampled when
                     exploring, the mode in eval). Its own Adam (method.meta_lr).
    critic           V(feat [, c]) (same MLP shape -> 1), slow copy every model.slow_critic_every updates.
    skill actor      pi(a | feat, [c,] z): the pre-trained actor, fine-tuned by dynamics backprop
                     (model.actor_grad) on the same lambda-returns.
    returns          R^lambda of the extrinsic reward head (method.reward in finetune), bootstrapped by the
                     slow critic; discount weights as DreamerV2.
    meta loss        -mean(w * (log pi(z_t | s_t) * sg(R_{t+1} - V_slow(s_t)) + meta_ent * H[pi(. | s_t)]))
                     REINFORCE: the skill is a detached sample and the features are detached, so this loss
                     reaches the meta-controller only, and the actor's dynamics gradient never reaches it.
    context          recomputed from the frozen embodiment head at every imagined step (as the official
                     `selector_imagine`) and at every env step.

Step convention (behavior.py): at feat[t] the meta-controller picks z_t and the skill actor picks
action[t+1] from cat(feat[t], c_t, z_t); both are scored by R_{t+1}.
"""
from __future__ import annotations

import copy
from typing import Callable, Dict

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

from ..backbones.dreamer.behavior import SlowCritic, cat_inputs, imagine, lambda_return
from ..backbones.dreamer.nets import ScalarHead, StreamNorm, mlp, unit_normal_nll

Tensor = torch.Tensor


class MetaController(nn.Module):
    """pi(z | x): MLP -> K logits. `forward(x)` -> float32 logits (..., K)."""

    def __init__(self, inp: int, num_skills: int, layers: int, units: int):
        super().__init__()
        self.net = mlp(inp, num_skills, layers, units)
        self.num_skills = num_skills

    def forward(self, x: Tensor) -> Tensor:
        return self.net(x).float()

    @staticmethod
    def sample(logits: Tensor) -> Tensor:
        """One-hot sample (no straight-through gradient) of the categorical per row. (..., K)."""
        probs = logits.detach().softmax(-1)
        idx = torch.multinomial(probs.reshape(-1, probs.shape[-1]), 1).view(probs.shape[:-1])
        return F.one_hot(idx, probs.shape[-1]).float()

    @staticmethod
    def mode(logits: Tensor) -> Tensor:
        return F.one_hot(logits.argmax(-1), logits.shape[-1]).float()

    @staticmethod
    def log_prob(logits: Tensor, z: Tensor) -> Tensor:
        return (logits.log_softmax(-1) * z).sum(-1)

    @staticmethod
    def entropy(logits: Tensor) -> Tensor:
        logp = logits.log_softmax(-1)
        return -(logp.exp() * logp).sum(-1)


class MetaSkillBehavior(SlowCritic, nn.Module):
    """Behavior (see behavior.py) for fine-tuning a skill method. Groups: "actor" (skill actor, model.actor_lr),
    "critic" (model.critic_lr), "meta" (method.meta_lr). Submodules: actor (copied from the snapshot as
    `behavior.actor`), meta, critic, slow_critic (fresh)."""

    def __init__(self, cfg, feat_dim: int, num_skills: int, context_dims: Dict[str, int],
                 default_factory: Callable[[], nn.Module], actor_entropy: float):
        super().__init__()
        m = cfg.model
        self.cfg = m
        self.meta_ent = cfg.method.meta_ent
        self.meta_lr = cfg.method.meta_lr
        self.actor_entropy = actor_entropy
        self.num_skills = num_skills
        base = default_factory()               # DreamerV2 actor-critic over cat(feat, [c,] z)
        self.extra_order = list(base.extra_order)
        if self.extra_order[-1:] != ["skill"] or set(self.extra_order[:-1]) != set(context_dims):
            raise ValueError(f"skill actor inputs {self.extra_order} do not match context {list(context_dims)} + skill")
        self.context_order = self.extra_order[:-1]
        self.actor = base.actor                # its critic is not used (the meta critic replaces it)
        inp = feat_dim + sum(context_dims.values())
        self.meta = MetaController(inp, num_skills, m.head_layers, m.head_units)
        self.critic = ScalarHead(inp, m.head_layers, m.head_units)
        self.slow_critic = copy.deepcopy(self.critic).requires_grad_(False)
        self.return_norm = StreamNorm(m.return_norm_momentum, enabled=m.return_norm)

    @property
    def replay_spec(self):
        return {"skill": ((self.num_skills,), np.dtype(np.float32))}

    def param_groups(self):
        return {"actor": (list(self.actor.parameters()), self.cfg.actor_lr),
                "critic": (list(self.critic.parameters()), self.cfg.critic_lr),
                "meta": (list(self.meta.parameters()), self.meta_lr)}

    # ---- acting ----------------------------------------------------------------------------------
    def choose_skill(self, feat: Tensor, context: Dict[str, Tensor], mode: str) -> Tensor:
        logits = self.meta(cat_inputs(feat, context, self.context_order))
        return self.meta.mode(logits) if mode == "eval" else self.meta.sample(logits)

    def act(self, feat: Tensor, extras: Dict[str, Tensor], state, mode: str):
        context = {k: extras[k] for k in self.context_order}
        skill = self.choose_skill(feat, context, mode)
        dist = self.actor(cat_inputs(feat, {**context, "skill": skill}, self.extra_order))
        action = dist.mode() if mode == "eval" else dist.rsample()
        return action, {"skill": skill}, state

    # ---- learning --------------------------------------------------------------------------------
    def losses(self, wm, method, start: Dict[str, Tensor]):
        if not method.behavior_ready:                          # e.g. Choreographer's reward-smoothing gate
            return {}, {}
        m = self.cfg
        reinforce = m.actor_grad == "reinforce"

        def policy(feat, t):                                   # feat is detached by `imagine`
            context = method.context_inputs(feat)              # frozen net, recomputed every step
            logits = self.meta(cat_inputs(feat, context, self.context_order))
            skill = self.meta.sample(logits)                   # detached one-hot
            dist = self.actor(cat_inputs(feat, {**context, "skill": skill}, self.extra_order))
            action = dist.rsample()
            stat = dict(entropy=dist.entropy(), meta_logp=self.meta.log_prob(logits, skill),
                        meta_entropy=self.meta.entropy(logits), skill=skill)
            if reinforce:
                action = action.detach()
                stat["logp"] = dist.log_prob(action)
            return action, stat

        traj = imagine(wm, policy, start, m.horizon)
        traj["extras"] = {k: v.detach() for k, v in method.start_inputs(start).items()}
        traj["embodiment_id"] = start["embodiment_id"]
        reward, metrics = method.reward(traj, wm)              # extrinsic reward head in fine-tuning
        reward = self.return_norm(reward.float())
        context = method.context_inputs(traj["feat"])          # (H+1, N, C) or {}
        inp = cat_inputs(traj["feat"], context, self.context_order).detach()
        value = self.slow_critic(inp).float()                  # (H+1, N)
        disc = wm.predict_discount(traj["feat"])
        weight = torch.cumprod(torch.cat([torch.ones_like(disc[:1]), disc[:-1]], 0), 0).detach()
        target = lambda_return(reward[:-1], value[:-1], disc[:-1], value[-1], m.lam)   # (H, N)

        # skill actor: dynamics backprop (or REINFORCE) on R_{t+1}, t = 0..H-2
        advantage = (target[1:] - value[:-2]).detach()
        ent = traj["entropy"][:-1]
        objective = traj["logp"][:-1] * advantage if reinforce else target[1:]
        actor_loss = -(weight[:-2] * (objective + self.actor_entropy * ent)).mean()
        # meta-controller: REINFORCE with the slow critic as baseline
        meta_ent = traj["meta_entropy"][:-1]
        meta_obj = traj["meta_logp"][:-1] * advantage + self.meta_ent * meta_ent
        meta_loss = -(weight[:-2] * meta_obj).mean()
        # critic
        value_pred = self.critic(inp[:-1]).float()
        critic_loss = (weight[:-1] * unit_normal_nll(value_pred, target.detach(), 0)).mean()

        skills_used = (traj["skill"].sum((0, 1)) > 0).sum().float()
        metrics = {**metrics, "actor_loss": actor_loss.detach(), "critic_loss": critic_loss.detach(),
                   "meta_loss": meta_loss.detach(), "actor_entropy": ent.detach().mean(),
                   "meta_entropy": meta_ent.detach().mean(), "meta_skills_used": skills_used.detach(),
                   "imag_reward": reward.detach().mean(), "imag_return": target.detach().mean(),
                   "imag_value": value_pred.detach().mean()}
        return {"actor": actor_loss, "critic": critic_loss, "meta": meta_loss}, metrics

"""DIAYN (Eysenbach et al. 2018, "Diversity is All You Need") on Dreamer features, and the skill machinery
shared by PEAC-DIAYN and DIAYN-Context (methods/peac_diayn.py).

Pre-training (phase=pretrain)
    skills: K = method.num_skills one-hot vectors z, uniform prior p(z) = 1/K.
    acting: a skill is drawn uniformly at every episode start (`is_first`) and every method.skill_every
        agent steps after it (the policy state holds the skill and a step counter); it is stored in replay
        under "skill" (K,) float32 and is an extra actor/critic input: actor(cat(feat, [c,] z)).
    imagination: every start state gets a fresh uniform skill, fixed along its trajectory.
    discriminator q(z | feat): `SkillNet`, trunk F -> U -> U (ReLU, U = method.skill_units) and a skill head
        U -> K; its own Adam (lr method.skill_lr) on DETACHED replay posterior features.
    reward: R_DIAYN(feat_t) = diayn_scale * (log q(z | feat_t) - log p(z)) = log_softmax(q(feat_t))[z] + log K,
        normalised by a running mean |r| (method.reward_norm, momentum method.reward_norm_momentum).

    Discriminator training data (a choice; the official code and mastering-urlb do the same): REPLAY
    posterior features with the STORED skill, not imagined ones. The pairing is the URLB one: a feature is
    labelled with the skill that chose the action leading to it. Under this repository's step convention
    (skill[t] is the skill active at obs_t, action[t] led to obs_t) that is
        (feat[:, t], skill[:, t-1]) for t >= 1 where not is_first[:, t],
    which is the same pairing the imagined reward uses (feat[t], t >= 1, came from actions chosen under z).
    The official replay stores with obs t the skill whose action produced it, and at an episode start the
    skill drawn at the reset (dreamer_pretrain.py:223-269); its discriminator trains on ALL B*T steps
    (diayn.py:153-165). Ours under protocol.variant=official (`official_skill_labels`): every step t,
    labelled skill[:, t-1], and skill[:, t] where is_first[:, t] (step 0 of every window: the window's first
    stored skill, which the official's equals unless a skill switch falls exactly there). Under corrected /
    symmetric only the pairs above (t >= 1, not an episode start): obs 0's official label is a skill that
    did not produce it.

    Plain DIAYN's trunk width is the feature size F (method.diayn_units=0, official: hidden_dim =
    wm.inp_size, CEURL agent/diayn.py:46); PEAC-DIAYN and DIAYN-Context use method.skill_units (50).

Fine-tuning (phase=finetune, also phase=train)
    copied from the snapshot: wm.encoder, wm.rssm, wm.decoder, method.skill_net (then FROZEN: no gradient,
    no optimiser) and behavior.actor (the skill actor). The reward is the world model's extrinsic reward
    head (base class), reward normalisation is off, the world model is shaped by [decoder] only under
    protocol.variant=official (configs/agent/diayn_dreamer.yaml:7). Two ways to choose skills:
    * meta (PEAC-DIAYN and DIAYN-Context always; plain DIAYN under protocol.variant=symmetric or
      method.diayn_finetune=meta): a fresh meta-controller pi(z | feat [, c]) picks a skill at every step
      (methods/meta.py `MetaSkillBehavior`, hooked in through `make_behavior`). Plain DIAYN has no
      embodiment head, so its meta-controller sees the feature only.
    * regress (plain DIAYN's official default, CEURL agent/diayn.py:113-151 `regress_meta`): during the seed
      frames skills are drawn as in pre-training; on the first update ONE skill is fixed for the rest of
      the run,
          z* = argmax_k mean_b( sum_t r[b,t] * sum_t log pi(a[b,t] | feat[b,t], z_k) )
      over a replay batch (a[b,t] is the stored action that led to obs t, paired with feat t as the
      official code pairs them), and the actor-critic fine-tunes with z* as its fixed skill input.
      Under protocol.variant=official the score is the official one as released: its return (B,1) times
      log pi (B,) broadcasts to B x B, so score_k = mean_b(R_b) * mean_b(log pi_k) and the return weighting
      cancels (diayn.py:126,137-139, the same in cic.py:176,187-189 and lsd.py:131,142-144); corrected /
      symmetric: the per-window product above.
    Skill-actor entropy in fine-tuning, NOT the pre-training method.actor_ent (PEAC-DIAYN's 0.1): the
    regressed skill's actor-critic uses model.actor_ent (1e-4, the official `finetune_mode`, diayn.py:60-65);
    a meta-controller's skill executor has NO entropy term, as the official executor loss
    `-(weight * target[1:]).mean()` (peac_diayn.py:619-646; Choreographer's MetaCtrlAC, skill_utils.py:268,294).
    method.finetune_actor_ent=X sets it for any of them (1e-4: every fine-tuned actor alike).
"""
from __future__ import annotations

import math
from typing import Dict, List, Optional

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

from ..backbones.dreamer.nets import StreamNorm
from ..backbones.dreamer.nets.heads import orthogonal_init
from .base import Method

Tensor = torch.Tensor


# ---- pure functions --------------------------------------------------------------------------------
def random_skills(n: int, num_skills: int, device) -> Tensor:
    """(n, K) uniform one-hot skills (float32)."""
    idx = torch.randint(num_skills, (n,), device=device)
    return F.one_hot(idx, num_skills).float()


def diayn_reward(logits: Tensor, skill: Tensor) -> Tensor:
    """R_DIAYN = log q(z | feat) - log p(z) = log_softmax(logits)[z] - log(1/K).
    logits (..., K); skill one-hot broadcastable to (..., K) -> (...)."""
    k = logits.shape[-1]
    logq = logits.float().log_softmax(-1)
    idx = skill.argmax(-1).expand(logq.shape[:-1])
    return logq.gather(-1, idx[..., None]).squeeze(-1) + math.log(k)


def resample_skills(skill: Tensor, count: Tensor, is_first: Tensor, every: int, draw=None):
    """Skill schedule of the policy state, without host syncs.
    skill (B,K) current skills, count (B,) int64 steps since the last draw, is_first (B,) bool.
    A new skill is drawn where `is_first` or `count >= every`; -> (skill, count + 1 / 1).
    draw(n, device) -> (n, K) draws it (default: uniform one-hot; APS/CIC: unit Gaussian directions)."""
    redraw = is_first.bool() | (count >= every)
    draw = draw or (lambda n, device: random_skills(n, skill.shape[-1], device))
    new = draw(skill.shape[0], skill.device).to(skill.dtype)
    skill = torch.where(redraw[:, None], new, skill)
    count = torch.where(redraw, torch.zeros_like(count), count) + 1
    return skill, count


def official_skill_labels(batch: Dict[str, Tensor]) -> Tensor:
    """(B,T,K): the skill the official replay stores with obs t: the one whose action produced obs t (ours
    at t-1), and at an episode start (every window's step 0) the skill stored there (ours at t)
    (dreamer_pretrain.py:223-269). Used by the official forms of the replay skill losses."""
    skill = batch["skill"].float()
    prev = torch.cat([skill[:, :1], skill[:, :-1]], 1)
    return torch.where(batch["is_first"].bool()[..., None], skill, prev)


@torch.no_grad()
def regress_skill(agent, batch: Dict[str, Tensor], num_skills: int, broadcast: bool = False) -> Tensor:
    """Official `regress_meta` (CEURL agent/diayn.py:113-151): the skill whose actor best explains the
    batch's actions, weighted by the episode-window return.
        score_k = mean_b( sum_t r[b,t] * sum_t log pi(a[b,t] | cat(feat[b,t], z_k)) ),  z* = onehot(argmax_k)
    broadcast=True: the official score as released, whose (B,1) return times the (B,) log-likelihood is a
    B x B product, score_k = mean_b(R_b) * mean_b(log pi_k) (diayn.py:126,137-139).
    batch: reward (B,T), action (B,T,A) and the observations; -> z* (K,) float32."""
    feat = agent.observe(batch)["feat"]                                      # (B,T,F)
    ret = batch["reward"].float().sum(1)                                     # (B,)
    action = batch["action"].float()
    scores = []
    for k in range(num_skills):
        z = F.one_hot(torch.full(feat.shape[:-1], k, device=feat.device), num_skills).float()
        logp = agent.behavior.actor(torch.cat([feat, z], -1)).log_prob(action).sum(1)   # (B,)
        scores.append((ret[:, None] * logp[None, :]).mean() if broadcast else (ret * logp).mean())
    return F.one_hot(torch.stack(scores).argmax(), num_skills).float()


class SkillNet(nn.Module):
    """Shared trunk F -> U -> U (ReLU) with a skill head U -> K and (if num_embodiments) an embodiment head
    U -> N (PEAC-DIAYN's q(z, e | feat), official code facts). forward(feat) -> (skill logits, emb logits|None)."""

    def __init__(self, feat_dim: int, units: int, num_skills: int, num_embodiments: int = 0):
        super().__init__()
        self.trunk = nn.Sequential(nn.Linear(feat_dim, units), nn.ReLU(), nn.Linear(units, units), nn.ReLU())
        self.skill_head = nn.Linear(units, num_skills)
        self.emb_head = nn.Linear(units, num_embodiments) if num_embodiments else None
        orthogonal_init(self)       # official diayn.py:25, peac_diayn.py:33 (utils.weight_init)

    def forward(self, feat: Tensor):
        h = self.trunk(feat)
        emb = self.emb_head(h).float() if self.emb_head is not None else None
        return self.skill_head(h).float(), emb


# ---- the method ------------------------------------------------------------------------------------
class DIAYN(Method):
    name = "diayn"
    uses_context = False     # PEAC-DIAYN / DIAYN-Context: embodiment head + context input
    use_r_ce = False         # PEAC-DIAYN only: R_CE in the reward
    official_finetune_heads = ("decoder",)

    def __init__(self, cfg, feat_dim, act_dim, num_embodiments):
        super().__init__(cfg, feat_dim, act_dim, num_embodiments)
        mc = cfg.method
        self.num_skills = mc.num_skills
        self.skill_every = mc.skill_every
        self.finetuning = self.phase != "pretrain"
        units = mc.skill_units if self.uses_context else (mc.diayn_units or feat_dim)
        self.skill_net = SkillNet(feat_dim, units, mc.num_skills, num_embodiments if self.uses_context else 0)
        self.reward_norm = StreamNorm(mc.reward_norm_momentum, enabled=mc.reward_norm)
        mode = mc.diayn_finetune
        if mode == "auto":
            mode = "regress" if self.official else "meta"
        self.regress = self.finetuning and not self.uses_context and mode == "regress"
        # the regressed skill z* (K,) and whether it is set; buffers, so checkpoints keep them
        self.register_buffer("solved_skill", torch.zeros(mc.num_skills))
        self.register_buffer("solved", torch.zeros((), dtype=torch.bool))

    @property
    def official_finetune_ent(self):
        """0 for a meta-controller's skill executor (no entropy term in the official executor loss,
        peac_diayn.py:619-646); None (model.actor_ent) for the regressed skill's actor-critic."""
        return 0.0 if self.finetuning and not self.regress else None

    # ---- context hooks (PEAC-DIAYN overrides) --------------------------------------------------
    def context_dims(self) -> Dict[str, int]:
        return {}

    def context_inputs(self, feat: Tensor) -> Dict[str, Tensor]:
        """{name: (..., dim)} context extras of a feature (detached); {} for plain DIAYN."""
        return {}

    # ---- 1. losses ------------------------------------------------------------------------------
    def aux_groups(self):
        groups = super().aux_groups()
        if not self.finetuning:     # frozen in fine-tuning: no optimiser
            groups["skill"] = (["skill_net"], self.cfg.method.skill_lr)
        return groups

    def aux_losses(self, post, batch):
        losses, metrics = super().aux_losses(post, batch)
        if self.finetuning:
            return losses, metrics
        feat = post["feat"].detach()                                         # (B,T,F)
        skill_logits, emb_logits = self.skill_net(feat)
        if self.official_forms:     # every step, with the official replay's labels (module doc)
            labels = official_skill_labels(batch).argmax(-1).long()          # (B,T)
            valid = torch.ones(labels.shape, device=labels.device)
            logits = skill_logits
        else:   # label feat[t] with the skill that chose the action leading to it: skill[t-1] (module doc)
            labels = batch["skill"][:, :-1].argmax(-1).long()                # (B,T-1)
            valid = (~batch["is_first"][:, 1:].bool()).float()               # (B,T-1)
            logits = skill_logits[:, 1:]
        ce = F.cross_entropy(logits.flatten(0, 1), labels.flatten(), reduction="none")
        denom = valid.sum().clamp(min=1)
        skill_ce = (ce * valid.flatten()).sum() / denom
        correct = (logits.argmax(-1) == labels).float()
        metrics["skill_ce"] = skill_ce.detach()
        metrics["skill_acc"] = ((correct * valid).sum() / denom).detach()
        loss = skill_ce
        emb_loss, emb_metrics = self.embodiment_loss(emb_logits, batch)
        if emb_loss is not None:
            loss = loss + emb_loss
        metrics.update(emb_metrics)
        losses["skill"] = loss
        return losses, metrics

    def embodiment_loss(self, emb_logits: Optional[Tensor], batch):
        return None, {}

    # ---- 2. reward ------------------------------------------------------------------------------
    def intrinsic_reward(self, traj, wm):
        skill_logits, emb_logits = self.skill_net(traj["feat"])             # (H+1,N,K)
        rd = diayn_reward(skill_logits, traj["extras"]["skill"][None])      # (H+1,N)
        reward = self.cfg.method.diayn_scale * rd
        metrics = {"r_diayn": rd.detach().mean()}
        extra, extra_metrics = self.extra_reward(emb_logits, traj)
        if extra is not None:
            reward = reward + extra
        metrics.update(extra_metrics)
        return self.reward_norm(reward), metrics

    def extra_reward(self, emb_logits: Optional[Tensor], traj):
        return None, {}

    # ---- 3. extra inputs ------------------------------------------------------------------------
    def extra_inputs(self) -> Dict[str, int]:
        return {**super().extra_inputs(), **self.context_dims(), "skill": self.num_skills}

    def start_inputs(self, start):
        extras = {**super().start_inputs(start), **self.context_inputs(start["feat"])}
        n, device = start["feat"].shape[0], start["feat"].device
        if self.regress:            # the one regressed skill z* for every start state
            extras["skill"] = self.solved_skill.expand(n, self.num_skills)
        elif not self.finetuning:   # meta fine-tuning: the meta-controller picks the skill at every step
            extras["skill"] = self.draw_skills(n, device)
        return extras

    def draw_skills(self, n: int, device) -> Tensor:
        """(n, K) skills from the prior p(z): uniform one-hot (APS/CIC override: unit Gaussian directions)."""
        return random_skills(n, self.num_skills, device)

    def init_policy_state(self, batch_size, device):
        # count starts at skill_every so the very first step always draws a skill
        return dict(skill=torch.zeros(batch_size, self.num_skills, device=device),
                    count=torch.full((batch_size,), self.skill_every, dtype=torch.long, device=device))

    def policy_inputs(self, feat, obs, state, mode):
        extras, out, state = super().policy_inputs(feat, obs, state, mode)
        extras = {**extras, **self.context_inputs(feat)}                     # recomputed every step
        if self.finetuning and not self.regress:
            return extras, out, state
        if state is None:
            state = self.init_policy_state(feat.shape[0], feat.device)
        skill, count = resample_skills(state["skill"], state["count"], obs["is_first"].to(feat.device),
                                       self.skill_every, self.draw_skills)
        if self.regress:            # z* once regressed (no host sync: torch.where on the flag)
            skill = torch.where(self.solved, self.solved_skill.expand_as(skill), skill)
        state = {**state, "skill": skill, "count": count}
        return {**extras, "skill": skill}, {**out, "skill": skill}, state

    @property
    def replay_spec(self):
        return {**super().replay_spec, "skill": ((self.num_skills,), np.dtype(np.float32))}

    # ---- 4. hand-over ---------------------------------------------------------------------------
    def transfer_modules(self) -> List[str]:
        return super().transfer_modules() + ["method.skill_net"]

    def frozen_modules(self) -> List[str]:
        return super().frozen_modules() + (["method.skill_net"] if self.finetuning else [])

    # ---- 6. behaviour ---------------------------------------------------------------------------
    def prepare_update(self, batch, agent) -> None:
        if not self.regress or getattr(self, "_solved_seen", False):
            return                  # one host sync per run at most (not per update)
        if not bool(self.solved):
            self.solved_skill.copy_(regress_skill(agent, batch, self.num_skills, broadcast=self.official_forms))
            self.solved.fill_(True)
        self._solved_seen = True

    def make_behavior(self, default_factory):
        if not self.finetuning or self.regress:
            return default_factory()
        from .meta import MetaSkillBehavior
        return MetaSkillBehavior(self.cfg, self.feat_dim, self.num_skills, self.context_dims(),
                                 default_factory, self.actor_entropy)


# ---- the state-based DDPG adapter (backbone=ddpg) ----------------------------------------------------
from ..backbones.ddpg.method import SkillState, one_hot_skills  # noqa: E402


class DIAYNState(SkillState):
    """DIAYN on the DDPG backbone, as CEURL DMC_state agent/diayn.py codes it (configs/ddpg/method/diayn.yaml):
    K = 16 one-hot skills (method.num_skills), redrawn at every episode start and every 50 steps
    (method.skill_every), in pre-training AND fine-tuning (the official update_meta has no fine-tuning
    branch: a random skill every 50 steps, no skill selection; one random skill per evaluation call);
    q(z | s') = `SkillNet` (D -> W -> W -> K, ReLU, orthogonal; W = ddpg.hidden) on o_{t+3}, the n-step
    sampler's next_obs (diayn.py:15-29, 130-136); CE loss with its own Adam (ddpg.lr), then, after that
    step, the reward diayn_scale * `diayn_reward` = log q(z | s') + log K (diayn.py:89-98). The actor and
    critic see cat(s, z). The hand-over is the default (actor, critic trunk; q stays fresh)."""

    name = "diayn"
    paper_name = "DIAYN"
    group = "skill"
    summary = "skill discriminator reward log q(z|s) - log p(z)"
    reference = "Eysenbach et al. 2018, Diversity is All You Need"
    pretrains = True

    def __init__(self, cfg, obs_dim, act_dim, num_embodiments):
        super().__init__(cfg, obs_dim, act_dim, num_embodiments)
        self.meta_dim = cfg.method.num_skills
        self.skill_every = cfg.method.skill_every
        self.disc = SkillNet(obs_dim, cfg.ddpg.hidden, self.meta_dim)

    def draw_meta(self, n, device):
        return one_hot_skills(n, self.meta_dim, device)

    def groups(self):
        return {"diayn": (["disc"], self.cfg.ddpg.lr)}

    def losses(self, batch):
        logits, _ = self.disc(batch["next_obs"])                             # (B,K)
        labels = batch[self.meta_key].argmax(-1)                             # (B,)
        ce = F.cross_entropy(logits, labels)
        acc = (logits.argmax(-1) == labels).float().mean()
        return {"diayn": ce}, {"diayn_ce": ce.detach(), "diayn_acc": acc.detach()}, None

    @torch.no_grad()
    def intrinsic_reward(self, batch):
        logits, _ = self.disc(batch["next_obs"])
        r = self.cfg.method.diayn_scale * diayn_reward(logits, batch[self.meta_key].float())
        return r, {"r_diayn": r.mean()}

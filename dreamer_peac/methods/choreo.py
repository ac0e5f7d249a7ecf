"""Choreographer (Mazzaglia et al. 2022, "Choreographer: Learning and Adapting Skills in Imagination"), as in
CEURL DMC_image/agent/choreo.py (configs/agent/choreo.yaml).

Pre-training: two behaviours learn in imagination from the same start states (choreo.py:470-490).
    explorer   an LBS actor-critic on feat (no extra inputs): the LBS head MLP(F -> model.head_layers x
               model.head_units ELU -> 1) regresses sg KL(post || prior) from sg feat (unit-variance Normal
               NLL, own Adam at model.wm_lr, choreo.py:298-300,432-442); the explorer's reward is
               lbs(imagined feat), with gradient into the feature, normalised by a running mean |r|
               (momentum 0.95, choreo.yaml reward_norm). The explorer is the policy that ACTS in pre-training
               (choreo.py:368-376); skills are not needed in replay.
    skill module  a VQ-VAE over the deterministic state h (choreo.py:99-276):
               enc: MLP(D -> C) and dec: MLP(C -> D), model.head_layers x model.head_units, LayerNorm + ELU;
               codebook: K = method.num_skills (64) codes of size C = method.choreo_code_dim (16), uniform
               in [0, 1) at init, moved by EMA (decay 0.99, eps 1e-5), not by gradient:
                   n_k <- d n_k + (1-d) max(count_k, 1)      (an unused code counts 1, as the official)
                   s_k <- d s_k + (1-d) sum_{i -> k} z_e,i
                   c_k  = s_k / ((n_k + eps) / (sum n + K eps) * sum n)
               loss on the detached posterior h of every replay step, straight-through:
                   L = MSE(dec(z_e + sg(c(z_e) - z_e)), h) + 1e-4 * MSE(z_e, sg c(z_e)),   z_e = enc(h)
               own Adam at model.actor_lr (the official skill module uses actor_opt). Every
               method.choreo_resample_every (200) updates each code unused since the last check is re-seeded
               from a batch encoding drawn with probability proportional to its distance to the nearest
               code (choreo.py:168-201).
    skill policy  a skill actor-critic over cat(feat, z), z a uniform one-hot of K per start state, fixed
               along the trajectory; reward (choreo.py:413-430)
                   r(h_t) = -||dec(c_z) - h_t||_2 + PBE(h_t)
               the code term keeps its gradient in h_t; PBE over all imagined h with k = 30, mean over k, no
               running-mean division, clip 1e-4, NO log (urlb.knn_entropy), detached. No reward
               normalisation (skill_reward_norm momentum 1.0). Actor entropy 0 for both behaviours.

Fine-tuning (choreo.py:340-350,502-514)
    copied: wm.encoder, wm.rssm, wm.decoder, the skill actor (`behavior.actor`) and the skill module with
    its codebook (`method.skill_module`, then frozen: the official never updates it in fine-tuning). The
    LBS head, the explorer and the skill critic are dropped. A meta-controller pi(z | feat) over the K codes
    picks a skill at every step and the skill actor is fine-tuned by dynamics backprop
    (methods/meta.py `MetaSkillBehavior`, the official `MetaCtrlAC`, skill_utils.py:199-377); extrinsic
    reward head, world-model grad heads [decoder], no reward normalisation, meta-controller entropy 1e-4.

    Official forms (protocol.variant=official, the default), with the corrected ones of
    protocol.variant=corrected (and symmetric):
    * reward smoothing: `finetune_mode` turns it on, and each update turns it off for good once a replay
      batch holds a raw reward > 1e-4; while it is on, no behaviour trains (choreo.py:342,492-499). Until
      then, and during the seed frames (the first 4000 frames, choreo.py:379), the skill actor acts on a
      random one-hot skill redrawn every method.skill_every (125, update_skill_every_step) agent steps and
      at episode starts, not on the meta-controller's (choreo.py:379-411). Here the gate is a buffer
      (`smoothing`, saved with the agent) read by `behavior_ready` and by the behaviour's `act`; the seed
      frames need no test of their own, as updates (and so the gate's opening) start after them.
      Corrected: the meta-controller acts and learns from the start (with dense DMC rewards the official
      gate opens on the first batch anyway);
    * the skill executor's loss has no entropy term (skill_utils.py:268,294, although finetune_mode sets
      skill_actor_ent to 1e-4, choreo.py:344); corrected: model.actor_ent (1e-4).

Source: the CEURL re-implementation (agent/choreo.py). The paper's own Choreographer numbers come from
the authors' repository (mazpie/choreographer, PEAC appendix), which this code was not checked against.

Deliberate difference from the official code: the codebook EMA and the resampling use the update's pre-step
encodings, committed after the update's finiteness check (one parameter snapshot per update, agent.py).
"""
from __future__ import annotations

from typing import Dict, List

import torch
import torch.nn.functional as F
from torch import nn

from ..backbones.dreamer.behavior import ActorCritic, cat_inputs
from ..backbones.dreamer.nets import ScalarHead, StreamNorm, unit_normal_nll
from .base import Method
from .diayn import random_skills, resample_skills
from .meta import MetaSkillBehavior
from .urlb import knn_entropy

Tensor = torch.Tensor


def ln_mlp(inp: int, out: int, layers: int, units: int) -> nn.Sequential:
    """`layers` x (Linear, LayerNorm, ELU), then Linear(units -> out)."""
    mods, dim = [], inp
    for _ in range(layers):
        mods += [nn.Linear(dim, units), nn.LayerNorm(units), nn.ELU()]
        dim = units
    mods.append(nn.Linear(dim, out))
    return nn.Sequential(*mods)


class VQCodebookEMA(nn.Module):
    """K codes of size C (buffer `codes` (K, C)), moved by EMA (module doc). `quantize(x)` -> (idx (M,), codes
    (M, C)); `stage(x, idx)` computes the EMA step and the usage counts, `commit()` stores them;
    `resample(x)` re-seeds the codes unused since the last resample from rows of x."""

    def __init__(self, num_codes: int, code_dim: int, decay: float = 0.99, eps: float = 1e-5):
        super().__init__()
        self.decay, self.eps = decay, eps
        codes = torch.rand(num_codes, code_dim)
        self.register_buffer("codes", codes)
        self.register_buffer("cluster_size", torch.zeros(num_codes))
        self.register_buffer("code_sum", codes.clone())
        self.register_buffer("usage", torch.zeros(num_codes))
        self._pending = None

    def quantize(self, x: Tensor):
        idx = torch.cdist(x.float(), self.codes).argmin(-1)
        return idx, self.codes[idx]

    @torch.no_grad()
    def stage(self, x: Tensor, idx: Tensor) -> None:
        x = x.detach().float()
        onehot = F.one_hot(idx, self.codes.shape[0]).float()                # (M, K)
        count = onehot.sum(0)
        d = self.decay
        size = d * self.cluster_size + (1 - d) * count.clamp(min=1)
        total = d * self.code_sum + (1 - d) * onehot.T @ x                  # (K, C)
        n = size.sum()
        smoothed = (size + self.eps) / (n + size.numel() * self.eps) * n
        self._pending = (size, total, total / smoothed[:, None], self.usage + count)

    @torch.no_grad()
    def commit(self) -> None:
        if self._pending is not None:
            for buf, val in zip((self.cluster_size, self.code_sum, self.codes, self.usage), self._pending):
                buf.copy_(val)
            self._pending = None

    @torch.no_grad()
    def resample(self, x: Tensor) -> int:
        """Re-seed each unused code from a row of x, drawn with probability proportional to the row's
        distance to its nearest code; reset the usage counts. -> the number of re-seeded codes."""
        x = x.detach().float()
        unused = (self.usage == 0).nonzero().flatten().tolist()
        done = 0
        for k in unused:
            dist = torch.cdist(x, self.codes).min(-1).values
            if float(dist.sum()) <= 0:
                break
            row = x[torch.multinomial(dist / dist.sum(), 1)].squeeze(0)
            self.codes[k] = row
            self.code_sum[k] = row
            done += 1
        self.usage.zero_()
        return done


class SkillModule(nn.Module):
    """VQ-VAE over the deterministic state: enc D -> C, codebook, dec C -> D (module doc)."""

    def __init__(self, deter: int, num_codes: int, code_dim: int, layers: int, units: int):
        super().__init__()
        self.encoder = ln_mlp(deter, code_dim, layers, units)
        self.decoder = ln_mlp(code_dim, deter, layers, units)
        self.codebook = VQCodebookEMA(num_codes, code_dim)

    def loss(self, h: Tensor):
        """h (M, D) detached -> (loss, metrics, z_e (M, C) detached); stages the codebook's EMA step."""
        h = h.float()
        z_e = self.encoder(h).float()
        idx, code = self.codebook.quantize(z_e.detach())
        recon = self.decoder(z_e + (code - z_e).detach()).float()           # straight-through
        rec = F.mse_loss(recon, h)
        commit = F.mse_loss(z_e, code)
        self.codebook.stage(z_e, idx)
        metrics = {"skill_rec_loss": rec.detach(), "skill_commit_loss": commit.detach(),
                   "skill_codes_used": (F.one_hot(idx, self.codebook.codes.shape[0]).sum(0) > 0).sum().float()}
        return rec + 1e-4 * commit, metrics, z_e.detach()

    def code_reward(self, skill: Tensor, deter: Tensor) -> Tensor:
        """-||dec(c_z) - h||_2. skill (N, K) one-hot, deter (H+1, N, D) -> (H+1, N), with gradient in h."""
        target = self.decoder(skill.float() @ self.codebook.codes).float()   # (N, D)
        return -(target[None] - deter.float()).norm(dim=-1)


class _View:
    """What an ActorCritic needs from a method: start_inputs and reward (one per Choreographer behaviour)."""

    def __init__(self, start_inputs, reward):
        self.start_inputs, self.reward = start_inputs, reward


class ChoreoBehavior(ActorCritic):
    """Pre-training behaviour: this ActorCritic is the SKILL policy over cat(feat, z) (its actor is the
    `behavior.actor` fine-tuning copies); `explorer` is the LBS actor-critic that acts. Groups: actor,
    critic (skill), explorer_actor, explorer_critic."""

    def __init__(self, cfg, feat_dim: int, act_dim: int, num_skills: int, actor_entropy: float):
        super().__init__(cfg, feat_dim, act_dim, {"skill": num_skills}, actor_entropy)
        self.explorer = ActorCritic(cfg, feat_dim, act_dim, {}, actor_entropy)

    def param_groups(self):
        groups = super().param_groups()
        groups.update({f"explorer_{k}": v for k, v in self.explorer.param_groups().items()})
        return groups

    def act(self, feat, extras, state, mode):
        return self.explorer.act(feat, {}, state, mode)

    def compile_regions(self, opts) -> None:
        """train.compile leaves both scores eager: each update passes them a new `_View` of the method,
        which a compiled region would guard on and recompile for."""

    def losses(self, wm, method, start):
        skill_losses, skill_metrics = super().losses(wm, _View(method.skill_start, method.skill_reward), start)
        exp_losses, exp_metrics = self.explorer.losses(wm, _View(lambda s: {}, method.explore_reward), start)
        losses = {**skill_losses, **{f"explorer_{k}": v for k, v in exp_losses.items()}}
        def tag(prefix, ms):                                    # reward metrics (r_*) keep their names
            return {(k if k.startswith("r_") else f"{prefix}{k}"): v for k, v in ms.items()}

        metrics = {**tag("skill_", skill_metrics), **tag("explorer_", exp_metrics)}
        metrics["actor_loss"] = exp_losses["actor"].detach()    # the acting policy's, for the usual logs
        return losses, metrics

    def before_update(self, updates: int) -> None:
        super().before_update(updates)
        self.explorer.before_update(updates)

    def after_update(self, updates: int) -> None:
        super().after_update(updates)
        self.explorer.after_update(updates)


class ChoreoFinetuneBehavior(MetaSkillBehavior):
    """The meta-controller behaviour with the official reward-smoothing gate for acting (methods doc):
    while extras["smoothing"] is True the skill actor follows the held random skill extras["skill"]."""

    def act(self, feat, extras, state, mode):
        if "smoothing" not in extras:
            return super().act(feat, extras, state, mode)
        chosen = self.choose_skill(feat, {}, mode)
        skill = torch.where(extras["smoothing"], extras["skill"].to(chosen.dtype), chosen)   # no host sync
        dist = self.actor(cat_inputs(feat, {"skill": skill}, self.extra_order))
        action = dist.mode() if mode == "eval" else dist.rsample()
        return action, {"skill": skill}, state


class Choreographer(Method):
    name = "choreo"
    paper_name = "Choreographer"
    group = "exploration"      # the paper's tables list it with the exploration baselines (it uses both)
    reference = "Mazzaglia et al. 2022, Choreographer: Learning and Adapting Skills in Imagination"
    summary = ("exploration + skills: LBS explorer, VQ codebook skills on deter, skill policy in "
               "imagination; meta-controller")
    official_finetune_heads = ("decoder",)                  # choreo.yaml grad_heads [decoder]
    official_finetune_ent = 0.0       # the executor's loss has no entropy term (skill_utils.py:268,294)
    finetune_ent_is_bug = True

    def __init__(self, cfg, feat_dim, act_dim, num_embodiments):
        super().__init__(cfg, feat_dim, act_dim, num_embodiments)
        m, mc = cfg.model, cfg.method
        self.pretraining = self.phase == "pretrain"
        self.num_skills = mc.num_skills
        self.skill_module = SkillModule(m.rssm.deter, mc.num_skills, mc.choreo_code_dim, m.head_layers,
                                        m.head_units)
        if self.pretraining:
            self.lbs = ScalarHead(feat_dim, m.head_layers, m.head_units)
            self.reward_norm = StreamNorm(mc.reward_norm_momentum, enabled=mc.reward_norm)
        self._staged_z = None
        self.register_buffer("skill_updates", torch.zeros((), dtype=torch.long))   # resampling clock
        self.gated = not self.pretraining and self.official_forms
        if self.gated:              # the official reward smoothing (module doc), on until a reward shows
            self.register_buffer("smoothing", torch.ones((), dtype=torch.bool))
        self._gate_open = False     # host mirror of ~smoothing (set in prepare_update)

    def _load_from_state_dict(self, state_dict, prefix, *args, **kwargs):
        key = prefix + "smoothing"
        if self.gated and key not in state_dict:    # a checkpoint from before the gate existed: open
            state_dict[key] = torch.zeros((), dtype=torch.bool)
        super()._load_from_state_dict(state_dict, prefix, *args, **kwargs)

    # ---- 1. losses ------------------------------------------------------------------------------
    def aux_groups(self):
        groups = super().aux_groups()
        if self.pretraining:
            groups["lbs"] = (["lbs"], self.cfg.model.wm_lr)
            groups["skill_module"] = (["skill_module"], self.cfg.model.actor_lr)
        return groups

    def aux_losses(self, post, batch):
        losses, metrics = super().aux_losses(post, batch)
        if not self.pretraining:
            return losses, metrics
        target = post["kl"].detach().float()                                 # (B,T)
        losses["lbs"] = unit_normal_nll(self.lbs(post["feat"].detach()).float(), target, 0).mean()
        loss, skill_metrics, z_e = self.skill_module.loss(post["deter"].detach().flatten(0, 1))
        losses["skill_module"] = loss
        self._staged_z = z_e
        metrics.update(skill_metrics)
        return losses, metrics

    def after_update(self, updates: int) -> None:
        if not self.pretraining:
            return
        self.skill_module.codebook.commit()
        self.skill_updates += 1
        every = self.cfg.method.choreo_resample_every
        if every > 0 and int(self.skill_updates) % every == 0 and self._staged_z is not None:
            self.skill_module.codebook.resample(self._staged_z)
        self._staged_z = None

    # ---- 2. rewards (one per pre-training behaviour) ---------------------------------------------
    def explore_reward(self, traj, wm):
        r = self.lbs(traj["feat"]).float()                                   # (H+1,N), with gradient
        return self.reward_norm(r), {"r_lbs": r.detach().mean()}

    def skill_start(self, start) -> Dict[str, Tensor]:
        return {"skill": random_skills(start["feat"].shape[0], self.num_skills, start["feat"].device)}

    def skill_reward(self, traj, wm):
        mc = self.cfg.method
        deter = traj["deter"]                                                # (H+1,N,D)
        code = self.skill_module.code_reward(traj["extras"]["skill"], deter)
        ent = knn_entropy(deter.detach().flatten(0, 1), mc.knn_k, mc.knn_avg, mc.knn_clip, mc.knn_log
                          ).view(deter.shape[:2])
        return code + ent, {"r_code": code.detach().mean(), "r_pbe": ent.mean()}

    def intrinsic_reward(self, traj, wm):
        return self.explore_reward(traj, wm)

    # ---- 3. inputs ------------------------------------------------------------------------------
    def extra_inputs(self) -> Dict[str, int]:
        return {"skill": self.num_skills}       # the skill actor's (the explorer has none)

    def context_inputs(self, feat: Tensor) -> Dict[str, Tensor]:
        return {}                               # the meta-controller sees the feature only

    def init_policy_state(self, batch_size, device):
        if not self.gated:
            return None
        return dict(skill=torch.zeros(batch_size, self.num_skills, device=device),
                    count=torch.full((batch_size,), self.cfg.method.skill_every, dtype=torch.long, device=device))

    def policy_inputs(self, feat, obs, state, mode):
        """Under the gate: a random one-hot skill, redrawn at episode starts and every method.skill_every
        agent steps (choreo.py:322-338 init_meta / update_meta), and the gate itself."""
        extras, out, state = super().policy_inputs(feat, obs, state, mode)
        if not self.gated:
            return extras, out, state
        if state is None:
            state = self.init_policy_state(feat.shape[0], feat.device)
        skill, count = resample_skills(state["skill"], state["count"], obs["is_first"].to(feat.device),
                                       self.cfg.method.skill_every)
        return {**extras, "skill": skill, "smoothing": self.smoothing}, out, {**state, "skill": skill, "count": count}

    # ---- 4. hand-over ---------------------------------------------------------------------------
    def transfer_modules(self) -> List[str]:
        return super().transfer_modules() + ["method.skill_module"]

    def frozen_modules(self) -> List[str]:
        return super().frozen_modules() + ([] if self.pretraining else ["method.skill_module"])

    # ---- 6. behaviour ---------------------------------------------------------------------------
    def make_behavior(self, default_factory):
        if self.pretraining:
            return ChoreoBehavior(self.cfg, self.feat_dim, self.act_dim, self.num_skills, self.actor_entropy)
        return ChoreoFinetuneBehavior(self.cfg, self.feat_dim, self.num_skills, {}, default_factory,
                                      self.actor_entropy)

    def prepare_update(self, batch, agent) -> None:
        """The gate opens for good on the first batch with a raw reward > 1e-4 (choreo.py:492); one host
        sync per update while it is closed, none after."""
        if not self.gated or self._gate_open:
            return
        if bool(self.smoothing) and bool((batch["reward"] > 1e-4).any()):
            self.smoothing.fill_(False)
        self._gate_open = not bool(self.smoothing)

    @property
    def behavior_ready(self) -> bool:
        return not self.gated or self._gate_open

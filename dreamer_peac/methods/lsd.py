"""LSD (Park et al. 2022, "Lipschitz-constrained Unsupervised Skill Discovery") on Dreamer features, as in
CEURL DMC_image/agent/lsd.py (configs/agent/lsd.yaml). Skill plumbing: methods/diayn.py.

Pre-training
    skills     K = method.num_skills (50) uniform one-hot skills, redrawn every 50 agent steps (lsd.yaml:12,16)
    phi        three spectrally normalised Linear layers F -> U -> U -> K with ReLU (U = F,
               method.baseline_units = 0), one power iteration per training-mode forward, orthogonal init
               (lsd.py:18-34; spectral_utils.py; torch.nn.utils.parametrizations.spectral_norm here), so phi
               is 1-Lipschitz; its own Adam (method.skill_lr)
    mask       m(z) = (z - mean(z)) * K / (K - 1): +1 on the active skill, -1/(K-1) elsewhere
    loss       on replay transitions t -> t+1 (lsd.py:189-208):
                   L = -sum_t (phi(sg feat_{t+1}) - phi(sg feat_t)) . m(z_t) / n
               official (protocol.variant=official), as released: z_t is the official replay's label of obs
               t (methods/diayn.py `official_skill_labels`), the skill that produced obs t, not the one that
               chose the action of t -> t+1 (off by one at skill switches), and n = B*T (the last step's zero
               difference counted); corrected: z_t = skill_t, the skill that chose that action, and n the
               transitions inside an episode
    reward     with gradient into the imagined features, then a running mean-|r| normalisation (momentum 0.95,
               lsd.yaml:14); actor entropy 0.1 (lsd.yaml:9,15); scalar critic over cat(feat, z) (lsd.py:45-47).
               official, as released (lsd.py:172-187): the "next state" is taken along the BATCH axis of the
               time-major imagined sequence, so rollout b at time t is rewarded with the difference to the
               NEIGHBOURING rollout b+1 (0 for the last rollout):
                   r[t, b] = lsd_scale * (phi(feat[t, b+1]) - phi(feat[t, b])) . m(z_b)
               corrected: the difference along time, credited to the step that arrives at feat_t (the
               repository's reward convention, behavior.py, as Plan2Explore's):
                   r_t = lsd_scale * (phi(feat_t) - phi(feat_{t-1})) . m(z),  t >= 1;  r_0 = 0

Fine-tuning (protocol.variant=official; method.diayn_finetune=auto|regress)
    copied: the world model parts, the skill actor and phi (then frozen, unused; the official does not
    copy it, which changes nothing). On the first update ONE skill is fixed by plain DIAYN's regression
    (methods/diayn.py `regress_skill`; lsd.py:114-156), official: with its B x B broadcast score
    (lsd.py:131,142-144, see methods/cic.py); corrected: the per-window product. The actor-critic
    fine-tunes with it; actor entropy model.actor_ent (1e-4, lsd.py:64-70, the right key here). Under
    protocol.variant=symmetric the meta-controller of methods/meta.py picks the skill at every step.

The official forms are the default (protocol.variant=official: the paper's numbers came from them); the
corrected ones are protocol.variant=corrected (and symmetric).
"""
from __future__ import annotations

import torch
from torch import nn
from torch.nn.utils.parametrizations import spectral_norm

from .diayn import DIAYN, official_skill_labels
from .urlb import SkillBaseline, masked_mean, orthogonal_init, prev_skill_pairs

Tensor = torch.Tensor


class LSDNet(nn.Module):
    """phi: spectrally normalised ReLU MLP F -> U -> U -> K. (..., F) -> (..., K)."""

    def __init__(self, feat_dim: int, skill_dim: int, units: int):
        super().__init__()
        dims = [feat_dim, units, units, skill_dim]
        layers = []
        for i in range(3):
            lin = orthogonal_init(nn.Linear(dims[i], dims[i + 1]))
            layers.append(spectral_norm(lin, n_power_iterations=1))
            if i < 2:
                layers.append(nn.ReLU())
        self.net = nn.Sequential(*layers)

    def forward(self, feat: Tensor) -> Tensor:
        return self.net(feat).float()


def skill_mask(skill: Tensor) -> Tensor:
    """m(z) = (z - mean(z)) * K / (K - 1) for one-hot z (..., K)."""
    k = skill.shape[-1]
    return (skill - skill.mean(-1, keepdim=True)) * (k / (k - 1) if k > 1 else 1.0)


class LSD(SkillBaseline, DIAYN):
    name = "lsd"
    paper_name = "LSD"
    reference = "Park et al. 2022, Lipschitz-constrained Unsupervised Skill Discovery"
    summary = "1-Lipschitz phi(s); reward (phi(s') - phi(s)) . m(z) along imagined time"
    skill_net_cls = LSDNet

    # ---- 1. losses ------------------------------------------------------------------------------
    def pretrain_losses(self, post, batch):
        losses, metrics = {}, {}
        phi = self.skill_net(post["feat"].detach())                          # (B,T,K)
        skill, valid = prev_skill_pairs(batch)                               # (B,T-1,K), (B,T-1)
        if self.official_forms:     # lsd.py:197-207: label z_t of obs t, mean over all B*T rows
            skill = official_skill_labels(batch)[:, :-1]
        gain = ((phi[:, 1:] - phi[:, :-1]) * skill_mask(skill)).sum(-1)      # (B,T-1)
        if self.official_forms:
            losses["skill"] = -(gain * valid).sum() / phi[..., 0].numel()
        else:
            losses["skill"] = -masked_mean(gain, valid)
        metrics["lsd_gain"] = -losses["skill"].detach()
        return losses, metrics

    # ---- 2. reward ------------------------------------------------------------------------------
    def intrinsic_reward(self, traj, wm):
        phi = self.skill_net(traj["feat"])                                   # (H+1,N,K), with gradient
        mask = skill_mask(traj["extras"]["skill"].float())[None]             # (1,N,K)
        if self.official_forms:     # along the rollout axis, 0 for the last rollout (module doc)
            diff = torch.cat([phi[:, 1:] - phi[:, :-1], torch.zeros_like(phi[:, :1])], 1)
            r = self.cfg.method.lsd_scale * (diff * mask).sum(-1)           # (H+1,N)
            return self.reward_norm(r), {"r_lsd": r.detach().mean()}
        r = ((phi[1:] - phi[:-1]) * mask).sum(-1)                            # (H,N): r_1..r_H
        r = self.cfg.method.lsd_scale * torch.cat([torch.zeros_like(r[:1]), r], 0)
        return self.reward_norm(r), {"r_lsd": r.detach().mean()}

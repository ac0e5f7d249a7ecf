"""LSD (Park et al. 2022, "Lipschitz-constrained Unsupervised Skill Discovery") on Dreamer features, as in
CEURL DMC_image/agent/lsd.py (configs/agent/lsd.yaml). Skill plumbing: methods/diayn.py.

Pre-training
    skills     K = method.num_skills (50) uniform one-hot skills, redrawn every 50 agent steps (lsd.yaml:12,16)
    phi        three spectrally normalised Linear layers F -> U -> U -> K with ReLU (U = F,
               method.baseline_units = 0), one power iteration per training-mode forward, orthogonal init
               (lsd.py:18-34; spectral_utils.py; torch.nn.utils.parametrizations.spectral_norm here), so phi
               is 1-Lipschitz; its own Adam (method.skill_lr)
    mask       m(z) = (z - mean(z)) * K / (K - 1): +1 on the active skill, -1/(K-1) elsewhere
    loss       on replay transitions inside an episode, labelled with the skill that chose the action:
                   L = -mean_t (phi(sg feat_{t+1}) - phi(sg feat_t)) . m(z_t)        (lsd.py:189-208)
    reward     in imagination, the same quantity along TIME, with gradient into the imagined features:
                   r_t = lsd_scale * (phi(feat_t) - phi(feat_{t-1})) . m(z),  t >= 1;  r_0 = 0
               (lsd.py:172-187), then a running mean-|r| normalisation (momentum 0.95, lsd.yaml:14);
               actor entropy 0.1 (lsd.yaml:9,15); scalar critic over cat(feat, z) (lsd.py:45-47)

Fine-tuning (protocol.variant=official; method.diayn_finetune=auto|regress)
    copied: the world model parts, the skill actor and phi (then frozen, unused). On the first update ONE
    skill is fixed by plain DIAYN's regression (methods/diayn.py `regress_skill`; lsd.py:114-156) and the
    actor-critic fine-tunes with it; actor entropy model.actor_ent (1e-4, lsd.py:64-70). Under
    protocol.variant=symmetric the meta-controller of methods/meta.py picks the skill at every step.

Deliberate differences from the official code:
  * the official reward shifts along the BATCH axis of the time-major imagined sequence, so it rewards the
    difference between neighbouring rollouts (lsd.py:176-181); here it is the difference along time;
  * r_t is credited to the step that arrives at feat_t (r_0 = 0), the repository's reward convention
    (behavior.py), as Plan2Explore's reward is; the official puts the t -> t+1 difference at index t;
  * the loss pairs each transition with the skill that chose its action (methods/diayn.py pairing), where
    the official's z_t is off by one at skill switches; transitions across episode starts are left out;
  * phi is copied from the snapshot (the official does not copy it; it is unused in fine-tuning either way);
  * the regression's return weighting is not broadcast away (see methods/cic.py).
"""
from __future__ import annotations

import torch
from torch import nn
from torch.nn.utils.parametrizations import spectral_norm

from .diayn import DIAYN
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
        gain = ((phi[:, 1:] - phi[:, :-1]) * skill_mask(skill)).sum(-1)      # (B,T-1)
        losses["skill"] = -masked_mean(gain, valid)
        metrics["lsd_gain"] = -losses["skill"].detach()
        return losses, metrics

    # ---- 2. reward ------------------------------------------------------------------------------
    def intrinsic_reward(self, traj, wm):
        phi = self.skill_net(traj["feat"])                                   # (H+1,N,K), with gradient
        mask = skill_mask(traj["extras"]["skill"].float())[None]             # (1,N,K)
        r = ((phi[1:] - phi[:-1]) * mask).sum(-1)                            # (H,N): r_1..r_H
        r = self.cfg.method.lsd_scale * torch.cat([torch.zeros_like(r[:1]), r], 0)
        return self.reward_norm(r), {"r_lsd": r.detach().mean()}

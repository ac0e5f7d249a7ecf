"""PEAC-DIAYN (PEAC, NeurIPS 2024, Sec. 4 "Embodiment-Aware Skill Discovery", Alg. PEAC-DIAYN) and the
DIAYN-Context ablation (Appendix, "LBS-Context and DIAYN-Context").

PEAC-DIAYN
    one network q(z, e | feat) (`SkillNet`): trunk F -> U -> U (ReLU, U = method.skill_units = 50), a skill
    head U -> K and an embodiment head U -> N; trained by its own Adam (method.skill_lr) on DETACHED replay
    features with CE(skill) + CE(embodiment) (the world model has no embodiment head here, unlike PEAC-LBS).
    context c = softmax(embodiment head(feat)) (detached): actor/critic input cat(feat, c, z); fixed at the
    start state in imagination, recomputed at every step when acting.
    reward = ce_scale * R_CE + diayn_scale * R_DIAYN, normalised by a running mean |r| (momentum 0.95):
        R_CE    = - log_softmax(emb head(feat_t))[e]   (e = the start state's TRUE id; + log(1/N) with
                  method.r_ce_constant=true, the paper's form; see methods/peac.py)
        R_DIAYN = log_softmax(skill head(feat_t))[z] - log(1/K)
    actor entropy 0.1 in pre-training (configs/method/peac_diayn.yaml).
    Fine-tuning: the embodiment-aware meta-controller pi(z | feat, c) (methods/meta.py); see diayn.py.

DIAYN-Context: the same network, CE losses, context input and fine-tuning, but reward = R_DIAYN only
    (the analogue of lbs_context, which is PEAC-LBS without R_CE). R_CE is still logged.
"""
from __future__ import annotations

from typing import Dict

import torch
import torch.nn.functional as F

from .diayn import DIAYN
from .peac import confusion, r_ce

Tensor = torch.Tensor


class PEACDIAYN(DIAYN):
    name = "peac_diayn"
    uses_context = True
    use_r_ce = True

    def context_dims(self) -> Dict[str, int]:
        return {"context": self.num_embodiments}

    def context_inputs(self, feat: Tensor) -> Dict[str, Tensor]:
        with torch.no_grad():
            _, emb_logits = self.skill_net(feat.detach())
        return {"context": emb_logits.softmax(-1).detach()}

    def embodiment_loss(self, emb_logits, batch):
        labels = batch["embodiment_id"].long()                               # (B,T)
        ce = F.cross_entropy(emb_logits.flatten(0, 1), labels.flatten())
        metrics = {"emb_ce": ce.detach(),
                   "emb_acc": (emb_logits.argmax(-1) == labels).float().mean().detach(),
                   "emb_confusion": confusion(emb_logits.detach(), labels, self.num_embodiments)}
        return ce, metrics

    def extra_reward(self, emb_logits, traj):
        rce = r_ce(emb_logits, traj["embodiment_id"][None], self.cfg.method.r_ce_constant)   # (H+1,N)
        metrics = {"r_ce": rce.detach().mean()}
        if not self.use_r_ce:
            return None, metrics
        return self.cfg.method.ce_scale * rce, metrics


class DIAYNContext(PEACDIAYN):
    name = "diayn_context"
    use_r_ce = False

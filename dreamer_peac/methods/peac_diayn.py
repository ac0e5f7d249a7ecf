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
from .peac import confusion, r_ce, seen_embodiment_ce, trains_on_unseen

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
        if trains_on_unseen(self.cfg, self.num_embodiments):                 # rows of unseen ids: no target
            ce, acc, safe, w = seen_embodiment_ce(emb_logits.flatten(0, 1), labels.flatten(), self.num_embodiments)
            return ce, {"emb_ce": ce.detach(), "emb_acc": acc.detach(),
                        "emb_confusion": confusion(emb_logits.detach(), safe, self.num_embodiments, w)}
        ce = F.cross_entropy(emb_logits.flatten(0, 1), labels.flatten())
        metrics = {"emb_ce": ce.detach(),
                   "emb_acc": (emb_logits.argmax(-1) == labels).float().mean().detach(),
                   "emb_confusion": confusion(emb_logits.detach(), labels, self.num_embodiments)}
        return ce, metrics

    def extra_reward(self, emb_logits, traj):
        e, n = traj["embodiment_id"], self.num_embodiments
        if trains_on_unseen(self.cfg, n):                                    # an unseen id: R_CE 0
            rce = r_ce(emb_logits, e.clamp(max=n - 1)[None], self.cfg.method.r_ce_constant) * (e < n).float()[None]
        else:
            rce = r_ce(emb_logits, e[None], self.cfg.method.r_ce_constant)   # (H+1,N)
        metrics = {"r_ce": rce.detach().mean()}
        if not self.use_r_ce:
            return None, metrics
        return self.cfg.method.ce_scale * rce, metrics


class DIAYNContext(PEACDIAYN):
    name = "diayn_context"
    use_r_ce = False


# ---- DIAYN-Context on the state-based DDPG backbone (backbone=ddpg) ---------------------------------
from torch import nn  # noqa: E402

from ..backbones.ddpg.method import SkillState, one_hot_skills  # noqa: E402
from ..backbones.dreamer.nets.heads import orthogonal_init  # noqa: E402
from .diayn import diayn_reward  # noqa: E402
from .peac import ContextGRU  # noqa: E402


class DIAYNContextNet(nn.Module):
    """The state ablation's task model (CEURL DMC_state agent/diayn_context.py:15-38 at commit 73a970f):
    context logits c = `ContextGRU`(h_t) over the 10 previous (state, action) pairs from a zero state (the
    GRU keeps torch's init; its Linear is orthogonal), and skill logits from cat(c, o_t):
    Linear(N + D -> W) -> ReLU -> Linear(W -> K), orthogonal. The raw logits c (not detached) feed the
    skill head, so the skill loss also trains the GRU."""

    def __init__(self, obs_dim: int, act_dim: int, hidden: int, num_embodiments: int, num_skills: int):
        super().__init__()
        self.context = ContextGRU(obs_dim, act_dim, hidden, num_embodiments)
        self.skill_head = orthogonal_init(nn.Sequential(nn.Linear(num_embodiments + obs_dim, hidden), nn.ReLU(),
                                                        nn.Linear(hidden, num_skills)))

    def forward(self, obs: Tensor, his_obs: Tensor, his_action: Tensor):
        """-> (context logits (B,N), skill logits (B,K))."""
        c = self.context(his_obs, his_action)
        return c, self.skill_head(torch.cat([c, obs], -1))


class DIAYNContextState(SkillState):
    """DIAYN-Context (the paper's state ablation, appendix table `table_app_abla_context_state`) as CEURL
    DMC_state agent/diayn_context.py codes it at commit 73a970f (deleted after it; configs/ddpg/method/
    diayn_context.yaml). Skills as DIAYN on this backbone (16 one-hot, redrawn at episode starts and every
    50 steps, also when fine-tuning; one per evaluation call). `DIAYNContextNet` on (o_t, h_t), h_t the 10
    previous pairs (ddpg.history, also when fine-tuning: obs indices >= 10); one Adam (ddpg.lr) on
    CE(c, e_true) + CE(skill logits, z) (diayn_context.py:87-120); after that step the reward
    `diayn_reward` of the skill logits on o_t, coefficient 1 (its constructor has no scale,
    diayn_context.py:122-131). The actor and critic see cat(s, z) (no context input). Fine-tuning: the
    extrinsic reward, no task-model step, the default hand-over (actor, critic trunk)."""

    name = "diayn_context"
    paper_name = "DIAYN-Context"
    group = "ablation"
    summary = "DIAYN whose skill discriminator sees the embodiment context of a history GRU, no R_CE"
    reference = "Ying et al. 2024, PEAC: Unsupervised Pre-training for Cross-Embodiment RL (NeurIPS), appendix"
    pretrains = True

    def __init__(self, cfg, obs_dim, act_dim, num_embodiments):
        super().__init__(cfg, obs_dim, act_dim, num_embodiments)
        self.meta_dim = cfg.method.num_skills
        self.skill_every = cfg.method.skill_every
        width = cfg.ddpg.context_hidden or cfg.ddpg.hidden
        self.task_model = DIAYNContextNet(obs_dim, act_dim, width, num_embodiments, self.meta_dim)

    @property
    def history(self) -> int:
        return self.cfg.ddpg.history

    def draw_meta(self, n, device):
        return one_hot_skills(n, self.meta_dim, device)

    def groups(self):
        return {"task": (["task_model"], self.cfg.ddpg.lr)}

    def losses(self, batch):
        c, logits = self.task_model(batch["obs"], batch["his_obs"], batch["his_action"])
        e, z = batch["embodiment_id"].long(), batch[self.meta_key].argmax(-1)
        if trains_on_unseen(self.cfg, self.num_embodiments):   # rows of unseen ids: no context target
            context_ce, context_acc, _, _ = seen_embodiment_ce(c, e, self.num_embodiments)
        else:
            context_ce, context_acc = F.cross_entropy(c.float(), e), (c.argmax(-1) == e).float().mean()
        skill_ce = F.cross_entropy(logits.float(), z)
        metrics = dict(context_ce=context_ce.detach(), skill_ce=skill_ce.detach(),
                       context_acc=context_acc.detach(),
                       skill_acc=(logits.argmax(-1) == z).float().mean().detach())
        return {"task": context_ce + skill_ce}, metrics, None

    @torch.no_grad()
    def intrinsic_reward(self, batch):
        _, logits = self.task_model(batch["obs"], batch["his_obs"], batch["his_action"])
        r = diayn_reward(logits, batch[self.meta_key].float())
        return r, {"r_diayn": r.mean()}

"""BeCL (Yang et al. 2023, "Behavior Contrastive Learning for Unsupervised Skill Discovery") on the
state-based DDPG backbone, as CEURL DMC_state agent/becl.py codes it (= Rooshy-yang/BeCL agent/becl.py;
configs/ddpg/method/becl.yaml). DDPG only.

    skills     one-hot over K = 16, drawn at episode starts and every 50 steps in pre-training (becl.py:64-80).
               Fine-tuning: ONE fixed skill index, method.becl_skill, or where it is -1 (the default) drawn
               once when the agent is built (becl.py:47, 67-75) and kept in the checkpoint; acting and
               evaluation use it.
    network    f(s) = project(embed(s)): embed D -> W -> W -> K, project K -> W -> K (ReLU, W = ddpg.hidden),
               orthogonal init (becl.py:17-35); its own Adam (ddpg.lr).
    loss       `becl_info_nce` on s' = o_{t+3} with the skills of the batch: for row i, the cosine
               similarities to every other row j != i over tau = 0.5 (method.becl_temp), shifted by their
               row maximum and exponentiated; the positive is the FIRST other row of the same skill
               (column 0 of the off-diagonal row when there is none), the denominator the sum over all
               j != i: loss_i = -log(pos_i / (sum_i + 1e-6) + 1e-6) (becl.py:113-140).
    updates    method.becl_updates (3) contrastive steps per agent update, each on its own batch, the
               first ones drawn before the update's own batch (`batch_plan`: they come from the shards
               before it, as the official draws them in turn from its loader); the critic and actor train
               on the last (becl.py:148-171).
    reward     exp(-loss_i) on the last batch, after the steps (becl.py:101-111, 165-166).
    Fine-tuning: the extrinsic reward, one batch per update, no BeCL step, the default hand-over (actor,
    critic trunk).
"""
from __future__ import annotations

from typing import Dict, List

import torch
import torch.nn.functional as F
from torch import nn

from ..backbones.ddpg.method import SkillState, one_hot_skills
from .urlb import orthogonal_init, relu_mlp

Tensor = torch.Tensor


def becl_info_nce(features: Tensor, skills: Tensor, temp: float, eps: float = 1e-6) -> Tensor:
    """features (B,C), one-hot skills (B,K) -> (B,) the per-sample loss of the module doc."""
    labels = skills.argmax(-1)
    same = (labels[None, :] == labels[:, None]).long()                       # (B,B)
    f = F.normalize(features, dim=1)
    sim = f @ f.T                                                            # (B,B)
    keep = ~torch.eye(same.shape[0], dtype=torch.bool, device=same.device)
    same = same[keep].view(same.shape[0], -1)                                # (B,B-1) without i itself
    sim = sim[keep].view(sim.shape[0], -1) / temp
    sim = (sim - sim.max(1)[0][:, None]).exp()
    pos = sim.gather(1, same.argmax(-1, keepdim=True)).squeeze(1)            # the first same-skill row
    return -torch.log(pos / (sim.sum(1) + eps) + eps)


class BeCLNet(nn.Module):
    def __init__(self, obs_dim: int, skill_dim: int, hidden: int):
        super().__init__()
        self.embed = relu_mlp(obs_dim, skill_dim, hidden, 2)
        self.project = relu_mlp(skill_dim, skill_dim, hidden, 1)
        orthogonal_init(self)

    def forward(self, obs: Tensor) -> Tensor:
        return self.project(self.embed(obs))


class BeCLState(SkillState):
    """BeCL on the DDPG backbone (module doc)."""

    name = "becl"
    paper_name = "BeCL"
    group = "skill"
    summary = "behaviour contrastive learning: InfoNCE over same-skill states, reward exp(-loss)"
    reference = "Yang et al. 2023, Behavior Contrastive Learning for Unsupervised Skill Discovery (ICML)"
    pretrains = True

    def __init__(self, cfg, obs_dim, act_dim, num_embodiments):
        super().__init__(cfg, obs_dim, act_dim, num_embodiments)
        mc = cfg.method
        if mc.becl_updates < 1:
            raise ValueError(f"method.becl_updates must be >= 1, got {mc.becl_updates}")
        self.meta_dim = mc.num_skills
        self.skill_every = mc.skill_every
        self.net = BeCLNet(obs_dim, self.meta_dim, cfg.ddpg.hidden)
        if mc.becl_skill >= self.meta_dim:
            raise ValueError(f"method.becl_skill={mc.becl_skill} is not below method.num_skills={self.meta_dim}")
        # drawn on the CPU generator wherever the agent is built (the fine-tuning check builds it on "meta")
        fixed = mc.becl_skill if mc.becl_skill >= 0 else int(torch.randint(self.meta_dim, (), device="cpu"))
        self.register_buffer("finetune_skill", torch.tensor(fixed, dtype=torch.long))

    def draw_meta(self, n, device):
        if self.phase == "pretrain":
            return one_hot_skills(n, self.meta_dim, device)
        return F.one_hot(self.finetune_skill.to(device).expand(n), self.meta_dim).float()

    def groups(self):
        return {"becl": (["net"], self.cfg.ddpg.lr)}

    def batch_plan(self, update):
        return (self.cfg.method.becl_updates - 1, 0) if self.phase == "pretrain" else (0, 0)

    def loss_batches(self, batch) -> List[Dict[str, Tensor]]:
        n = batch["before/next_obs"].shape[0] if "before/next_obs" in batch else 0
        extra = [{k[len("before/"):]: v[j] for k, v in batch.items() if k.startswith("before/")} for j in range(n)]
        return extra + [batch]

    def losses(self, batch):
        loss = becl_info_nce(self.net(batch["next_obs"]), batch[self.meta_key].float(),
                             self.cfg.method.becl_temp).mean()
        return {"becl": loss}, {"becl_loss": loss.detach()}, None

    @torch.no_grad()
    def intrinsic_reward(self, batch):
        r = torch.exp(-becl_info_nce(self.net(batch["next_obs"]), batch[self.meta_key].float(),
                                     self.cfg.method.becl_temp))
        return r, {"r_becl": r.mean()}

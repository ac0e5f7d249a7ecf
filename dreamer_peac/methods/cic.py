"""CIC (Laskin et al. 2022, "CIC: Contrastive Intrinsic Control for Unsupervised Skill Discovery") on
Dreamer features, as in CEURL DMC_image/agent/cic.py (configs/agent/cic_dreamer.yaml). Skill plumbing:
methods/diayn.py.

Pre-training
    skills     w ~ N(0, I_K) / ||.||, K = method.num_skills (5), redrawn every 50 agent steps, as in APS
               (cic.py:144-157; cic_dreamer.yaml:15-16)
    networks   g(s): F -> K; h(g(s), g(s')): 2K -> K; p(w): K -> K; each a ReLU MLP with two U-unit hidden
               layers (U = F, method.baseline_units = 0), orthogonal init (cic.py:19-52); one Adam
               (method.skill_lr)
    loss       on replay transitions (s, s', w) = (sg feat_t, sg feat_{t+1}, skill_t) inside an episode:
                   q_i = p(w_i) / ||.||,  k_i = h(g(s_i), g(s'_i)) / ||.||   (project_skill true)
                   L = mean_i -log( exp(q_i.k_i / tau) / sum_{j != i} exp(q_i.k_j / tau) ),  tau = 0.5
               every other transition of the batch is a negative (cic.py:203-249; cic_dreamer.yaml:28-29)
    reward     PBE(g(s)) over the imagined features, detached: log(1 + mean_{j<=k} max(d_j / M - clip, 0)),
               k = 16, M the running mean of the distances (knn_rms true), clip 5e-4 (cic.py:278-288;
               cic_dreamer.yaml:22-25; urlb.knn_entropy). No reward normalisation (momentum 1.0, :9,12);
               actor entropy 0 (:13). The contrastive loss shapes g; only the entropy term is the reward.
    critic     successor features, V = psi(feat, w) . w (urlb.SFCritic; skill_utils.py:151-196)

Fine-tuning (protocol.variant=official; method.diayn_finetune=auto|regress)
    copied: the world model parts, the skill actor, and the CIC networks (then frozen, unused). On the first
    update ONE skill is fixed among the K one-hot directions by the regression plain DIAYN uses
    (methods/diayn.py `regress_skill`; cic.py:159-201):
        z* = argmax_k mean_b( sum_t r[b,t] * sum_t log pi(a[b,t] | feat[b,t], e_k) )
    and the actor-critic (SF critic, fresh) fine-tunes with z*. Under protocol.variant=symmetric the
    meta-controller of methods/meta.py picks among the same K one-hots at every step.

Deliberate differences from the official code:
  * the denominator holds the negatives exactly, sum_{j != i}; the official subtracts the constant
    e^{1/tau} from the full sum, which equals removing the positive only when q_i.k_i = 1 (cic.py:211-213);
  * the official pairs s = feat_{t-1} with a zero vector at t = 0; here the t = 0 row (and any pair across
    an episode start) is left out;
  * the official PBE source is a copy shifted along the BATCH axis of the time-major imagined sequence (row
    (t, b) is rollout b-1's state, cic.py:281-284); here source = target = g(imagined states), as in APT/APS;
  * the official regression's return weighting broadcasts (B,1) x (B,) to B x B and cancels; the regression
    here is plain DIAYN's, with the per-window return (methods/diayn.py).
"""
from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn

from .diayn import DIAYN
from .urlb import SFSkillBaseline, orthogonal_init, particle_reward, prev_skill_pairs, relu_mlp

Tensor = torch.Tensor


class CICNet(nn.Module):
    """state_net g, pred_net h, skill_net p. `query(w)` (..., K) and `key(s, s')` (..., K), unnormalised."""

    def __init__(self, feat_dim: int, skill_dim: int, units: int, project_skill: bool = True):
        super().__init__()
        self.state_net = relu_mlp(feat_dim, skill_dim, units, 2)
        self.pred_net = relu_mlp(2 * skill_dim, skill_dim, units, 2)
        self.skill_proj = relu_mlp(skill_dim, skill_dim, units, 2) if project_skill else nn.Identity()
        orthogonal_init(self)

    def query(self, skill: Tensor) -> Tensor:
        return self.skill_proj(skill).float()

    def key(self, feat: Tensor, next_feat: Tensor) -> Tensor:
        return self.pred_net(torch.cat([self.state_net(feat), self.state_net(next_feat)], -1)).float()


def cic_loss(query: Tensor, key: Tensor, temp: float, valid: Tensor = None) -> Tensor:
    """Contrastive loss over M pairs (M, K), (M, K) -> (M,): -log(exp(q_i.k_i/tau) / sum_{j!=i} exp(q_i.k_j/tau)),
    with q and k L2-normalised. `valid` (M,) bool: only valid pairs serve as negatives; invalid rows get 0."""
    q, k = F.normalize(query, dim=-1), F.normalize(key, dim=-1)
    logits = q @ k.T / temp                                                  # (M, M)
    pos = logits.diagonal()
    drop = torch.eye(logits.shape[0], dtype=torch.bool, device=logits.device)
    if valid is not None:
        drop = drop | ~valid[None, :]
    neg = logits.masked_fill(drop, float("-inf")).logsumexp(-1)
    loss = neg - pos
    return loss if valid is None else torch.where(valid, loss, torch.zeros_like(loss))


class CIC(SFSkillBaseline, DIAYN):
    name = "cic"
    paper_name = "CIC"
    reference = "Laskin et al. 2022, CIC: Contrastive Intrinsic Control for Unsupervised Skill Discovery"
    summary = "contrastive skill/transition loss; k-NN entropy reward of the learned state embedding"
    skill_net_cls = CICNet

    # ---- 1. losses ------------------------------------------------------------------------------
    def pretrain_losses(self, post, batch):
        losses, metrics = {}, {}
        feat = post["feat"].detach()                                         # (B,T,F)
        skill, valid = prev_skill_pairs(batch)                               # (B,T-1,K), (B,T-1)
        rows = valid.flatten().bool()                                        # transitions inside episodes
        q = self.skill_net.query(skill.flatten(0, 1))                        # (M,K), M = B*(T-1)
        k = self.skill_net.key(feat[:, :-1].flatten(0, 1), feat[:, 1:].flatten(0, 1))
        loss = cic_loss(q, k, self.cfg.method.cic_temp, rows)
        losses["skill"] = loss.sum() / rows.sum().clamp(min=1)
        metrics["cic_loss"] = losses["skill"].detach()
        return losses, metrics

    # ---- 2. reward ------------------------------------------------------------------------------
    @torch.no_grad()
    def intrinsic_reward(self, traj, wm):
        feat = traj["feat"].detach()                                         # (H+1,N,F)
        rep = self.skill_net.state_net(feat).float()                         # (H+1,N,K)
        r = particle_reward(rep, self.cfg.method, self.knn_moments)         # (H+1,N)
        return self.reward_norm(r), {"r_cic_entropy": r.mean()}

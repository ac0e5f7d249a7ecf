"""CIC (Laskin et al. 2022, "CIC: Contrastive Intrinsic Control for Unsupervised Skill Discovery") on
Dreamer features, as in CEURL DMC_image/agent/cic.py (configs/agent/cic_dreamer.yaml). Skill plumbing:
methods/diayn.py.

Pre-training
    skills     w ~ N(0, I_K) / ||.||, K = method.num_skills (5), redrawn every 50 agent steps, as in APS
               (cic.py:144-157; cic_dreamer.yaml:15-16)
    networks   g(s): F -> K; h(g(s), g(s')): 2K -> K; p(w): K -> K; each a ReLU MLP with two U-unit hidden
               layers (U = F, method.baseline_units = 0), orthogonal init (cic.py:19-52); one Adam
               (method.skill_lr)
    loss       on replay pairs (s, s', w), q_i = p(w_i) / ||.||, k_i = h(g(s_i), g(s'_i)) / ||.|| (project_skill
               true), tau = 0.5, every other pair of the batch a negative (cic.py:203-249; cic_dreamer.yaml:28-29):
               official (protocol.variant=official), as released: every step t of the batch, s = feat_{t-1}
               (a zero vector at t = 0, cic.py:236-237), s' = feat_t, w = the official replay's label of obs t
               (methods/diayn.py `official_skill_labels`), and
                   L = mean_i -log( exp(q_i.k_i / tau) / (max(sum_j exp(q_i.k_j / tau) - e^{1/tau}, 1e-6) + 1e-6) )
               (cic.py:209-216: subtracting e^{1/tau} removes the positive only when q_i.k_i = 1);
               corrected: the transitions t -> t+1 inside an episode, labelled skill_t, and the exact negatives
                   L = mean_i -log( exp(q_i.k_i / tau) / sum_{j != i} exp(q_i.k_j / tau) )
    reward     PBE over the imagined g(s), detached: log(1 + mean_{j<=k} max(d_j / M - clip, 0)), k = 16, M the
               running mean of the distances (knn_rms true), clip 5e-4 (cic_dreamer.yaml:22-25;
               urlb.knn_entropy). Official: the k-NN SOURCE row (t, b) is g of rollout b-1 at time t (a zero
               vector for b = 0), the targets are all imagined g(s): the "previous state" shift goes along the
               batch axis of the time-major sequence (cic.py:278-288), so rollout b is rewarded with rollout
               b-1's entropy; corrected: source = target = g(imagined states), as in APT / APS. No reward
               normalisation (momentum 1.0, :9,12); actor entropy 0 (:13). The contrastive loss shapes g;
               only the entropy term is the reward.
    critic     successor features, V = psi(feat, w) . w (urlb.SFCritic; skill_utils.py:151-196)

Fine-tuning (protocol.variant=official; method.diayn_finetune=auto|regress)
    copied: the world model parts, the skill actor, and the CIC networks (then frozen, unused). On the first
    update ONE skill is fixed among the K one-hot directions by the regression plain DIAYN uses
    (methods/diayn.py `regress_skill`; cic.py:159-201):
        z* = argmax_k mean_b( sum_t r[b,t] * sum_t log pi(a[b,t] | feat[b,t], e_k) )
    official: the score as released, whose (B,1) x (B,) product broadcasts to B x B so the return weighting
    cancels, score_k = mean(R) * mean(log pi_k) (cic.py:176,187-189); corrected: the per-window product.
    The actor-critic (SF critic, fresh) fine-tunes with z*; actor entropy 0 under official (finetune_mode
    sets keys the skill actor never reads, cic.py:97-103), model.actor_ent (1e-4) under corrected. Under
    protocol.variant=symmetric the meta-controller of methods/meta.py picks among the same K one-hots.

The official forms are the default (protocol.variant=official: the paper's numbers came from them); the
corrected ones are protocol.variant=corrected (and symmetric).
"""
from __future__ import annotations

import math

import torch
import torch.nn.functional as F
from torch import nn

from .diayn import DIAYN, official_skill_labels
from .urlb import SFSkillBaseline, knn_entropy, orthogonal_init, particle_reward, prev_skill_pairs, relu_mlp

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


def cic_loss_official(query: Tensor, key: Tensor, temp: float, eps: float = 1e-6) -> Tensor:
    """The official contrastive loss as released (cic.py:203-216), (M, K), (M, K) -> (M,): the negatives are
    the full sum of exp(q_i.k_j / tau) minus the constant e^{1/tau}, floored at eps, plus eps. Written in the
    official's operations (the image and the state agents share them, DMC_state cic.py:154-168), so both
    backbones match it to the last bit."""
    q, k = F.normalize(query, dim=-1), F.normalize(key, dim=-1)
    logits = q @ k.T / temp
    neg = (logits.exp().sum(-1) - math.e ** (1.0 / temp)).clamp(min=eps)
    pos = ((q * k).sum(-1) / temp).exp()
    return -torch.log(pos / (neg + eps))


def shifted_source(rep: Tensor) -> Tensor:
    """(H+1, N, D) -> the official CIC k-NN source: row (t, b) holds rep[t, b-1], zeros at b = 0
    (cic.py:281-282 shifts axis 1 of the time-major imagined sequence)."""
    return torch.cat([torch.zeros_like(rep[:, :1]), rep[:, :-1]], 1)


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
    official_finetune_ent = 0.0          # cic.py:97-103 (the wrong key): corrected forms use model.actor_ent
    finetune_ent_is_bug = True

    # ---- 1. losses ------------------------------------------------------------------------------
    def pretrain_losses(self, post, batch):
        losses, metrics = {}, {}
        feat = post["feat"].detach()                                         # (B,T,F)
        if self.official_forms:                                              # cic.py:234-244, all B*T rows
            first = batch["is_first"].bool()[..., None]
            prev = torch.cat([torch.zeros_like(feat[:, :1]), feat[:, :-1]], 1).masked_fill(first, 0.0)
            q = self.skill_net.query(official_skill_labels(batch).flatten(0, 1))
            k = self.skill_net.key(prev.flatten(0, 1), feat.flatten(0, 1))
            losses["skill"] = cic_loss_official(q, k, self.cfg.method.cic_temp).mean()
            metrics["cic_loss"] = losses["skill"].detach()
            return losses, metrics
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
        if self.official_forms:     # source shifted along the rollout axis (module doc), targets all rep
            mc = self.cfg.method
            r = knn_entropy(shifted_source(rep).flatten(0, 1), mc.knn_k, mc.knn_avg, mc.knn_clip, mc.knn_log,
                            self.knn_moments, target=rep.flatten(0, 1)).view(rep.shape[:2])
        else:
            r = particle_reward(rep, self.cfg.method, self.knn_moments)     # (H+1,N)
        return self.reward_norm(r), {"r_cic_entropy": r.mean()}


# ---- the state-based DDPG adapter (backbone=ddpg) ----------------------------------------------------
from ..backbones.ddpg.method import SkillState  # noqa: E402
from .urlb import RunningMoments, commit_moments  # noqa: E402


class CICState(SkillState):
    """CIC on the DDPG backbone, as CEURL DMC_state agent/cic.py codes it (the official rll-research/cic
    agent/cic.py; configs/ddpg/method/cic.yaml).

    Pre-training: skills w ~ U(0, 1)^K (K = 64), redrawn at episode starts and every 50 steps
    (cic.py:138-152); `CICNet` with width W = ddpg.hidden (state_net g on s = o_t and s' = o_{t+3},
    pred_net, skill_net; the official's unused next_state_net is not built); `cic_loss_official` at
    tau 0.5 with its own Adam (ddpg.lr) (cic.py:154-183); after that step the reward is the k-NN entropy
    of g(s') over the batch's own g(s') (k 16, averaged, clip 5e-4, log(1 + .)), the distances divided by
    the running VARIANCE of the distances, which the official RMS returns as "moving_std" (cic.py:54-104,
    196-202, 224; method.cic_knn_norm=mean for the running mean of APT / APS). The contrastive reward is
    not used. Fine-tuning: the fixed skill 0.5 * 1 (cic.py:138-147) for acting and evaluation, the
    extrinsic reward, no CIC update; the hand-over is the default (actor, critic trunk)."""

    name = "cic"
    paper_name = "CIC"
    group = "skill"
    summary = "contrastive skill/transition loss; k-NN entropy reward of the learned state embedding"
    reference = "Laskin et al. 2022, CIC: Contrastive Intrinsic Control for Unsupervised Skill Discovery"
    pretrains = True

    def __init__(self, cfg, obs_dim, act_dim, num_embodiments):
        super().__init__(cfg, obs_dim, act_dim, num_embodiments)
        self.meta_dim = cfg.method.num_skills
        self.skill_every = cfg.method.skill_every
        self.net = CICNet(obs_dim, self.meta_dim, cfg.ddpg.hidden, project_skill=True)
        self.moments = RunningMoments(fp32=True) if cfg.method.knn_rms else None

    def draw_meta(self, n, device):
        if self.phase == "pretrain":
            return torch.rand(n, self.meta_dim, device=device)
        return torch.full((n, self.meta_dim), 0.5, device=device)

    def groups(self):
        return {"cic": (["net"], self.cfg.ddpg.lr)}

    def losses(self, batch):
        q = self.net.query(batch[self.meta_key].float())                     # (B,K)
        k = self.net.key(batch["obs"], batch["next_obs"])                    # (B,K)
        loss = cic_loss_official(q, k, self.cfg.method.cic_temp).mean()
        return {"cic": loss}, {"cic_loss": loss.detach()}, None

    @torch.no_grad()
    def intrinsic_reward(self, batch):
        mc = self.cfg.method
        rep = self.net.state_net(batch["next_obs"]).float()                  # (B,K)
        r = knn_entropy(rep, mc.knn_k, mc.knn_avg, mc.knn_clip, mc.knn_log, self.moments, norm=mc.cic_knn_norm,
                        form="state")
        return r, {"r_cic_entropy": r.mean()}

    def after_update(self):
        commit_moments(self)

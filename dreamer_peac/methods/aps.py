"""APS (Liu & Abbeel 2021, "APS: Active Pretraining with Successor Features") on Dreamer features, as in
CEURL DMC_image/agent/aps.py (configs/agent/aps_dreamer.yaml). Skill plumbing: methods/diayn.py.

Pre-training
    skills     w ~ N(0, I_K) / ||.||, K = method.num_skills (5), redrawn every method.skill_every (50)
               agent steps and at episode starts, stored in replay; one fresh w per imagination start
               state, fixed along the trajectory (aps.py:97-105; aps_dreamer.yaml:15-16)
    phi        ReLU MLP F -> U -> U -> K (U = F, method.baseline_units = 0), orthogonal init; phi(s) is the
               L2-normalised output, phi_raw(s) the raw one (aps.py:17-31); its own Adam (method.skill_lr)
    loss       L = -mean w . phi(sg feat) on replay (aps.py:160-163,193-198): under protocol.variant=official
               over every step t with the official replay's label (methods/diayn.py
               `official_skill_labels`), otherwise over t >= 1 with the skill whose action led to obs t
    reward     r(s) = PBE(phi_raw(s)) + w . phi(s) on the imagined features, detached (aps.py:165-184):
               PBE = log(1 + mean_{j<=k} max(d_j / M - clip, 0)) over the k = method.knn_k (12) nearest
               imagined particles, M the running mean of the distances (knn_rms true), clip 1e-4
               (aps_dreamer.yaml:18-21; urlb.knn_entropy). No reward normalisation (momentum 1.0, :9,12);
               actor entropy 0 (:13).
    critic     successor features: psi(feat, w) in R^K, V = psi . w (urlb.SFCritic; skill_utils.py:151-196)

Fine-tuning (protocol.variant=official, the default, or corrected; method.diayn_finetune=auto|regress)
    copied: the world model parts and the skill actor. The skill is fixed for good by least squares on the
    posterior features and extrinsic rewards of the replay batches (aps.py:112-145):
        w* = argmin_w || phi(feat) w - r ||^2,   w* <- w* / ||w*||
    once at least method.aps_lstsq_rows (4096, aps_dreamer.yaml lstsq_batch_size) rows are gathered, one
    update's batch after another (the official draws batches until it has them, aps.py:116-130; two of
    2500 rows at paper size; 0 = the first batch alone); until then only the world model trains (the
    official returns before the behaviour, aps.py:202-203) and skills are drawn as in pre-training. Then
    the actor-critic (SF critic, fresh) fine-tunes with w*. The extrinsic reward head gives the imagined
    reward; world-model grad heads [decoder].
    Under protocol.variant=symmetric (or method.diayn_finetune=meta) the meta-controller of methods/meta.py
    picks among the K one-hot directions instead, as for every skill method.

The official forms (protocol.variant=official, the default: the paper's numbers came from them), with the
corrected forms of protocol.variant=corrected (and symmetric):
  * phi: the official `init_from` copies only the world model and the actor (dreamer.py:93-112), so the
    regression runs on the fine-tuning run's freshly initialised phi (a bug); corrected: phi is copied
    from the snapshot (and frozen);
  * actor entropy: the official `finetune_mode` sets `actor_ent` / `sf_actor_ent`, keys the skill actor
    never reads (it reads skill_actor_ent, skill_utils.py:110), so its entropy stays at the YAML's 0
    (aps.py:62-67); corrected: model.actor_ent (1e-4) like every fine-tuned actor;
  * the replay loss's step-0 label (see loss above).
"""
from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn

from .diayn import DIAYN
from .diayn import official_skill_labels
from .urlb import SFSkillBaseline, masked_mean, orthogonal_init, particle_reward, prev_skill_pairs, relu_mlp

Tensor = torch.Tensor


class APSNet(nn.Module):
    """phi: ReLU MLP F -> U -> U -> K, orthogonal init. forward(feat, norm=True) -> (..., K)."""

    def __init__(self, feat_dim: int, skill_dim: int, units: int):
        super().__init__()
        self.net = orthogonal_init(relu_mlp(feat_dim, skill_dim, units, 2))

    def forward(self, feat: Tensor, norm: bool = True) -> Tensor:
        out = self.net(feat).float()
        return F.normalize(out, dim=-1) if norm else out


@torch.no_grad()
def aps_reward(raw: Tensor, skill: Tensor, entropy, dot=None):
    """The APS reward of raw features phi_raw(s) (..., K) under tasks w (broadcastable to (..., K)), both
    backbones (aps.py:165-178 image, DMC_state aps.py:167-178): -> (entropy(phi_raw(s)) (...), the k-NN
    particle entropy of the backbone's points, w . phi_raw(s) / ||phi_raw(s)|| (...)); the reward is their
    sum. `dot(w, x)` is the inner product over the last axis (default: the sum of the product; the state
    adapter passes the official's einsum, `sf_dot`, the same numbers up to rounding)."""
    dot = dot or (lambda a, b: (a * b).sum(-1))
    return entropy(raw), dot(skill.float(), F.normalize(raw, dim=-1))


@torch.no_grad()
def lstsq_skill(phi: Tensor, reward: Tensor) -> Tensor:
    """w* = argmin ||phi w - r||, normalised. phi (M, K), reward (M,) -> (K,)."""
    # driver gelsd (SVD, minimum-norm like the default gelsy): torch 2.13's CPU gelsy returned answers that
    # differed by up to 4.6e-7 relative between calls on the same input (11 distinct in 200); gelsd was exact.
    w = torch.linalg.lstsq(phi.float().cpu(), reward.float().cpu()[:, None], driver="gelsd").solution.squeeze(-1)
    return (w / w.norm().clamp(min=1e-8)).to(phi.device)


class APS(SFSkillBaseline, DIAYN):
    name = "aps"
    paper_name = "APS"
    reference = "Liu & Abbeel 2021, APS: Active Pretraining with Successor Features"
    summary = "successor features: k-NN entropy of phi(s) + w . phi(s), skills on the unit sphere"
    skill_net_cls = APSNet
    official_finetune_ent = 0.0          # aps.py:62-67 (the wrong key): corrected forms use model.actor_ent
    finetune_ent_is_bug = True

    def __init__(self, cfg, feat_dim, act_dim, num_embodiments):
        super().__init__(cfg, feat_dim, act_dim, num_embodiments)
        self._rows = []             # (phi (M,K), reward (M,)) gathered for the regression, not saved

    # ---- 1. losses ------------------------------------------------------------------------------
    def pretrain_losses(self, post, batch):
        losses, metrics = {}, {}
        if self.official_forms:                                              # aps.py:160-163 on all B*T
            skill = official_skill_labels(batch)                             # (B,T,K)
            phi = self.skill_net(post["feat"].detach())                      # (B,T,K)
            valid = torch.ones(phi.shape[:2], device=phi.device)
        else:
            skill, valid = prev_skill_pairs(batch)                           # (B,T-1,K), (B,T-1)
            phi = self.skill_net(post["feat"][:, 1:].detach())               # (B,T-1,K)
        score = (skill * phi).sum(-1)
        losses["skill"] = -masked_mean(score, valid)
        metrics["aps_score"] = -losses["skill"].detach()
        return losses, metrics

    # ---- 2. reward ------------------------------------------------------------------------------
    @torch.no_grad()
    def intrinsic_reward(self, traj, wm):
        feat = traj["feat"].detach()                                         # (H+1,N,F)
        raw = self.skill_net(feat, norm=False)                               # (H+1,N,K)
        ent, sf = aps_reward(raw, traj["extras"]["skill"][None],
                             lambda r: particle_reward(r, self.cfg.method, self.knn_moments))  # (H+1,N) each
        reward = ent + sf
        return self.reward_norm(reward), {"r_aps_entropy": ent.mean(), "r_aps_sf": sf.mean()}

    # ---- 4. hand-over ---------------------------------------------------------------------------
    def transfer_modules(self):
        names = super().transfer_modules()
        if self.official_forms:     # the official init_from copies the world model and the actor only
            names = [n for n in names if n != "method.skill_net"]
        return names

    # ---- 6. behaviour ---------------------------------------------------------------------------
    def prepare_update(self, batch, agent) -> None:
        if not self.regress or getattr(self, "_solved_seen", False):
            return                  # one host sync per update until solved, none after
        if not bool(self.solved):
            feat = agent.observe(batch)["feat"]                              # (B,T,F)
            self._rows.append((self.skill_net(feat.flatten(0, 1)), batch["reward"].flatten().float()))
            if sum(r.numel() for _, r in self._rows) < self.cfg.method.aps_lstsq_rows:
                return              # not enough rows yet: this update trains no behaviour
            phi, reward = (torch.cat(x, 0) for x in zip(*self._rows))
            self.solved_skill.copy_(lstsq_skill(phi, reward))
            self.solved.fill_(True)
            self._rows = []
        self._solved_seen = True

    @property
    def behavior_ready(self) -> bool:
        """The fine-tuning behaviour trains once the skill is regressed."""
        return not self.regress or getattr(self, "_solved_seen", False)


# ---- the state-based DDPG adapter (backbone=ddpg) ----------------------------------------------------
import math  # noqa: E402

from ..backbones.ddpg.method import SkillState  # noqa: E402
from ..backbones.ddpg.nets import Critic  # noqa: E402
from .urlb import RunningMoments, commit_moments, knn_entropy, unit_skills  # noqa: E402


def sf_dot(w: Tensor, x: Tensor) -> Tensor:
    """(B,K), (B,K) -> (B,) w . x as the official state APS writes it (einsum "bi,bi->b", aps.py:64-65, 176, 182)."""
    return torch.einsum("bi,bi->b", w, x)


class SFCriticState(Critic):
    """The state APS critic (CEURL DMC_state agent/aps.py:17-67 `CriticSF`): the DDPG critic's trunk on
    cat(s, w, a) and two heads of K successor features psi_1, psi_2; Q_i = w . psi_i, with w the last K
    entries of the input. (B, D+K), (B, A) -> (Q1, Q2), (B, 1) each."""

    def __init__(self, inp: int, act_dim: int, hidden: int, sf_dim: int):
        super().__init__(inp, act_dim, hidden, out=sf_dim)
        self.sf_dim = sf_dim

    def forward(self, obs, action):
        psi1, psi2 = super().forward(obs, action)
        task = obs[:, -self.sf_dim:]
        return sf_dot(task, psi1)[:, None], sf_dot(task, psi2)[:, None]


class APSState(SkillState):
    """APS on the DDPG backbone, as CEURL DMC_state agent/aps.py codes it (configs/ddpg/method/aps.yaml).

    Pre-training: tasks w ~ N(0, I_K)/||.|| (K = 10), redrawn at episode starts and every 5 steps
    (aps.py:134-147); phi = `APSNet` (D -> W -> W -> K, W = ddpg.hidden) on o_{t+3}; loss
    -mean w . phi(s') with its own Adam (ddpg.lr); after that step the reward `aps_reward` on
    phi_raw(s'): the k-NN entropy over the batch's own points (k 12, averaged, distances divided by their
    running mean, clip 1e-4, log(1 + .); the self-distance 0 among the k, utils.py:279-319) plus
    w . phi(s') (aps.py:149-213). The critic is `SFCriticState` (Q = w . psi), also when fine-tuning.

    Fine-tuning (aps.py:244-267, finetune.py:300-309): random tasks as in pre-training until the least-
    squares task exists; from the first step past method.aps_init_steps (4096) that is a multiple of 5,
    w* = argmin ||phi(s) w - r||, w* / ||w*||, over ceil(4096 / B) fresh batches of (o_t, n-step reward),
    re-solved at every such step; each redraw (every 5 steps) and each evaluation call then takes w*. Here
    the regression whose step falls between update u and u + 1 of the official schedule (update u at step
    seed + u * train_every) runs in update u's `prepare_update` on the `after/` batches that update draws
    (the official draws them from its loader between the two updates), before the policy reaches that step;
    with method.aps_init_steps below the seed frames, regression steps before the first update are not run.
    phi is NOT trained when fine-tuning, and the official hand-over does not copy it (only the actor and the
    trunk of the SF critic; its heads are fresh): the regression runs on a random phi (a bug; the fix
    method.aps_copy_phi=true copies phi too)."""

    name = "aps"
    paper_name = "APS"
    group = "skill"
    summary = "successor features: k-NN entropy of phi(s) + w . phi(s), tasks on the unit sphere"
    reference = "Liu & Abbeel 2021, APS: Active Pretraining with Successor Features"
    pretrains = True

    def __init__(self, cfg, obs_dim, act_dim, num_embodiments):
        super().__init__(cfg, obs_dim, act_dim, num_embodiments)
        mc = cfg.method
        self.meta_dim = mc.num_skills
        self.skill_every = mc.skill_every
        self.phi = APSNet(obs_dim, self.meta_dim, cfg.ddpg.hidden)
        self.moments = RunningMoments(fp32=True) if mc.knn_rms else None
        self.register_buffer("solved_task", torch.zeros(self.meta_dim))
        self.register_buffer("solved", torch.zeros((), dtype=torch.bool))

    def make_critic(self):
        return SFCriticState(self.obs_dim + self.meta_dim, self.act_dim, self.cfg.ddpg.hidden, self.meta_dim)

    def draw_meta(self, n, device):
        w = unit_skills(n, self.meta_dim, device)
        if self.phase == "pretrain":
            return w
        return torch.where(self.solved.to(device), self.solved_task.to(device).expand_as(w), w)

    def groups(self):
        return {"aps": (["phi"], self.cfg.ddpg.lr)}

    def losses(self, batch):
        score = sf_dot(batch[self.meta_key].float(), self.phi(batch["next_obs"]))          # (B,)
        loss = -score.mean()
        return {"aps": loss}, {"aps_score": -loss.detach()}, None

    @torch.no_grad()
    def intrinsic_reward(self, batch):
        mc = self.cfg.method
        raw = self.phi(batch["next_obs"], norm=False)                                   # (B,K)
        ent, sf = aps_reward(raw, batch[self.meta_key], lambda r: knn_entropy(
            r, mc.knn_k, mc.knn_avg, mc.knn_clip, mc.knn_log, self.moments, form="state"), dot=sf_dot)
        return ent + sf, {"r_aps_entropy": ent.mean(), "r_aps_sf": sf.mean()}

    def after_update(self):
        commit_moments(self)

    # ---- fine-tuning: the least-squares task ---------------------------------------------------------
    def regression_due(self, update: int) -> bool:
        """Whether an official regression step r (r > aps_init_steps, r % skill_every == 0) lies between
        update `update` and the next one of the official schedule (schedule.Cadence in agent steps: this
        adapter runs on backbone=ddpg, whose registry row counts them)."""
        from ..schedule import make_cadence

        if self.phase == "pretrain" or self.skill_every <= 0:
            return False
        c = make_cadence(self.cfg, in_steps=True)
        every = c.update_step(1) - c.update_step(0)
        s = c.update_step(update)
        init = self.cfg.method.aps_init_steps // self.cfg.env.action_repeat
        return any(r > init and r % self.skill_every == 0 for r in range(s + 1, s + every + 1))

    def batch_plan(self, update):
        if not self.regression_due(update):
            return 0, 0
        rows, batch = self.cfg.method.aps_lstsq_rows, self.cfg.train.batch_size
        return 0, max(1, math.ceil(rows / batch))

    @torch.no_grad()
    def prepare_update(self, batch, agent):
        if "after/obs" not in batch:
            return
        obs = batch["after/obs"].flatten(0, 1).float()                                  # (nB, D)
        reward = batch["after/reward"].flatten().float()                                # (nB,)
        self.solved_task.copy_(lstsq_skill(self.phi(obs), reward))
        self.solved.fill_(True)

    def transfer_modules(self):
        names = super().transfer_modules()
        return names + (["method.phi"] if self.cfg.method.aps_copy_phi else [])

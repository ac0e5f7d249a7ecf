"""LBS (Mazzaglia et al. 2022), latent Bayesian surprise, on the RSSM's own prior and posterior.

    target_t = KL(post_t || prior_t) summed over the S latents (detached), from the world-model pass
    head: MLP(F [+ N context] -> 4 x 400 -> 1), unit-variance Normal NLL, own Adam (lr model.wm_lr),
          its regression loss takes DETACHED inputs (it never shapes the world model); trained in
          pre-training only (reward-free, official lbs.py:47-55), unused and untrained when fine-tuning
    intrinsic reward(feat_t) = head(feat_t [, c_t]), normalised by a running mean |r| (method.reward_norm).
          On imagined features it is NOT detached: under dynamics backprop its gradient reaches the actor
          through feat_t (official CEURL agent/lbs.py, agent/peac_lbs.py:67-69). With a context (PEAC-LBS,
          LBS-Context) c_t = softmax(disc(feat_t)) is recomputed at every imagined step, also with gradient
          (peac_lbs.py:67); the actor and critic keep the start-state context.

The maths both backbones share: the regressor's loss `surprise_nll` (unit-variance Normal NLL of the detached
KL) and the reward, the regressor's prediction of the KL. On the state-based DDPG backbone (`LBSState`,
CEURL DMC_state agent/lbs.py, lbs.yaml:24; state-ddpg-facts.md section 5) there is no world model, so the
adapter brings its own latent model on states, with unit-variance Gaussian latents of width U = ddpg.hidden:
    prior      mu_p = Linear(D+A -> U) ReLU Linear(U -> U) of (o_t, a_t)                   (lbs.py:19-21)
    posterior  mu_q = Linear(2D+A -> U) ReLU Linear(U -> U) of (o_t, a_t, o_{t+3})         (lbs.py:23-25)
    decoder    Linear(U -> U) ReLU Linear(U -> D) of mu_q (no sampling)                    (lbs.py:27-29)
    loss       mean KL(N(mu_q, 1) || N(mu_p, 1)) + mean -log N(o_{t+3}; dec(mu_q), 1), one Adam (lbs.py:33-51,95-105)
    regressor  k(o_t, a_t) = Linear(D+A -> U) ReLU Linear(U -> 1), own Adam, on the KL of the pass before
               the model's step (lbs.py:54-71,107-115); every Linear orthogonal (lbs.py:31,62)
    reward     method.lbs_scale * k(o_t, a_t) after both steps (lbs.py:123-127; the scale multiplies the
               reward here, the regression loss on the Dreamer)
    official quirk (default): the regressor's Normal has batch shape (B,1) and the KL target is (B,), so
               log_prob broadcasts to (B,B): each prediction is regressed on EVERY KL of the batch and the
               B terms are summed (lbs.py:69,108), which pulls every prediction to the batch-mean KL.
               method.lbs_pred_pairwise=false regresses each prediction on its own KL.
"""
from __future__ import annotations

import torch
from torch import nn

from ..backbones.dreamer.nets import ScalarHead, StreamNorm, unit_normal_nll
from .base import Method
from .explore_state import ExplorationState
from .urlb import orthogonal_init, relu_mlp
from ..backbones.ppo.method import RolloutMethod

Tensor = torch.Tensor


def surprise_nll(pred: Tensor, kl: Tensor, pairwise: bool = False) -> Tensor:
    """The KL regressor's loss per prediction: -log N(kl; pred, 1), pred and kl of one shape (...).
    pairwise (the official DDPG form, (B,) each): -sum_j log N(kl_j; pred_i, 1) -> (B,)."""
    if pairwise:
        return unit_normal_nll(pred[:, None], kl[None, :], 1)
    return unit_normal_nll(pred, kl, 0)


class LBS(Method):
    name = "lbs"
    head_takes_context = False

    def __init__(self, cfg, feat_dim, act_dim, num_embodiments):
        super().__init__(cfg, feat_dim, act_dim, num_embodiments)
        ctx = num_embodiments if self.head_takes_context else 0
        self.lbs = ScalarHead(feat_dim + ctx, cfg.model.head_layers, cfg.model.head_units)
        self.reward_norm = StreamNorm(cfg.method.reward_norm_momentum, enabled=cfg.method.reward_norm)

    def _lbs_input(self, feat: torch.Tensor) -> torch.Tensor:
        """cat(feat, softmax(disc(feat))) (..., F [+ N]), differentiable in feat; detach outside if needed."""
        if not self.head_takes_context:
            return feat
        context = self.disc(feat).float().softmax(-1).to(feat.dtype)
        return torch.cat([feat, context], -1)

    @property
    def trains_lbs(self) -> bool:
        """The head trains only while reward-free: official lbs.py:47-55 and peac_lbs.py:54-60 update it
        under `if self.reward_free`, which finetune_mode turns off (peac.py:270; plain LBS fine-tunes as a
        DreamerAgent, which has no LBS head). In fine-tuning it has no optimiser and no loss."""
        return self.phase == "pretrain"

    def aux_groups(self):
        groups = super().aux_groups()
        if self.trains_lbs:
            groups["lbs"] = (["lbs"], self.cfg.model.wm_lr)
        return groups

    def aux_losses(self, post, batch):
        losses, metrics = super().aux_losses(post, batch)
        if not self.trains_lbs:
            return losses, metrics
        target = post["kl"].detach().float()                               # (B,T)
        pred = self.lbs(self._lbs_input(post["feat"].detach()).detach()).float()   # (B,T)
        losses["lbs"] = self.cfg.method.lbs_scale * surprise_nll(pred, target).mean()
        metrics["lbs_target"] = target.mean()
        return losses, metrics

    def lbs_reward(self, traj) -> torch.Tensor:
        """(H+1, N) predicted surprise of each imagined state, with gradient w.r.t. traj["feat"]."""
        return self.lbs(self._lbs_input(traj["feat"])).float()

    def intrinsic_reward(self, traj, wm):
        r = self.lbs_reward(traj)
        return self.reward_norm(r), {"r_lbs": r.detach().mean()}

    def transfer_modules(self):
        return super().transfer_modules()


# ---- the state-based DDPG adapter ------------------------------------------------------------------
class LatentSurprise(nn.Module):
    """The DDPG LBS latent model (module doc). (B,D), (B,A), (B,D) -> (KL (B,), reconstruction NLL (B,))."""

    def __init__(self, obs_dim: int, act_dim: int, units: int):
        super().__init__()
        self.prior = relu_mlp(obs_dim + act_dim, units, units, 1)
        self.posterior = relu_mlp(2 * obs_dim + act_dim, units, units, 1)
        self.decoder = relu_mlp(units, obs_dim, units, 1)
        orthogonal_init(self)

    def forward(self, obs: Tensor, action: Tensor, next_obs: Tensor):
        prior = self.prior(torch.cat([obs, action], -1)).float()                        # (B,U)
        post = self.posterior(torch.cat([obs, action, next_obs], -1)).float()           # (B,U)
        kl = 0.5 * (post - prior).square().sum(-1)        # KL of unit-variance Gaussians
        nll = unit_normal_nll(self.decoder(post).float(), next_obs.float(), 1)
        return kl, nll


class LBSState(ExplorationState):
    """LBS on the DDPG backbone (module doc)."""

    name = "lbs"
    paper_name = "LBS"
    reference = "Mazzaglia et al. 2022, Curiosity-Driven Exploration via Latent Bayesian Surprise"
    summary = "predicted KL(posterior || prior) of a latent model on states"

    def __init__(self, cfg, obs_dim, act_dim, num_embodiments):
        super().__init__(cfg, obs_dim, act_dim, num_embodiments)
        self.lbs = LatentSurprise(obs_dim, act_dim, self.width)
        self.lbs_pred = orthogonal_init(relu_mlp(self.pred_inputs(), 1, self.width, 1))

    def pred_inputs(self) -> int:
        return self.obs_dim + self.act_dim

    def pred_input(self, batch) -> Tensor:
        """The regressor's input (B, pred_inputs)."""
        return torch.cat([batch["obs"], batch["action"]], -1)

    def groups(self):
        return {"lbs": (["lbs"], self.lr()), "lbs_pred": (["lbs_pred"], self.lr())}

    def losses(self, batch):
        kl, nll = self.lbs(batch["obs"], batch["action"], batch["next_obs"])
        pred = self.lbs_pred(self.pred_input(batch)).squeeze(-1).float()                 # (B,)
        pred_loss = surprise_nll(pred, kl.detach(), self.cfg.method.lbs_pred_pairwise).mean()
        metrics = dict(lbs_kl=kl.detach().mean(), lbs_recon_nll=nll.detach().mean())
        return {"lbs": kl.mean() + nll.mean(), "lbs_pred": pred_loss}, metrics, None

    @torch.no_grad()
    def intrinsic_reward(self, batch):
        pred = self.lbs_pred(self.pred_input(batch)).squeeze(-1).float()
        return self.cfg.method.lbs_scale * pred, {}


# ---- the PPO adapter (backbone=ppo) -------------------------------------------------------------------

class LBSPPO(RolloutMethod, LBSState):
    """LBS on PPO: LBSState's latent model and surprise regressor on the rollout's (s, a, s')."""

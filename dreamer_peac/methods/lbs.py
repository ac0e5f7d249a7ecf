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
"""
from __future__ import annotations

import torch

from ..nets import ScalarHead, StreamNorm, unit_normal_nll
from .base import Method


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
        losses["lbs"] = self.cfg.method.lbs_scale * unit_normal_nll(pred, target, 0).mean()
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

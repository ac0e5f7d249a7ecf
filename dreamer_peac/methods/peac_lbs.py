"""PEAC-LBS and the LBS-Context ablation.

PEAC-LBS:    reward_t = norm(lbs(feat_t, c_t) + beta * R_CE(feat_t)), c_t = softmax(disc(feat_t)) recomputed at
             every imagined step inside the LBS term (official peac_lbs.py:67), both terms differentiable
             in feat_t (dynamics backprop reaches the actor); discriminator CE in the world-model loss;
             actor/critic take cat(feat, c_0) with the start-state context c_0.
LBS-Context: the same networks and inputs (discriminator, context), but reward = norm(lbs(feat, c)),
             without R_CE.
"""
from __future__ import annotations

from .lbs import LBS
from .peac import ContextMixin


class PEACLBS(ContextMixin, LBS):
    name = "peac_lbs"
    head_takes_context = True
    use_r_ce = True

    def combine(self, r_lbs, r_ce_):
        """The summed reward before normalisation: r_lbs + beta * R_CE."""
        return r_lbs + self.cfg.method.beta * r_ce_ if self.use_r_ce else r_lbs

    def intrinsic_reward(self, traj, wm):
        r_lbs = self.lbs_reward(traj)
        metrics = {"r_lbs": r_lbs.detach().mean()}
        if self.use_r_ce:
            rce = self.cross_embodiment_reward(traj)
            metrics["r_ce"] = rce.detach().mean()
            reward = self.combine(r_lbs, rce)
        else:
            reward = r_lbs
        return self.reward_norm(reward), metrics


class LBSContext(PEACLBS):
    name = "lbs_context"
    use_r_ce = False

"""PEAC-LBS and the LBS-Context ablation.

PEAC-LBS:    reward_t = norm(lbs(feat_t, c_t) + beta * R_CE(feat_t)), c_t = softmax(disc(feat_t)) recomputed at
             every imagined step inside the LBS term (official peac_lbs.py:67), both terms differentiable
             in feat_t (dynamics backprop reaches the actor); discriminator CE in the world-model loss;
             actor/critic take cat(feat, c_0) with the start-state context c_0.
LBS-Context: the same networks and inputs (discriminator, context), but reward = norm(lbs(feat, c)),
             without R_CE.

LBS-Context on the state-based DDPG backbone (`LBSContextState`): the paper's state ablation
(table_app_abla_context_state), CEURL DMC_state agent/lbs_context.py at commit 73a970f (deleted later).
That commit holds two versions; the table is taken to come from lbs_context.py, because
  * its config is the one named after the method (configs/agent/lbs_context.yaml, `name: lbs_context`;
    lbs_context2.yaml is a numbered variant of it);
  * it is the design of the image-based PEAC-LBS / LBS-Context (DMC_image agent/peac_lbs.py:32-40,68-69):
    the DETACHED softmax context concatenated to the KL regressor's input, the regressor with its own
    optimiser, the discriminator trained by its CE alone;
  * lbs_context2.py instead feeds the raw logits, with gradient, to a regressor inside the discriminator
    and trains both on one summed loss, so the KL regression shapes the embodiment model: an ablation of
    something else than "LBS plus the embodiment discriminator" (the paper's description, tex:1728).
As lbs_context.py codes it (on LBS's DDPG adapter, methods/lbs.py `LBSState`; history as PEAC's,
methods/peac.py `ContextGRU`):
    context    q(e | h_t) = softmax(W relu(GRU(h_t))) over the 10 previous (o, a) pairs, from a zero state
               (lbs_context.py:13-32); CE on the true id, own Adam, stepped FIRST (:126-144, 208-209)
    LBS        the latent model and its loss as LBS, stepped next (:146-159)
    regressor  k(c, o_t, a_t), input cat(softmax context of the STEPPED discriminator (no grad), o_t, a_t)
               (:77-94, 161-165), on LBS's pre-step KL, with LBS's pairwise quirk (method.lbs_pred_pairwise)
    reward     method.lbs_scale * k(c, o_t, a_t) after all three steps (:180-187, 214-216); no R_CE
The actor and critic see the state only; history H = ddpg.history (his_o_a 10) also restricts the sampled
obs indices when fine-tuning. The hand-over is DDPG's (actor, critic trunk). The discriminator steps in
`prepare_update` (with the agent's `method/context` Adam) so that the regressor's loss sees the stepped
discriminator, as the official order has it; that CE is logged as context_loss.
"""
from __future__ import annotations

import torch
import torch.nn.functional as F

from .lbs import LBS, LBSState
from .peac import ContextGRU, ContextMixin, confusion, seen_embodiment_ce, trains_on_unseen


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


class LBSContextState(LBSState):
    """LBS-Context on the DDPG backbone (module doc)."""

    name = "lbs_context"
    paper_name = "LBS-Context"
    group = "ablation"
    reference = "Ying et al. 2024, PEAC: Unsupervised Pre-training for Cross-Embodiment RL (NeurIPS), appendix"
    summary = "LBS whose KL regressor also sees the embodiment context q(e | history); no R_CE"

    def __init__(self, cfg, obs_dim, act_dim, num_embodiments):
        super().__init__(cfg, obs_dim, act_dim, num_embodiments)
        self.context = ContextGRU(obs_dim, act_dim, cfg.ddpg.context_hidden or cfg.ddpg.hidden, num_embodiments)
        self._step_metrics, self._ctx = {}, None

    @property
    def history(self) -> int:
        return self.cfg.ddpg.history

    def pred_inputs(self) -> int:
        return self.num_embodiments + self.obs_dim + self.act_dim

    def pred_input(self, batch):
        if self._ctx is None:
            with torch.no_grad():
                self._ctx = self.context(batch["his_obs"], batch["his_action"]).float().softmax(-1)
        return torch.cat([self._ctx.to(batch["obs"].dtype), batch["obs"], batch["action"]], -1)

    def groups(self):
        return {"context": (["context"], self.lr()), **super().groups()}

    def prepare_update(self, batch, agent):
        """The discriminator's CE step, before the LBS losses (module doc)."""
        self._ctx = None
        if not self.trains_now:
            return
        logits = self.context(batch["his_obs"], batch["his_action"]).float()              # (B,N)
        labels = batch["embodiment_id"].long()
        weight = None
        if trains_on_unseen(self.cfg, self.num_embodiments):   # rows of unseen ids have no target
            ce, acc, labels, weight = seen_embodiment_ce(logits, labels, self.num_embodiments)
        else:
            ce = F.cross_entropy(logits, labels)
            acc = (logits.argmax(-1) == labels).float().mean()
        opt = agent.optims["method/context"]
        opt.zero_grad(set_to_none=True)
        ce.backward()
        opt.step()
        self._step_metrics = dict(context_loss=ce.detach(), context_acc=acc.detach(),
                                  context_confusion=confusion(logits.detach(), labels, self.num_embodiments, weight))

    def losses(self, batch):
        losses, metrics, _ = super().losses(batch)
        metrics.update(self._step_metrics)
        return losses, metrics, None

    @torch.no_grad()
    def intrinsic_reward(self, batch):
        r, metrics = super().intrinsic_reward(batch)     # the context of the stepped discriminator, reused
        self._ctx = None
        return r, metrics

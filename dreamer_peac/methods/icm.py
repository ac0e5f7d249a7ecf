"""ICM (Pathak et al. 2017, "Curiosity-driven Exploration by Self-supervised Prediction") on the Dreamer
world model's embeddings, as in CEURL DMC_image/agent/icm.py (configs/agent/icm_dreamer.yaml).

    inputs     e_t = sg(embed_t) (B,T,E) of the replay observations, a_{t+1} = action[:, t+1] (the action
               that led to obs t+1), pairs inside one episode (icm.py:89-93)
    forward    f(e_t, a_{t+1}) = Linear(E+A -> U) ReLU Linear(U -> E), U = E (method.baseline_units = 0),
               orthogonal init (icm.py:12-24); its own Adam at model.wm_lr
    loss       mean_t ||e_{t+1} - f(e_t, a_{t+1})||_2   (the L2 norm, not squared; icm.py:63-68)
    reward     r_{t+1} = log(1 + icm_scale * ||e_{t+1} - f(e_t, a_{t+1})||_2)   on replay (icm.py:76-81),
               regressed by the method's reward head on sg(feat_{t+1}); the imagined reward is that head's
               prediction on the imagined feature (with gradient), normalised by a running mean |r|
               (momentum 0.95, icm_dreamer.yaml:8). Actor entropy 0 (icm_dreamer.yaml:9).

Step 0 of each window has no ICM target. Official (protocol.variant=official, the default): the constant 1
is written into reward[:, 0] (icm.py:102-103) and the head regresses it with the rest, over all B*T steps;
corrected (protocol.variant=corrected, symmetric): step 0 (and any step that starts an episode) is masked
out of the head's regression.

Deliberate differences from the official code:
  * the inverse model is left out: the official builds it but its loss is commented out (icm.py:68), so
    it never trains and plays no part;
  * all losses come from one parameter snapshot (agent.py), so the replay reward uses the forward model
    before this update's step, not after it.
Fine-tuning: a plain Dreamer on the extrinsic reward (urlb.ExplorationBaseline).

The maths both backbones share: `forward_error` (the L2 norm of the forward model's miss) and
`curiosity_reward` r = log(1 + scale * err). On the state-based DDPG backbone (`ICMState`, CEURL DMC_state
agent/icm.py, icm.yaml:19; state-ddpg-facts.md section 5) the adapter feeds them the raw states:
    forward    f(o_t, a_t) -> o_{t+3}: Linear(D+A -> U) ReLU Linear(U -> D), U = ddpg.hidden (icm.py:15-17)
    inverse    g(o_t, o_{t+3}) -> a_t: Linear(2D -> U) ReLU Linear(U -> A) tanh (icm.py:19-22), trained
               here (the DDPG loss has it, icm.py:64); both orthogonal-initialised (icm.py:24)
    loss       mean ||o_{t+3} - f(o_t, a_t)||_2 + mean ||a_t - g(o_t, o_{t+3})||_2, one Adam (icm.py:55,59-72)
    reward     log(1 + method.icm_scale * ||o_{t+3} - f(o_t, a_t)||_2) after that step (icm.py:79-84,101-106);
               o_{t+3} is the n-step sampler's next_obs
"""
from __future__ import annotations

import torch
from torch import nn

from .explore_state import ExplorationState

from .urlb import (ExplorationBaseline, ReplayRewardHead, embed_sizes, masked_mean, next_step_valid,
                   orthogonal_init, relu_mlp)
from ..backbones.ppo.method import RolloutMethod

Tensor = torch.Tensor


class ForwardModel(torch.nn.Module):
    """f(e_t, a_{t+1}) -> predicted e_{t+1}. (..., E), (..., A) -> (..., E)."""

    def __init__(self, embed: int, act_dim: int, units: int):
        super().__init__()
        self.net = orthogonal_init(relu_mlp(embed + act_dim, embed, units, 1))

    def forward(self, embed: Tensor, action: Tensor) -> Tensor:
        return self.net(torch.cat([embed, action.to(embed.dtype)], -1))


def forward_error(model: ForwardModel, x: Tensor, action: Tensor, target: Tensor) -> Tensor:
    """||target - f(x, action)||_2 over the last dim: (..., E), (..., A), (..., E) -> (...)."""
    return (target.float() - model(x, action).float()).norm(dim=-1)


def curiosity_reward(err: Tensor, scale: float) -> Tensor:
    """ICM's reward of a forward error: log(1 + scale * err)."""
    return torch.log1p(scale * err)


def icm_error(model: ForwardModel, embed: Tensor, action: Tensor) -> Tensor:
    """||e_{t+1} - f(e_t, a_{t+1})||_2 for a (B,T,E) embedding and (B,T,A) action batch -> (B, T-1)."""
    return forward_error(model, embed[:, :-1], action[:, 1:], embed[:, 1:])


class ICM(ReplayRewardHead, ExplorationBaseline):
    name = "icm"
    paper_name = "ICM"
    reference = "Pathak et al. 2017, Curiosity-driven Exploration by Self-supervised Prediction"
    summary = "forward-model error on world-model embeddings, regressed by a reward head"
    pretrain_groups = {"icm": ("icm",), "intr_head": ("intr_head",)}

    def __init__(self, cfg, feat_dim, act_dim, num_embodiments):
        super().__init__(cfg, feat_dim, act_dim, num_embodiments)
        if self.pretraining:
            self.embed_dim, units = embed_sizes(cfg)
            self.icm = ForwardModel(self.embed_dim, act_dim, units)
            self.make_intr_head(cfg, feat_dim)

    def pretrain_losses(self, post, batch):
        losses, metrics = {}, {}
        embed = self.replay_embed(post)                                      # (B,T,E)
        valid = next_step_valid(batch)                                       # (B,T-1)
        err = icm_error(self.icm, embed, batch["action"])                    # (B,T-1)
        losses["icm"] = masked_mean(err, valid)
        target = curiosity_reward(err.detach(), self.cfg.method.icm_scale)   # r_{t+1}
        if self.official_forms:     # reward[:, 0] = 1, the head regresses every step (icm.py:102-103)
            one = torch.ones_like(target[:, :1])
            losses["intr_head"] = self.intr_head_loss(post, torch.cat([one, target], 1), torch.cat([one, valid], 1))
        else:
            losses["intr_head"] = self.intr_head_loss({"feat": post["feat"][:, 1:]}, target, valid)
        metrics["icm_error"] = losses["icm"].detach()
        metrics["r_icm_replay"] = masked_mean(target, valid).detach()
        return losses, metrics


# ---- the state-based DDPG adapter ------------------------------------------------------------------
class InverseModel(nn.Module):
    """g(o_t, o_{t+3}) -> predicted a_t in (-1, 1). (B,D), (B,D) -> (B,A)."""

    def __init__(self, obs_dim: int, act_dim: int, units: int):
        super().__init__()
        self.net = orthogonal_init(relu_mlp(2 * obs_dim, act_dim, units, 1))

    def forward(self, obs: Tensor, next_obs: Tensor) -> Tensor:
        return torch.tanh(self.net(torch.cat([obs, next_obs], -1)))


class ICMState(ExplorationState):
    """ICM on the DDPG backbone (module doc)."""

    name = "icm"
    encoder_grad = True           # on DrQ its loss trains the encoder too (URLB pixel ICM steps encoder_opt)
    paper_name = "ICM"
    reference = ICM.reference
    summary = "forward-model error log(1 + ||f(s, a) - s'||); the inverse model trains beside it"

    def __init__(self, cfg, obs_dim, act_dim, num_embodiments):
        super().__init__(cfg, obs_dim, act_dim, num_embodiments)
        self.icm = ForwardModel(obs_dim, act_dim, self.width)
        self.inverse = InverseModel(obs_dim, act_dim, self.width)

    def groups(self):
        return {"icm": (["icm", "inverse"], self.lr())}

    def losses(self, batch):
        fwd = forward_error(self.icm, batch["obs"], batch["action"], batch["next_obs"])       # (B,)
        inv = (batch["action"].float() - self.inverse(batch["obs"], batch["next_obs"]).float()).norm(dim=-1)
        metrics = dict(icm_forward_error=fwd.detach().mean(), icm_inverse_error=inv.detach().mean())
        return {"icm": fwd.mean() + inv.mean()}, metrics, None

    @torch.no_grad()
    def intrinsic_reward(self, batch):
        err = forward_error(self.icm, batch["obs"], batch["action"], batch["next_obs"])
        return curiosity_reward(err, self.cfg.method.icm_scale), {}


# ---- the PPO adapter (backbone=ppo) -------------------------------------------------------------------

class ICMPPO(RolloutMethod, ICMState):
    """ICM on PPO: ICMState's forward and inverse models, loss and reward on the rollout's (s, a, s')."""

"""Plan2Explore (Sekar et al. 2020, "Planning to Explore via Self-Supervised World Models"): ensemble
disagreement over next-step embeddings, as in CEURL DMC_image/agent/plan2explore.py
(configs/agent/plan2explore.yaml).

    ensemble   M = method.p2e_models (5) MLPs f_m(feat_t, a_{t+1}) = Linear(F+A -> U) ReLU Linear(U -> E),
               U = E (method.baseline_units = 0), PyTorch default init (plan2explore.py:12-20,49-58)
    loss       on replay, inputs sg(feat_t) (posterior) and a_{t+1} = action[:, t+1], target sg(embed_{t+1}):
                   L = mean_m mean_t ||embed_{t+1} - f_m(feat_t, a_{t+1})||_2   (plan2explore.py:91-106)
               its own Adam at model.wm_lr
    reward     in imagination, r_t = mean_j Var_m[f_m(feat_{t-1}, sg a_t)]_j (unbiased variance over the M
               models, averaged over the E dims) for t >= 1, r_0 = 0; the feature keeps its gradient, the
               action is detached (plan2explore.py:78-89); running mean-|r| normalisation (momentum 0.95,
               plan2explore.yaml:8); actor entropy 0 (:9).
Pairs that cross an episode start are masked out of the loss (the replay windows lie inside episodes).
Fine-tuning: a plain Dreamer on the extrinsic reward (urlb.ExplorationBaseline).
"""
from __future__ import annotations

import torch
from torch import nn

from .urlb import ExplorationBaseline, embed_sizes, make_reward_norm, masked_mean, next_step_valid, relu_mlp

Tensor = torch.Tensor


class Ensemble(nn.Module):
    """M one-hidden-layer ReLU MLPs. forward(feat (...,F), action (...,A)) -> predictions (M, ..., E)."""

    def __init__(self, feat_dim: int, act_dim: int, out_dim: int, units: int, models: int):
        super().__init__()
        self.models = nn.ModuleList([relu_mlp(feat_dim + act_dim, out_dim, units, 1) for _ in range(models)])

    def forward(self, feat: Tensor, action: Tensor) -> Tensor:
        x = torch.cat([feat, action.to(feat.dtype)], -1)
        return torch.stack([m(x).float() for m in self.models], 0)


def disagreement(preds: Tensor) -> Tensor:
    """(M, ..., E) predictions -> (...) unbiased variance over the models, averaged over E."""
    return preds.var(0, unbiased=True).mean(-1)


class Plan2Explore(ExplorationBaseline):
    name = "plan2explore"
    paper_name = "Plan2Explore"
    reference = "Sekar et al. 2020, Planning to Explore via Self-Supervised World Models"
    summary = "disagreement of an ensemble predicting the next embedding, in imagination"
    pretrain_groups = {"ensemble": ("ensemble",)}

    def __init__(self, cfg, feat_dim, act_dim, num_embodiments):
        super().__init__(cfg, feat_dim, act_dim, num_embodiments)
        if self.pretraining:
            self.embed_dim, units = embed_sizes(cfg)
            if cfg.method.p2e_models < 2:
                raise ValueError("method.p2e_models must be >= 2 (a disagreement needs two models)")
            self.ensemble = Ensemble(feat_dim, act_dim, self.embed_dim, units, cfg.method.p2e_models)
            self.reward_norm = make_reward_norm(cfg)

    def pretrain_losses(self, post, batch):
        losses, metrics = {}, {}
        embed = self.replay_embed(post)                                      # (B,T,E)
        preds = self.ensemble(post["feat"][:, :-1].detach(), batch["action"][:, 1:])    # (M,B,T-1,E)
        err = (embed[None, :, 1:].float() - preds).norm(dim=-1)              # (M,B,T-1)
        valid = next_step_valid(batch)                                       # (B,T-1)
        losses["ensemble"] = masked_mean(err.mean(0), valid)
        metrics["p2e_error"] = losses["ensemble"].detach()
        return losses, metrics

    def intrinsic_reward(self, traj, wm):
        feat, action = traj["feat"], traj["action"]                          # (H+1,N,F), (H+1,N,A)
        r = disagreement(self.ensemble(feat[:-1], action[1:].detach()))      # (H,N): r_1..r_H
        r = torch.cat([torch.zeros_like(r[:1]), r], 0)                       # (H+1,N)
        return self.reward_norm(r), {"r_p2e": r.detach().mean()}

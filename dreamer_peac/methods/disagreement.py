"""Disagreement (Pathak et al. 2019, "Self-Supervised Exploration via Disagreement") on the state-based
DDPG backbone, as CEURL DMC_state agent/disagreement.py (configs/agent/disagreement.yaml;
state-ddpg-facts.md section 5). The ensemble and its disagreement are Plan2Explore's (methods/plan2explore.py
`Ensemble`, `disagreement`), fed raw states instead of world-model features:

    ensemble   M = method.p2e_models (5) MLPs f_m(o_t, a_t) = Linear(D+A -> U) ReLU Linear(U -> D),
               U = ddpg.hidden, PyTorch's default init (no orthogonal init, disagreement.py:11-18,53-54)
    loss       mean_m mean_b ||o_{t+3} - f_m(o_t, a_t)||_2, one Adam (disagreement.py:20-34,57-80)
    reward     mean_d Var_m[f_m(o_t, a_t)]_d (unbiased over the M models) after that step
               (disagreement.py:36-45,82-85,102-108); o_{t+3} is the n-step sampler's next_obs
Fine-tuning: plain DDPG on the extrinsic reward; the ensemble is neither trained nor copied.
DDPG backbone only (the Dreamer's ensemble method is Plan2Explore).
"""
from __future__ import annotations

import torch

from .explore_state import ExplorationState
from .plan2explore import Ensemble, disagreement


class DisagreementState(ExplorationState):
    name = "disagreement"
    paper_name = "Disagreement"
    reference = "Pathak et al. 2019, Self-Supervised Exploration via Disagreement"
    summary = "variance of an ensemble of forward models on states"

    def __init__(self, cfg, obs_dim, act_dim, num_embodiments):
        super().__init__(cfg, obs_dim, act_dim, num_embodiments)
        if cfg.method.p2e_models < 2:
            raise ValueError("method.p2e_models must be >= 2 (a disagreement needs two models)")
        self.ensemble = Ensemble(obs_dim, act_dim, obs_dim, self.width, cfg.method.p2e_models)

    def groups(self):
        return {"disagreement": (["ensemble"], self.lr())}

    def losses(self, batch):
        preds = self.ensemble(batch["obs"], batch["action"])                               # (M,B,D)
        err = (batch["next_obs"][None].float() - preds).norm(dim=-1)                       # (M,B)
        return {"disagreement": err.mean()}, {"disagreement_error": err.detach().mean()}, None

    @torch.no_grad()
    def intrinsic_reward(self, batch):
        return disagreement(self.ensemble(batch["obs"], batch["action"])), {}

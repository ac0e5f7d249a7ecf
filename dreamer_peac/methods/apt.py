"""APT (Liu & Abbeel 2021, "Behavior From the Void: Unsupervised Active Pre-Training"): a particle-based
k-NN entropy reward over the imagined deterministic states, as in CEURL DMC_image/agent/apt_dreamer.py
(configs/agent/apt_dreamer.yaml). No learned module.

    reward     all P = (H+1) * N imagined deter states h (detached) are the particles; for each,
                   r = log(1 + mean_{j<=k} max(||h - h_(j)||_2 - clip, 0))
               over its k nearest particles h_(j) (itself included, at distance 0), with k = method.knn_k
               (12), clip = method.knn_clip (0.0), no running-mean division (knn_rms false)
               (apt_dreamer.py:24-30, apt_dreamer.yaml:11-14; urlb.knn_entropy)
               then a running mean-|r| normalisation (momentum 0.95, apt_dreamer.yaml:8); actor entropy 0 (:9).
The reward is detached, so the actor learns it through the critic and the lambda-returns' values only.
Fine-tuning: a plain Dreamer on the extrinsic reward (urlb.ExplorationBaseline).
"""
from __future__ import annotations

from .urlb import ExplorationBaseline, RunningMoments, make_reward_norm, particle_reward


class APT(ExplorationBaseline):
    name = "apt"
    paper_name = "APT"
    reference = "Liu & Abbeel 2021, Behavior From the Void: Unsupervised Active Pre-Training"
    summary = "k-NN particle entropy of the imagined deterministic states"

    def __init__(self, cfg, feat_dim, act_dim, num_embodiments):
        super().__init__(cfg, feat_dim, act_dim, num_embodiments)
        if self.pretraining:
            self.knn_moments = RunningMoments() if cfg.method.knn_rms else None
            self.reward_norm = make_reward_norm(cfg)

    def intrinsic_reward(self, traj, wm):
        r = particle_reward(traj["deter"].detach(), self.cfg.method, self.knn_moments)   # (H+1,N)
        return self.reward_norm(r), {"r_apt": r.mean()}

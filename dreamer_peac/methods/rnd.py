"""RND (Burda et al. 2019, "Exploration by Random Network Distillation") on pixels, as in CEURL
DMC_image/agent/rnd.py (configs/agent/rnd_dreamer.yaml).

    input      x = clamp(BN(image / 255 - 0.5), -5, 5): per-channel normalisation with the batch's own
               statistics (BatchNorm2d(3, affine=False) in training mode, rnd.py:28-31,49-59)
    networks   predictor g and target g*, each a conv encoder like the world model's (model.encoder:
               depth d, 2d, 4d, 8d, k4 s2 ELU -> E) + ReLU MLP E -> U -> U -> rnd_rep_dim (512), U = E,
               both orthogonally initialised independently; g* is frozen (rnd.py:33-47,79)
    loss       err(x) = mean_j (g(x)_j - g*(x)_j)^2 over the rep dims, then the batch mean (rnd.py:60-63)
    reward     r_t = rnd_scale * err(x_t) / (sqrt(S) + 1e-8) on replay, with S the running variance of err
               (urlb.RunningMoments; no mean subtraction, rnd.py:105-110), regressed by the method's reward
               head on sg(feat_t); imagined reward = that head's prediction (gradient into the imagined
               feature). No reward normalisation (momentum 1.0, rnd_dreamer.yaml:8); actor entropy 0 (:9).

Official forms (protocol.variant=official, the default), with the corrected ones of protocol.variant=corrected
(and symmetric):
  * the official forward pass writes the normalised image back into the batch dict, so the reward pass
    normalises the normalised image again, with that image's own batch statistics (rnd.py:55,122-125):
    the loss uses err(x), the reward err(clamp(BN(x), -5, 5)); corrected: both use x, normalised once;
  * the official optimiser is handed all RND parameters, the frozen target's included, and its weight decay
    p <- (1 - wd) p runs over every one of them (rnd.py:87, dreamer_utils.py:684-690), so the target
    shrinks by (1 - model.weight_decay) at every update (here after the update's steps); corrected: the
    target stays as initialised.
Deliberate difference: one parameter snapshot per update (agent.py): the replay reward uses the predictor
before its step.
Pixels only (model.obs=pixels), like the official (obs_shape hard-coded to (3, 64, 64), rnd.py:76).
Fine-tuning: a plain Dreamer on the extrinsic reward (urlb.ExplorationBaseline).

The maths both backbones share: `rnd_error` and `rnd_reward` r = scale * err / (sqrt(S) + 1e-8), S the
running variance of err (updated with this batch first). On the state-based DDPG backbone (`RNDState`,
CEURL DMC_state agent/rnd.py, rnd.yaml:17,20; state-ddpg-facts.md section 5) the adapter feeds them states:
    input      x = clamp(BN(o_t), -5, 5): BatchNorm1d(D, affine=False) always in training mode, i.e. the
               batch's own statistics (rnd.py:161-165,182-185), once per pass (no double normalisation)
    networks   g and g* = Linear(D -> U) ReLU Linear(U -> U) ReLU Linear(U -> rnd_rep_dim), U = ddpg.hidden,
               separate orthogonal inits, g* frozen (rnd.py:166-180); one Adam on g (rnd.py:204)
    loss       mean err(x_t) (rnd.py:208-219)
    reward     rnd_reward(err(x_t)) with the predictor after its step, on o_t, not on o_{t+3}
               (rnd.py:228-233,246-251); the running moments start at M = 0, S = 1, n = 1e-4
               (utils.py:257-276) and move once per update
"""
from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn

from .explore_state import ExplorationState

from ..backbones.dreamer.nets import ConvEncoder, preprocess_image
from .urlb import ExplorationBaseline, ReplayRewardHead, RunningMoments, orthogonal_init, relu_mlp, units_or
from ..backbones.ppo.method import RolloutMethod

Tensor = torch.Tensor


def batch_normalise(x: Tensor, clip: float = 5.0) -> Tensor:
    """(N,3,H,W) float -> per-channel normalised with the batch's own statistics, clamped to [-clip, clip]."""
    return F.batch_norm(x, None, None, training=True, momentum=0.0, eps=1e-5).clamp(-clip, clip)


def normalise_pixels(image: Tensor, clip: float = 5.0) -> Tensor:
    """uint8 (N,3,H,W) -> per-channel batch-normalised floats clamped to [-clip, clip]."""
    return batch_normalise(preprocess_image(image), clip)


class RNDNet(nn.Module):
    """Conv encoder + ReLU MLP E -> U -> U -> R. (N,3,H,W) float -> (N,R)."""

    def __init__(self, cfg, units: int, rep_dim: int):
        super().__init__()
        e = cfg.model.encoder
        self.encoder = ConvEncoder(e.cnn_depth, e.cnn_kernel, 3, cfg.env.image_size)
        self.head = relu_mlp(self.encoder.out_dim, rep_dim, units_or(units, self.encoder.out_dim), 2)
        orthogonal_init(self)

    def forward(self, x: Tensor) -> Tensor:
        return self.head(self.encoder(x))


def rnd_error(predictor: nn.Module, target: nn.Module, x: Tensor) -> Tensor:
    """err(x) = mean over rep dims of (g(x) - sg g*(x))^2. (N,3,H,W) -> (N,)."""
    with torch.no_grad():
        goal = target(x).float()
    return (predictor(x).float() - goal).square().mean(-1)


def rnd_reward(err: Tensor, moments: RunningMoments, scale: float) -> Tensor:
    """scale * err / (sqrt(S') + 1e-8), S' the running variance after `moments.update(err)` (no mean is
    subtracted, CEURL rnd.py). `moments` keeps the update pending until its commit()."""
    _, var = moments.update(err)
    return scale * err.detach() / (var.sqrt() + 1e-8)


class RND(ReplayRewardHead, ExplorationBaseline):
    name = "rnd"
    paper_name = "RND"
    reference = "Burda et al. 2019, Exploration by Random Network Distillation"
    summary = "prediction error of a frozen random conv network on pixels, regressed by a reward head"
    pretrain_groups = {"rnd": ("predictor",), "intr_head": ("intr_head",)}

    def __init__(self, cfg, feat_dim, act_dim, num_embodiments):
        super().__init__(cfg, feat_dim, act_dim, num_embodiments)
        if cfg.model.obs != "pixels":
            raise ValueError("method rnd works on pixels (as the official); set model.obs=pixels")
        if self.pretraining:
            mc = cfg.method
            self.predictor = RNDNet(cfg, mc.baseline_units, mc.rnd_rep_dim)
            self.target = RNDNet(cfg, mc.baseline_units, mc.rnd_rep_dim).requires_grad_(False)
            self.err_moments = RunningMoments()
            self.make_intr_head(cfg, feat_dim)

    def frozen_modules(self):
        return super().frozen_modules() + (["method.target"] if self.pretraining else [])

    def after_update(self, updates: int) -> None:
        super().after_update(updates)
        decay = self.cfg.model.weight_decay
        if self.pretraining and self.official_forms and decay:   # the frozen target decays too (module doc)
            with torch.no_grad():
                torch._foreach_mul_(list(self.target.parameters()), 1.0 - decay)

    def pretrain_losses(self, post, batch):
        losses, metrics = {}, {}
        image = batch["image"]                                               # (B,T,3,H,W) uint8
        B, T = image.shape[:2]
        x = normalise_pixels(image.flatten(0, 1))
        err = rnd_error(self.predictor, self.target, x).view(B, T)           # (B,T)
        losses["rnd"] = err.mean()
        if self.official_forms:     # the reward pass normalises the normalised image again (module doc)
            with torch.no_grad():
                err = rnd_error(self.predictor, self.target, batch_normalise(x)).view(B, T)
        target = rnd_reward(err, self.err_moments, self.cfg.method.rnd_scale)
        losses["intr_head"] = self.intr_head_loss(post, target, torch.ones_like(target))
        metrics["rnd_error"] = losses["rnd"].detach()
        metrics["r_rnd_replay"] = target.mean()
        return losses, metrics


# ---- the state-based DDPG adapter ------------------------------------------------------------------
def normalise_states(obs: Tensor, clip: float = 5.0) -> Tensor:
    """(B,D) states -> per-dimension normalised with the batch's own statistics (biased variance, eps
    1e-5: BatchNorm1d(affine=False) in training mode), clamped to [-clip, clip]."""
    return F.batch_norm(obs.float(), None, None, training=True, momentum=0.0, eps=1e-5).clamp(-clip, clip)


class RNDState(ExplorationState):
    """RND on the DDPG backbone (module doc)."""

    name = "rnd"
    paper_name = "RND"
    reference = RND.reference
    summary = "prediction error of a frozen random network on batch-normalised states"

    def __init__(self, cfg, obs_dim, act_dim, num_embodiments):
        super().__init__(cfg, obs_dim, act_dim, num_embodiments)
        rep = cfg.method.rnd_rep_dim
        self.predictor = orthogonal_init(relu_mlp(obs_dim, rep, self.width, 2))
        self.target = orthogonal_init(relu_mlp(obs_dim, rep, self.width, 2)).requires_grad_(False)
        self.err_moments = RunningMoments()

    def groups(self):
        return {"rnd": (["predictor"], self.lr())}

    def losses(self, batch):
        err = rnd_error(self.predictor, self.target, normalise_states(batch["obs"]))          # (B,)
        return {"rnd": err.mean()}, {"rnd_error": err.detach().mean()}, None

    @torch.no_grad()
    def intrinsic_reward(self, batch):
        err = rnd_error(self.predictor, self.target, normalise_states(batch["obs"]))
        return rnd_reward(err, self.err_moments, self.cfg.method.rnd_scale), {}

    def after_update(self) -> None:
        self.err_moments.commit()   # the update's losses were finite


# ---- the PPO adapter (backbone=ppo) -------------------------------------------------------------------

class RNDPPO(RolloutMethod, RNDState):
    """RND on PPO: RNDState's predictor, frozen target and normalised error on the rollout's states (the
    states normalised by the whole rollout's statistics)."""

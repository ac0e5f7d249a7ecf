"""Pieces shared by the URL baselines (ICM, RND, Plan2Explore, APT, APS, CIC, LSD): not a method itself.

Official facts (thu-ml/CEURL DMC_image, read at c213c29; /work/shared/notes/baselines-facts.md):

orthogonal_init(module)       Linear / Conv weights orthogonal (ReLU gain for convs), zero biases
                              (CEURL utils.py:60-70 `weight_init`).
RunningMoments                running mean M and (biased, pooled) variance S of a batch stream
                              (CEURL utils.py:278-297 `RMS`): with batch x of size b and n seen so far,
                                  d  = mean(x) - M
                                  M' = M + d * b / (n + b)
                                  S' = (S * n + var(x) * b + d^2 * n * b / (n + b)) / (n + b)
                                  n' = n + b          (n starts at 1e-4, M at 0, S at 1)
                              `update(x)` returns the new (M, S) and keeps them pending; `commit()` stores
                              them (the method calls it from `after_update`, i.e. only after an update
                              whose losses were all finite).
knn_entropy(rep, ...)         particle-based entropy reward (CEURL utils.py:300-348 `PBE`): for each row i
                              of `rep` (P, D) the k smallest L2 distances d_i1..d_ik to the rows of
                              `target` (default: rep itself, so the 0 self-distance is among the k); then
                                  avg=True : r_i = mean_j max(d_ij / M - clip, 0)    (M: running mean of
                                             all d, only if rms=True, else M = 1)
                                  avg=False: r_i = max(d_ik / M - clip, 0)
                                  log=True : r_i <- log(1 + r_i)
                              The distances are the exact difference form (knn_distances), computed in
                              row chunks, so memory is chunk x P, not P x P (the official full 40 000^2
                              cdist is about 6.4 GB in fp32); the result does not depend on the chunk.
ReplayRewardHead (mixin)      for ICM and RND, whose intrinsic reward is a function of REPLAY data
                              (embeddings, pixels) that imagined states do not have: the official code
                              writes it into the batch reward and lets the reward head (on detached
                              features, grad_heads [decoder]) regress it; the imagined reward is that
                              head's prediction, with gradient into the imagined feature
                              (CEURL icm.py:102-111, rnd.py:127-135). Here the head is the method's own
                              ScalarHead (F -> model.head_layers x model.head_units -> 1, unit-variance
                              Normal NLL, own Adam at model.wm_lr), so the world model never has a reward
                              head in pre-training.
ExplorationBaseline           the frame of ICM, RND, Plan2Explore, APT: pre-training-only modules, each aux
                              group (`pretrain_groups`) with its own Adam at model.wm_lr, losses from
                              `pretrain_losses`; fine-tuning is a plain Dreamer (class doc).
SkillBaseline / SFSkillBaseline  the frame of APS, CIC, LSD (on methods/diayn.py DIAYN): the method's own
                              `skill_net_cls` as skill_net, losses from `pretrain_losses` (none in
                              fine-tuning); APS and CIC add unit-sphere skills, the k-NN moments and the
                              successor-feature critic.
Small helpers: masked_mean(x, valid) = sum(x * valid) / max(sum(valid), 1); embed_sizes(cfg) = (E, U)
with U = method.baseline_units or E; make_reward_norm(cfg) (running mean |r|, method.reward_norm*);
particle_reward(rep (H+1,N,D), method cfg, moments) = knn_entropy over the (H+1)N imagined rows.
"""
from __future__ import annotations

from typing import Dict, Optional, Tuple

import torch
from torch import nn

from ..backbones.dreamer.nets import ConvEncoder, ScalarHead, StreamNorm, unit_normal_nll
from ..backbones.dreamer.nets.heads import orthogonal_init, relu_mlp  # noqa: F401  (the baselines import them from here)
from .base import Method

Tensor = torch.Tensor


# ---- init ------------------------------------------------------------------------------------------
def embed_dim(cfg) -> int:
    """The encoder's output size E for this config (the world model builds the same encoder)."""
    m = cfg.model
    if m.obs == "pixels":
        return ConvEncoder(m.encoder.cnn_depth, m.encoder.cnn_kernel, 3, cfg.env.image_size).out_dim
    return m.encoder.mlp_units


def units_or(value: int, default: int) -> int:
    """method.baseline_units: 0 means the official width (`default`)."""
    return default if value <= 0 else value


def embed_sizes(cfg) -> Tuple[int, int]:
    """(E, U): the encoder's output size and the hidden width of a network on it (method.baseline_units,
    0 = E, the official width)."""
    e = embed_dim(cfg)
    return e, units_or(cfg.method.baseline_units, e)


def make_reward_norm(cfg) -> StreamNorm:
    """The intrinsic reward's running mean-|r| normalisation (method.reward_norm, reward_norm_momentum)."""
    mc = cfg.method
    return StreamNorm(mc.reward_norm_momentum, enabled=mc.reward_norm)


def masked_mean(x: Tensor, valid: Tensor) -> Tensor:
    """sum(x * valid) / max(sum(valid), 1): the mean over the valid entries (0 if there are none)."""
    return (x * valid).sum() / valid.sum().clamp(min=1)


# ---- running moments -------------------------------------------------------------------------------
class RunningMoments(nn.Module):
    """Running scalar mean M and variance S (CEURL `RMS`, formula in the module doc). Buffers are saved
    with the agent. `update(x)` -> (M', S') from the committed state plus the flattened batch x;
    `commit()` stores the last pending values. fp32=True keeps M and S as float32 (1,) tensors and the count
    in float64, the arithmetic of the official state-based RMS (CEURL DMC_state utils.py:257-276, cic.py:54-71:
    float32 tensors and a Python float count); the default computes in float64."""

    def __init__(self, fp32: bool = False):
        super().__init__()
        self.fp32 = fp32
        shape, dtype = ((1,), torch.float32) if fp32 else ((), torch.float64)
        self.register_buffer("mean", torch.zeros(shape, dtype=dtype))
        self.register_buffer("var", torch.ones(shape, dtype=dtype))
        self.register_buffer("count", torch.full((), 1e-4, dtype=torch.float64))
        self._pending = None

    @torch.no_grad()
    def update(self, x: Tensor):
        if self.fp32:   # the official's operations in its order: float32 moments, the float64 count as a scalar
            x = x.detach().reshape(-1, 1).float()
            b, n = float(x.shape[0]), self.count
            delta = x.mean(0) - self.mean
            mean = self.mean + delta * b / (n + b)
            var = (self.var * n + x.var(0) * b + delta.square() * n * b / (n + b)) / (n + b)
            self._pending = (mean, var, n + b)
            return mean, var
        x = x.detach().reshape(-1).double()
        b = float(x.numel())
        n = self.count
        delta = x.mean() - self.mean
        mean = self.mean + delta * b / (n + b)
        var_x = x.var() if x.numel() > 1 else torch.zeros((), dtype=x.dtype, device=x.device)
        var = (self.var * n + var_x * b + delta.square() * n * b / (n + b)) / (n + b)
        self._pending = (mean, var, n + b)
        return mean.float(), var.float()

    @torch.no_grad()
    def commit(self) -> None:
        if self._pending is not None:
            for buf, val in zip((self.mean, self.var, self.count), self._pending):
                buf.copy_(val)
            self._pending = None


def commit_moments(module: nn.Module) -> None:
    """Commit every RunningMoments inside `module` (a method's `after_update`: the update was finite)."""
    for mod in module.modules():
        if isinstance(mod, RunningMoments):
            mod.commit()


# ---- particle-based entropy ------------------------------------------------------------------------
@torch.no_grad()
def knn_distances(source: Tensor, k: int, target: Optional[Tensor] = None, chunk: int = 2048,
                  form: str = "cdist") -> Tensor:
    """(P, D) source, (Q, D) target (default: source) -> (P, k) the k smallest L2 distances, ascending.

    Each distance is sqrt(sum_d (s_d - t_d)^2) of the coordinate differences, the form of the official
    PBE without `cdist` (CEURL DMC_image/utils.py:321-324, torch.norm(source[:, None] - target[None])).
    It is evaluated by torch.cdist's difference kernel (compute_mode="donot_use_mm_for_euclid_dist"),
    which forms the same differences without a (P, Q, D) intermediate, `chunk` source rows at a time
    (memory chunk x Q). A point's distance to itself is exactly 0 and a row's distances do not depend
    on `chunk`. Not the matrix-multiply form sqrt(|s|^2 + |t|^2 - 2 s.t), which torch.cdist takes by
    default above 25 rows and which the official image agents reach by passing cdist=True
    (apt_dreamer.py:28, aps.py:175, cic.py:286, choreo.py:416): it loses the small distances to
    cancellation (a self-distance of ~2e-3 at D=8, ~2e-2 at D=200 in fp32) and its rounding depends
    on the BLAS kernel the CPU or GPU runs. form="norm": torch.norm of the (chunk, Q, D) differences, the
    operation the official state-based PBE and CIC run (CEURL DMC_state utils.py:303-306, cic.py:85), the same
    numbers up to rounding (memory chunk x Q x D)."""
    if form not in ("cdist", "norm"):
        raise ValueError(f"knn form={form!r} is not one of cdist|norm")
    target = source if target is None else target
    source, target = source.float(), target.float()
    if k > target.shape[0]:
        raise ValueError(f"knn k={k} exceeds the number of points {target.shape[0]}; lower method.knn_k")
    if chunk < 1:
        raise ValueError(f"knn chunk={chunk} must be >= 1")
    def dist(s: Tensor) -> Tensor:
        if form == "norm":
            return torch.norm(s[:, None, :] - target[None, :, :], dim=-1, p=2)
        return torch.cdist(s, target, compute_mode="donot_use_mm_for_euclid_dist")
    out = [dist(source[i:i + chunk]).topk(k, dim=1, largest=False, sorted=True).values
           for i in range(0, source.shape[0], chunk)]
    return torch.cat(out, 0)


@torch.no_grad()
def knn_entropy(rep: Tensor, k: int, avg: bool = True, clip: float = 0.0, log: bool = True,
                moments: Optional[RunningMoments] = None, target: Optional[Tensor] = None,
                norm: str = "mean", form: str = "image") -> Tensor:
    """Particle-based entropy reward of each row of `rep` (P, D) -> (P,), detached (formula: module doc).
    `moments` given: distances are divided by their running mean (official knn_rms=True), or with
    norm="var" by their running variance S (the official state-based CIC divides by the S its RMS returns
    as "moving_std", CEURL DMC_state agent/cic.py:92-99). form="state": the state-based official's
    operations, the same numbers up to rounding: torch.norm distances (knn_distances form="norm") and
    log(r + 1) for log1p (utils.py:303-319, cic.py:85-103); "image": cdist and log1p."""
    if norm not in ("mean", "var") or form not in ("image", "state"):
        raise ValueError(f"knn norm={norm!r} / form={form!r}: not one of mean|var / image|state")
    dist = knn_distances(rep, k, target, form="norm" if form == "state" else "cdist")   # (P, k)
    if not avg:
        dist = dist[:, -1:]
    if moments is not None:
        mean, var = moments.update(dist)
        dist = dist / (mean if norm == "mean" else var)
    if clip >= 0.0:
        dist = (dist - clip).clamp(min=0.0)
    r = dist.mean(1)
    if not log:
        return r
    return torch.log(r + 1.0) if form == "state" else torch.log1p(r)


@torch.no_grad()
def particle_reward(rep: Tensor, mc, moments: Optional[RunningMoments]) -> Tensor:
    """knn_entropy of every imagined row of `rep` (H+1, N, D) against all of them, with the method config's
    knn_k / knn_avg / knn_clip / knn_log -> (H+1, N), detached."""
    r = knn_entropy(rep.flatten(0, 1), mc.knn_k, mc.knn_avg, mc.knn_clip, mc.knn_log, moments)
    return r.view(rep.shape[:2])


# ---- replay-reward methods (ICM, RND) --------------------------------------------------------------
class ReplayRewardHead:
    """Mixin for a Method whose intrinsic reward is computed on replay data and regressed by a reward head.

    The subclass builds `self.intr_head = ScalarHead(F, ...)` (use `make_intr_head`) and implements
    `replay_reward(post, batch) -> (target (B,T), valid (B,T) float mask, losses, metrics)`; this mixin
    adds the head's regression loss to the "intr_head" group and gives the imagined reward
    head(feat) (gradient flows into the imagined feature, as in the official code)."""

    def make_intr_head(self, cfg, feat_dim: int) -> None:
        self.intr_head = ScalarHead(feat_dim, cfg.model.head_layers, cfg.model.head_units)
        self.reward_norm = make_reward_norm(cfg)

    def intr_head_loss(self, post, target: Tensor, valid: Tensor) -> Tensor:
        pred = self.intr_head(post["feat"].detach()).float()                 # (B,T)
        nll = unit_normal_nll(pred, target.detach().float(), 0)
        return masked_mean(nll, valid)

    def imagined_replay_reward(self, traj):
        r = self.intr_head(traj["feat"]).float()                             # (H+1,N)
        return self.reward_norm(r), {"r_intr_head": r.detach().mean()}

    def intrinsic_reward(self, traj, wm):
        return self.imagined_replay_reward(traj)


def next_step_valid(batch) -> Tensor:
    """(B, T-1) float mask of the transitions t -> t+1 inside one episode (obs t+1 is not a reset)."""
    return (~batch["is_first"][:, 1:].bool()).float()


def check_dim(x: Tensor, expected: int, what: str, fix: str) -> None:
    if x.shape[-1] != expected:
        raise ValueError(f"{what} has size {x.shape[-1]}, the method was built for {expected}; {fix}")



# ---- the exploration baselines' common frame -------------------------------------------------------
class ExplorationBaseline(Method):
    """ICM, RND, Plan2Explore, APT. Pre-training: the method's modules and reward. Fine-tuning: the official
    code turns these agents into a plain DreamerAgent (CEURL dreamer_finetune.py:110-124): the extrinsic
    reward head, reward normalisation off, actor entropy model.actor_ent (1e-4, dreamer_finetune.yaml:58-60;
    base.Method.actor_entropy), and world-model grad heads [decoder, reward] (the base class's
    `official_finetune_heads`); the method's own networks are neither built nor copied.

    A subclass builds its modules only when `self.pretraining`, names its optimiser groups in
    `pretrain_groups` ({group: submodule names}, each an Adam at model.wm_lr) and returns their losses from
    `pretrain_losses(post, batch)` (called in pre-training only)."""

    group = "exploration"
    pretrain_groups: Dict[str, Tuple[str, ...]] = {}

    def __init__(self, cfg, feat_dim, act_dim, num_embodiments):
        super().__init__(cfg, feat_dim, act_dim, num_embodiments)
        self.pretraining = self.phase == "pretrain"

    def aux_groups(self):
        groups = super().aux_groups()
        if self.pretraining:
            for name, modules in self.pretrain_groups.items():
                groups[name] = (list(modules), self.cfg.model.wm_lr)
        return groups

    def aux_losses(self, post, batch):
        losses, metrics = super().aux_losses(post, batch)
        if self.pretraining:
            extra_losses, extra_metrics = self.pretrain_losses(post, batch)
            losses.update(extra_losses)
            metrics.update(extra_metrics)
        return losses, metrics

    def pretrain_losses(self, post, batch):
        """{group: loss}, metrics of the pre-training groups (none by default)."""
        return {}, {}

    def replay_embed(self, post) -> Tensor:
        """sg(embed) (B,T,E) of the replay observations, checked against the size the method was built for."""
        embed = post["embed"].detach()
        check_dim(embed, self.embed_dim, "the world model's embedding", "check model.encoder / env.image_size")
        return embed

    def after_update(self, updates: int) -> None:
        commit_moments(self)


# ---- the skill baselines' common pieces (APS, CIC, LSD; the skill plumbing itself is methods/diayn.py) ---
def unit_skills(n: int, dim: int, device) -> Tensor:
    """(n, K) skills w ~ N(0, I_K) / ||.||: uniform directions on the unit sphere (CEURL aps.py:97-105)."""
    w = torch.randn(n, dim, device=device)
    return w / w.norm(dim=-1, keepdim=True).clamp(min=1e-8)


def prev_skill_pairs(batch):
    """Replay pairing of the skill methods, the one DIAYN uses (methods/diayn.py): obs t+1 was reached by
    an action that skill[:, t] chose, so the transition t -> t+1 is labelled with skill[:, t].
    -> (skill (B,T-1,K), valid (B,T-1) float: obs t+1 is not an episode start)."""
    return batch["skill"][:, :-1], next_step_valid(batch)


class SFCritic(nn.Module):
    """Successor-feature critic (CEURL skill_utils.py:151-196 `SFActorCritic`): psi(x) = MLP(x -> K) with the
    critic's shape (model.head_layers x model.head_units, ELU) and V(x) = psi(x) . w, where w is the skill,
    the last K entries of the input x = cat(feat, w). (..., inp) -> (...). Trained like the scalar critic
    (unit-variance Normal NLL of V against the lambda-return, i.e. MSE up to a constant factor)."""

    def __init__(self, inp: int, skill_dim: int, layers: int, units: int):
        super().__init__()
        from ..backbones.dreamer.nets import mlp
        self.net = mlp(inp, skill_dim, layers, units)
        self.skill_dim = skill_dim

    def forward(self, x: Tensor) -> Tensor:
        from ..backbones.dreamer.nets import fp32_linear
        psi = fp32_linear(self.net[:-1](x), self.net[-1])       # a value head: its output layer in fp32
        return (psi * x[..., -self.skill_dim:].float()).sum(-1)


def use_sf_critic(behavior: nn.Module, skill_dim: int, cfg) -> nn.Module:
    """Swap an ActorCritic's scalar critic (and its slow copy) for an SFCritic over the same inputs."""
    import copy
    inp = behavior.critic.net[0].in_features
    behavior.critic = SFCritic(inp, skill_dim, cfg.model.head_layers, cfg.model.head_units)
    behavior.slow_critic = copy.deepcopy(behavior.critic).requires_grad_(False)
    return behavior


class SkillBaseline:
    """Mixin for APS, CIC, LSD (subclasses of methods/diayn.py DIAYN, whose skill schedule, replay key,
    fine-tuning hand-over (copy + freeze `skill_net`) and fine-tuning modes they reuse).

    `skill_net` is the subclass's `skill_net_cls(feat_dim, K, U)` (K = method.num_skills, U =
    method.baseline_units or F), in place of DIAYN's discriminator; `pretrain_losses(post, batch)` gives the
    aux losses in pre-training (fine-tuning has none: skill_net is frozen)."""

    group = "skill"
    official_finetune_heads = ("decoder",)            # their agent YAMLs: grad_heads [decoder]
    skill_net_cls: type

    def __init__(self, cfg, feat_dim, act_dim, num_embodiments):
        super().__init__(cfg, feat_dim, act_dim, num_embodiments)
        mc = cfg.method
        self.skill_net = self.skill_net_cls(feat_dim, mc.num_skills, units_or(mc.baseline_units, feat_dim))

    def aux_losses(self, post, batch):
        if self.finetuning:
            return {}, {}
        return self.pretrain_losses(post, batch)

    def after_update(self, updates: int) -> None:
        super().after_update(updates)
        commit_moments(self)


class SFSkillBaseline(SkillBaseline):
    """APS and CIC: skills w uniform on the unit sphere (`unit_skills`), the k-NN entropy's running moments
    (`knn_moments`, method.knn_rms) and a successor-feature critic (`use_sf_critic`), except under the
    meta-controller (fine-tuning without regression, methods/meta.py via DIAYN)."""

    def __init__(self, cfg, feat_dim, act_dim, num_embodiments):
        super().__init__(cfg, feat_dim, act_dim, num_embodiments)
        self.knn_moments = RunningMoments() if cfg.method.knn_rms else None

    def draw_skills(self, n, device):
        return unit_skills(n, self.num_skills, device)

    def make_behavior(self, default_factory):
        if self.finetuning and not self.regress:
            return super().make_behavior(default_factory)                   # the meta-controller
        return use_sf_critic(default_factory(), self.num_skills, self.cfg)

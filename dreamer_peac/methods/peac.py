"""PEAC: the embodiment discriminator q(e | h, s), the context c and the cross-embodiment reward R_CE.

    q(e | feat) = softmax(disc(feat)),  disc: MLP F -> units -> units -> N (ReLU)
    world-model loss += disc_scale * CE(disc(feat_post), e_true)   (not detached: shapes the representation)
    R_CE(feat_t) = - log q(e | feat_t) = - log_softmax(disc(feat_t))[e]               (official, default)
                 = log p(e) - log q(e | feat_t), p(e) = 1/N   (the paper's form: method.r_ce_constant=true)
        with e the TRUE id of the imagined trajectory's start state. The official code drops the constant
        (CEURL agent/peac_lbs.py:71-84); since the reward is then normalised by a running mean |r|, the
        constant changes the reward's scale against the entropy bonus, so it is not a no-op.
    context c = softmax(disc(feat)) (detached): an extra actor/critic input. Fixed at the start state in
        imagination; recomputed at every step when acting.

On the state-based DDPG backbone (`PEACState`, CEURL DMC_state agent/peac.py; state-ddpg-facts.md section 4)
the same R_CE comes from a history model instead of the world model's feature:
    q(e | h_t) = softmax(W relu(GRU(h_t))),  h_t = ((o_j, a_j), j = t-H .. t-1), H = 10, from a zero state
        (the current o_t and a_t are not in it; GRUCell D+A -> W, W = ddpg.hidden; only the Linear is
        orthogonal-initialised, peac.py:12-31)
    loss = CE(q(. | h_t), e_true), its own Adam (lr ddpg.lr), one step per update, also when fine-tuning
    r_t = R_CE(h_t) with coefficient 1, taken before that step (peac.py:93-96 vs 112); the actor and the
        critic see the state alone (no context input).
"""
from __future__ import annotations

import math
from typing import Dict, Optional

import torch
import torch.nn.functional as F

from torch import nn

from ..backbones.ddpg.method import StateMethod
from ..backbones.dreamer.nets import Discriminator, StreamNorm
from .base import Method
from ..backbones.ppo.method import RolloutMethod

Tensor = torch.Tensor


def r_ce(logits: Tensor, embodiment_id: Tensor, constant: bool = False) -> Tensor:
    """logits (..., N), embodiment_id broadcastable to (...) -> -log_softmax(logits)[e] (+ log(1/N) if
    `constant`)."""
    n = logits.shape[-1]
    logp = logits.float().log_softmax(-1)
    e = embodiment_id.expand(logp.shape[:-1]).long()
    out = -logp.gather(-1, e[..., None]).squeeze(-1)
    return out - math.log(n) if constant else out


def confusion(logits: Tensor, labels: Tensor, n: int, weight: Optional[Tensor] = None) -> Tensor:
    """Row-normalised confusion matrix (N, N): row = true id, column = predicted id (no host sync).
    weight (same shape as labels): a row's count (0 leaves it out), default 1."""
    pred = logits.argmax(-1).flatten()
    ones = torch.ones_like(pred, dtype=torch.float32) if weight is None else weight.flatten().float()
    counts = torch.zeros(n * n, device=logits.device).index_add_(
        0, labels.flatten().long() * n + pred, ones).view(n, n)
    return counts / counts.sum(1, keepdim=True).clamp(min=1)


def trains_on_unseen(cfg, n: int) -> bool:
    """True when the run collects data on embodiment ids the discriminator has no class for: ids >= n, the
    suite's unseen embodiments (fine-tuning a snapshot on them, e.g. Robosuite's Jaco: env.embodiments=unseen).
    The discriminator keeps the pre-training's N classes, so its snapshot loads; such rows have no target."""
    sel = str(cfg.env.embodiments).strip().lower()
    if sel in ("unseen", "all"):
        return True
    try:
        return any(int(x) >= n for x in sel.split(",") if x.strip())
    except ValueError:   # "train"
        return False


def seen_embodiment_ce(logits: Tensor, labels: Tensor, n: int):
    """CE and accuracy over the rows whose true id has a class (id < n); the rows of other ids take no part
    (0 when no row has one). logits (M,N), labels (M,) -> (ce, acc, labels clamped to a class (M,), weight (M,):
    1 for a row that counts, 0 for one that does not)."""
    weight = (labels < n).float()
    safe = labels.clamp(max=n - 1)
    count = weight.sum().clamp(min=1)
    ce = (F.cross_entropy(logits.float(), safe, reduction="none") * weight).sum() / count
    acc = ((logits.argmax(-1) == safe).float() * weight).sum() / count
    return ce, acc, safe, weight


class ContextMixin(Method):
    """The discriminator, its CE loss and the context input; shared by PEAC, PEAC-LBS, LBS-Context.
    Official fine-tuning (CEURL configs/agent/peac_lbs.yaml:7,13): grad_heads [decoder], and the context
    behaviour's reward normaliser (momentum 0.95) stays on for the extrinsic reward."""

    official_finetune_heads = ("decoder",)
    finetune_reward_norm = True

    def __init__(self, cfg, feat_dim, act_dim, num_embodiments):
        super().__init__(cfg, feat_dim, act_dim, num_embodiments)
        self.disc = Discriminator(feat_dim, num_embodiments, cfg.method.disc_units)

    def wm_modules(self):
        return super().wm_modules() + ["disc"]

    def wm_losses(self, post, batch):
        losses, metrics = super().wm_losses(post, batch)
        logits = self.disc(post["feat"]).float()                        # (B,T,N)
        labels = batch["embodiment_id"].long()                           # (B,T)
        if trains_on_unseen(self.cfg, self.num_embodiments):             # rows of unseen ids: no target
            ce, acc, safe, w = seen_embodiment_ce(logits.flatten(0, 1), labels.flatten(), self.num_embodiments)
            losses["disc"] = self.cfg.method.disc_scale * ce
            metrics.update(disc_ce=ce.detach(), disc_acc=acc.detach(),
                           disc_confusion=confusion(logits.detach(), safe, self.num_embodiments, w))
            return losses, metrics
        ce = F.cross_entropy(logits.flatten(0, 1), labels.flatten())
        losses["disc"] = self.cfg.method.disc_scale * ce
        metrics["disc_ce"] = ce.detach()
        metrics["disc_acc"] = (logits.argmax(-1) == labels).float().mean().detach()
        metrics["disc_confusion"] = confusion(logits.detach(), labels, self.num_embodiments)
        return losses, metrics

    def context(self, feat: Tensor) -> Tensor:
        """(..., F) -> c = softmax(q(. | feat)) (..., N), detached."""
        return self.disc(feat.detach()).float().softmax(-1).detach()

    def extra_inputs(self) -> Dict[str, int]:
        return {**super().extra_inputs(), "context": self.num_embodiments}

    def start_inputs(self, start):
        return {**super().start_inputs(start), "context": self.context(start["feat"])}

    def policy_inputs(self, feat, obs, state, mode):
        extras, out, state = super().policy_inputs(feat, obs, state, mode)
        return {**extras, "context": self.context(feat)}, out, state

    def transfer_modules(self):
        return super().transfer_modules() + ["method.disc"]

    def cross_embodiment_reward(self, traj) -> Tensor:
        """R_CE of each imagined state (H+1, N), e = the start state's true id."""
        logits = self.disc(traj["feat"])                                # (H+1, N, n)
        e = traj["embodiment_id"]
        if trains_on_unseen(self.cfg, self.num_embodiments):             # an unseen id: reward 0
            n = self.num_embodiments
            return r_ce(logits, e.clamp(max=n - 1)[None], self.cfg.method.r_ce_constant) * (e < n).float()[None]
        return r_ce(logits, e[None], self.cfg.method.r_ce_constant)


class PEAC(ContextMixin):
    """PEAC alone: reward = R_CE (normalised by a running mean |r| if method.reward_norm)."""

    name = "peac"

    def __init__(self, cfg, feat_dim, act_dim, num_embodiments):
        super().__init__(cfg, feat_dim, act_dim, num_embodiments)
        self.reward_norm = StreamNorm(cfg.method.reward_norm_momentum, enabled=cfg.method.reward_norm)

    def intrinsic_reward(self, traj, wm):
        rce = self.cross_embodiment_reward(traj)
        return self.reward_norm(rce), {"r_ce": rce.detach().mean()}


class ContextGRU(nn.Module):
    """q(e | h): his_obs (B,H,D), his_action (B,H,A) -> logits (B,N)."""

    def __init__(self, obs_dim: int, act_dim: int, hidden: int, n: int):
        super().__init__()
        self.gru = nn.GRUCell(obs_dim + act_dim, hidden)   # torch's default uniform init (as the official)
        self.head = nn.Linear(hidden, n)
        nn.init.orthogonal_(self.head.weight.data)
        self.head.bias.data.fill_(0.0)

    def forward(self, his_obs: Tensor, his_action: Tensor) -> Tensor:
        x = torch.cat([his_obs, his_action], -1)                     # (B,H,D+A)
        h = x.new_zeros(x.shape[0], self.gru.hidden_size)            # (B,W)
        skip = self.skips_zero_state(x.shape[1])                     # one finiteness check per pass
        if skip:
            h = self.first_step(x[:, 0], h)
        for t in range(int(skip), x.shape[1]):
            h = self.gru(x[:, t], h)
        return self.head(torch.relu(h))

    def skips_zero_state(self, steps: int) -> bool:
        """Whether the first step runs as `first_step`: with a bias, finite weights (0 * inf is not 0) and a
        later step, so that W_hh still gets a gradient (with H = 1 torch's cell gives it an exact zero
        gradient, which Adam would still step on)."""
        g = self.gru
        return steps > 1 and g.bias_hh is not None and bool(torch.isfinite(g.weight_hh).all())

    def first_step(self, x: Tensor, h: Tensor) -> Tensor:
        """`self.gru(x, h)` for h = 0 (B,W), the same numbers bit for bit (forward and every gradient), without
        its two products with the zero state: W_hh h + b_hh is b_hh exactly, and this step's W_hh gradient,
        g^T h, is exactly zero. At width W and batch B that is 2 * 2B*W*3W FLOPs less (12.9 GFLOP of the
        230 in the paper-size PEAC update). The rest is torch's GRU cell (aten/src/ATen/native/RNN.cpp
        GRUCell), op for op and in the same layout, so its vector loops round alike:
            r = sigmoid(h_r + i_r),  z = sigmoid(h_z + i_z),  n = tanh(i_n + h_n * r),  h' = (h - n) * z + n
        with (i_r, i_z, i_n) = W_ih x + b_ih and (h_r, h_z, h_n) = b_hh, each (B,W)."""
        g = self.gru
        i_r, i_z, i_n = F.linear(x, g.weight_ih, g.bias_ih).unsafe_chunk(3, 1)
        h_r, h_z, h_n = g.bias_hh.expand(x.shape[0], -1).contiguous().unsafe_chunk(3, 1)
        r = h_r.add_(i_r).sigmoid_()
        z = h_z.add_(i_z).sigmoid_()
        n = i_n.add(h_n.mul_(r)).tanh_()
        return (h - n).mul_(z).add_(n)


class PEACState(StateMethod):
    """PEAC on the DDPG backbone (see the module docstring)."""

    name = "peac"
    paper_name = "PEAC"
    group = "PEAC"
    summary = "cross-embodiment reward R_CE from a history model"
    reference = "Ying et al. 2024, PEAC: Unsupervised Pre-training for Cross-Embodiment RL (NeurIPS)"
    pretrains = True

    @property
    def train_in_finetune(self) -> bool:
        """Whether the fresh q(e | h) trains when fine-tuning (this adapter runs on DDPG and DrQ; the PPO
        adapter decides for itself): method.finetune_disc=train (the
        official keeps training it, unused, CEURL peac.py:112-113), not by default (frozen: the same batches,
        history windows included, without its cost)."""
        return self.cfg.method.finetune_disc == "train"

    def __init__(self, cfg, obs_dim, act_dim, num_embodiments):
        super().__init__(cfg, obs_dim, act_dim, num_embodiments)
        width = cfg.ddpg.context_hidden or cfg.ddpg.hidden
        self.context = ContextGRU(obs_dim, act_dim, width, num_embodiments)

    @property
    def history(self) -> int:
        return self.cfg.ddpg.history

    def groups(self):
        return {"context": (["context"], self.cfg.ddpg.lr)}

    def losses(self, batch):
        logits = self.context(batch["his_obs"], batch["his_action"]).float()      # (B,N)
        labels = batch["embodiment_id"].long()                                     # (B,)
        if trains_on_unseen(self.cfg, self.num_embodiments):   # rows of unseen ids: no target, reward 0
            ce, acc, safe, w = seen_embodiment_ce(logits, labels, self.num_embodiments)
            reward = self.cfg.method.beta * r_ce(logits.detach(), safe, self.cfg.method.r_ce_constant) * w
            metrics = dict(context_ce=ce.detach(), context_acc=acc.detach(), r_ce=reward.mean(),
                           context_confusion=confusion(logits.detach(), safe, self.num_embodiments, w))
            return {"context": ce}, metrics, reward
        ce = F.cross_entropy(logits, labels)
        # the reward of the same forward pass, before the step: -log q(e | h) (+ log p(e) if r_ce_constant)
        reward = self.cfg.method.beta * r_ce(logits.detach(), labels, self.cfg.method.r_ce_constant)
        metrics = dict(context_ce=ce.detach(), context_acc=(logits.argmax(-1) == labels).float().mean().detach(),
                       r_ce=reward.mean(),
                       context_confusion=confusion(logits.detach(), labels, self.num_embodiments))
        return {"context": ce}, metrics, reward


# ---- the PPO adapter (backbone=ppo, the paper's A1-disabled setting) ------------------------------------

class PEACPPO(RolloutMethod, PEACState):
    """PEAC on PPO as the paper states it for Markovian policies: q(e | h_t) = ContextGRU over the last
    ppo.peac_history (24) (s, a) pairs (GRUCell S + A -> ppo.peac_hidden (128), from a zero state, then
    relu and a Linear to the N = 12 logits), trained by cross-entropy with its own Adam (ppo.method_lr)
    on every rollout; R_CE(h_t) = -log q(e_true | h_t) (r_ce above, times method.beta) replaces the
    extrinsic reward in pre-training. Pairs of an earlier episode are zeros. The policy sees s_t alone."""

    def __init__(self, cfg, obs_dim, act_dim, num_embodiments):
        StateMethod.__init__(self, cfg, obs_dim, act_dim, num_embodiments)
        self.context = ContextGRU(obs_dim, act_dim, cfg.ppo.peac_hidden, num_embodiments)

    @property
    def history(self) -> int:
        return self.cfg.ppo.peac_history

    @property
    def train_in_finetune(self) -> bool:
        """method.finetune_disc=train: the fresh q(e | h) keeps training (unused) when fine-tuning."""
        return self.cfg.method.finetune_disc == "train"

    def groups(self):
        return {"context": (["context"], self.lr())}

    @torch.no_grad()
    def intrinsic_reward(self, batch):
        logits = self.context(batch["his_obs"], batch["his_action"]).float()
        labels = batch["embodiment_id"].long()
        if trains_on_unseen(self.cfg, self.num_embodiments):
            _, _, safe, w = seen_embodiment_ce(logits, labels, self.num_embodiments)
            return self.cfg.method.beta * r_ce(logits, safe, self.cfg.method.r_ce_constant) * w, {}
        return self.cfg.method.beta * r_ce(logits, labels, self.cfg.method.r_ce_constant), {}

"""Parity harness: our agent against the official PEAC code (thu-ml/CEURL, DMC_image/), number by number.

    python benchmarks/parity_official.py --official /path/to/CEURL/DMC_image [--methods dreamer,lbs]

The user fetches the official code (`git clone https://github.com/thu-ml/CEURL`); nothing of it is copied
here. Its agent modules are imported from the given path by benchmarks/harness/ceurl_image.py (they need
torch, numpy, omegaconf and dm_env, and import `hydra` without using it: `pip install -e '.[parity]'`, or a
placeholder module is used).

For each method (dreamer, lbs, peac_lbs, diayn, peac_diayn), at the `small` preset size, fp32 on CPU:
1. both agents are built with the same sizes from each side's own defaults (the official ones from its
   YAML files under configs/, ours from dreamer_peac.config); the official weights are copied into ours
   through NAME_MAP below, which is also the documentation of which module is which;
2. one batch (B, T) is fed to both. Sampling is pinned to the same values on both sides: every RSSM
   latent is the straight-through MODE (one-hot argmax + probs - sg(probs)), the actor's reparameterised
   samples use the same standard-normal noise eps_t (queued, one draw per imagined step, shape-checked),
   and the imagined skills are the same one-hot draws;
3. the official optimisers are replaced by recorders, so its own `agent.update(data)` runs end to end
   from ONE parameter snapshot (as ours does, dreamer_peac/backbones/dreamer/agent.py) and hands us each loss and the
   actor's gradient instead of stepping. Ours runs `Agent._losses(batch)`, the code path of `update`.
4. each quantity is compared as rel_err = max|ours - official| / max(max|official|, 1e-12) (the error
   relative to the quantity's scale; element-wise ratios explode near zero).

A row marked DEVIATES is a documented, deliberate difference (its reason is printed) and does not count
towards the last line `parity_max_rel_err=X`; its matched twin (official side adjusted as the reason
says) does. The goal is <= 1e-4 for every counted row.
"""
from __future__ import annotations

import argparse
import contextlib
import os
import sys
from dataclasses import dataclass
from typing import Dict, List, Optional, Tuple

import numpy as np
import torch
import torch.nn.functional as F

import harness  # noqa: F401  (the repository on sys.path)
from harness.ceurl_image import build_official, load_official, official_batch  # noqa: F401
from harness.compare import DrawQueue
from harness.scripts import run_script, take_option
from dreamer_peac.backbones.dreamer import behavior as our_behavior  # noqa: E402
from dreamer_peac.backbones.dreamer.agent import Agent  # noqa: E402
from dreamer_peac.config import load_config  # noqa: E402
from dreamer_peac.methods import diayn as our_diayn  # noqa: E402
from dreamer_peac.methods import peac as our_peac  # noqa: E402
from dreamer_peac.backbones.dreamer import nets as our_nets  # noqa: E402
from dreamer_peac.backbones.dreamer.nets import rssm as our_rssm  # noqa: E402

METHODS = ("dreamer", "lbs", "peac_lbs", "diayn", "peac_diayn")
TOL = 1e-4
Tensor = torch.Tensor

# the phase both run in (the official agent YAML of each method: harness.ceurl_image.OFFICIAL_AGENT)
PHASE = {"dreamer": "train", "lbs": "pretrain", "peac_lbs": "pretrain", "diayn": "pretrain",
         "peac_diayn": "pretrain"}


# ---------------------------------------------------------------------------------------------------
# Sizes (the small preset) and the two configs
# ---------------------------------------------------------------------------------------------------
@dataclass
class Sizes:
    deter: int = 64
    hidden: int = 64
    stoch: int = 8
    classes: int = 8
    depth: int = 8
    layers: int = 2
    units: int = 64
    disc_units: int = 64
    skill_units: int = 32
    batch: int = 4
    length: int = 8
    act_dim: int = 6
    num_embodiments: int = 3

    @property
    def feat(self) -> int:
        return self.stoch * self.classes + self.deter


def build_ours(method: str, s: Sizes) -> Agent:
    over = [f"preset=small", f"method={method}", f"phase={PHASE[method]}", "train.device=cpu",
            "train.precision=fp32",
            f"model.rssm.deter={s.deter}", f"model.rssm.hidden={s.hidden}", f"model.rssm.stoch={s.stoch}",
            f"model.rssm.classes={s.classes}", f"model.encoder.cnn_depth={s.depth}",
            f"model.decoder.cnn_depth={s.depth}", f"model.head_layers={s.layers}",
            f"model.head_units={s.units}", f"method.disc_units={s.disc_units}"]
    base = load_config(over)
    if method == "diayn" and not hasattr(base.method, "diayn_units"):
        over.append(f"method.skill_units={s.feat}")          # official width: the feature size
    elif method == "peac_diayn":
        over.append(f"method.skill_units={s.skill_units}")
    cfg = load_config(over)
    return Agent(cfg, {"image": ((3, 64, 64), np.uint8)}, s.act_dim, s.num_embodiments, torch.device("cpu"))


# ---------------------------------------------------------------------------------------------------
# NAME_MAP: official parameter -> our parameter
# ---------------------------------------------------------------------------------------------------
# Each entry is (ours, official, how). `how` is "same" (copy), or a tag for the few layouts that differ:
#   "post_deter" / "post_embed": the official posterior layer Linear(D + E -> H) on cat(deter, embed) is
#       our two parts post_deter (columns :D, no bias) and post_embed (columns D:, with the bias);
#   "actor_out": the official actor head has two Linear layers (mean `_out._out`, std `_out._std`), ours
#       one Linear(units -> 2A) whose output is chunked (mean, std): rows cat(mean rows, std rows).
# Modules the official code has and we do not are listed in UNMAPPED with the reason.
def _mlp(ours: str, off: str, layers: int, out: str = "_out._out") -> List[Tuple[str, str, str]]:
    """Official common.MLP (dense0..L-1, then DistLayer `_out`) -> our nets.mlp Sequential (Linear at 2i)."""
    rows = [(f"{ours}.{2 * i}", f"{off}.dense{i}", "same") for i in range(layers)]
    return rows + [(f"{ours}.{2 * layers}", f"{off}.{out}", "same")]


def name_map(method: str, s: Sizes) -> List[Tuple[str, str, str]]:
    L = s.layers
    rows = [(f"wm.encoder.net.{2 * i}", f"wm.encoder._conv_model.{3 * i}", "same") for i in range(4)]
    rows += [
        ("wm.rssm.img_in", "wm.rssm._img_in.0", "same"),
        ("wm.rssm.gru.linear", "wm.rssm._cell._layer", "same"),
        ("wm.rssm.gru.norm", "wm.rssm._cell._norm", "same"),
        ("wm.rssm.prior_net.0", "wm.rssm._ensemble_img_out.0.0", "same"),
        ("wm.rssm.prior_net.2", "wm.rssm._ensemble_img_dist.0", "same"),
        ("wm.rssm.post_deter", "wm.rssm._obs_out.0", "post_deter"),
        ("wm.rssm.post_embed", "wm.rssm._obs_out.0", "post_embed"),
        ("wm.rssm.post_out", "wm.rssm._obs_dist", "same"),
        ("wm.decoder.embed", "wm.heads.decoder._conv_in.0", "same"),
    ]
    rows += [(f"wm.decoder.net.{2 * i}", f"wm.heads.decoder._conv_model.{3 * i}", "same") for i in range(4)]
    if PHASE[method] != "pretrain":
        rows += _mlp("wm.reward.net", "wm.heads.reward", L)
    rows += [(f"behavior.actor.net.{2 * i}", f"_task_behavior.actor.dense{i}", "same") for i in range(L)]
    rows += [(f"behavior.actor.net.{2 * L}", "_task_behavior.actor._out", "actor_out")]
    rows += _mlp("behavior.critic.net", "_task_behavior.critic", L)
    rows += _mlp("behavior.slow_critic.net", "_task_behavior._target_critic", L)
    if method == "lbs":
        rows += _mlp("method.lbs.net", "lbs", L)
    if method == "peac_lbs":
        rows += [(f"method.disc.net.{i}", f"wm.task_model.model.{i}", "same") for i in (0, 2, 4)]
        rows += _mlp("method.lbs.net", "lbs", L)
    if method == "diayn":
        rows += [("method.skill_net.trunk.0", "diayn.skill_pred_net.0", "same"),
                 ("method.skill_net.trunk.2", "diayn.skill_pred_net.2", "same"),
                 ("method.skill_net.skill_head", "diayn.skill_pred_net.4", "same")]
    if method == "peac_diayn":
        rows += [("method.skill_net.trunk.0", "peacdiayn.feat_net.0", "same"),
                 ("method.skill_net.trunk.2", "peacdiayn.feat_net.2", "same"),
                 ("method.skill_net.skill_head", "peacdiayn.skill_pred_net", "same"),
                 ("method.skill_net.emb_head", "peacdiayn.task_pred_net", "same")]
    return rows


UNMAPPED = {
    "wm.heads.reward.": "pre-training only: the official world model also fits a reward head on detached "
                        "features (never used by the reward-free agent); ours has no reward head in "
                        "pre-training by construction.",
    "_skill_behavior.": "PEAC-DIAYN's fine-tuning meta-controller (not used in pre-training).",
}


def _official_tensor(off_params: Dict[str, Tensor], off: str, how: str, leaf: str, s: Sizes) -> Tensor:
    if how == "same":
        return off_params[f"{off}.{leaf}"]
    if how == "post_deter":
        return off_params[f"{off}.weight"][:, :s.deter]
    if how == "post_embed":
        w = off_params[f"{off}.{leaf}"]
        return w[:, s.deter:] if leaf == "weight" else w
    if how == "actor_out":
        return torch.cat([off_params[f"{off}._out.{leaf}"], off_params[f"{off}._std.{leaf}"]], 0)
    raise ValueError(how)


def map_official(values: Dict[str, Tensor], method: str, s: Sizes, ours_names) -> Dict[str, Tensor]:
    """Official {name: tensor} (weights or gradients) -> ours {name: tensor} through NAME_MAP."""
    out = {}
    for ours, off, how in name_map(method, s):
        for leaf in ("weight", "bias"):
            name = f"{ours}.{leaf}"
            if name not in ours_names:
                continue
            if how == "post_deter" and leaf == "bias":
                continue
            src_name = f"{off}.{leaf}" if how in ("same", "post_embed") else None
            if src_name is not None and src_name not in values:
                continue
            out[name] = _official_tensor(values, off, how, leaf, s)
    return out


def copy_official_into_ours(off_agent, ours: Agent, method: str, s: Sizes) -> List[str]:
    """Copy every official weight into ours; -> the official names left unmapped (with UNMAPPED reasons).
    Raises if one of our trainable parameters got no value, or a shape differs."""
    ours_params = dict(ours.nets.named_parameters())
    with torch.no_grad():
        off_agent._task_behavior._target_critic.load_state_dict(off_agent._task_behavior.critic.state_dict())
    off_params = dict(off_agent.named_parameters())
    mapped = map_official(off_params, method, s, set(ours_params))
    missing = sorted(set(ours_params) - set(mapped))
    if missing:
        raise RuntimeError(f"{method}: our parameters without an official counterpart: {missing}")
    with torch.no_grad():
        for name, value in mapped.items():
            if ours_params[name].shape != value.shape:
                raise RuntimeError(f"{method}: {name} {tuple(ours_params[name].shape)} != official "
                                   f"{tuple(value.shape)}")
            ours_params[name].copy_(value)
    used = set()
    for _, off, how in name_map(method, s):
        used.update(n for n in off_params if n.startswith(off + "."))
    left = sorted(n for n in off_params if n not in used)
    unexplained = [n for n in left if not any(n.startswith(p) for p in UNMAPPED)]
    if unexplained:
        raise RuntimeError(f"{method}: official parameters with no counterpart and no reason: {unexplained}")
    return left


# ---------------------------------------------------------------------------------------------------
# Pinned sampling
# ---------------------------------------------------------------------------------------------------
def _st_mode(logits: Tensor) -> Tensor:
    """One-hot argmax with straight-through gradients (the pinned value of a latent sample)."""
    probs = logits.float().softmax(-1)
    hard = F.one_hot(probs.argmax(-1), probs.shape[-1]).to(probs.dtype)
    return hard + probs - probs.detach()


@contextlib.contextmanager
def pinned(off, noise: List[Tensor], skill_idx: Optional[Tensor], num_skills: int):
    """Both sides: latents = straight-through mode; actor eps from `noise`; skills = `skill_idx`."""
    # the same standard-normal draws for both actors, one per imagined step, checked by shape
    ours_q, off_q = DrawQueue("ours", "actor noise", noise), DrawQueue("official", "actor noise", noise)
    saved = dict(st=our_rssm.onehot_st_sample, randn_like=torch.randn_like, randint=torch.randint,
                 onehot=off.common.OneHotDist.sample, normal=off.utils._standard_normal)

    def ours_randn_like(x, *a, **k):
        return ours_q.next(x.shape).clone().to(x.dtype)

    def off_standard_normal(shape, dtype=None, device=None):
        return off_q.next(shape).clone().to(dtype)

    def off_onehot_sample(self, sample_shape=(), seed=None):
        return _st_mode(self.logits)

    def randint(*args, **kw):
        size = kw.get("size", args[-1] if args and isinstance(args[-1], (tuple, list, torch.Size)) else None)
        high = args[1] if len(args) >= 3 or (len(args) == 2 and "size" in kw) else args[0]
        if skill_idx is not None and size is not None and tuple(size) == tuple(skill_idx.shape) \
                and high == num_skills:
            return skill_idx.clone()
        return saved["randint"](*args, **kw)

    our_rssm.onehot_st_sample = _st_mode
    torch.randn_like = ours_randn_like
    torch.randint = randint
    off.common.OneHotDist.sample = off_onehot_sample
    off.utils._standard_normal = off_standard_normal
    try:
        yield ours_q, off_q
    finally:
        our_rssm.onehot_st_sample = saved["st"]
        torch.randn_like = saved["randn_like"]
        torch.randint = saved["randint"]
        off.common.OneHotDist.sample = saved["onehot"]
        off.utils._standard_normal = saved["normal"]


# ---------------------------------------------------------------------------------------------------
# One batch, both conventions
# ---------------------------------------------------------------------------------------------------
def make_batch(s: Sizes, method: str, seed: int = 0, num_skills: int = 50) -> Dict[str, Tensor]:
    """Our convention (docs/contracts.md): action[t] led to obs t, skill[t] is active at obs t."""
    g = torch.Generator().manual_seed(seed)
    B, T = s.batch, s.length
    b = dict(image=torch.randint(0, 256, (B, T, 3, 64, 64), dtype=torch.uint8, generator=g),
             action=torch.rand(B, T, s.act_dim, generator=g) * 2 - 1,
             is_first=torch.zeros(B, T, dtype=torch.bool),
             embodiment_id=torch.randint(0, s.num_embodiments, (B, 1), generator=g).expand(B, T).clone())
    b["is_first"][::2, 0] = True
    b["action"][b["is_first"]] = 0
    if PHASE[method] != "pretrain":
        b["reward"] = torch.rand(B, T, generator=g)
    if method in ("diayn", "peac_diayn"):
        idx = torch.randint(0, num_skills, (B, T), generator=g)
        b["skill"] = F.one_hot(idx, num_skills).float()
    return b


# ---------------------------------------------------------------------------------------------------
# Running each side
# ---------------------------------------------------------------------------------------------------
class Recorder:
    """Stands in for an official common.Optimizer: records the loss and the gradient, steps nothing."""

    def __init__(self, name: str, store: Dict):
        self.name, self.store = name, store

    def __call__(self, loss, params):
        params = list(params)
        self.store[f"{self.name}_loss"] = loss.detach().clone()
        grads = torch.autograd.grad(loss, params, retain_graph=True, allow_unused=True)
        self.store[f"{self.name}_grad"] = grads
        return {}


class Wrap:
    """Calls `fn` and records its (first) output under `key` (cloned before anyone edits it in place)."""

    def __init__(self, fn, store, key, arg=False):
        self.fn, self.store, self.key, self.arg = fn, store, key, arg

    def __call__(self, *a, **k):
        if self.arg:
            self.store[self.key + "_in"] = a[0].detach().clone()
        out = self.fn(*a, **k)
        first = out[0] if isinstance(out, tuple) else out
        self.store[self.key] = first.detach().clone()
        return out


def run_official(off, agent, data: Dict[str, Tensor], method: str) -> Dict[str, Tensor]:
    rec: Dict[str, Tensor] = {}
    beh = agent._task_behavior
    agent.wm.model_opt = Recorder("model", rec)
    beh.actor_opt, beh.critic_opt = Recorder("actor", rec), Recorder("critic", rec)
    for opt in ("lbs_opt", "diayn_opt", "peacdiayn_opt"):
        if hasattr(agent, opt):
            setattr(agent, opt, Recorder("aux", rec))
    wm_loss = agent.wm.loss
    agent.wm.loss = lambda d, state=None: _keep(rec, "wm", wm_loss(d, state))
    beh.rewnorm = Wrap(beh.rewnorm, rec, "reward", arg=True)
    saved_lr = off.common.lambda_return
    off.common.lambda_return = Wrap(saved_lr, rec, "returns")
    imagine = agent.wm.imagine
    agent.wm.imagine = lambda *a, **k: _keep(rec, "seq", imagine(*a, **k))
    try:
        with contextlib.redirect_stdout(open(os.devnull, "w")):
            agent.update(data, 0)
    finally:
        off.common.lambda_return = saved_lr
        del agent.wm.loss, agent.wm.imagine
    _, _, outs, mets = rec["wm"]
    out = dict(kl_loss=mets["kl_loss"], kl=outs["kl"], image_nll=mets["observation_loss"],
               post_logits=outs["post"]["logit"], prior_logits=outs["prior"]["logit"],
               feat=rec["seq"]["feat"], reward=rec["reward"], returns=rec["returns"],
               actor_loss=rec["actor_loss"], critic_loss=rec["critic_loss"],
               actor_grad=dict(zip([f"_task_behavior.actor.{n}" for n, _ in beh.actor.named_parameters()],
                                   rec["actor_grad"])),
               post_feat=outs["feat"], obs=data["observation"])
    if "reward_loss" in mets and method == "dreamer":
        out["reward_nll"] = mets["reward_loss"]
    if "embodiment_id_loss" in mets:
        out["disc_ce"] = mets["embodiment_id_loss"]
    if "aux_loss" in rec:
        out["aux_loss"] = rec["aux_loss"]
    out["seq"] = rec["seq"]
    # The official actor loss adds the entropy bonus IN PLACE to a view of the lambda-returns
    # (`objective = target[1:]; objective += ent_scale * ent`), so the critic it trains next regresses on
    # R_t + ent_scale * H_t for t >= 1. The clean twin: its own critic loss on the returns as computed.
    with torch.no_grad():
        seq = {k: v.detach() for k, v in rec["seq"].items()}
        out["critic_loss_clean"] = beh.critic_loss(seq, rec["returns"].clone())[0]
    return out


def _keep(store, key, value):
    store[key] = value
    return value


def run_ours(agent: Agent, batch: Dict[str, Tensor]) -> Dict[str, Tensor]:
    rec: Dict[str, Tensor] = {}
    wm_loss, reward, lam = agent.wm.loss, agent.method.reward, our_behavior.lambda_return

    def wm_loss_rec(b, heads):
        out = wm_loss(b, heads)
        rec["wm_metrics"], rec["post"] = out[2], out[1]
        return out

    def reward_rec(traj, wm):
        out = reward(traj, wm)
        rec["reward"], rec["feat"] = out[0].detach().clone(), traj["feat"].detach().clone()
        rec["traj"] = traj
        return out

    agent.wm.loss, agent.method.reward = wm_loss_rec, reward_rec
    our_behavior.lambda_return = Wrap(lam, rec, "returns")
    try:
        agent.behavior.before_update(agent.updates)
        losses, metrics = agent._losses({k: v.clone() for k, v in batch.items()})
    finally:
        our_behavior.lambda_return = lam
        del agent.wm.loss, agent.method.reward
    actor = agent.behavior.actor
    grads = torch.autograd.grad(losses["actor"], list(actor.parameters()), retain_graph=True)
    m = rec["wm_metrics"]
    out = dict(kl_loss=m["kl_loss"], kl=rec["post"]["kl"].detach(), image_nll=m["image_nll"],
               post_logits=rec["post"]["post_logits"],
               prior_logits=rec["post"]["prior_logits"], feat=rec["feat"], reward=rec["reward"],
               returns=rec["returns"], actor_loss=losses["actor"].detach(),
               critic_loss=losses["critic"].detach(),
               actor_grad=dict(zip([f"behavior.actor.{n}" for n, _ in actor.named_parameters()], grads)),
               traj=rec["traj"], metrics=metrics, post=rec["post"])
    if "reward_nll" in m:
        out["reward_nll"] = m["reward_nll"]
    if "disc_ce" in metrics:
        out["disc_ce"] = metrics["disc_ce"]
    aux = [v for k, v in losses.items() if k.startswith("aux/")]
    if aux:
        out["aux_loss"] = sum(a.detach() for a in aux)
    return out


# ---------------------------------------------------------------------------------------------------
# Intrinsic rewards on the SAME features (the official imagined trajectory)
# ---------------------------------------------------------------------------------------------------
def intrinsic_terms(method: str, ours: Agent, off_agent, seq: Dict[str, Tensor], traj: Dict) -> List[Tuple]:
    """[(name, ours (H+1,N), official (H+1,N))] of each raw reward term on the official features."""
    feat = seq["feat"].detach()
    m = ours.method
    rows = []
    with torch.no_grad():
        if method in ("lbs", "peac_lbs"):
            r_ours = m.lbs_reward({**traj, "feat": feat})     # PEAC-LBS: c_t is recomputed inside
            r_off = (off_agent.compute_intr_reward(seq) if method == "peac_lbs"
                     else off_agent.lbs(feat).mean)
            rows.append(("reward/LBS", r_ours, r_off.squeeze(-1)))
        if method == "peac_lbs":
            r_ours = m.cross_embodiment_reward({**traj, "feat": feat})
            rows.append(("reward/R_CE", r_ours, off_agent.compute_task_reward(seq).squeeze(-1)))
        if method in ("diayn", "peac_diayn"):
            logits, emb = m.skill_net(feat)
            skill = seq["skill"].detach()
            rows.append(("reward/DIAYN", m.cfg.method.diayn_scale * our_diayn.diayn_reward(logits, skill),
                         (off_agent.compute_intr_reward(seq, 0) if method == "diayn"
                          else off_agent.compute_skill_reward(seq)).squeeze(-1)))
            if method == "peac_diayn":
                r_ce, _ = m.extra_reward(emb, {**traj, "feat": feat})
                rows.append(("reward/R_CE", r_ce, off_agent.compute_context_reward(seq).squeeze(-1)))
    return rows


# ---------------------------------------------------------------------------------------------------
# Comparison
# ---------------------------------------------------------------------------------------------------
def rel_err(a, b) -> float:
    if isinstance(a, dict):
        return max(rel_err(a[k], b[k]) for k in a)
    a, b = torch.as_tensor(a).detach().double(), torch.as_tensor(b).detach().double()
    if a.shape != b.shape:
        if a.numel() == b.numel():
            b = b.reshape(a.shape)
        else:
            raise RuntimeError(f"shapes differ: {tuple(a.shape)} vs {tuple(b.shape)}")
    return float((a - b).abs().max() / max(float(b.abs().max()), 1e-12))


@dataclass
class Row:
    method: str
    quantity: str
    err: float
    deviates: str = ""          # the reason, for a deliberate difference

    @property
    def counted(self) -> bool:
        return not self.deviates


def compare_method(off, method: str, s: Sizes, seed: int = 0) -> List[Row]:
    torch.manual_seed(seed)
    off_agent = build_official(off, method, s)
    torch.manual_seed(seed + 1)
    ours = build_ours(method, s)
    copy_official_into_ours(off_agent, ours, method, s)
    dec = off_agent.wm.heads["decoder"]._conv_model      # its last module: the final ELU (ours by default too)

    K = ours.cfg.method.num_skills
    if method in ("diayn", "peac_diayn") and off_agent.skill_dim != K:
        raise RuntimeError(f"{method}: {K} skills here, {off_agent.skill_dim} in the official config")
    H = ours.cfg.model.horizon
    if off_agent.cfg.imag_horizon != H:
        raise RuntimeError(f"{method}: horizon {H} here, {off_agent.cfg.imag_horizon} in the official config")
    batch = make_batch(s, method, seed, K)
    data = official_batch(batch)
    N = s.batch * s.length
    g = torch.Generator().manual_seed(seed + 2)
    noise = [torch.randn(N, s.act_dim, generator=g) for _ in range(H)]
    skill_idx = torch.randint(0, K, (N,), generator=g) if method in ("diayn", "peac_diayn") else None

    with pinned(off, noise, skill_idx, K) as (oq, fq):
        r_off = run_official(off, off_agent, data, method)
        r_ours = run_ours(ours, batch)
        for q in (oq, fq):
            if q.used != H:
                raise RuntimeError(f"{method}: {q.who} drew {q.used} actor noise tensors, expected {H} "
                                   "(its actor does not sample through the pinned call any more?)")
        terms = intrinsic_terms(method, ours, off_agent, r_off["seq"], r_ours["traj"])

    rows = []

    def add(q, a, b, deviates=""):
        rows.append(Row(method, q, rel_err(a, b), deviates))

    add("wm/kl_loss", r_ours["kl_loss"], r_off["kl_loss"])          # may sit at the free-nats floor
    add("wm/kl[per step, before free nats]", r_ours["kl"], r_off["kl"])
    add("wm/image_nll", r_ours["image_nll"], r_off["image_nll"])   # both decoders end in an ELU (the default)
    with torch.no_grad():   # the option model.decoder.out_act=linear against the official without its final ELU
        final_elu, ours_elu = dec[len(dec) - 1], ours.wm.decoder.net[-1]
        dec[len(dec) - 1], ours.wm.decoder.net[-1] = torch.nn.Identity(), torch.nn.Identity()
        obs = r_off["obs"].float() / 255.0 - 0.5
        feat = r_off["post_feat"]
        nll_off = -off_agent.wm.heads["decoder"](feat)["observation"].log_prob(obs).mean()
        recon = ours.wm.decode(feat.flatten(0, 1)).float()
        nll_ours = our_nets.unit_normal_nll(recon, obs.flatten(0, 1), 3).mean()
        dec[len(dec) - 1], ours.wm.decoder.net[-1] = final_elu, ours_elu
    add("wm/image_nll[out_act=linear, no final ELU]", nll_ours, nll_off)
    if "reward_nll" in r_ours:
        add("wm/reward_nll", r_ours["reward_nll"], r_off["reward_nll"])
    if "disc_ce" in r_ours:
        add("wm/disc_ce", r_ours["disc_ce"], r_off["disc_ce"])
    add("wm/post_logits", r_ours["post_logits"], r_off["post_logits"])
    add("wm/prior_logits", r_ours["prior_logits"], r_off["prior_logits"])
    rows += _aux_rows(method, ours, off_agent, batch, data, r_ours, r_off)
    add("imag/feat", r_ours["feat"], r_off["feat"])
    for name, a, b in terms:
        add(name, a, b)
    add("reward/normalised", r_ours["reward"], r_off["reward"])
    add("behavior/lambda_returns", r_ours["returns"], r_off["returns"])
    # ours reproduces the official in-place side effect by default (model.critic_target_entropy=true: the
    # critic regresses on R_t + eta*H_t for t >= 1); with it off, ours matches the clean twin
    if ours.cfg.model.critic_target_entropy:
        add("behavior/critic_loss", r_ours["critic_loss"], r_off["critic_loss"])
    else:
        add("behavior/critic_loss", r_ours["critic_loss"], r_off["critic_loss_clean"])
    add("behavior/actor_loss", r_ours["actor_loss"], r_off["actor_loss"])
    off_grad = map_official(r_off["actor_grad"], method, s, set(r_ours["actor_grad"]))
    add("behavior/actor_grad", r_ours["actor_grad"], off_grad)
    rows.append(config_row(method, ours, off_agent))
    return rows


def _aux_rows(method, ours, off_agent, batch, data, r_ours, r_off) -> List[Row]:
    rows = []
    if method in ("lbs", "peac_lbs"):
        rows.append(Row(method, "aux/lbs_loss", rel_err(r_ours["aux_loss"], r_off["aux_loss"])))
    if method in ("diayn", "peac_diayn"):
        # ours (protocol.variant=official): every B*T step with the official replay labels, as released
        rows.append(Row(method, "aux/skill_loss", rel_err(r_ours["aux_loss"], r_off["aux_loss"])))
        # protocol.variant=corrected: the steps t >= 1 only, against the official loss function on those
        with torch.no_grad():
            ours.cfg.protocol.variant = "corrected"
            try:
                losses, _ = ours.method.aux_losses(r_ours["post"], batch)
            finally:
                ours.cfg.protocol.variant = "official"
            corrected = sum(v.detach() for v in losses.values())
            feat = r_off["post_feat"].detach()
            B, T = feat.shape[:2]
            f1 = feat[:, 1:].reshape(B * (T - 1), -1)
            z1 = data["skill"][:, 1:].reshape(B * (T - 1), -1)
            if method == "diayn":
                loss, _ = off_agent.compute_diayn_loss(f1, z1)
            else:
                emb1 = data["embodiment_id"][:, 1:].reshape(B * (T - 1)).long()
                skill_loss, _, _ = off_agent.compute_diayn_loss(f1, z1, emb1)
                emb = data["embodiment_id"].reshape(B * T).long()
                _, _, task_loss = off_agent.compute_diayn_loss(feat.reshape(B * T, -1),
                                                               data["skill"].reshape(B * T, -1), emb)
                loss = skill_loss + task_loss
        rows.append(Row(method, "aux/skill_loss[corrected vs official t>=1]", rel_err(corrected, loss)))
    return rows


def config_row(method: str, ours: Agent, off_agent) -> Row:
    """The optimiser settings a one-snapshot comparison cannot see: (ours, official) pairs, max rel diff."""
    m, c = ours.cfg.model, off_agent.cfg
    pairs = {"wm_lr": (m.wm_lr, c.model_opt.lr), "actor_lr": (m.actor_lr, c.actor_opt.lr),
             "critic_lr": (m.critic_lr, c.critic_opt.lr), "opt_eps": (m.opt_eps, c.model_opt.eps),
             "grad_clip": (m.grad_clip, c.model_opt.clip), "weight_decay": (m.weight_decay, c.model_opt.wd),
             "slow_critic_every": (m.slow_critic_every, c.slow_target_update)}
    if method in ("lbs", "peac_lbs"):
        pairs["lbs_lr"] = (m.wm_lr, c.model_opt.lr)                    # official lbs_opt: model_opt
    if method in ("diayn", "peac_diayn"):
        pairs["skill_lr"] = (ours.cfg.method.skill_lr, c.model_opt.lr)  # official diayn_opt: model_opt
    errs = {k: abs(a - b) / max(abs(b), 1e-12) for k, (a, b) in pairs.items()}
    bad = [f"{k}: {pairs[k][0]} vs {pairs[k][1]}" for k, e in errs.items() if e > 0]
    return Row(method, "config/optimisers" + (f" ({'; '.join(bad)})" if bad else ""), max(errs.values()))


def print_table(rows: List[Row]) -> float:
    """One row per (method, quantity); the reasons of deliberate deviations as numbered notes below."""
    notes: List[str] = []
    print(f"{'method':<11} {'quantity':<44} {'max_rel_err':>11}  status")
    for r in rows:
        if r.deviates:
            if r.deviates not in notes:
                notes.append(r.deviates)
            status = f"DEVIATES [{notes.index(r.deviates) + 1}] (not counted)"
        else:
            status = "ok" if r.err <= TOL else f"MISMATCH (> {TOL:g})"
        print(f"{r.method:<11} {r.quantity:<44} {r.err:>11.2e}  {status}")
    for i, note in enumerate(notes, 1):
        print(f"[{i}] {note}")
    counted = [r.err for r in rows if r.counted]
    worst = max(counted) if counted else float("nan")
    print(f"parity_max_rel_err={worst:.3g}")
    return worst


def main_ddpg(argv) -> int:
    """--backbone ddpg: the state-based harnesses (parity_ddpg.py: DDPG and PEAC; parity_ddpg_explore.py:
    ICM, RND, Disagreement, ProtoRL, LBS, LBS-Context; parity_ddpg_skill.py: DIAYN, SMM, APS, CIC, BeCL,
    DIAYN-Context), each run as its own command with its own table; the last line is the max over all of
    them (each one's `parity_max_rel_err=` line)."""
    p = argparse.ArgumentParser(description=main_ddpg.__doc__)
    p.add_argument("--official", required=True, help="a CEURL checkout's DMC_state/ folder (HEAD)")
    p.add_argument("--official-73a970f", default="", help="DMC_state/ at commit 73a970f (the context ablations)")
    p.add_argument("--sizes", default="paper", choices=["paper", "small"])
    args = p.parse_args(argv)
    common = ["--official", args.official, "--sizes", args.sizes]
    old = args.official_73a970f
    worst = 0.0
    for script, extra in (("parity_ddpg.py", []), ("parity_ddpg_explore.py", ["--ablations", old] if old else []),
                          ("parity_ddpg_skill.py", ["--official-73a970f", old] if old else [])):
        rc, lines = run_script(script, common + extra)
        last = [ln for ln in lines if ln.startswith("parity_max_rel_err=")]
        if rc or not last:
            raise SystemExit(f"benchmarks/{script} exited with status {rc}" + ("" if last else ", no parity line"))
        worst = max(worst, float(last[-1].split("=", 1)[1].split()[0]))
    print(f"parity_max_rel_err={worst:.3g}  (backbone ddpg, every method)")
    return 0 if worst <= 1e-5 else 1


def main(argv=None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    backbone = take_option(argv, "--backbone")
    if backbone == "ddpg":
        return main_ddpg(argv)
    if backbone not in (None, "dreamer"):
        raise SystemExit(f"--backbone {backbone!r}: choices dreamer, ddpg")
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--official", required=True, help="path to a CEURL checkout's DMC_image/ folder")
    p.add_argument("--methods", default=",".join(METHODS), help=f"comma-separated subset of {METHODS}")
    p.add_argument("--seed", type=int, default=0)
    args = p.parse_args(argv)
    methods = [m for m in args.methods.split(",") if m]
    bad = [m for m in methods if m not in METHODS]
    if bad:
        raise SystemExit(f"--methods: unknown {bad}; choices: {list(METHODS)}")
    torch.set_num_threads(1)
    off = load_official(args.official)
    rows = []
    for m in methods:
        rows += compare_method(off, m, Sizes(), args.seed)
    worst = print_table(rows)
    return 0 if worst <= TOL else 1


if __name__ == "__main__":
    sys.exit(main())

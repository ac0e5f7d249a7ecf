"""The one Dreamer agent: world model + method + behaviour learner; acting and updating. No files, no envs.

update(batch), in order (all losses come from ONE parameter snapshot, as in DreamerV3, so that the
finiteness check happens before any optimiser step):
    1. world-model loss (+ the method's world-model losses, e.g. PEAC's discriminator CE)
    2. the method's own losses on detached features (e.g. LBS's KL regressor)
    3. imagination from every posterior state (detached) and the behaviour losses (actor, critic)
    4. each loss is back-propagated into its own parameter group only (`backward(inputs=...)`), so the
       actor's dynamics-backprop gradient never reaches the world model
    5. if any loss is non-finite: raise NonFiniteLossError (nothing has been stepped); else clip at 100,
       decoupled weight decay p <- (1 - wd) p (official), Adam steps (fused on CUDA), gradients dropped
    6. running normalisers commit, the update counter advances, slow targets follow.
Metrics stay tensors; nothing here calls .item() or .cpu().
"""
from __future__ import annotations

import warnings
from typing import Any, Dict, List, Optional, Tuple

import numpy as np
import torch
from torch import nn

from ..contract import NonFiniteLossError, copy_modules, load_optimisers  # NonFiniteLossError re-exported
from .behavior import ActorCritic
from .method_table import make_method
from .nets import StreamNorm
from ...precision import (adam_choice, adam_options, autocast, make_scaler, resolve_precision, use_channels_last,
                          use_channels_last_batches)
from .world_model import WorldModel, compiler_problem

Tensor = torch.Tensor


class Agent:
    def __init__(self, cfg, obs_space: Dict[str, Tuple[tuple, Any]], act_dim: int, num_embodiments: int,
                 device: torch.device):
        self.cfg = cfg
        self.device = torch.device(device)
        self.precision = resolve_precision(cfg.train.precision, self.device)
        self.act_dim = act_dim
        self.num_embodiments = num_embodiments
        wm = WorldModel(cfg, obs_space, act_dim)
        method = make_method(cfg, wm.feat_dim, act_dim, num_embodiments)

        def default_behavior():
            return ActorCritic(cfg, wm.feat_dim, act_dim, method.extra_inputs(), method.actor_entropy)

        behavior = method.make_behavior(default_behavior)
        self.nets = nn.ModuleDict(dict(wm=wm, method=method, behavior=behavior)).to(self.device)
        self.wm, self.method, self.behavior = wm, method, behavior
        for name in method.frozen_modules():
            self.nets.get_submodule(name).requires_grad_(False)
        self.channels_last = use_channels_last(self.device, self.precision) and wm.obs_key == "image"
        if self.channels_last:
            wm.encoder.to(memory_format=torch.channels_last)
            wm.decoder.to(memory_format=torch.channels_last)
        wm.channels_last = use_channels_last_batches(self.device, self.precision) and wm.obs_key == "image"
        if cfg.train.compile:     # the update's regions: WorldModel.compile_update, then the method's and
            problem = compiler_problem(self.device.type)     # the behaviour's losses with the same options
            if problem:
                raise RuntimeError(f"train.compile=true: {problem}")
            opts = wm.compile_update(self.device)
            for part in (method, behavior):
                if hasattr(part, "compile_regions"):
                    part.compile_regions(opts)
        self.groups = self._param_groups()
        self.optims = {name: self._adam(params, lr) for name, (params, lr) in self.groups.items()}
        self.scaler = make_scaler(self.device, self.precision)
        self.updates = 0

    # ---- construction helpers ----------------------------------------------------------------------
    def _param_groups(self) -> Dict[str, Tuple[List[nn.Parameter], float]]:
        """{"wm": WM + method.wm_modules, "aux/<g>": method groups, <behaviour groups>} (trainable only)."""
        m = self.cfg.model
        wm_params = list(self.wm.parameters())
        for name in self.method.wm_modules():
            wm_params += list(self.method.get_submodule(name).parameters())
        groups = {"wm": (wm_params, m.wm_lr)}
        for g, (names, lr) in self.method.aux_groups().items():
            groups[f"aux/{g}"] = ([p for n in names for p in self.method.get_submodule(n).parameters()], lr)
        groups.update(self.behavior.param_groups())
        out, seen = {}, set()
        for g, (params, lr) in groups.items():
            params = [p for p in params if p.requires_grad and id(p) not in seen]
            seen.update(id(p) for p in params)
            if params:
                out[g] = (params, lr)
        return out

    def _adam(self, params, lr) -> torch.optim.Optimizer:
        m = self.cfg.model
        # no Adam L2 term: weight decay is decoupled and applied in `_step` (model.weight_decay)
        # CPU: foreach, not fused: an interleaved A/B of the full paper-size update on this CPU (16x50, fp32)
        # gave foreach 5.8 / 9.5 / 11.8 s against fused 12.0 / 10.2 / 14.4 s (a machine under load); on a quiet
        # one, at the cpu preset, the two are within noise (docs/performance.md, train.adam)
        # CUDA: fused (precision.adam_options: one kernel per group, step counts on the device)
        options = adam_choice(self.cfg.train.adam, adam_options(self.device))   # train.adam=fused: fused anywhere
        return torch.optim.Adam(params, lr=lr, eps=m.opt_eps, **options)

    @property
    def replay_spec(self) -> Dict[str, Tuple[tuple, Any]]:
        return {**self.method.replay_spec, **getattr(self.behavior, "replay_spec", {})}

    # ---- the sampler (backbones/contract.py) -------------------------------------------
    def ready(self, replay) -> bool:
        return replay.ready(self.cfg.train.batch_length)

    def batches(self, replay, start: int = 0, prefetch: int = 2):
        """Windows of train.batch_size x train.batch_length steps (`start` is unused: every batch is
        drawn the same way)."""
        return replay.dataset(self.cfg.train.batch_size, self.cfg.train.batch_length, self.device, prefetch=prefetch)

    def _autocast(self):
        return autocast(self.device, self.precision)

    # ---- acting --------------------------------------------------------------------------------------
    def initial_state(self, batch_size: int) -> Dict[str, Any]:
        latent = self.wm.rssm.initial(batch_size, self.device)
        return dict(latent=latent, action=torch.zeros(batch_size, self.act_dim, device=self.device),
                    method=self.method.init_policy_state(batch_size, self.device), behavior=None)

    @torch.no_grad()
    def policy(self, obs: Dict[str, Tensor], state: Optional[Dict[str, Any]] = None, mode: str = "explore"):
        """obs: image uint8 (B,3,H,W) (or state (B,D)), is_first bool (B,), embodiment_id (B,) (unused).
        -> ({"action": (B,A) in [-1,1], **replay_spec keys}, state)."""
        if mode not in ("explore", "eval", "random"):
            raise ValueError(f"mode={mode!r} is not one of explore|eval|random")
        x = obs[self.wm.obs_key]
        B = x.shape[0]
        if state is None:
            state = self.initial_state(B)
        is_first = obs["is_first"].to(self.device).bool()
        with self._autocast():
            embed = self.wm.encode(self.wm.preprocess(x.to(self.device)))
            stoch, deter = self.wm.rssm.obs_step(state["latent"]["stoch"], state["latent"]["deter"],
                                                 state["action"], embed, is_first)
            feat = self.wm.rssm.feat(stoch, deter)
            extras, out, mstate = self.method.policy_inputs(feat, obs, state["method"], mode)
            action, bout, bstate = self.behavior.act(feat, extras, state["behavior"], mode)
        if mode == "random":
            action = torch.rand(B, self.act_dim, device=self.device) * 2 - 1
        action = action.float().clamp(-1, 1)
        new_state = dict(latent=dict(stoch=stoch, deter=deter), action=action, method=mstate, behavior=bstate)
        return {"action": action, **out, **bout}, new_state

    # ---- learning ------------------------------------------------------------------------------------
    def update(self, batch: Dict[str, Tensor]) -> Dict[str, Tensor]:
        """One world-model + method + behaviour update on a batch of (B, T, ...) tensors."""
        batch = {k: v.to(self.device, non_blocking=True) for k, v in batch.items()}
        if self.cfg.phase == "pretrain" and "reward" in batch:
            raise ValueError("phase=pretrain batches must not carry an env reward")
        self.behavior.before_update(self.updates)
        self.method.prepare_update(batch, self)
        losses, metrics = self._losses(batch)
        finite = torch.stack([l.detach().float() for l in losses.values()]).isfinite().all()
        metrics.update(self._step(losses, finite))
        for mod in self.nets.modules():
            if isinstance(mod, StreamNorm):
                mod.commit()
        self.updates += 1
        self.behavior.after_update(self.updates)
        self.method.after_update(self.updates)
        return metrics

    def _losses(self, batch):
        with self._autocast():
            wm_loss, post, metrics = self.wm.loss(batch, self.method.grad_heads())
            m_losses, m_metrics = self.method.wm_losses(post, batch)
            for k, v in m_losses.items():
                wm_loss = wm_loss + v
                m_metrics[f"{k}_loss"] = v.detach()
            aux, aux_metrics = self.method.aux_losses(post, batch)
            start = {k: post[k].detach().flatten(0, 1) for k in ("stoch", "deter", "feat")}
            start["embodiment_id"] = batch["embodiment_id"].flatten(0, 1)
            beh, beh_metrics = self.behavior.losses(self.wm, self.method, start)
        losses = {**beh, **{f"aux/{k}": v for k, v in aux.items()}, "wm": wm_loss}
        missing = set(losses) - set(self.optims)
        if missing:
            raise KeyError(f"losses {sorted(missing)} have no parameter group ({sorted(self.optims)})")
        return losses, {**metrics, **m_metrics, **aux_metrics, **beh_metrics}

    def _step(self, losses: Dict[str, Tensor], finite: Optional[Tensor] = None) -> Dict[str, Tensor]:
        """Backward passes, then (if `finite`, a device bool, holds) clip, decay and Adam steps.

        The finiteness check is the one host sync of an update. It comes after the backward passes are
        queued, so that on a GPU they run while the host waits, and before any optimiser steps, so that a
        non-finite loss leaves parameters and optimiser state untouched (NonFiniteLossError; the
        gradients are dropped and the running normalisers discard their pending statistics)."""
        names = list(losses)
        for i, name in enumerate(names):
            params = self.groups[name][0]
            self.optims[name].zero_grad(set_to_none=True)
            self.scaler.scale(losses[name]).backward(inputs=params, retain_graph=i < len(names) - 1)
        if finite is not None and not bool(finite):
            for name in names:
                self.optims[name].zero_grad(set_to_none=True)
            for mod in self.nets.modules():
                if isinstance(mod, StreamNorm):
                    mod.discard()
            bad = [k for k, l in losses.items() if not torch.isfinite(l).all()]
            raise NonFiniteLossError(f"non-finite loss in {bad} at update {self.updates}")
        metrics = {}
        decay = self.cfg.model.weight_decay
        for name in names:
            params, opt = self.groups[name][0], self.optims[name]
            self.scaler.unscale_(opt)
            norm = torch.nn.utils.clip_grad_norm_(params, self.cfg.model.grad_clip, foreach=True)
            metrics[f"grad_norm/{name}"] = norm.detach()
            if decay:  # official order: clip, then p <- (1 - wd) p, then the Adam step (dreamer_utils.py:669-680)
                with torch.no_grad():
                    torch._foreach_mul_(params, self._decay_factor(opt, decay))
            self.scaler.step(opt)
        self.scaler.update()
        for name in names:
            # no .grad outlives the update: a compiled backward's gradients live in its CUDA-graph
            # memory pool, which the next replay overwrites
            self.optims[name].zero_grad(set_to_none=True)
        return metrics

    def _decay_factor(self, opt, decay: float):
        """1 - decay; under the fp16 scaler, 1 where it will skip this optimiser's step (unscale_ found
        inf/NaN gradients), so that a skipped step is skipped whole. A device tensor: no host sync."""
        if not self.scaler.is_enabled():
            return 1.0 - decay
        found = sum(self.scaler._per_optimizer_states[id(opt)]["found_inf_per_device"].values())
        return 1.0 - decay * (found == 0).to(torch.float32)

    # ---- features for analysis -------------------------------------------------------------------
    @torch.no_grad()
    def observe(self, batch: Dict[str, Tensor]) -> Dict[str, Tensor]:
        """Posterior features of sequences: feat (B,T,F), deter (B,T,D), float32."""
        batch = {k: v.to(self.device) for k, v in batch.items()}
        with self._autocast():
            post = self.wm.observe(batch)
        return dict(feat=post["feat"].float(), deter=post["deter"].float())

    def features(self, batch: Dict[str, Tensor]) -> Tensor:
        return self.observe(batch)["feat"]

    # ---- checkpoints -------------------------------------------------------------------------------
    def state_dict(self) -> Dict[str, Any]:
        return dict(nets=self.nets.state_dict(), optims={k: o.state_dict() for k, o in self.optims.items()},
                    scaler=self.scaler.state_dict(), updates=self.updates)

    def load_state_dict(self, sd: Dict[str, Any]) -> None:
        self.nets.load_state_dict(sd["nets"])
        load_optimisers(self.optims, sd["optims"])
        if self.scaler.is_enabled() and not sd["scaler"]:
            # written without a scaler (bf16 / fp32) and resumed in fp16: start one, as a new fp16 run does
            warnings.warn(f"the checkpoint holds no gradient scaler (it was not written in fp16); this fp16 run "
                          f"starts a fresh one at scale {self.scaler.get_scale():g}", stacklevel=2)
        else:
            self.scaler.load_state_dict(sd["scaler"])   # a no-op on a disabled scaler
        self.updates = int(sd["updates"])

    def transfer_modules(self) -> List[str]:
        """The modules fine-tuning copies: the method's choice, e.g. ["wm.encoder", "wm.rssm", "wm.decoder",
        "method.disc", "behavior.actor"]."""
        return list(self.method.transfer_modules())

    def load_pretrained(self, snapshot_state: Dict[str, Any]) -> List[str]:
        """Copy `transfer_modules()` from a pre-training snapshot (an `Agent.state_dict()`, or a dict
        holding one under "agent"). The rest (critic, reward head, optimisers) stays fresh.
        -> the copied module names."""
        copied = copy_modules(self.nets, snapshot_state, self.transfer_modules(), self.method.name)
        if hasattr(self.behavior, "slow_critic"):
            self.behavior.before_update(0)
        return copied

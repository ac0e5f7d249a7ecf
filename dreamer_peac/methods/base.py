"""The Method interface: everything an unsupervised-RL method adds to the one Dreamer agent.

There is one `Agent` (dreamer_peac/backbones/dreamer/agent.py) holding a world model, a behaviour learner and a method.
A method never copies the agent; it plugs into it at these points (shape symbols: dreamer_peac/SHAPES.md):

1. Modules and losses.
   A method is an `nn.Module`; its submodules are saved with the agent under the prefix `method.`.
   * `wm_modules()`: names of submodules trained by the WORLD-MODEL optimiser. Their losses come from
     `wm_losses(post, batch)`; the posterior features are NOT detached, so these losses shape the encoder
     and RSSM (PEAC's embodiment discriminator).
   * `aux_groups()`: `{group: (submodule names, lr)}`, each trained by its own Adam on DETACHED inputs.
     Their losses come from `aux_losses(post, batch)` (LBS's KL regressor, a DIAYN skill discriminator).
   Every loss is a 0-d tensor. The agent checks all losses of an update for finiteness before any
   optimiser step and back-propagates each loss only into its own group's parameters.

2. The imagined reward.
   `reward(traj, wm)` returns (H+1, N) rewards for an imagined trajectory. The base class dispatches on
   `cfg.phase`: in pretrain it calls `intrinsic_reward(traj, wm)` (each method's own); in finetune and
   train it returns the world model's reward-head prediction (extrinsic), normalised by the method's
   running mean |r| (`self.reward_norm`) only where `finetune_reward_norm` is True and
   protocol.variant=official (the official PEAC behaviours keep their normaliser on when fine-tuning).
   Pre-training never sees an env reward: its batches have no `reward` key and the reward head is not
   trained.

3. Extra actor / critic inputs.
   `extra_inputs()` -> ordered `{name: dim}`, e.g. `{"context": N}` or `{"context": N, "skill": K}`. The
   actor and critic take `cat(feat, *extras in this order)`.
   * In imagination, `start_inputs(start)` gives the extras of each start state; they stay FIXED along the
     trajectory (PEAC's context c is computed at the start state; a skill is drawn per start state).
   * When acting, `policy_inputs(feat, obs, state, mode)` gives the extras of the current step and the
     method's per-step policy state (e.g. a skill resampled every K steps, a step counter), plus what
     replay must store (`replay_spec`). The context is recomputed at every step.

4. What pre-training hands to fine-tuning.
   `transfer_modules()` -> agent-level module names copied from a snapshot by `agent.load_pretrained`
   (e.g. "wm.encoder", "wm.rssm", "wm.decoder", "method.disc", "behavior.actor"). `frozen_modules()` ->
   names whose parameters get `requires_grad=False` and no optimiser (a frozen skill network).

5. Knobs: `actor_entropy` (the actor entropy scale: cfg.method.actor_ent in pre-training where a method
   preset sets it; in fine-tuning cfg.method.finetune_actor_ent if set, else `official_finetune_ent` under
   the official protocol, else cfg.model.actor_ent),
   `grad_heads()` (which heads' losses reach the world model; the reward head is dropped in pretrain).
   Class attributes: `official_finetune_heads` (the heads the official code lets shape the world model
   when fine-tuning this method) and `finetune_reward_norm` (see 2). Both apply under the official
   fine-tuning protocol (protocol.variant=official or corrected) only; under symmetric every method uses
   cfg.model.grad_heads and no reward normalisation in fine-tuning.
   `official` is that protocol; `official_forms` (protocol.variant=official only) selects the image
   baselines' official forms as released, bugs included (symmetric and corrected use the corrected forms).

6. Replacing the behaviour learner, and a hook before each update.
   `prepare_update(batch, agent)` is called at the start of every `Agent.update` with the (device) batch,
   before any loss; it may change the method's state from data (plain DIAYN's official fine-tuning
   regresses its one fixed skill on the first fine-tuning batch). Default: nothing.
   `behavior_ready` (a Python bool, read by the behaviour at the start of its `losses`): while False the
   behaviour returns no losses, so an update trains the world model and the method's own modules only
   (the official APS waits for its regressed skill, aps.py:202-203; Choreographer for a reward, choreo.py:492-499).
   `make_behavior(default_factory)` returns the `Behavior` (dreamer_peac/backbones/dreamer/behavior.py) the agent uses. The
   default returns `default_factory()`, the DreamerV2 actor-critic over `extra_inputs()`. A fine-tuning
   meta-controller returns its own Behavior (it can build the skill actor with `default_factory()` and
   reuse `behavior.imagine`, `behavior.lambda_return`, `behavior.ActorCritic` pieces). The Behavior's
   submodules are saved under `behavior.`; its optimisers are declared by `Behavior.param_groups()`.

Data conventions (from the replay): `batch[k]` is (B, T, ...); `batch["action"][:, t]` is the action that
led to observation t (zeros where `is_first`); `batch["reward"][:, t]` the reward received on arriving at t.
`batch["embodiment_id"]` (B, T) int64 is the TRUE id; only losses and rewards may use it, never a network
input.

The `post` dict handed to `wm_losses` / `aux_losses` / `intrinsic_reward` has (shapes B, T):
    feat (B,T,F)  deter (B,T,D)  stoch (B,T,S,C) one-hot  post_logits, prior_logits (B,T,S,C)
    kl (B,T) = KL(post || prior) summed over the S latents (with gradient; detach it yourself)
    embed (B,T,E) the encoder's embedding of each observation (with gradient; ICM, Plan2Explore)
The imagined `traj` dict has (H+1 steps, N = B*T start states):
    feat (H+1,N,F)  deter (H+1,N,D)  stoch (H+1,N,S,C)  action (H+1,N,A) (action[0] is zeros)
    extras {name: (N, dim)} (from start_inputs)  embodiment_id (N,) the start states' true ids
"""
from __future__ import annotations

from typing import Any, Callable, Dict, List, Optional, Tuple

import torch
from torch import nn

Tensor = torch.Tensor
Losses = Dict[str, Tensor]
Metrics = Dict[str, Tensor]


class Method(nn.Module):
    """Base class; plain Dreamer is this class with no additions (see methods/dreamer.py)."""

    name = "base"
    pretrains = True   # False for a method that cannot pre-train (plain Dreamer has no intrinsic reward)
    # official fine-tuning (protocol.variant=official): dreamer_finetune.py builds plain DreamerAgents for
    # dreamer / lbs / the exploration baselines (global grad_heads [decoder, reward], reward_norm off,
    # dreamer_finetune.yaml:58-60) and the method's own agent for PEAC and skill methods (their agent
    # YAML: grad_heads [decoder]).
    official_finetune_heads: Tuple[str, ...] = ("decoder", "reward")
    finetune_reward_norm = False
    # the fine-tuned actor's entropy scale in the official code; None = cfg.model.actor_ent (1e-4). Where
    # `finetune_ent_is_bug`, the corrected forms (protocol.variant=corrected) use cfg.model.actor_ent instead.
    official_finetune_ent: Optional[float] = None
    finetune_ent_is_bug = False

    def __init__(self, cfg, feat_dim: int, act_dim: int, num_embodiments: int):
        super().__init__()
        self.cfg = cfg
        self.phase = cfg.phase
        self.feat_dim = feat_dim
        self.act_dim = act_dim
        self.num_embodiments = num_embodiments
        if self.phase == "pretrain" and not self.pretrains:
            raise ValueError(f"method {self.name!r} has no intrinsic reward and cannot run phase=pretrain")

    # ---- 1. modules and losses ---------------------------------------------------------------
    def wm_modules(self) -> List[str]:
        """Submodule names (of this method) trained by the world-model optimiser."""
        return []

    def wm_losses(self, post: Dict[str, Tensor], batch: Dict[str, Tensor]) -> Tuple[Losses, Metrics]:
        """Losses added to the world-model loss. `post` is NOT detached."""
        return {}, {}

    def aux_groups(self) -> Dict[str, Tuple[List[str], float]]:
        """{group name: (submodule names, learning rate)}: extra Adam optimisers of this method."""
        return {}

    def aux_losses(self, post: Dict[str, Tensor], batch: Dict[str, Tensor]) -> Tuple[Losses, Metrics]:
        """{group name: loss} for `aux_groups()`. Detach the inputs you take from `post`."""
        return {}, {}

    def compile_regions(self, opts) -> None:
        """train.compile (the Dreamer's update): `wm_losses` and `aux_losses` as compiled regions, with the
        world model's options (the reward is compiled with the behaviour's `score`, which calls it)."""
        self.wm_losses = torch.compile(self.wm_losses, **opts)      # instance attributes: the class's
        self.aux_losses = torch.compile(self.aux_losses, **opts)    # methods stay as they are

    # ---- 2. reward in imagination ------------------------------------------------------------
    def reward(self, traj: Dict[str, Any], wm) -> Tuple[Tensor, Metrics]:
        """(H+1, N) reward of each imagined state. Extrinsic (reward head) unless pre-training."""
        if self.phase == "pretrain":
            return self.intrinsic_reward(traj, wm)
        reward = wm.predict_reward(traj["feat"])
        if self.phase == "finetune" and self.official and self.finetune_reward_norm:
            reward = self.reward_norm(reward)
        return reward, {}

    def intrinsic_reward(self, traj: Dict[str, Any], wm) -> Tuple[Tensor, Metrics]:
        raise NotImplementedError(f"method {self.name!r} defines no intrinsic reward")

    # ---- 3. extra actor / critic inputs ------------------------------------------------------
    def extra_inputs(self) -> Dict[str, int]:
        """Ordered {name: dim} of inputs appended to the feature for the actor and the critic."""
        return {}

    def start_inputs(self, start: Dict[str, Tensor]) -> Dict[str, Tensor]:
        """Extras of each imagination start state (N, dim); fixed along the imagined trajectory.
        `start` has feat (N,F), deter, stoch, embodiment_id (N,)."""
        return {}

    def init_policy_state(self, batch_size: int, device: torch.device) -> Any:
        return None

    def policy_inputs(self, feat: Tensor, obs: Dict[str, Tensor], state: Any, mode: str
                      ) -> Tuple[Dict[str, Tensor], Dict[str, Tensor], Any]:
        """When acting: (extras {name: (B, dim)}, replay outputs {key: (B, ...)}, new state).
        `feat` (B,F) is the current posterior feature, `obs["is_first"]` (B,) marks episode starts."""
        return {}, {}, state

    @property
    def replay_spec(self) -> Dict[str, Tuple[tuple, Any]]:
        """Extra per-step keys `policy_inputs` emits and replay must store: {name: (shape, np.dtype)}."""
        return {}

    # ---- 4. pretrain -> finetune hand-over ---------------------------------------------------
    def transfer_modules(self) -> List[str]:
        """Agent-level names copied from a pre-training snapshot in fine-tuning."""
        return ["wm.encoder", "wm.rssm", "wm.decoder", "behavior.actor"]

    def frozen_modules(self) -> List[str]:
        """Agent-level names whose parameters are frozen (no gradient, no optimiser)."""
        return []

    # ---- 5. knobs ------------------------------------------------------------------------------
    @property
    def actor_entropy(self) -> float:
        """Pre-training: cfg.method.actor_ent where a method preset sets it (official agent YAMLs: LBS and
        the exploration baselines 0, the skill methods 0.1), else cfg.model.actor_ent. Fine-tuning (and
        phase=train): cfg.method.finetune_actor_ent if set; else, under the official protocol, the class's
        `official_finetune_ent` where it has one (a skill executor without entropy term, APS / CIC at 0);
        else cfg.model.actor_ent (1e-4: dreamer_finetune.yaml:60 for DreamerAgent fine-tuning,
        peac_lbs.yaml:15 context_actor_ent, diayn.py:64 and lsd.py:69 finetune_mode)."""
        ent = self.cfg.method.actor_ent
        if self.phase == "pretrain":
            return self.cfg.model.actor_ent if ent is None else ent
        if self.cfg.method.finetune_actor_ent is not None:
            return self.cfg.method.finetune_actor_ent
        official = self.official_finetune_ent
        if (self.phase == "finetune" and self.official and official is not None
                and not (self.finetune_ent_is_bug and not self.official_forms)):
            return official
        return self.cfg.model.actor_ent

    @property
    def official(self) -> bool:
        """Fine-tuning follows the official protocol (protocol.variant=official or corrected)."""
        return self.cfg.protocol.variant != "symmetric"

    @property
    def official_forms(self) -> bool:
        """The image baselines' official forms as released, bugs included (protocol.variant=official);
        False under corrected and symmetric (the corrected forms)."""
        return self.cfg.protocol.variant == "official"

    def grad_heads(self) -> List[str]:
        """Heads whose NLL reaches the world model. The reward head exists only outside pretrain.
        Fine-tuning: `official_finetune_heads` under the official protocol (PEAC and skill methods:
        [decoder]; the rest [decoder, reward]), cfg.model.grad_heads for every method under symmetric.
        Pre-training and phase=train use cfg.model.grad_heads (without the reward head in pretrain)."""
        if self.phase == "finetune" and self.official:
            heads = list(self.official_finetune_heads)
        else:
            heads = list(self.cfg.model.grad_heads)
        if self.phase == "pretrain":
            heads = [h for h in heads if h != "reward"]
        return heads

    # ---- 6. behaviour learner hook -----------------------------------------------------------
    def make_behavior(self, default_factory: Callable[[], nn.Module]) -> nn.Module:
        """The behaviour learner (see dreamer_peac/backbones/dreamer/behavior.py `Behavior`). Override to replace it."""
        return default_factory()

    def prepare_update(self, batch: Dict[str, Tensor], agent) -> None:
        """Called at the start of every update with the batch (see 6)."""

    @property
    def behavior_ready(self) -> bool:
        """Whether this update trains the behaviour (see 6). Default: always."""
        return True

    def after_update(self, updates: int) -> None:
        """Called after the optimiser steps of an update (e.g. slow targets of a method)."""

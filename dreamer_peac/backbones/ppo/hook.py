"""The hook through which a method shapes PPO's reward: a per-env-step intrinsic reward before GAE.

A method module on PPO (PEAC's history discriminator, ICM, RND, LBS; written in dreamer_peac/methods/
and adapted to PPO beside this file) fulfils `IntrinsicReward`:

    history: int                       H, the (s, a) pairs before s_t it reads (0: none; PEAC: 24)
    reward(rollout) -> (T, N) tensor   r_int(s_t, a_t, s_{t+1}, history_t) of every step of the rollout

After each rollout, the loop (the PPO agent) calls, in this order:

    view = ppo.rollout_view(method.history)       # the rollout as the method sees it (RolloutView)
    r_int = method.reward(view)                   # no grad; its own module's state is its own business
    ppo.compute_returns(last_obs, intrinsic=r_int)  # r_int replaces (ppo.intrinsic_mode=replace, the
                                                  # reward-free pre-training) or adds to (add) r_ext,
                                                  # times ppo.intrinsic_scale, then the time-out
                                                  # bootstrap; then GAE
    ppo.update()                                  # PPO's 5 x 4 mini-batch steps
    method.update(view) (its own, e.g. the discriminator's cross-entropy steps beside PPO's) may run on
    the same view, before the next rollout; the PPO core does not call it.

Fine-tuning and plain PPO pass no intrinsic reward: GAE reads r_ext alone. The reward is per step,
computed once per rollout on the whole (T, N) batch, so a method's network runs batched, never in the
env loop. The history (T,N,H,S+A) is built on demand from the rollout and the H steps before it (see
storage.RolloutStorage.history); with 4096 envs, 24 steps and H = 24 it is 24*4096*24*(S+A) floats, so a
method may ask for it per env slice via `view.history_for(H, envs)`.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Optional, Protocol, Tuple, runtime_checkable

import torch

Tensor = torch.Tensor


@dataclass
class RolloutView:
    """One rollout, time-major, read-only for the method (T steps, N envs, S obs dim, A action dim).

    obs (T,N,S) s_t; actions (T,N,A) a_t; next_obs (T,N,S) s_{t+1}, the terminal obs where the episode
    ended (None unless the rollout keeps it); dones (T,N) bool, the episode ended after step t (terminal
    or time-out); time_outs (T,N) bool; embodiment_id (T,N) long, the TRUE embodiment (a label for losses
    and rewards, never a policy input); history (T,N,H,S+A) and history_valid (T,N,H): the H pairs
    (s, a) before s_t, oldest first, zeros where they belong to an earlier episode (None when H = 0)."""
    obs: Tensor
    actions: Tensor
    next_obs: Optional[Tensor]
    dones: Tensor
    time_outs: Tensor
    embodiment_id: Tensor
    history: Optional[Tensor]
    history_valid: Optional[Tensor]
    storage: object = None

    def history_for(self, length: int, envs=None) -> Tuple[Tensor, Tensor]:
        """The history of `length` pairs (<= the rollout's) of the envs `envs` (a slice or index tensor;
        None: all), built now rather than held in the view."""
        return self.storage.history(length, envs)


@runtime_checkable
class IntrinsicReward(Protocol):
    """What PPO needs of a method: its history length and a per-step reward over a rollout."""

    history: int

    def reward(self, rollout: RolloutView) -> Tensor: ...


def view_of(storage, history: int = 0, build_history: bool = True) -> RolloutView:
    """The RolloutView of a full RolloutStorage (history built now when build_history, else on demand)."""
    pairs = valid = None
    if history and build_history:
        pairs, valid = storage.history(history)
    return RolloutView(obs=storage.obs, actions=storage.actions, next_obs=storage.next_obs,
                       dones=storage.dones, time_outs=storage.time_outs, embodiment_id=storage.embodiment_id,
                       history=pairs, history_valid=valid, storage=storage)

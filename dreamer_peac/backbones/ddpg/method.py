"""What a method adds to the state-based DDPG agent (backbones/ddpg/agent.py), and plain DDPG.

A method's maths lives once in dreamer_peac/methods/<name>.py; its DDPG adapter is a `StateMethod`
there (PEAC: `methods/peac.py` `PEACState`), listed in backbones/ddpg/method_table.py (and, where it runs
on encoder features too, in backbones/drq/method_table.py). The agent calls it at these points, in this order per update
(shape symbols: dreamer_peac/SHAPES.md; the batch is the n-step sampler's, see `batch` below):

0. `batch_plan(u)` -> (before, after): how many extra sampler batches update u takes from the stream
   besides its own, drawn just before and just after it (default (0, 0)). `DDPGAgent.batches` honours it:
   the item of update u holds its own batch under the plain keys and the extras stacked under
   `before/<key>` (nb,B,...) and `after/<key>` (na,B,...), every batch from the next shard in turn, as
   the official agents draw them one after another from their loader (BeCL: its first two contrastive
   batches before; APS when fine-tuning: the regression batches after).
1. `prepare_update(batch, agent)`: any change of the method's state from data (nothing by default; APS
   fine-tuning solves its task by least squares here).
2. `losses(batch)` -> (losses {group: 0-d loss}, metrics, reward_before): the method's own losses, each
   stepped by the Adam of its group in `groups()` (`{group: (submodule names, lr)}`). Called in
   pre-training, and in fine-tuning only where `train_in_finetune` (the official PEAC keeps training its
   discriminator there, unused; the curiosity and skill baselines stop). It runs once per batch of
   `loss_batches(batch)` (default: the update's batch alone; BeCL: three contrastive batches, the update's
   last), each round stepped before the next is computed. A method whose official code computes the
   intrinsic reward BEFORE its module's step (PEAC, SMM) returns it as `reward_before` (B,) from the same
   forward pass (the numbers are those of a separate no-grad pass on the same parameters).
3. `intrinsic_reward(batch)` -> ((B,) reward, metrics): called after the method's steps when
   `reward_before` is None (ICM, RND, DIAYN, APS, CIC, BeCL, ... compute their reward after their step).
   Pre-training only: fine-tuning and `train` use the replay's n-step extrinsic reward for every method.
   `after_update()` runs once the update's losses were all finite (commits running statistics).
4. Inputs of the actor and critic: `cat(obs, meta)` where `meta_dim` > 0 (a skill); `policy_inputs`
   gives the meta when acting and what replay must store (`replay_spec`), `batch_meta(batch)` the meta
   of a sampled batch. PEAC has none: its policy is Markovian on the state alone. Skill methods derive
   from `SkillState` below (the schedule, the replay key, the evaluation meta). `make_critic()`, where a
   method defines it, builds its own critic (and target) in place of `nets.Critic` (APS: successor
   features); it is called as critic(cat(obs, meta), action) -> (Q1, Q2) like the default.
5. The hand-over: `transfer_modules()` names the agent modules fine-tuning copies from a snapshot
   (default: the whole actor and the critic trunk, CEURL ddpg.py:199-204; the Q heads, the critic
   target and every method module stay fresh).
6. `history`: the (obs, action) pairs before o_t the sampler adds as his_obs (B,H,D) / his_action
   (B,H,A) (PEAC, DIAYN-Context: 10). It also moves the first sampled obs to index H (CEURL
   replay_buffer.py:159-160).

The batch (dreamer_peac/replay.py `Replay.sample_nstep`): obs (B,D) = o_t, action (B,A) = a_t, next_obs
(B,D) = o_{t+n}, discount (B,) = gamma^n (0 after a terminal state), reward (B,) the discounted n-step
extrinsic sum (absent in pre-training), embodiment_id (B,) the TRUE id (losses and rewards only, never a
network input), his_obs / his_action when history > 0, and the method's replay keys at o_t.
"""
from __future__ import annotations

from typing import Any, Dict, List, Optional, Tuple

import numpy as np
import torch
from torch import nn

Tensor = torch.Tensor


class StateMethod(nn.Module):
    """The base: plain DDPG on the extrinsic reward (no modules, no intrinsic reward)."""

    name = "ddpg"
    paper_name = "DDPG"
    group = "backbone"
    summary = "no pre-training; the extrinsic reward only"
    reference = "Lillicrap et al. 2016, Continuous control with deep reinforcement learning"
    pretrains = False
    train_in_finetune = False
    encoder_grad = False      # on DrQ: whether the method's losses also train the pixel encoder

    def __init__(self, cfg, obs_dim: int, act_dim: int, num_embodiments: int):
        super().__init__()
        self.cfg = cfg
        self.phase = cfg.phase
        self.obs_dim, self.act_dim, self.num_embodiments = obs_dim, act_dim, num_embodiments
        if self.phase == "pretrain" and not self.pretrains:
            raise ValueError(f"method {self.name!r} has no intrinsic reward and cannot run phase=pretrain")

    # 0: batches per update
    def batch_plan(self, update: int) -> Tuple[int, int]:
        """(before, after): the extra sampler batches update `update` takes besides its own (see 0)."""
        return 0, 0

    # 1-3: losses and rewards
    def prepare_update(self, batch: Dict[str, Tensor], agent) -> None:
        pass

    def groups(self) -> Dict[str, Tuple[List[str], float]]:
        return {}

    def loss_batches(self, batch: Dict[str, Tensor]) -> List[Dict[str, Tensor]]:
        """The batches `losses` runs on, one optimiser round each, in order (see 2)."""
        return [batch]

    def losses(self, batch: Dict[str, Tensor]) -> Tuple[Dict[str, Tensor], Dict[str, Tensor], Optional[Tensor]]:
        return {}, {}, None

    def intrinsic_reward(self, batch: Dict[str, Tensor]) -> Tuple[Tensor, Dict[str, Tensor]]:
        raise NotImplementedError(f"method {self.name!r} defines no intrinsic reward")

    def after_update(self) -> None:
        pass

    @property
    def trains_now(self) -> bool:
        return self.phase == "pretrain" or self.train_in_finetune

    # 4: actor / critic inputs
    meta_dim = 0

    def init_policy_state(self, batch_size: int, device) -> Any:
        return None

    def policy_inputs(self, obs: Dict[str, Tensor], state: Any, mode: str
                      ) -> Tuple[Optional[Tensor], Dict[str, Tensor], Any]:
        """-> (meta (B,meta_dim) or None, replay outputs {key: (B, ...)}, new state)."""
        return None, {}, state

    def new_eval_call(self, device) -> None:
        """A new evaluation call begins (the agent calls it at the first eval episode after any update or
        load): a skill method draws the one meta its episodes share."""

    def batch_meta(self, batch: Dict[str, Tensor]) -> Optional[Tensor]:
        return None

    @property
    def replay_spec(self) -> Dict[str, Tuple[tuple, Any]]:
        return {}

    # 5-6: hand-over and history
    def transfer_modules(self) -> List[str]:
        names = ["actor"]
        if self.cfg.ddpg.init_critic:
            names.append("critic.trunk")
        return names

    @property
    def history(self) -> int:
        return 0


class SkillState(StateMethod):
    """A skill (meta) method: the actor and the critic take cat(obs, meta), meta (B,K) from the policy state.

    The schedule is the official loops' (CEURL pretrain.py:163-234, finetune.py:255-327): at every episode
    start the meta is `draw_meta` (the official `init_meta`), and before every action where the episode's
    step count is a multiple of `skill_every` (> 0) it is drawn again (`update_meta`; the official counts
    global steps, the same with its 1000-step episodes, as 1000 is a multiple of 5 and 50). SMM keeps its
    meta for the episode (skill_every 0).

    The replay key `meta_key` (K,) float32 at o_t (ddpg.skill_record):
      official  the meta BEFORE this step's redraw, i.e. the one of the previous action, and at an episode
                start the one drawn at the reset: the official stores each time step with the meta that
                chose the action leading to it and samples the meta at o_t's index with the action after
                it (replay_buffer.py:162-166), so where a redraw falls at o_t the batch pairs a_t with the
                previous meta (1 in skill_every transitions; at an episode start the reset draw, which a
                redraw at step 0 replaces before it acts);
      acted     the meta that chose a_t.
    Evaluation (mode eval): one meta for every episode of an evaluation call, drawn by `new_eval_call`
    (finetune.py:151: one init_meta per eval call), never redrawn within it.
    Subclasses set `meta_dim` and `skill_every` in __init__ and define `draw_meta(n, device)`."""

    meta_key = "skill"
    skill_every = 0

    def draw_meta(self, n: int, device) -> Tensor:
        """(n, K): the official init_meta of this phase."""
        raise NotImplementedError

    def init_policy_state(self, batch_size: int, device):
        return dict(meta=torch.zeros(batch_size, self.meta_dim, device=device),
                    step=torch.zeros(batch_size, dtype=torch.long, device=device))

    def new_eval_call(self, device) -> None:
        self._eval_meta = self.draw_meta(1, device)

    def policy_inputs(self, obs, state, mode):
        first = obs["is_first"].bool()
        device = first.device
        if state is None:
            state = self.init_policy_state(first.shape[0], device)
        if mode == "eval":
            fixed = getattr(self, "_eval_meta", None)
            if fixed is None:
                self.new_eval_call(device)
                fixed = self._eval_meta
            meta = torch.where(first[:, None], fixed.to(device).expand_as(state["meta"]), state["meta"])
            return meta, {self.meta_key: meta}, dict(meta=meta, step=state["step"])
        step = torch.where(first, torch.zeros_like(state["step"]), state["step"])
        meta = state["meta"]
        if bool(first.any()):
            meta = torch.where(first[:, None], self.draw_meta(first.shape[0], device), meta)      # init_meta
        before = meta
        if self.skill_every > 0:
            due = step % self.skill_every == 0
            if bool(due.any()):
                meta = torch.where(due[:, None], self.draw_meta(first.shape[0], device), meta)   # update_meta
        record = before if self.cfg.ddpg.skill_record == "official" else meta
        return meta, {self.meta_key: record}, dict(meta=meta, step=step + 1)

    def batch_meta(self, batch):
        return batch[self.meta_key].float()

    @property
    def replay_spec(self):
        return {self.meta_key: ((self.meta_dim,), np.dtype(np.float32))}


def one_hot_skills(n: int, k: int, device) -> Tensor:
    """(n, k) uniform one-hot skills (the official init_meta of DIAYN, SMM, BeCL: np.random.choice)."""
    return torch.nn.functional.one_hot(torch.randint(k, (n,), device=device), k).float()

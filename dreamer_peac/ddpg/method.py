"""What a method adds to the state-based DDPG agent (dreamer_peac/ddpg/agent.py), and plain DDPG.

A method's maths lives once in dreamer_peac/methods/<name>.py; its DDPG adapter is a `StateMethod`
there (PEAC: `methods/peac.py` `PEACState`). The agent calls it at these points, in this order per update
(shape symbols: dreamer_peac/SHAPES.md; the batch is the n-step sampler's, see `batch` below):

1. `prepare_update(batch, agent)`: any change of the method's state from data (nothing by default).
2. `losses(batch)` -> (losses {group: 0-d loss}, metrics, reward_before): the method's own losses, each
   stepped by the Adam of its group in `groups()` (`{group: (submodule names, lr)}`). Called in
   pre-training, and in fine-tuning only where `train_in_finetune` (the official PEAC keeps training its
   discriminator there, unused; the curiosity baselines stop). A method whose official code computes
   the intrinsic reward BEFORE its module's step (PEAC, SMM) returns it as `reward_before` (B,) from the
   same forward pass (the numbers are those of a separate no-grad pass on the same parameters).
3. `intrinsic_reward(batch)` -> ((B,) reward, metrics): called after the method's step when
   `reward_before` is None (ICM, RND, ... compute their reward after their step). Pre-training only:
   fine-tuning and `train` use the replay's n-step extrinsic reward for every method.
4. Inputs of the actor and critic: `cat(obs, meta)` where `meta_dim` > 0 (a skill); `policy_inputs`
   gives the meta when acting and what replay must store (`replay_spec`), `batch_meta(batch)` the meta
   of a sampled batch. PEAC has none: its policy is Markovian on the state alone.
5. The hand-over: `transfer_modules()` names the agent modules fine-tuning copies from a snapshot
   (default: the whole actor and the critic trunk, CEURL ddpg.py:199-204; the Q heads, the critic
   target and every method module stay fresh).
6. `history`: the (obs, action) pairs before o_t the sampler adds as his_obs (B,H,D) / his_action
   (B,H,A) (PEAC: 10). It also moves the first sampled obs to index H (CEURL replay_buffer.py:159-160).

The batch (dreamer_peac/replay.py `Replay.sample_nstep`): obs (B,D) = o_t, action (B,A) = a_t, next_obs
(B,D) = o_{t+n}, discount (B,) = gamma^n (0 after a terminal state), reward (B,) the discounted n-step
extrinsic sum (absent in pre-training), embodiment_id (B,) the TRUE id (losses and rewards only, never a
network input), his_obs / his_action when history > 0, and the method's replay keys at t.
"""
from __future__ import annotations

from typing import Any, Dict, List, Optional, Tuple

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

    def __init__(self, cfg, obs_dim: int, act_dim: int, num_embodiments: int):
        super().__init__()
        self.cfg = cfg
        self.phase = cfg.phase
        self.obs_dim, self.act_dim, self.num_embodiments = obs_dim, act_dim, num_embodiments
        if self.phase == "pretrain" and not self.pretrains:
            raise ValueError(f"method {self.name!r} has no intrinsic reward and cannot run phase=pretrain")

    # 1-3: losses and rewards
    def prepare_update(self, batch: Dict[str, Tensor], agent) -> None:
        pass

    def groups(self) -> Dict[str, Tuple[List[str], float]]:
        return {}

    def losses(self, batch: Dict[str, Tensor]) -> Tuple[Dict[str, Tensor], Dict[str, Tensor], Optional[Tensor]]:
        return {}, {}, None

    def intrinsic_reward(self, batch: Dict[str, Tensor]) -> Tuple[Tensor, Dict[str, Tensor]]:
        raise NotImplementedError(f"method {self.name!r} defines no intrinsic reward")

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

"""The common frame of the exploration baselines on the state-based DDPG backbone (ICM, RND, Disagreement,
ProtoRL, LBS and the LBS-Context ablation): not a method itself (it sets no `name`).

As the official DMC_state agents (CEURL agent/icm.py, rnd.py, disagreement.py, proto.py, lbs.py;
state-ddpg-facts.md section 5):
  * the method's networks are built in every phase, with hidden width ddpg.hidden (1024) and an Adam per
    optimiser group at ddpg.lr (1e-4);
  * they train only while reward-free (`if self.reward_free:` around the module update), so fine-tuning is
    plain DDPG on the extrinsic n-step reward and the modules stay as built (or as copied, ProtoRL);
  * the intrinsic reward is computed under no_grad AFTER the module's step on the same batch, and it is a
    single value per sampled transition: the n-step sampler's next_obs is o_{t+3} and the reward replaces
    the n-step extrinsic sum, with the gamma^3 bootstrap kept (facts 1.3, quirk 8);
  * the hand-over copies the whole actor and the critic trunk (the StateMethod default), except ProtoRL.
Shapes: B batch, D state dims, A action dims, U = ddpg.hidden (dreamer_peac/SHAPES.md).
"""
from __future__ import annotations

from ..backbones.ddpg.method import StateMethod


class ExplorationState(StateMethod):
    group = "exploration"
    pretrains = True
    train_in_finetune = False

    @property
    def width(self) -> int:
        """U: the hidden width of the method's networks (the official hidden_dim)."""
        return self.cfg.ddpg.hidden

    def lr(self) -> float:
        return self.cfg.ddpg.lr

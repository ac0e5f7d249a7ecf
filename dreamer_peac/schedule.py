"""When a run acts at random and when it updates (`Cadence`): the schedule of the one training loop
(trainer.py), in a module of its own so that a method adapter that follows the schedule (APS's
least-squares step) reads it without importing the loop."""
from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class Cadence:
    """When a run acts at random and when it updates, in agent steps t: the env steps taken before the step
    being sent (the official loops' global_step, which grows by one after each env step). At step t the
    policy acts (uniformly at random while t is below the random steps), then the updates due at t run, then
    the env steps; an episode that ended at the step before is in the replay by then.

    backbone=ddpg|drq (a registry row with step_schedule), in agent steps (CEURL DMC_state pretrain.py:225 / finetune.py:319, RL-ViGen
    train.py:248, and their agents' update(step): `step % update_every_steps`): one update at every
    t >= seed with t % every == 0, seed = train.seed_frames // action repeat (utils.Until(num_seed_frames,
    action_repeat)), every = train.train_every agent steps (update_every_steps); random actions while
    t < train.random_frames agent steps (RL-ViGen num_expl_steps); the seed steps act in
    train.seed_actions' mode.
    backbone=dreamer, in frames f = t * action repeat (DMC_image dreamer_pretrain.py:255-257,
    dreamer_finetune.py:310-312,394-396):
    one update at f = seed_frames and one per train.train_every frames after it, so (f - seed_frames) //
    train_every + 1 by step t; with seed_frames a multiple of train_every (the paper's 4000 and 10) these
    are the official t >= seed_frames // repeat with t % (train_every // repeat) == 0. Random actions while
    f < random_frames, the seed mode while f < seed_frames."""
    action_repeat: int
    in_steps: bool       # True: seed, random and every are agent steps (the model-free rule)
    seed: int
    random: int
    every: int

    def updates_due(self, t: int) -> int:
        """Updates the schedule has asked for once step t's updates have run (those of steps 0 .. t)."""
        if self.in_steps:
            return 0 if t < self.seed else t // self.every - (self.seed - 1) // self.every
        f = t * self.action_repeat
        return 0 if f < self.seed else (f - self.seed) // self.every + 1

    def update_step(self, u: int) -> int:
        """The agent step of update u (0-based)."""
        if self.in_steps:
            return -(-self.seed // self.every) * self.every + u * self.every
        return -(-(self.seed + u * self.every) // self.action_repeat)

    def mode(self, t: int, seed_mode: str) -> str:
        """The policy mode at step t: "random", the seed mode (no update yet), or "explore"."""
        x = t if self.in_steps else t * self.action_repeat
        return "random" if x < self.random else seed_mode if x < self.seed else "explore"


def make_cadence(cfg, in_steps: bool) -> Cadence:
    """A config's `Cadence`: in agent steps (in_steps, the model-free backbones: train.random_frames and
    train.train_every count agent steps, train.seed_frames converts from frames) or in frames (the Dreamer)."""
    t, repeat = cfg.train, cfg.env.action_repeat
    if in_steps:
        return Cadence(repeat, True, t.seed_frames // repeat, t.random_frames, t.train_every)
    return Cadence(repeat, False, t.seed_frames, t.random_frames, t.train_every)

"""The PPO backbone's settings (`ppo.*`), a dataclass in the style of config.py's DDPGConfig / DrQConfig.

Defaults: the paper's Isaac Gym table (PEAC, Appendix, "Details of hyper-parameters used for Isaacgym":
clip 0.2, GAE lambda 0.95, learning rate 1e-4, gamma 0.99, minimum policy std 0.2, 4096 envs, 24 steps
per env per iteration, 5 epochs, 4 mini-batches); every setting the table leaves out is the reference's
rsl_rl fork (github:ZiwenZhuang/parkour at 96317ac, rsl_rl/rsl_rl/algorithms/ppo.py and the A1 configs
legged_gym/legged_gym/envs/{base/legged_robot_config.py, a1/a1_field_config.py, a1/a1_jump_config.py}).
Where the table and the fork differ, the table is the default and the fork an option:

    lr 1e-4, schedule fixed        the table      | ppo.lr=1e-3 ppo.schedule=adaptive: the fork
    min_std 0.2                    the table      | the fork's skills (climb, leap, crawl, tilt) also
                                                    0.2; its run task 1e-12 (ppo.min_std=1e-12)
    entropy_coef 0.01              the fork's run (and base A1) value; its skills 0.0

Pure Python (no torch), so config.py can import it.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import List

SCHEDULES = ("fixed", "adaptive")
ACTIVATIONS = ("elu", "selu", "relu", "lrelu", "tanh", "sigmoid")
MU_ACTIVATIONS = ("", "tanh")
TIMEOUT_BOOTSTRAP = ("current", "successor")
INTRINSIC_MODES = ("replace", "add")


@dataclass
class PPOConfig:
    """backbone=ppo: PPO from states over N batched envs (issue 30, section "The backbone")."""
    # rollout
    num_envs: int = 4096             # the table's 4096 parallel envs (configs/ppo/preset/cpu.yaml: fewer)
    steps_per_env: int = 24          # transitions per env per iteration (table; legged_robot_config.py:238)
    # update
    epochs: int = 5                  # num_learning_epochs (table; legged_robot_config.py:225)
    mini_batches: int = 4            # num_mini_batches (table; :226); num_envs * steps_per_env must divide
    clip: float = 0.2                # surrogate clip, also the value clip (table; ppo.py:194,200)
    clipped_value_loss: bool = True  # use_clipped_value_loss (legged_robot_config.py:222)
    value_coef: float = 1.0          # value_loss_coef (:221)
    entropy_coef: float = 0.01       # A1RoughCfgPPO / A1FieldCfgPPO (run); skills 0.0 (a1_jump_config.py:101)
    gamma: float = 0.99              # table; legged_robot_config.py:229
    lam: float = 0.95                # table; :230
    lr: float = 1e-4                 # the table's; the fork's 1e-3 (legged_robot_config.py:227)
    schedule: str = "fixed"          # fixed (the table's fixed lr) | adaptive (the fork's KL rule, ppo.py:176-188)
    desired_kl: float = 0.01         # the adaptive rule's target (legged_robot_config.py:231)
    max_grad_norm: float = 1.0       # one global grad-norm clip over actor, critic and std (ppo.py:150)
    # policy
    actor_hidden: List[int] = field(default_factory=lambda: [512, 256, 128])   # legged_robot_config.py:211
    critic_hidden: List[int] = field(default_factory=lambda: [512, 256, 128])  # :212
    activation: str = "elu"          # :213
    mu_activation: str = "tanh"      # the A1 configs' tanh on the action mean (a1_field_config.py:278);
                                     # "" = a linear mean (the base ActorCritic default)
    init_std: float = 1.0            # init_noise_std: std is a parameter, not log-std (actor_critic.py:88)
    min_std: float = 0.2             # the table's minimum std; the std parameter is clamped to it after
                                     # each update (ppo.py:159-160, actor_critic.py:141-143)
    # returns
    timeout_bootstrap: str = "current"   # on a time-out the reward gets + gamma * V: "current" = V(s_t),
                                         # the value the fork stored when acting (ppo.py:115-116), since
                                         # its envs reset in place and never return s_{t+1}; "successor" =
                                         # V of the truncated successor s_{t+1}, where the env returns it
    # the method hook (backbones/ppo/hook.py): how a method's per-step intrinsic reward enters GAE
    intrinsic_mode: str = "replace"  # replace: r = scale * r_int (reward-free pre-training) | add: r = r_ext
                                     # + scale * r_int (rsl-rl-lib's RND extension adds, extensions/rnd.py)
    intrinsic_scale: float = 1.0
    # the batched env (envs/a1_batch.py A1BatchEnv; backbones/ppo/vec_env.py builds it from a config)
    obs: str = "proprio"             # proprio: the reference's 48 proprioceptive values | oracle: + its
                                     # simulator-only parts (81)
    reward: str = "reference"        # reference: the reference's terms x scale x dt | shaped: the gymnasium env's
    domain_rand: bool = True         # friction, added mass, CoM, motor strength (the reference's ranges)
    terrain_levels: int = 20         # the reference's grid of difficulty levels x tracks (terrain rows x cols)
    terrain_tracks: int = 50
    nthread: int = 0                 # physics threads of mujoco.rollout; 0 = the CPU count
    eval_steps: int = 0              # evaluation episode length in control steps; 0 = env.episode_frames
    # the methods on PPO (dreamer_peac/methods/*.py, their PPO adapters); the paper gives their sizes for
    # PEAC alone
    method_hidden: int = 256         # ICM / RND / LBS width (not in the paper: the policy's first width / 2)
    method_lr: float = 1e-4          # their Adam and the discriminator's (the paper's PPO learning rate)
    method_epochs: int = 1           # passes of a method's own update over each rollout
    peac_history: int = 24           # the paper: the last 24 (state, action) pairs
    peac_hidden: int = 128           # the paper: GRU S + A -> 128

"""PPO from states over N batched envs (backbone=ppo), the paper's A1-disabled backbone (issue 30).

    config.py     PPOConfig, the ppo.* keys: the paper's Isaac Gym table, the rest as the reference's
                  rsl_rl fork (github:ZiwenZhuang/parkour at 96317ac); pure Python
    checks.py     its config checks (one-line problems: a rollout that does not divide into mini-batches, ...)
    nets.py       ActorCritic: separate ELU MLPs [512, 256, 128], tanh mean, std a parameter (init 1.0)
    storage.py    RolloutStorage: T x N steps, time-out bootstrap, GAE, normalised advantages, mini-batches,
                  the (s, a) history before each step
    hook.py       how a method's per-step intrinsic reward enters GAE (RolloutView, IntrinsicReward)
    algorithm.py  PPO: acting, returns, the clipped update with the fork's optional adaptive-KL lr; why it
                  is written here rather than taken from rsl-rl-lib (its docstring)

benchmarks/parity_ppo.py checks one update against the fork's rsl_rl/algorithms/ppo.py.
"""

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

Differences from the fork (github:ZiwenZhuang/parkour at 96317ac), each with its reason:
- the policy is the Markovian MLP ActorCritic; the fork's A1 tasks run ActorCriticRecurrent (a GRU-256 in
  actor and critic, a1_field_config.py:276-281): the paper says PEAC's PPO policy is Markovian;
- lr 1e-4 fixed by default (the paper's table); the fork's 1e-3 with the adaptive-KL rule is
  ppo.lr=1e-3 ppo.schedule=adaptive;
- min std 0.2 for every task (the paper's table); the fork's run task uses 1e-12 (a1_field_config.py:274);
- the mini-batch permutation and the action noise come from this core's own torch.Generators (the fork
  draws them from the global RNG), so a run is reproducible and resumable; on CPU with equal seeds the
  permutation is the fork's;
- the Gaussian is built with validate_args=False; the fork means to turn validation off too
  (`Normal.set_default_validate_args = False`, actor_critic.py:91) but that line only shadows the method,
  so its Normal still checks its arguments: the numbers are the same, only a bad std raises there;
- a non-finite loss raises NonFiniteLossError (contract.py) instead of stepping on;
- options the fork has not: ppo.timeout_bootstrap=successor (bootstrap V of the truncated successor
  where the env returns it), and the method hook (hook.py) with the (s, a) history before each step.
"""

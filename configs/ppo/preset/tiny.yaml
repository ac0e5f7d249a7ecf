# Test-sized PPO (tests/): 8 envs x 24 steps in 4 mini-batches of 48, widths [32, 32]; not for results.
ppo:
  num_envs: 8
  actor_hidden: [32, 32]
  critic_hidden: [32, 32]

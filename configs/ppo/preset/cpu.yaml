# A CPU-sized PPO: the same algorithm, networks and schedule as `paper` over 256 envs (6,144 samples per
# iteration in 4 mini-batches of 1,536), so that the env, not the update, sets an iteration's time on a
# few cores.
ppo:
  num_envs: 256
  actor_hidden: [512, 256, 128]
  critic_hidden: [512, 256, 128]

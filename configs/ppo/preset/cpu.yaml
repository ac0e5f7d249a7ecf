# A CPU-sized PPO: the same algorithm, networks and schedule as `paper` over 256 envs (6,144 samples per
# iteration in 4 mini-batches of 1,536). One update (5 x 4 mini-batch steps) measured 4.7 s on one core of
# the 2-core development CPU (benchmarks/parity_ppo.py --size small, the same sizes); the paper's 4096 envs
# measured 54 to 92 s there over four runs (a shared machine).
ppo:
  num_envs: 256
  actor_hidden: [512, 256, 128]
  critic_hidden: [512, 256, 128]

# The paper's PPO sizes (Appendix, Isaac Gym table; the fork's networks, legged_robot_config.py:210-212):
# 4096 envs x 24 steps = 98,304 samples per iteration in 4 mini-batches of 24,576, MLPs [512, 256, 128].
ppo:
  num_envs: 4096
  actor_hidden: [512, 256, 128]
  critic_hidden: [512, 256, 128]

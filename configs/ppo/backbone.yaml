# backbone=ppo: PPO from proprioceptive states over N batched envs, the paper's A1-disabled backbone (issue 30;
# ../shared notes a1-ppo-facts.md section 3): the paper's Isaac Gym table (clip 0.2, lambda 0.95, lr 1e-4,
# gamma 0.99, min std 0.2, 4096 envs x 24 steps, 5 epochs x 4 mini-batches), the rest as the reference's
# rsl_rl fork (github:ZiwenZhuang/parkour at 96317ac). The ppo.* keys and their sources:
# dreamer_peac/backbones/ppo/config.py. Layered before the preset, the suite and the method; a key=value
# override wins over all. The fork's own learning rate: ppo.lr=1e-3 ppo.schedule=adaptive.
model: {obs: state}
env:
  suite: a1_disabled
  task: run
  action_repeat: 1                 # the policy at 50 Hz: 4 physics steps of 5 ms per control step, in the env
  episode_frames: 1000             # 20 s episodes (legged_robot_config.py:42), time-outs bootstrapped
train:
  seed_frames: 0                   # on-policy: every iteration learns from its own rollout
  random_frames: 0
ppo:
  steps_per_env: 24                # the table; legged_robot_config.py:238
  epochs: 5                        # the table; :225
  mini_batches: 4                  # the table; :226
  clip: 0.2                        # the table (surrogate and value clip); :223
  clipped_value_loss: true         # :222
  value_coef: 1.0                  # :221
  entropy_coef: 0.01               # a1_field_config.py:273 (run); the fork's skills use 0.0
  gamma: 0.99                      # the table; :229
  lam: 0.95                        # the table; :230
  lr: 1.0e-4                       # the table (the fork: 1e-3, :227)
  schedule: fixed                  # the table's fixed lr (the fork: adaptive, :228)
  desired_kl: 0.01                 # :231, read by schedule=adaptive
  max_grad_norm: 1.0               # :232; one global norm (ppo.py:150)
  activation: elu                  # :213
  mu_activation: tanh              # a1_field_config.py:278
  init_std: 1.0                    # :210
  min_std: 0.2                     # the table (the fork: 0.2 on skills, 1e-12 on run; a1_jump_config.py:102)
  timeout_bootstrap: current       # + gamma V(s_t) on a time-out, as the fork (ppo.py:115-116)
  intrinsic_mode: replace          # a method's reward replaces the extrinsic one in reward-free pre-training
  intrinsic_scale: 1.0

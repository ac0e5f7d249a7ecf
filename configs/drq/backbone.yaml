# backbone=drq: DrQ (SAC with random-shift augmentation) from 84x84 frames, 3 stacked, as RL-ViGen runs it
# on Robosuite (cfgs/drq_config.yaml, algos/drq.py; ../shared notes robosuite-drq-facts.md sections 1-2) with
# the paper's Robosuite table where the two differ (action repeat 1, Appendix "hyper-parameters used for
# Robosuite"). Layered before the preset, the suite and the method; a key=value override wins over all.
model: {obs: pixels}
env:
  suite: robosuite_lift
  task: lift
  image_size: 84                   # robo_config.yaml:2-3 (the Dreamer's Robosuite runs keep 64)
  action_repeat: 1                 # the paper's table (RL-ViGen's cfg says 2)
  episode_frames: 500              # robosuite horizon 500 (robo_config.yaml:21)
  osc_frame: world                 # OSC_POSE deltas in the world frame, as robosuite 1.4 (osc.py:96-97)
  two_arm_layout: opposed          # TwoArmPegInHole: robosuite's single-arm-opposed default (two_arm_env.py:23-24)
ddpg:                              # the model-free family's shared keys, at DrQ's values
  hidden: 1024                     # hidden_dim (drq_config.yaml:49)
  lr: 1.0e-4                       # all four Adams (drq_config.yaml:32)
  critic_tau: 0.01                 # critic_target_tau, after every update (drq_config.yaml:45)
  nstep: 1                         # drq_config.yaml:21; the paper's table
  discount: 0.99                   # drq_config.yaml:10
  shards: 4                        # 4 replay loader workers, episodes split by index (replay_buffer.py:131-133,175)
  init_critic: true                # the hand-over copies the critic trunk (as CEURL init_from)
  history: 10                      # PEAC: 10 (feature, action) pairs (the paper's Robosuite PEAC table)
  context_hidden: 50               # PEAC: GRU(feature + |A| -> 50), MLP(50 -> N) (the same table)
train:
  seed_frames: 4000                # no updates before 4000 frames = 4000 steps at action repeat 1 (:12)
  random_frames: 2000              # uniform random actions for the first 2000 steps (num_expl_steps, :48)
  seed_actions: policy             # then the (fresh or pre-trained) stochastic policy (drq.py:243-248)
  train_every: 2                   # one update every 2 steps (update_every_steps, :46)
  batch_size: 256                  # drq_config.yaml:22
  replay_capacity: 1000000         # :19-20 (the official splits it over 4 workers)
  eval_episodes: 10                # 10 episodes per evaluation (:15)
  eval_at_start: true              # RL-ViGen evaluates at step 0 (train.py:195-196, Every is true at 0)
method: {name: drq}                # plain DrQ unless method= names another

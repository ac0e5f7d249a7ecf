# backbone=ddpg: the state-based DMC schedule of the official code (CEURL DMC_state pretrain.yaml,
# finetune.yaml, configs/agent/ddpg.yaml; ../shared notes state-ddpg-facts.md sections 1.3-1.4).
# Layered before the preset, the suite and the method; a key=value override wins over all of them.
model: {obs: state}                # the flat state vector (walker 24 dims, quadruped 78)
env:
  action_repeat: 1                 # frames = agent steps = control steps (pretrain.yaml:12)
  episode_frames: 1000             # 1000-step episodes; the time limit is bootstrapped through
train:
  seed_frames: 4000                # no updates and uniform random actions for 4000 steps, also when
  seed_actions: random             #   fine-tuning a pre-trained actor (ddpg.py:230-231, finetune.py:88)
  train_every: 2                   # one update every 2 steps (ddpg.yaml:11)
  batch_size: 1024                 # transitions per update (ddpg.yaml:19)
  replay_capacity: 1000000         # pretrain.yaml:24 (the official splits it over 4 workers)
  eval_at_start: true              # fine-tuning evaluates at steps 0, 10k, ..., 100k: 11 points (finetune.py)
method: {name: ddpg}               # plain DDPG unless method= names another

# Plan2Explore (disagreement) on the Dreamer backbone (CEURL DMC_image/configs/agent/plan2explore.yaml)
method:
  name: plan2explore
  reward_norm: true           # plan2explore.yaml:8 momentum 0.95
  reward_norm_momentum: 0.95
  actor_ent: 0.0              # plan2explore.yaml:9
  p2e_models: 5               # agent/plan2explore.py:13 n_models=5

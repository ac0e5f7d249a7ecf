# ICM on the Dreamer backbone (CEURL DMC_image/configs/agent/icm_dreamer.yaml)
method:
  name: icm
  reward_norm: true           # icm_dreamer.yaml:8 reward_norm momentum 0.95
  reward_norm_momentum: 0.95
  actor_ent: 0.0              # icm_dreamer.yaml:9
  icm_scale: 1.0              # icm_dreamer.yaml:10

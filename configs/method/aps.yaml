# APS on the Dreamer backbone (CEURL DMC_image/configs/agent/aps_dreamer.yaml)
method:
  name: aps
  reward_norm: false          # aps_dreamer.yaml:9,12 momentum 1.0 ("important ... otherwise SF won't work")
  actor_ent: 0.0              # aps_dreamer.yaml:13 skill_actor_ent
  num_skills: 5               # aps_dreamer.yaml:15 skill_dim
  skill_every: 50             # aps_dreamer.yaml:16 update_skill_every_step
  skill_lr: 3.0e-4            # model_opt lr (the APS network's optimiser)
  knn_rms: true               # aps_dreamer.yaml:18
  knn_k: 12                   # aps_dreamer.yaml:19
  knn_avg: true               # aps_dreamer.yaml:20
  knn_clip: 1.0e-4            # aps_dreamer.yaml:21
  knn_log: true               # PBE apply_log default (utils.py:314)

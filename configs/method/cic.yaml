# CIC on the Dreamer backbone (CEURL DMC_image/configs/agent/cic_dreamer.yaml)
method:
  name: cic
  reward_norm: false          # cic_dreamer.yaml:9,12 momentum 1.0
  actor_ent: 0.0              # cic_dreamer.yaml:13 skill_actor_ent
  num_skills: 5               # cic_dreamer.yaml:15 skill_dim
  skill_every: 50             # cic_dreamer.yaml:16 update_skill_every_step
  skill_lr: 3.0e-4            # model_opt lr (the CIC networks' optimiser)
  knn_k: 16                   # cic_dreamer.yaml:22
  knn_rms: true               # cic_dreamer.yaml:23
  knn_avg: true               # cic_dreamer.yaml:24
  knn_clip: 5.0e-4            # cic_dreamer.yaml:25
  knn_log: true               # PBE apply_log default (utils.py:314)
  cic_temp: 0.5               # cic_dreamer.yaml:29 temp (project_skill: True, :28, is built in)

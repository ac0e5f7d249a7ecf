# CIC on the state-based DDPG backbone (CEURL DMC_state configs/agent/cic.yaml and cic.py APTArgs)
method:
  name: cic
  num_skills: 64              # cic.yaml skill_dim
  skill_every: 50             # cic.yaml update_skill_every_step
  cic_temp: 0.5               # cic.yaml temp (project_skill: true is built in)
  knn_k: 16                   # cic.py:75 APTArgs knn_k
  knn_avg: true               # APTArgs knn_avg
  knn_rms: true               # APTArgs rms
  knn_clip: 5.0e-4            # APTArgs knn_clip
  knn_log: true               # log(1 + r) (cic.py:103)
  cic_knn_norm: var           # the running variance as the normaliser (cic.py:92-99)

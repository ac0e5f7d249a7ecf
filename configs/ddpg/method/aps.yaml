# APS on the state-based DDPG backbone (CEURL DMC_state configs/agent/aps.yaml)
method:
  name: aps
  num_skills: 10              # aps.yaml sf_dim
  skill_every: 5              # aps.yaml update_task_every_step
  knn_k: 12                   # aps.yaml knn_k
  knn_avg: true               # aps.yaml knn_avg
  knn_rms: true               # aps.yaml knn_rms (distances / their running mean)
  knn_clip: 1.0e-4            # aps.yaml knn_clip
  knn_log: true               # PBE: log(1 + r) (utils.py:319)
  aps_init_steps: 4096        # aps.yaml num_init_steps
  aps_lstsq_rows: 4096        # aps.yaml lstsq_batch_size

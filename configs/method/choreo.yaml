# Choreographer on the Dreamer backbone (CEURL DMC_image/configs/agent/choreo.yaml)
method:
  name: choreo
  reward_norm: true           # choreo.yaml:10 explorer reward_norm momentum 0.95 (skill reward: none, :15)
  reward_norm_momentum: 0.95
  actor_ent: 0.0              # choreo.yaml:11,16 actor_ent / skill_actor_ent
  num_skills: 64              # choreo.yaml:14 skill_dim (codebook size)
  skill_every: 125            # choreo.yaml:23 update_skill_every_step (the random skill of fine-tuning's gate)
  choreo_code_dim: 16         # choreo.yaml:17
  choreo_resample_every: 200  # choreo.yaml:18-19 (code_resampling True)
  knn_rms: false              # choreo.yaml:27
  knn_k: 30                   # choreo.yaml:28
  knn_avg: true               # choreo.yaml:29
  knn_clip: 1.0e-4            # choreo.yaml:30
  knn_log: false              # agent/choreo.py:416 apply_log=False

# APT on the Dreamer backbone (CEURL DMC_image/configs/agent/apt_dreamer.yaml)
method:
  name: apt
  reward_norm: true           # apt_dreamer.yaml:8 momentum 0.95
  reward_norm_momentum: 0.95
  actor_ent: 0.0              # apt_dreamer.yaml:9
  knn_rms: false              # apt_dreamer.yaml:11
  knn_k: 12                   # apt_dreamer.yaml:12
  knn_avg: true               # apt_dreamer.yaml:13
  knn_clip: 0.0               # apt_dreamer.yaml:14
  knn_log: true               # agent/apt_dreamer.py:28 (PBE default apply_log=True)

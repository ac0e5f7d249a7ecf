# RND on the Dreamer backbone (CEURL DMC_image/configs/agent/rnd_dreamer.yaml)
method:
  name: rnd
  reward_norm: false          # rnd_dreamer.yaml:8 momentum 1.0 = no normalisation
  actor_ent: 0.0              # rnd_dreamer.yaml:9
  rnd_scale: 1.0              # rnd_dreamer.yaml:11
  rnd_rep_dim: 512            # rnd_dreamer.yaml:12

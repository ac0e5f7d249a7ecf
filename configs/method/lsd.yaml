# LSD on the Dreamer backbone (CEURL DMC_image/configs/agent/lsd.yaml)
method:
  name: lsd
  reward_norm: true           # lsd.yaml:14 skill_reward_norm momentum 0.95
  reward_norm_momentum: 0.95
  actor_ent: 0.1              # lsd.yaml:15 skill_actor_ent
  num_skills: 50              # lsd.yaml:16 skill_dim
  skill_every: 50             # lsd.yaml:12 update_skill_every_step
  skill_lr: 3.0e-4            # model_opt lr (the LSD network's optimiser)
  lsd_scale: 1.0              # lsd.yaml:11

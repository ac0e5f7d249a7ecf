# DIAYN on the state-based DDPG backbone (CEURL DMC_state configs/agent/diayn.yaml)
method:
  name: diayn
  num_skills: 16              # diayn.yaml skill_dim
  skill_every: 50             # diayn.yaml update_skill_every_step
  diayn_scale: 1.0            # diayn.yaml diayn_scale

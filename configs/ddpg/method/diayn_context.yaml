# DIAYN-Context on the state-based DDPG backbone (CEURL DMC_state configs/agent/diayn_context.yaml at 73a970f)
method:
  name: diayn_context
  num_skills: 16              # diayn_context.yaml skill_dim
  skill_every: 50             # diayn_context.yaml update_skill_every_step
ddpg:
  history: 10                 # diayn_context.yaml his_o_a

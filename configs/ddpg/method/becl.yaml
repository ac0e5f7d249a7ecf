# BeCL on the state-based DDPG backbone (CEURL DMC_state configs/agent/becl.yaml)
method:
  name: becl
  num_skills: 16              # becl.yaml skill_dim
  skill_every: 50             # becl.yaml update_skill_every_step
  becl_updates: 3             # becl.yaml contrastive_update_rate
  becl_temp: 0.5              # becl.yaml temperature
  becl_skill: -1              # becl.yaml skill (-1: one drawn when the fine-tuning agent is built)

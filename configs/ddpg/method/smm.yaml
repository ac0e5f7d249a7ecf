# SMM on the state-based DDPG backbone (CEURL DMC_state configs/agent/smm.yaml)
method:
  name: smm
  num_skills: 4               # smm.yaml z_dim
  smm_pred_lr: 1.0e-3         # smm.yaml sp_lr
  smm_vae_lr: 1.0e-2          # smm.yaml vae_lr
  smm_vae_beta: 0.5           # smm.yaml vae_beta
  smm_state_ent: 1.0          # smm.yaml state_ent_coef
  smm_latent_ent: 1.0         # smm.yaml latent_ent_coef
  smm_latent_cond_ent: 1.0    # smm.yaml latent_cond_ent_coef (-1.0: the SMM paper's sign)

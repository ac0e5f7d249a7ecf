# The paper's DrQ sizes (Appendix, Robosuite table; RL-ViGen drq_config.yaml): width 1024, feature 50,
# batch 256 (configs/drq/backbone.yaml).
ddpg: {hidden: 1024}
drq: {feature_dim: 50}
train: {batch_size: 256}

# The paper's state-based DDPG sizes (appendix "hyper-parameters used for state-based DMC"): the
# DDPGConfig defaults, width 1024, batch 1024 (configs/ddpg/backbone.yaml).
ddpg: {hidden: 1024}

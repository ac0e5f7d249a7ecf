"""DrQ from pixels (backbone=drq), the paper's Robosuite backbone: a SAC with random-shift augmentation.

    nets.py          the conv encoder, the random shift, the tanh-Gaussian actor (the double-Q critic is
                     the model-free family's `ddpg.nets.Critic` with an obs-only trunk)
    agent.py         DrQAgent: a DDPGAgent (same replay, n-step sampler, shards, method contract,
                     checkpoint and hand-over) with its own acting and update
    method_table.py  plain DrQ and the DDPG backbone's `StateMethod` adapters fed with encoder features:
                     PEAC, ICM, RND, LBS
    checks.py        its config checks (the ddpg.* and drq.* keys)
"""

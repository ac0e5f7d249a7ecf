"""The state-based DDPG backbone (backbone=ddpg): actor, double-Q critic, n-step targets.

    nets.py          Actor, Critic (two Q heads on one trunk), orthogonal init, the clipped-noise sample
    method.py        the contract a method fulfils on this backbone (StateMethod) and plain DDPG
    agent.py         DDPGAgent: acting, the update, the fine-tuning hand-over, state_dict
    method_table.py  the methods on DDPG (each a StateMethod, adapters in dreamer_peac/methods/<name>.py)
    checks.py        its config checks (the ddpg.* keys)

The replay is the one file-backed store of dreamer_peac/replay.py with its n-step sampler.
"""

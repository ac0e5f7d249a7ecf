"""The Dreamer backbone (backbone=dreamer, the default): DreamerV2 from pixels (or the state vector).

    nets/            encoder, decoder, RSSM, heads, distributions, StreamNorm (pure torch)
    world_model.py   WorldModel: the RSSM's observe / imagine, its heads and losses
    behavior.py      ActorCritic, lambda-returns, the imagination rollout
    agent.py         Agent: world model + method + behaviour; acting and the update
    method_table.py  the methods on the Dreamer (each a methods.base.Method)

The replay is dreamer_peac/replay.py with its window sampler.
"""

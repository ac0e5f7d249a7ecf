"""The methods of the PPO backbone: name -> class (each the PPO adapter of a method's maths in
dreamer_peac/methods/<name>.py: backbones/ppo/method.py RolloutMethod before its state-based adapter;
plain PPO is PlainPPO). A method runs on PPO by being listed here."""
from __future__ import annotations

from typing import Dict

from ...methods import icm, lbs, peac, rnd
from ..contract import make_method as _make
from ..contract import method_table
from .method import PlainPPO

METHODS: Dict[str, type] = method_table(
    PlainPPO,            # plain PPO on the extrinsic reward (the from-scratch run)
    peac.PEACPPO,
    icm.ICMPPO,
    rnd.RNDPPO,
    lbs.LBSPPO,
)


def make_method(cfg, obs_dim: int, act_dim: int, num_embodiments: int):
    """The configured method on PPO, reading the state vector (obs_dim)."""
    return _make(METHODS, cfg, obs_dim, act_dim, num_embodiments)

"""The methods of the DDPG backbone: name -> class (each a `StateMethod`, the DDPG adapter of the method's
maths in dreamer_peac/methods/<name>.py; plain DDPG is the base itself). A method runs on DDPG by being
listed here."""
from __future__ import annotations

from typing import Dict, Type

from ...methods import aps, becl, cic, diayn, disagreement, icm, lbs, peac, peac_diayn, peac_lbs, proto, rnd, smm
from ..contract import make_method as _make
from ..contract import method_table
from .method import StateMethod

METHODS: Dict[str, Type[StateMethod]] = method_table(
    StateMethod,                         # plain DDPG on the extrinsic reward
    peac.PEACState,
    diayn.DIAYNState,
    peac_diayn.DIAYNContextState,
    aps.APSState,
    cic.CICState,
    becl.BeCLState,
    smm.SMMState,
    lbs.LBSState,
    icm.ICMState,
    rnd.RNDState,
    disagreement.DisagreementState,
    proto.ProtoState,
    peac_lbs.LBSContextState,
)


def make_method(cfg, obs_dim: int, act_dim: int, num_embodiments: int) -> StateMethod:
    """The configured method on DDPG, reading the state vector (obs_dim)."""
    return _make(METHODS, cfg, obs_dim, act_dim, num_embodiments)

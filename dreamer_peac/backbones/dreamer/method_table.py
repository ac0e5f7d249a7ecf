"""The methods of the Dreamer backbone: name -> class (each a `methods.base.Method`, the Dreamer's adapter
of the method's maths in dreamer_peac/methods/<name>.py). A method runs on the Dreamer by being listed here."""
from __future__ import annotations

from typing import Dict, Type

from ...methods import aps, apt, choreo, cic, diayn, dreamer, icm, lbs, lsd, peac, peac_diayn, peac_lbs, plan2explore, rnd
from ...methods.base import Method
from ..contract import make_method as _make
from ..contract import method_table

METHODS: Dict[str, Type[Method]] = method_table(
    dreamer.Dreamer,
    peac.PEAC,
    lbs.LBS,
    peac_lbs.PEACLBS,
    peac_lbs.LBSContext,
    diayn.DIAYN,
    peac_diayn.PEACDIAYN,
    peac_diayn.DIAYNContext,
    icm.ICM,
    rnd.RND,
    plan2explore.Plan2Explore,
    apt.APT,
    aps.APS,
    cic.CIC,
    lsd.LSD,
    choreo.Choreographer,
)


def make_method(cfg, feat_dim: int, act_dim: int, num_embodiments: int) -> Method:
    """The configured method on the Dreamer, reading the world model's features (feat_dim)."""
    return _make(METHODS, cfg, feat_dim, act_dim, num_embodiments)

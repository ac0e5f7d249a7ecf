"""Method registry: METHODS (name -> class) and make_method. One Dreamer agent; methods plug into it
through the interface in base.py."""
from __future__ import annotations

from typing import Dict, Type

from . import dreamer, lbs, peac, peac_lbs
from . import diayn, peac_diayn
from .base import Method

# >>> skill-method engineer: import your modules above (e.g. `from . import diayn, peac_diayn`) and add
# >>> their classes to this list. No try/except: a broken import must fail loudly.
_CLASSES = [
    dreamer.Dreamer,
    peac.PEAC,
    lbs.LBS,
    peac_lbs.PEACLBS,
    peac_lbs.LBSContext,
    diayn.DIAYN,
    peac_diayn.PEACDIAYN,
    peac_diayn.DIAYNContext,
]

METHODS: Dict[str, Type[Method]] = {cls.name: cls for cls in _CLASSES}


def make_method(cfg, feat_dim: int, act_dim: int, num_embodiments: int) -> Method:
    name = cfg.method.name
    if name not in METHODS:
        raise ValueError(f"unknown method {name!r}; choices: {sorted(METHODS)}")
    return METHODS[name](cfg, feat_dim, act_dim, num_embodiments)

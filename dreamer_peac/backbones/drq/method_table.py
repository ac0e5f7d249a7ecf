"""The methods of the DrQ backbone: name -> class. Plain DrQ, and the DDPG backbone's `StateMethod` adapters
that also run on DrQ, where they read the encoder's features as their obs (obs_dim = the encoder's
feature size; `encoder_grad` says whether a method's loss trains the encoder too). A method runs on DrQ by
being listed here."""
from __future__ import annotations

from typing import Dict, Type

from ...methods import icm, lbs, peac, rnd
from ..contract import make_method as _make
from ..contract import method_table
from ..ddpg.method import StateMethod


class PlainDrQ(StateMethod):
    """Plain DrQ on the extrinsic reward (backbone=drq's from-scratch agent; no modules, no intrinsic reward)."""

    name = "drq"
    paper_name = "DrQ"
    reference = "Yarats et al. 2021, Image Augmentation Is All You Need (DrQ)"


METHODS: Dict[str, Type[StateMethod]] = method_table(
    PlainDrQ,
    peac.PEACState,
    lbs.LBSState,
    icm.ICMState,
    rnd.RNDState,
)


def make_method(cfg, feat_dim: int, act_dim: int, num_embodiments: int) -> StateMethod:
    """The configured method on DrQ, reading the encoder's features (feat_dim)."""
    return _make(METHODS, cfg, feat_dim, act_dim, num_embodiments)

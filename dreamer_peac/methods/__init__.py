"""Method registry: METHODS (name -> class) and make_method. One Dreamer agent; methods plug into it
through the interface in base.py."""
from __future__ import annotations

from typing import Dict, List, Type

from . import dreamer, lbs, peac, peac_lbs
from . import diayn, peac_diayn
from . import apt, icm, plan2explore, rnd   # baselines (issue 11)
from . import aps, choreo, cic, lsd
from . import becl, smm   # state-based DDPG only (their StateMethods register themselves)
from . import disagreement, proto   # exploration baselines on backbone=ddpg only (ICM, RND, LBS adapters: in their files)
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
    icm.ICM,
    rnd.RND,
    plan2explore.Plan2Explore,
    apt.APT,
    aps.APS,
    cic.CIC,
    lsd.LSD,
    choreo.Choreographer,
]

METHODS: Dict[str, Type[Method]] = {cls.name: cls for cls in _CLASSES}


_PEAC_REF = "Ying et al. 2024, PEAC: Unsupervised Pre-training for Cross-Embodiment RL (NeurIPS)"

# paper name, group and reference of the methods that do not carry them as class attributes
# (`paper_name`, `group`, `reference`, `summary`; the baselines do)
_DESCRIPTIONS = {
    "dreamer": ("DreamerV2", "backbone", "Hafner et al. 2021, Mastering Atari with Discrete World Models",
                "no pre-training; the extrinsic reward only"),
    "peac": ("PEAC", "PEAC", _PEAC_REF, "cross-embodiment reward R_CE alone"),
    "lbs": ("LBS", "exploration", "Mazzaglia et al. 2022, Curiosity-Driven Exploration via Latent Bayesian Surprise",
            "predicted KL(posterior || prior) of the world model"),
    "peac_lbs": ("PEAC-LBS", "PEAC", _PEAC_REF, "R_CE + LBS, embodiment context"),
    "lbs_context": ("LBS-Context", "ablation", _PEAC_REF + ", appendix",
                    "LBS with the embodiment context, no R_CE"),
    "diayn": ("DIAYN", "skill", "Eysenbach et al. 2018, Diversity is All You Need",
              "skill discriminator reward log q(z|s) - log p(z)"),
    "peac_diayn": ("PEAC-DIAYN", "PEAC", _PEAC_REF, "R_CE + DIAYN, embodiment context"),
    "diayn_context": ("DIAYN-Context", "ablation", _PEAC_REF + ", appendix",
                      "DIAYN with the embodiment context, no R_CE"),
}


def describe(cls: Type[Method]) -> Dict[str, str]:
    """{name, paper_name, group, reference, summary} of a method class."""
    paper, group, ref, summary = _DESCRIPTIONS.get(cls.name, (cls.name, "?", "", ""))
    return dict(name=cls.name, paper_name=getattr(cls, "paper_name", paper), group=getattr(cls, "group", group),
                reference=getattr(cls, "reference", ref), summary=getattr(cls, "summary", summary))


def describe_methods() -> List[str]:
    """One line per registered method (on any backbone): name, paper name, group, the backbones it runs
    on, what it is, and its reference."""
    from ..backbones import BACKBONES, methods_of

    classes: Dict[str, Type] = {}
    for backbone in BACKBONES:
        for name, cls in methods_of(backbone).items():
            classes.setdefault(name, cls)
    rows = [dict(describe(cls), backbones=",".join(b for b in BACKBONES if cls.name in methods_of(b)))
            for cls in classes.values()]
    w = {k: max(len(r[k]) for r in rows) for k in ("name", "paper_name", "group", "backbones")}
    return [f"{r['name']:<{w['name']}}  {r['paper_name']:<{w['paper_name']}}  {r['group']:<{w['group']}}  "
            f"{r['backbones']:<{w['backbones']}}  {r['summary']} ({r['reference']})" for r in rows]


def make_method(cfg, feat_dim: int, act_dim: int, num_embodiments: int) -> Method:
    name = cfg.method.name
    if name not in METHODS:
        raise ValueError(f"unknown method {name!r}; choices: {sorted(METHODS)}")
    return METHODS[name](cfg, feat_dim, act_dim, num_embodiments)

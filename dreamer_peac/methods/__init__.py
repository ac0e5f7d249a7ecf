"""Each method's maths, once: dreamer_peac/methods/<name>.py, with one small adapter per backbone that runs
it (the Dreamer's: a `base.Method` subclass; DDPG's and DrQ's: a `backbones.ddpg.method.StateMethod`
subclass, e.g. PEAC's `PEAC` and `PEACState` in peac.py). A method runs on a backbone by being listed in
that backbone's table, backbones/<backbone>/method_table.py; backbones/registry.py reads the tables.

This package imports none of its modules by itself, and nothing here imports a backbone's agent or the
registry. `describe` gives a method class's paper name, group, reference and summary.
"""
from __future__ import annotations

from typing import Dict, Type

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


def describe(cls: Type) -> Dict[str, str]:
    """{name, paper_name, group, reference, summary} of a method class."""
    paper, group, ref, summary = _DESCRIPTIONS.get(cls.name, (cls.name, "?", "", ""))
    return dict(name=cls.name, paper_name=getattr(cls, "paper_name", paper), group=getattr(cls, "group", group),
                reference=getattr(cls, "reference", ref), summary=getattr(cls, "summary", summary))

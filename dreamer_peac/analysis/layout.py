"""The paper's table layout, as data: method groups and order, display names, column (suite, task) order.

Method rows (the image-based DMC tables of the paper: `table_dmc_pix` and the aggregate table
`table_dmc_image_rliable` in the appendix of /work/shared/paper/peac-neurips2024.tex, and the main
text's generalisation table) come in two groups, skill discovery first, then exploration, split by a
rule:

    skill discovery: DIAYN, APS, LSD, CIC, PEAC-DIAYN
    exploration:     ICM, RND, Plan2Explore, APT, LBS, Choreographer, PEAC-LBS

The paper places Choreographer with the exploration methods (its caption: it "utilizes both exploration
and skill-discovery techniques"). Rows the comparison tables do not have are placed as follows:
  * the context ablations go just before the PEAC method they ablate, as in the ablation table
    `table_app_abla_context_image` (DIAYN, DIAYN-Context, PEAC-DIAYN / LBS, LBS-Context, PEAC-LBS);
  * PEAC (R_CE alone) closes the exploration group, after the exploration baselines, as PEAC does in
    the Robosuite table (ICM, RND, LBS, PEAC);
  * Dreamer (no pre-training) is in an "Other" group, and so is every method not listed here: they
    come last, sorted by name, never dropped.

A method class may carry a `paper_name` attribute (defined on the class itself, not inherited): it then
names the method's row. Otherwise the name in PAPER_LAYOUT is used, and a method listed nowhere shows
its registry name.

A table row is an *arm*: (method, protocol variant). Runs of different `protocol.variant` never share a
row (see runs.VARIANTS).

Runs of another backbone carry it in the variant (`ddpg/official`, runs.variant_label) and follow that
backbone's layout, after the Dreamer's rows. The state-based DDPG rows are the paper's state tables
(`table_dmc_state`, `table_dmc_state_eval`, `table_dmc_state_rliable`): ICM, RND, Disagreement, ProtoRL,
LBS, DIAYN, SMM, APS, CIC, BeCL, PEAC; the context ablations (`table_app_abla_context_state`) form their
own group below them, and plain DDPG (no pre-training) comes last. The DrQ rows (pixels; the paper's
Robosuite backbone) are the paper's Robosuite tables (`table_app_robosuite`, `table_robosuite_isaacgym`):
ICM, RND, LBS, PEAC, and plain DrQ (no pre-training) last; robosuite_table.py writes their per-arm table.
The PPO rows (states, batched A1 envs) are the paper's A1-disabled (Isaac Gym) table: ICM, RND, LBS, PEAC,
then plain PPO; a1_table.py writes it, labelled as MuJoCo numbers.
"""
from __future__ import annotations

import functools
from typing import Dict, Tuple

from ..backbones import registry
from .runs import VARIANTS

SKILL, EXPLORATION, OTHER = "Skill discovery", "Exploration", "Other"

# (group, ((registry name, paper name), ...)) in the paper's order. The one place the order lives.
PAPER_LAYOUT: Tuple[Tuple[str, Tuple[Tuple[str, str], ...]], ...] = (
    (SKILL, (("diayn", "DIAYN"), ("aps", "APS"), ("lsd", "LSD"), ("cic", "CIC"),
             ("diayn_context", "DIAYN-Context"), ("peac_diayn", "PEAC-DIAYN"))),
    (EXPLORATION, (("icm", "ICM"), ("rnd", "RND"), ("plan2explore", "Plan2Explore"), ("apt", "APT"),
                   ("lbs", "LBS"), ("choreo", "Choreographer"), ("choreographer", "Choreographer"),
                   ("lbs_context", "LBS-Context"), ("peac_lbs", "PEAC-LBS"), ("peac", "PEAC"))),
    (OTHER, (("dreamer", "DreamerV2"),)),
)
STATE, ABLATION, ROBOSUITE = "State-based DMC", "Context ablation", "Robosuite"
A1 = "A1-disabled (MuJoCo)"   # the paper's table is Isaac Gym; these rows are MuJoCo runs (a1_table.py)
# the state-based DDPG tables and the DrQ Robosuite tables, in the paper's row order: data about the paper's
# tables, keyed by the backbone whose runs fill them (the one place analysis/ names a backbone)
BACKBONE_LAYOUTS: Dict[str, Tuple] = {
    "ddpg": (
        (STATE, (("icm", "ICM"), ("rnd", "RND"), ("disagreement", "Disagreement"), ("proto", "ProtoRL"),
                 ("lbs", "LBS"), ("diayn", "DIAYN"), ("smm", "SMM"), ("aps", "APS"), ("cic", "CIC"),
                 ("becl", "BeCL"), ("peac", "PEAC"))),
        (ABLATION, (("lbs_context", "LBS-Context"), ("diayn_context", "DIAYN-Context"))),
        (OTHER, (("ddpg", "DDPG"),)),
    ),
    "drq": (
        (ROBOSUITE, (("icm", "ICM"), ("rnd", "RND"), ("lbs", "LBS"), ("peac", "PEAC"))),
        (OTHER, (("drq", "DrQ"),)),
    ),
    "ppo": (
        (A1, (("icm", "ICM"), ("rnd", "RND"), ("lbs", "LBS"), ("peac", "PEAC"))),
        (OTHER, (("ppo", "PPO"),)),
    ),
}
_POSITION: Dict[str, Tuple[int, int]] = {m: (gi, mi) for gi, (_, ms) in enumerate(PAPER_LAYOUT)
                                         for mi, (m, _) in enumerate(ms)}
_TABLE_NAME: Dict[str, str] = {m: name for _, ms in PAPER_LAYOUT for m, name in ms}
for _layout in BACKBONE_LAYOUTS.values():
    for _, _ms in _layout:
        for _m, _name in _ms:
            _TABLE_NAME.setdefault(_m, _name)
# the backbone of the paper's Robosuite tables (robosuite_table.py)
ROBOSUITE_BACKBONE = next(b for b, groups in BACKBONE_LAYOUTS.items() if any(g == ROBOSUITE for g, _ in groups))
# the backbone of the paper's A1-disabled table (a1_table.py)
A1_BACKBONE = next(b for b, groups in BACKBONE_LAYOUTS.items() if any(g == A1 for g, _ in groups))


def _backbone_order() -> Tuple[str, ...]:
    """The default backbone's rows first, then the paper's other tables, then any other registered backbone."""
    first = (registry.DEFAULT,) + tuple(BACKBONE_LAYOUTS)
    return first + tuple(b for b in registry.names() if b not in first)


def arm_backbone(arm: Tuple[str, str]) -> str:
    """The backbone of an arm: the prefix of its variant label (`ddpg/official`), else the Dreamer."""
    variant = arm[1]
    return variant.split("/", 1)[0] if "/" in variant else registry.DEFAULT


def _backbone_position(backbone: str, method: str) -> Tuple[int, int]:
    layout = BACKBONE_LAYOUTS[backbone]
    for gi, (_, ms) in enumerate(layout):
        for mi, (m, _) in enumerate(ms):
            if m == method:
                return gi, mi
    return len(layout) - 1, len(layout[-1][1])   # unknown: last group, after its rows

# Column order of the paper's detailed tables: walker-mass, quadruped-mass, quadruped-damping;
# stand, walk, run, flip / jump. Other suites and tasks follow, sorted by name.
SUITE_ORDER = ("walker_mass", "quadruped_mass", "quadruped_damping")
TASK_ORDER = ("stand", "walk", "run", "flip", "jump")


@functools.lru_cache(maxsize=1)
def _class_paper_names() -> Dict[str, str]:
    """{registry name: paper_name} of the method classes that define `paper_name` themselves."""
    methods = registry.methods_of(registry.DEFAULT)
    return {name: cls.__dict__["paper_name"] for name, cls in methods.items() if "paper_name" in cls.__dict__}


def display_name(method: str) -> str:
    return _class_paper_names().get(method) or _TABLE_NAME.get(method, method)


def method_group(method: str) -> str:
    return PAPER_LAYOUT[_POSITION[method][0]][0] if method in _POSITION else OTHER


def method_sort_key(method: str) -> Tuple[int, int, str]:
    """Paper order; unknown methods after every known one, by name."""
    gi, mi = _POSITION.get(method, (len(PAPER_LAYOUT), 0))
    return (gi, mi, method)


def arm_sort_key(arm: Tuple[str, str]) -> Tuple:
    """(method, variant): the backbone (the Dreamer first), the method's paper position in that backbone's
    layout, then official, corrected, symmetric, unknown, others by name."""
    method, variant = arm
    backbone = arm_backbone(arm)
    base = variant.split("/", 1)[1] if "/" in variant else variant
    vi = VARIANTS.index(base) if base in VARIANTS else len(VARIANTS)
    order = _backbone_order()
    bi = order.index(backbone) if backbone in order else len(order)
    pos = (_backbone_position(backbone, method) + (method,) if backbone in BACKBONE_LAYOUTS
           else method_sort_key(method))
    return (bi, backbone) + pos + (vi, variant)


def sort_arms(arms) -> list:
    return sorted(set(arms), key=arm_sort_key)


def arm_group(arm: Tuple[str, str]) -> str:
    """The group heading of an arm's row. Unknown methods and Dreamer share the last group; another
    backbone's rows carry its name (`DDPG: State-based DMC`)."""
    backbone = arm_backbone(arm)
    if backbone in BACKBONE_LAYOUTS:
        layout = BACKBONE_LAYOUTS[backbone]
        return f"{backbone.upper()}: {layout[_backbone_position(backbone, arm[0])[0]][0]}"
    return method_group(arm[0])


def arm_label(arm: Tuple[str, str]) -> str:
    """A one-line name of an arm for figures and warnings: 'PEAC-LBS [official]'."""
    return f"{display_name(arm[0])} [{arm[1]}]"


def task_sort_key(st: Tuple[str, str]):
    """The paper's column order: walker-mass, quadruped-mass, quadruped-damping; stand, walk, run, flip/jump."""
    s, t = st
    return (SUITE_ORDER.index(s) if s in SUITE_ORDER else len(SUITE_ORDER), s,
            TASK_ORDER.index(t) if t in TASK_ORDER else len(TASK_ORDER), t)


def task_label(suite: str, task: str) -> str:
    return f"{suite}/{task}"


def task_slug(suite: str, task: str) -> str:
    return f"{suite}__{task}".replace("/", "_").replace(" ", "_")


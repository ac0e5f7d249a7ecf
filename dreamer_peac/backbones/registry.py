"""The registry of backbones: the one table from a backbone's name to its agent, its methods, its config
folder and what it learns from, and the only place in the package that names a backbone.

    backbone  agent (backbones/<name>/agent.py)   learns from         methods (backbones/<name>/method_table.py)
    dreamer   Agent (DreamerV2)                   64x64 pixels        PEAC, LBS, DIAYN, their PEAC forms, baselines
              (or the state vector, model.obs=state)
    ddpg      DDPGAgent                           the state vector    PEAC, ten baselines, DDPG
    ppo       PPOAgent (on-policy: its own        the state vector    PEAC, ICM, RND, LBS, PPO
              batched A1 env, vector_env)
    drq       DrQAgent (a DDPGAgent: the model-   3 stacked 84x84     PEAC, ICM, RND, LBS, DrQ
              free family's replay sampler,       frames
              method contract, checkpoint and hand-over)

Code that needs a backbone's property asks here (`get(cfg.backbone).obs`, `make_agent`, `methods_of`,
`check_method`, `check_suite`, `is_default`) and never compares `cfg.backbone` with a name. The agent contract that
trainer.py, evaluate.py and checkpoint.py call is backbones/contract.py.

This module sits on top of the backbone folders: it imports each one inside the row's functions (only when
a run asks for it, so loading a config needs no torch), and no backbone folder imports it.

Adding a backbone: a folder backbones/<name>/ (agent.py fulfilling contract.Agent, method_table.py) and one
`register(Backbone(...))` row below. A backbone defined elsewhere (a test's toy) registers the same way.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Callable, Dict, List, Mapping, Optional, Tuple

DEFAULT = "dreamer"     # a config's backbone when none is given; its runs' names carry no backbone prefix


@dataclass(frozen=True)
class Backbone:
    """One row of the registry.

    name          the value of `backbone=`
    agent         factory (cfg, obs_spec, act_dim, num_embodiments, device) -> an agent (contract.Agent)
    methods       () -> {method name: class}: the backbone's method table
    obs           the model.obs values it learns from ("pixels", "state"); the first is its default. A suite
                  kind serves some of them (envs.registry.SuiteSpec.observations); `check_suite` refuses a
                  (backbone, suite) pair that shares none
    config_dir    its YAML presets: configs/<config_dir>/ holds backbone.yaml (its schedule), preset/ and
                  method/; "" = configs/ itself (preset/, method/: the default backbone's); None = none
                  (the dataclass defaults, the suite's presets and the overrides alone)
    compiles      whether train.compile applies (it compiles the Dreamer's update)
    reduced_precision  whether train.precision may be bf16 / fp16
    check_config  cfg -> None, or the message of the first of its own settings that is out of range
    summary       one line for `--list-methods` and docs
    step_schedule whether train.random_frames / train.train_every count agent steps (the official model-free
                  loops' num_expl_steps / update_every_steps) rather than frames (trainer.py Cadence)
    paper_seeds   {suite name or suite kind: (seed count, where the paper says it)}: the tables of the paper
                  this backbone reproduces, and so the default of a protocol grid's `seeds=` there
    vector_env    None (the trainer's env slots step one gymnasium env each), or, for an on-policy backbone
                  that steps N batched envs itself: (cfg, ids, reward_free, seed, num_envs=None,
                  random_start=True) -> a vector env (backbones/ppo/vec_env.py); trainer.OnPolicyRun drives it
    env_spec      with vector_env: cfg -> (obs_spec, act_dim) of that env, without building one
    """

    name: str
    agent: Callable[..., Any]
    methods: Callable[[], Mapping[str, type]]
    obs: Tuple[str, ...]
    config_dir: Optional[str] = None
    compiles: bool = False
    reduced_precision: bool = False
    check_config: Optional[Callable[[Any], Optional[str]]] = None
    summary: str = ""
    step_schedule: bool = False
    paper_seeds: Mapping[str, Tuple[int, str]] = field(default_factory=dict)
    vector_env: Optional[Callable[..., Any]] = None
    env_spec: Optional[Callable[[Any], Any]] = None


_ROWS: Dict[str, Backbone] = {}


def register(row: Backbone, replace: bool = False) -> Backbone:
    """Add a backbone (a name already taken is an error unless `replace`)."""
    if row.name in _ROWS and not replace:
        raise ValueError(f"backbone {row.name!r} is already registered")
    _ROWS[row.name] = row
    return row


def unregister(name: str) -> None:
    _ROWS.pop(name, None)


def names() -> Tuple[str, ...]:
    """Every registered backbone, in registration order (the default first)."""
    return tuple(_ROWS)


def get(name: str) -> Backbone:
    if name not in _ROWS:
        raise ValueError(f"unknown backbone {name!r}; choices: {list(_ROWS)}")
    return _ROWS[name]


def is_default(name: str) -> bool:
    """Whether runs of `name` are the default backbone's (their run and table names carry no prefix)."""
    return name == DEFAULT


def methods_of(backbone: str) -> Dict[str, type]:
    return dict(get(backbone).methods())


def backbones_of(method: str) -> List[str]:
    """The backbones a method name is registered on."""
    return [b for b in _ROWS if method in methods_of(b)]


def check_method(backbone: str, method: str) -> None:
    """ValueError naming the backbones that do run `method` when `backbone` does not."""
    if method in methods_of(backbone):
        return
    others = backbones_of(method)
    if others:
        raise ValueError(f"method {method!r} is not implemented on backbone={backbone}; it runs on "
                         f"backbone={'|'.join(others)} (methods on {backbone}: {sorted(methods_of(backbone))})")
    raise ValueError(f"unknown method {method!r} for backbone={backbone}; choices: {sorted(methods_of(backbone))}")


def backbones_for(suite) -> List[str]:
    """The backbones that learn from an observation the suite (an envs.registry.SuiteSpec) serves."""
    return [b for b, row in _ROWS.items() if set(row.obs) & set(suite.observations)]


def check_suite(backbone: str, obs: str, suite) -> None:
    """ValueError naming the backbones that do run `suite` when `backbone` learning from `obs` (model.obs)
    cannot: the backbone must accept `obs` and the suite's kind must serve it."""
    row = get(backbone)
    if obs in row.obs and obs in suite.observations:
        return
    runs = [f"backbone={b} (model.obs={'|'.join(o for o in _ROWS[b].obs if o in suite.observations)})"
            for b in backbones_for(suite)]
    raise ValueError(f"backbone={backbone} with model.obs={obs} cannot run suite {suite.name}: {suite.kind} suites "
                     f"serve model.obs={'|'.join(suite.observations)} only; {suite.name} runs on "
                     f"{', '.join(runs) or 'no backbone'}")


def __getattr__(name: str):
    """BACKBONES (the registered names) and OBSERVATIONS ({name: obs}), read from the rows when asked."""
    if name == "BACKBONES":
        return names()
    if name == "OBSERVATIONS":
        return {b: row.obs for b, row in _ROWS.items()}
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


def paper_seeds(backbone: str, suite) -> Tuple[List[int], str]:
    """(seeds, why): the default of `seeds=` for a protocol grid of `backbone` on `suite` (an
    envs.registry.SuiteSpec): the seed count of the paper's table for that pair, else one seed."""
    table = get(backbone).paper_seeds
    hit = table.get(suite.name) or table.get(suite.kind)
    if hit:
        return list(range(hit[0])), hit[1]
    return [0], f"the paper has no table of backbone={backbone} on {suite.name}: one seed"


def make_agent(cfg, obs_spec, act_dim: int, num_embodiments: int, device):
    check_method(cfg.backbone, cfg.method.name)
    return get(cfg.backbone).agent(cfg, obs_spec, act_dim, num_embodiments, device)


def describe_methods() -> List[str]:
    """One line per registered method (on any backbone): name, paper name, group, the backbones it runs
    on, what it is, and its reference."""
    from ..methods import describe

    classes: Dict[str, type] = {}
    for backbone in _ROWS:
        for name, cls in methods_of(backbone).items():
            classes.setdefault(name, cls)
    rows = [dict(describe(cls), backbones=",".join(b for b in _ROWS if cls.name in methods_of(b)))
            for cls in classes.values()]
    w = {k: max(len(r[k]) for r in rows) for k in ("name", "paper_name", "group", "backbones")}
    return [f"{r['name']:<{w['name']}}  {r['paper_name']:<{w['paper_name']}}  {r['group']:<{w['group']}}  "
            f"{r['backbones']:<{w['backbones']}}  {r['summary']} ({r['reference']})" for r in rows]


# ----------------------------------------------------------------------------------------------
# The rows. Each backbone's modules are imported inside its functions, when a run needs them.
# ----------------------------------------------------------------------------------------------
def _dreamer_agent(*args):
    from .dreamer.agent import Agent

    return Agent(*args)


def _dreamer_methods():
    from .dreamer.method_table import METHODS

    return METHODS


def _ddpg_agent(*args):
    from .ddpg.agent import DDPGAgent

    return DDPGAgent(*args)


def _ddpg_methods():
    from .ddpg.method_table import METHODS

    return METHODS


def _ddpg_checks(cfg):
    from .ddpg.checks import check_config

    return check_config(cfg)


def _drq_agent(*args):
    from .drq.agent import DrQAgent

    return DrQAgent(*args)


def _drq_methods():
    from .drq.method_table import METHODS

    return METHODS


def _drq_checks(cfg):
    from .drq.checks import check_config

    return check_config(cfg)


# The seed counts of the paper's tables (peac-neurips2024.tex). State-based DMC: 10 ("repeated 10 random
# seeds", Sec. 5; "mean of 10 seeds" in its tables; the official DMC_state/train_finetune.sh:23 loops
# `seq 0 9`). Image-based DMC: 3 (the aggregate figure's 36 runs = 3 settings x 4 tasks x 3 seeds, "mean of
# 3 seeds" in its tables; DMC_image/train_finetune.sh:23 loops `seq 0 2`). Robosuite: the compiled text
# gives none; the source's commented-out caption of its table says "mean of 3 seeds".
_PAPER_DMC = ("walker_mass", "quadruped_mass", "quadruped_damping")

register(Backbone("dreamer", agent=_dreamer_agent, methods=_dreamer_methods, obs=("pixels", "state"),
                  config_dir="", compiles=True, reduced_precision=True,
                  summary="DreamerV2: a world model, and an actor-critic that learns in its imagination",
                  paper_seeds={s: (3, "the paper's image-based DMC tables use 3 seeds") for s in _PAPER_DMC}))
register(Backbone("ddpg", agent=_ddpg_agent, methods=_ddpg_methods, obs=("state",), config_dir="ddpg", check_config=_ddpg_checks,
                  step_schedule=True,
                  summary="state-based DDPG of the official code (the paper's state DMC tables)",
                  paper_seeds={s: (10, "the paper's state-based DMC tables use 10 seeds") for s in _PAPER_DMC}))
register(Backbone("drq", agent=_drq_agent, methods=_drq_methods, obs=("pixels",), config_dir="drq", check_config=_drq_checks,
                  step_schedule=True,
                  summary="DrQ from stacked pixels, a SAC with random shifts (the paper's Robosuite backbone)",
                  paper_seeds={"robosuite": (3, "the paper's Robosuite table: 3 seeds (its commented-out caption; "
                                                "the compiled text gives no count)")}))


def _ppo_agent(*args):
    from .ppo.agent import PPOAgent

    return PPOAgent(*args)


def _ppo_methods():
    from .ppo.method_table import METHODS

    return METHODS


def _ppo_checks(cfg):
    from .ppo.checks import check_config

    return check_config(cfg)


def _ppo_vector_env(*args, **kw):
    from .ppo.vec_env import make_vector_env

    return make_vector_env(*args, **kw)


def _ppo_env_spec(cfg):
    from .ppo.vec_env import env_spec

    return env_spec(cfg)


register(Backbone("ppo", agent=_ppo_agent, methods=_ppo_methods, obs=("state",), config_dir="ppo",
                  check_config=_ppo_checks, vector_env=_ppo_vector_env, env_spec=_ppo_env_spec,
                  summary="PPO from proprioceptive states over N batched MuJoCo envs (the paper's A1-disabled "
                          "backbone; MuJoCo, not the paper's Isaac Gym)"))

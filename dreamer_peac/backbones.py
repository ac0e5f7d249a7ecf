"""Backbones as plug-ins: the agent contract the one training loop (trainer.py) drives, and which
method runs on which backbone.

    backbone  agent                          learns from         methods
    dreamer   agent.Agent (DreamerV2)        64x64 pixels        methods.METHODS (PEAC, LBS, DIAYN, ...)
    ddpg      ddpg.agent.DDPGAgent           the state vector    state_methods() below (PEAC, ten baselines, DDPG)
    drq       drq.agent.DrQAgent             3 stacked 84x84     drq_methods() below (PEAC, ICM, RND, LBS, DrQ)
              (a DDPGAgent: the model-free   frames
              family's replay sampler, method contract, checkpoint and hand-over)

The contract (what trainer.py, evaluate.py, checkpoint.py and the analysis commands call; nothing else):

    agent = make_agent(cfg, obs_spec, act_dim, num_embodiments, device)
    agent.replay_spec                 {key: (shape, dtype)} the agent's own per-step replay keys
    agent.policy(obs, state, mode)    obs {obs key (B,...), is_first (B,), embodiment_id (B,)} and the
                                      agent's state (None at the start) -> ({"action": (B,A) in [-1,1],
                                      **replay keys}, state); mode explore | eval | random
    agent.ready(replay)               whether the replay holds what one batch needs
    agent.batches(replay, start, prefetch)
                                      an iterator of batches for updates start, start+1, ... (the
                                      backbone's sampler: windows for the Dreamer, n-step transitions
                                      for DDPG and DrQ, with stacked frames for DrQ)
    agent.update(batch)               one update -> metrics {name: tensor}; raises NonFiniteLossError
    agent.transfer_modules()          the names of the `agent.nets` submodules the hand-over copies
    agent.load_pretrained(snapshot)   the fine-tuning hand-over -> names of the copied modules
    agent.state_dict() / load_state_dict(sd)
                                      everything a checkpoint needs (models, optimisers, counters)
    agent.features(batch)             latent features for t-SNE (B,T,F)

A method declares the backbones it supports by being registered for them; `check_method` refuses an
unsupported pair before any run folder exists. A backbone declares the observations it learns from
(`OBSERVATIONS`, the config's model.obs values) and a suite kind the ones it serves
(envs.registry.SuiteSpec.observations); `check_suite` refuses a pair that shares none, naming the
backbones that do run the suite. `module_mismatches` compares the modules a hand-over copies with a
snapshot's tensors (the fine-tuning check before any run folder, phases.check_handover, and `copy_modules`).
"""
from __future__ import annotations

from typing import Dict, List

BACKBONES = ("dreamer", "ddpg", "drq")

# What each backbone learns from: the config's model.obs values it accepts, its default first.
OBSERVATIONS = {"dreamer": ("pixels", "state"), "ddpg": ("state",), "drq": ("pixels",)}


class NonFiniteLossError(RuntimeError):
    """A loss of an update was NaN or inf."""


def _snapshot_params(snapshot_state: dict) -> dict:
    """The flat {name: tensor} of a snapshot's networks (an agent's state_dict, or a dict holding one
    under "agent")."""
    sd = snapshot_state.get("agent", snapshot_state)
    return sd["nets"] if "nets" in sd else sd


def _part(params: dict, name: str) -> dict:
    prefix = name + "."
    return {k[len(prefix):]: v for k, v in params.items() if k.startswith(prefix)}


def module_mismatches(nets, snapshot_state: dict, names: List[str]) -> List[str]:
    """Where the named submodules of `nets` and a snapshot's tensors differ, one line each: a module the
    snapshot lacks, a tensor only one side has, a tensor whose shape differs. [] when every tensor fits.
    Shapes only: `nets` may live on the meta device."""
    params, out = _snapshot_params(snapshot_state), []
    for name in names:
        theirs = _part(params, name)
        if not theirs:
            out.append(f"the snapshot has no module {name!r}")
            continue
        ours = nets.get_submodule(name).state_dict()
        for k in sorted(set(ours) | set(theirs)):
            full = f"{name}.{k}"
            if k not in theirs:
                out.append(f"{full}: not in the snapshot")
            elif k not in ours:
                out.append(f"{full}: in the snapshot only")
            elif tuple(ours[k].shape) != tuple(theirs[k].shape):
                out.append(f"{full}: snapshot {tuple(theirs[k].shape)}, this config {tuple(ours[k].shape)}")
    return out


def copy_modules(nets, snapshot_state: dict, names: List[str], method: str) -> List[str]:
    """The fine-tuning hand-over of every backbone: load each named submodule of `nets` (an nn.ModuleDict)
    strictly from a snapshot (an agent's state_dict, or a dict holding one under "agent"). -> `names`."""
    params = _snapshot_params(snapshot_state)
    for name in names:
        part = _part(params, name)
        if not part:
            raise KeyError(f"snapshot has no module {name!r} (method {method!r})")
        nets.get_submodule(name).load_state_dict(part, strict=True)
    return list(names)


def load_optimisers(optims: dict, states: dict) -> None:
    """Load {group: optimiser state} into {group: optimiser}; the groups must be the same."""
    if set(states) != set(optims):
        raise KeyError(f"optimiser groups differ: checkpoint {sorted(states)}, agent {sorted(optims)}")
    for k, o in optims.items():
        o.load_state_dict(states[k])


def state_methods() -> Dict[str, type]:
    """The methods of the ddpg backbone: name -> class, every `StateMethod` subclass in dreamer_peac/methods/
    that sets its own `name` (a method file registers its DDPG adapter by defining it; base classes that
    only share code define no name of their own)."""
    from . import methods  # noqa: F401  (imports every method module, and so every adapter)
    from .ddpg.method import StateMethod

    out, todo = {StateMethod.name: StateMethod}, list(StateMethod.__subclasses__())
    while todo:
        cls = todo.pop(0)
        todo += cls.__subclasses__()
        if "name" in vars(cls) and "ddpg" in cls.backbones:
            if cls.name in out and out[cls.name] is not cls:
                raise RuntimeError(f"two DDPG methods are named {cls.name!r}: {out[cls.name]} and {cls}")
            out[cls.name] = cls
    return out


def drq_methods() -> Dict[str, type]:
    """The methods of the drq backbone: plain DrQ (`PlainDrQ`, no modules) and the
    `StateMethod` adapters that list "drq" in their `backbones` (they read encoder features as their obs)."""
    from .ddpg.method import PlainDrQ

    out = {"drq": PlainDrQ}
    out.update({n: c for n, c in state_methods().items() if "drq" in vars(c).get("backbones", ())})
    return out


def methods_of(backbone: str) -> Dict[str, type]:
    if backbone == "dreamer":
        from .methods import METHODS

        return dict(METHODS)
    if backbone == "ddpg":
        return state_methods()
    if backbone == "drq":
        return drq_methods()
    raise ValueError(f"unknown backbone {backbone!r}; choices: {list(BACKBONES)}")


def backbones_of(method: str) -> List[str]:
    """The backbones a method name is registered on."""
    return [b for b in BACKBONES if method in methods_of(b)]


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
    return [b for b in BACKBONES if set(OBSERVATIONS[b]) & set(suite.observations)]


def check_suite(backbone: str, obs: str, suite) -> None:
    """ValueError naming the backbones that do run `suite` when `backbone` learning from `obs` (model.obs)
    cannot: the backbone must accept `obs` and the suite's kind must serve it."""
    if backbone not in OBSERVATIONS:
        raise ValueError(f"unknown backbone {backbone!r}; choices: {list(BACKBONES)}")
    if obs in OBSERVATIONS[backbone] and obs in suite.observations:
        return
    runs = [f"backbone={b} (model.obs={'|'.join(o for o in OBSERVATIONS[b] if o in suite.observations)})"
            for b in backbones_for(suite)]
    raise ValueError(f"backbone={backbone} with model.obs={obs} cannot run suite {suite.name}: {suite.kind} suites "
                     f"serve model.obs={'|'.join(suite.observations)} only; {suite.name} runs on "
                     f"{', '.join(runs) or 'no backbone'}")


def make_method(cfg, obs_dim: int, act_dim: int, num_embodiments: int):
    """The ddpg / drq backbone's method object (the Dreamer's: methods.make_method); obs_dim is the state
    size on DDPG and the encoder's feature size on DrQ."""
    check_method(cfg.backbone, cfg.method.name)
    return methods_of(cfg.backbone)[cfg.method.name](cfg, obs_dim, act_dim, num_embodiments)


def make_agent(cfg, obs_spec, act_dim: int, num_embodiments: int, device):
    check_method(cfg.backbone, cfg.method.name)
    if cfg.backbone == "ddpg":
        from .ddpg.agent import DDPGAgent

        return DDPGAgent(cfg, obs_spec, act_dim, num_embodiments, device)
    if cfg.backbone == "drq":
        from .drq.agent import DrQAgent

        return DrQAgent(cfg, obs_spec, act_dim, num_embodiments, device)
    from .agent import Agent

    return Agent(cfg, obs_spec, act_dim, num_embodiments, device)

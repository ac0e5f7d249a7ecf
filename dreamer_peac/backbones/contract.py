"""The agent contract: what the one training loop (trainer.py), evaluate.py, checkpoint.py and the analysis
commands call on every backbone's agent, and the helpers every backbone's agent shares.

This module is the bottom floor of backbones/: it imports no backbone, no method and not the registry
(backbones/registry.py), so every backbone folder can import it.

    agent = registry.make_agent(cfg, obs_spec, act_dim, num_embodiments, device)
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
    agent.updates, agent.precision    the update count; "fp32" | "bf16" | "fp16"

An on-policy backbone whose registry row has `vector_env` (backbones/ppo) is driven by trainer.OnPolicyRun:
it steps that batched env, and its agent adds `record(obs, out, reward, done, time_out, terminal_obs,
next_obs, embodiment_id)` (one step of the N envs into its rollout); `ready(None)` / `batches(None, ...)`
then mean "the rollout is full" / "that rollout", and `state_dict` holds the rollout so far.

A backbone's method table is a plain {method name: class} dict (`method_table` below builds one and
refuses two classes of one name); `make_method` builds the configured method from it.
`module_mismatches` compares the modules a hand-over copies with a snapshot's tensors (the fine-tuning check
before any run folder, phases.check_handover, and `copy_modules`).
"""
from __future__ import annotations

from typing import Any, Dict, Iterator, List, Mapping, Protocol, Tuple, runtime_checkable


class NonFiniteLossError(RuntimeError):
    """A loss of an update was NaN or inf."""


@runtime_checkable
class Agent(Protocol):
    """The agent protocol (see the module docstring); every backbone's agent class fulfils it."""

    updates: int
    precision: str

    @property
    def replay_spec(self) -> Dict[str, Tuple[tuple, Any]]: ...

    def policy(self, obs: Dict[str, Any], state: Any, mode: str) -> Tuple[Dict[str, Any], Any]: ...

    def ready(self, replay) -> bool: ...

    def batches(self, replay, start: int, prefetch: int) -> Iterator[Dict[str, Any]]: ...

    def update(self, batch: Dict[str, Any]) -> Dict[str, Any]: ...

    def transfer_modules(self) -> List[str]: ...

    def load_pretrained(self, snapshot_state: dict) -> List[str]: ...

    def state_dict(self) -> dict: ...

    def load_state_dict(self, sd: dict) -> None: ...

    def features(self, batch: Dict[str, Any]) -> Any: ...


def method_table(*classes: type) -> Dict[str, type]:
    """{cls.name: cls} of a backbone's method classes, in the order given; two classes of one name are an
    error (each backbone lists its methods once, in its folder's method_table.py)."""
    out: Dict[str, type] = {}
    for cls in classes:
        if cls.name in out:
            raise RuntimeError(f"two methods are named {cls.name!r}: {out[cls.name]} and {cls}")
        out[cls.name] = cls
    return out


def make_method(table: Mapping[str, type], cfg, *dims):
    """The configured method (cfg.method.name) of a backbone's method table, built as cls(cfg, *dims).
    (registry.check_method names the backbones that do run a method missing here; check_run calls it
    before any run folder exists.)"""
    name = cfg.method.name
    if name not in table:
        raise ValueError(f"unknown method {name!r} for backbone={cfg.backbone}; choices: {sorted(table)}")
    return table[name](cfg, *dims)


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


# the keys of an optimiser's param group that choose its kernel, not its maths (train.adam)
IMPLEMENTATION_KEYS = ("foreach", "fused")


def load_optimisers(optims: dict, states: dict) -> None:
    """Load {group: optimiser state} into {group: optimiser}; the groups must be the same. The kernel
    (foreach / fused) stays this run's: torch's load_state_dict would take the checkpoint's."""
    if set(states) != set(optims):
        raise KeyError(f"optimiser groups differ: checkpoint {sorted(states)}, agent {sorted(optims)}")
    for k, o in optims.items():
        load_keeping_impl(o, states[k])


def load_keeping_impl(optimiser, state: dict) -> None:
    """`optimiser.load_state_dict(state)`, then each param group gets its own kernel keys back."""
    kept = [{key: g[key] for key in IMPLEMENTATION_KEYS if key in g} for g in optimiser.param_groups]
    optimiser.load_state_dict(state)
    for group, keys in zip(optimiser.param_groups, kept):
        group.update(keys)

"""The official state-based agents (thu-ml/CEURL `DMC_state/`), imported from a checkout and driven directly.

    from harness import ceurl_state as O
    off = O.load_official("/path/to/CEURL/DMC_state")
    agent = off.peac.PEACAgent(**O.official_kwargs(off, "peac"))   # paper sizes from its configs/agent/peac.yaml
    rec = O.run_update(off, agent, O.official_batch(batch), noise=(eps_critic, eps_actor))

Nothing of the official code is copied here, and none of its files is edited. `load_official` imports
`agent/ddpg.py`, `agent/peac.py` and `utils.py` from the given folder with torch (CPU is fine). The only
module it needs that this project does not install is `hydra`: the agent files import it at the top and
never call it (the agents are built by `hydra.utils.instantiate` in pretrain.py:29-34, which
is done here by hand), so an empty placeholder module stands in when hydra is missing.
`omegaconf` (imported by utils.py:10) is a dependency of this project.

The official folder uses the top-level module names `utils` and `agent`. They are put in `sys.modules`
only while the official files import, and the previous entries (if any) are restored afterwards
(harness/isolation.py); the imported modules keep their own references, so a process can hold this and
other code side by side.

Driving one update (`run_update`):
- the batch goes in through the replay iterator the official `update(replay_iter, step)` pulls from
  (ddpg.py:300-302, peac.py:84-86): an iterator yielding one tuple in the replay's order
  (replay_buffer.py:178 and :181): obs, action, reward (B,1), discount (B,1), next_obs,
  embodiment_id (B,1) int64, and for PEAC his_o (B,H,obs), his_a (B,H,act);
- the exploration noise is pinned: `utils.TruncatedNormal.sample` draws its standard normal through the
  module-level name `utils._standard_normal` (utils.py:12, 142-144), which is replaced for the call by a
  queue of given tensors (a clone each, since the draw is scaled in place at utils.py:145). An update
  draws twice, in this order: the target-policy smoothing noise of the critic target (ddpg.py:240), then
  the actor's sample (ddpg.py:269);
- each optimiser gets a step pre-hook that records the gradient of every parameter it holds just before
  its step (after that loss's backward), and the parameters can be read back after the update;
- the losses are read from the metrics with use_tb on (ddpg.py:248-252, 281-284, peac.py:64-65: it only
  adds `.item()` reads of tensors computed either way), and PEAC's per-sample intrinsic reward is recorded
  by wrapping the instance's `compute_intr_reward` (peac.py:69-76).
"""
from __future__ import annotations

import contextlib
import types
from pathlib import Path
from typing import Dict, Optional, Sequence, Tuple

import torch

from harness.compare import DrawQueue, GradRecorder
from harness.isolation import official_import

Tensor = torch.Tensor


def load_official(path: str, modules: Sequence[str] = ("agent.ddpg", "agent.peac")) -> types.SimpleNamespace:
    """Import the official `utils` and `modules` (default agent.ddpg and agent.peac; e.g. agent.icm,
    agent.diayn_context) from `path` (a CEURL DMC_state/ folder). The top-level names `utils` and `agent`
    are in sys.modules only while the files import. -> namespace with root, utils, mods {name: module} and
    each module under its last name (ns.ddpg, ns.peac, ns.icm, ...)."""
    root = Path(path).expanduser().resolve()
    files = [root / "utils.py"] + [root / (m.replace(".", "/") + ".py") for m in modules]
    missing = [str(f) for f in files if not f.exists()]
    if missing:
        raise SystemExit(f"--official {path}: missing {missing}. Point it at the DMC_state/ folder of a CEURL "
                         "checkout (git clone https://github.com/thu-ml/CEURL); the context ablations live in "
                         "one exported at commit 73a970f (git archive 73a970f DMC_state | tar -x -C DIR).")
    with official_import(root, placeholders=["hydra"]) as clone:    # hydra: imported, never used, by agent/*.py
        ns = types.SimpleNamespace(root=root, mods={})
        ns.utils = clone.load("utils")
        for m in modules:
            ns.mods[m] = clone.load(m)
            setattr(ns, m.rsplit(".", 1)[-1], ns.mods[m])
    return ns


# ---------------------------------------------------------------------------------------------------
# Building the agents as pretrain.py / finetune.py do
# ---------------------------------------------------------------------------------------------------
def official_kwargs(off, name: str, obs_dim: int = 24, act_dim: int = 6, num_embodiments: int = 5,
                    reward_free: bool = True, device: str = "cpu", use_tb: bool = True,
                    **overrides) -> Dict:
    """The constructor arguments of the official agent `name` (ddpg|peac): its configs/agent/<name>.yaml
    with the fields pretrain.py fills in (obs_type states, obs_shape, action_shape, num_expl_steps =
    num_seed_frames // action_repeat = 4000 at pretrain.py:85, context_dim = number of training
    embodiments at pretrain.py:79-80), `reward_free` (pretrain.yaml:6 true; finetune: false) and
    `update_encoder` (pretrain.yaml:29 true; finetune.yaml:29 false). `overrides` replace yaml values
    (e.g. hidden_dim, batch_size for small test sizes)."""
    from omegaconf import OmegaConf
    raw = OmegaConf.to_container(OmegaConf.load(off.root / "configs" / "agent" / f"{name}.yaml"),
                                 resolve=False)
    kw = {k: v for k, v in raw.items() if k != "_target_"}
    kw.update(reward_free=reward_free, obs_type="states", obs_shape=(obs_dim,), action_shape=(act_dim,),
              device=device, use_tb=use_tb, use_wandb=False, num_expl_steps=4000,
              update_encoder=reward_free)
    if "context_dim" in kw:
        kw["context_dim"] = num_embodiments
    unknown = set(overrides) - set(kw)
    if unknown:
        raise ValueError(f"{name}: no such official agent field {sorted(unknown)}")
    kw.update(overrides)
    left = [k for k, v in kw.items() if isinstance(v, str) and ("${" in v or v == "???")]
    if left:
        raise RuntimeError(f"{name}: unresolved official config fields {left}")
    return kw


def named_parameters(agent, attrs: Optional[Sequence[str]] = None) -> Dict[str, Tensor]:
    """{'actor.trunk.0.weight': tensor, ...} of the agent's actor, critic, critic_target (the target included)
    and the modules named by `attrs` (None: its task_model where it has one)."""
    if attrs is None:
        attrs = ["task_model"] if hasattr(agent, "task_model") else []
    mods = {"actor": agent.actor, "critic": agent.critic, "critic_target": agent.critic_target,
            **{a: getattr(agent, a) for a in attrs}}
    return {f"{m}.{n}": p for m, mod in mods.items() for n, p in mod.named_parameters()}


def optimisers(agent) -> Dict[str, torch.optim.Optimizer]:
    out = {"actor": agent.actor_opt, "critic": agent.critic_opt}
    if hasattr(agent, "task_opt"):
        out["task_model"] = agent.task_opt
    return out


# ---------------------------------------------------------------------------------------------------
# One batch, pinned noise, recorded gradients
# ---------------------------------------------------------------------------------------------------
def official_batch(batch: Dict[str, Tensor], history: bool) -> Tuple[Tensor, ...]:
    """Our batch dict (obs, action, reward (B,), discount (B,), next_obs, embodiment_id (B,), his_obs,
    his_action) -> the tuple the official replay yields (replay_buffer.py:178/181; after the DataLoader's
    collation each per-sample (1,) field is (B,1))."""
    B = batch["obs"].shape[0]
    reward = batch.get("reward")
    if reward is None:
        reward = torch.zeros(B)        # pre-training: the stored extrinsic reward is unused by PEAC
    out = (batch["obs"], batch["action"], reward.reshape(B, 1), batch["discount"].reshape(B, 1),
           batch["next_obs"], batch["embodiment_id"].reshape(B, 1).long())
    if history:
        out += (batch["his_obs"], batch["his_action"])
    return out


class NoiseQueue(DrawQueue):
    """Stands in for utils._standard_normal: hands out the given draws in order, checking each shape."""

    def __init__(self, draws: Sequence[Tensor]):
        super().__init__("official", "noise", draws)

    def __call__(self, shape, dtype=None, device=None):
        return self.next(shape).to(dtype=dtype, device=device).clone()   # the caller scales it in place


@contextlib.contextmanager
def pinned_noise(off, draws: Optional[Sequence[Tensor]]):
    """Within the block the official TruncatedNormal samples use `draws` (None: torch's own RNG)."""
    if draws is None:
        yield None
        return
    saved = off.utils._standard_normal
    q = NoiseQueue(draws)
    off.utils._standard_normal = q
    try:
        yield q
    finally:
        off.utils._standard_normal = saved


def run_update(off, agent, batch: Tuple[Tensor, ...], noise: Optional[Sequence[Tensor]] = None,
               step: int = 0, record: bool = True) -> Dict:
    """One official `agent.update` on `batch` (official_batch's tuple) with the noise pinned.
    -> {'metrics': dict, 'grads': {param name: grad at its optimiser's step}, 'r_ce': (B,) or absent,
        'params': {name: tensor after the update (critic_target included)}, 'noise_used': int}."""
    if step % agent.update_every_steps:
        raise ValueError(f"step {step}: the official update skips steps not divisible by "
                         f"{agent.update_every_steps} (ddpg.py:297-298)")
    out: Dict = {"grads": {}}
    rec = None
    if record:
        rec = GradRecorder(named_parameters(agent), list(optimisers(agent).values()), grads=out["grads"])
        if hasattr(agent, "compute_intr_reward"):
            orig = agent.compute_intr_reward

            def wrapped(*a, **k):
                r = orig(*a, **k)
                out["r_ce"] = r.detach().clone().reshape(-1)
                return r
            agent.compute_intr_reward = wrapped
    try:
        with pinned_noise(off, noise) as q:
            out["metrics"] = agent.update(iter([batch]), step)
        out["noise_used"] = q.used if q is not None else None
        if q is not None and q.used != len(q.draws):
            raise RuntimeError(f"official: {q.used} noise draws used, {len(q.draws)} prepared")
    finally:
        if rec is not None:
            rec.close()
        if record and "compute_intr_reward" in vars(agent):
            del agent.compute_intr_reward
    if record:
        out["params"] = {n: p.detach().clone() for n, p in named_parameters(agent).items()}
    return out


def update_closure(off, agent, batch: Tuple[Tensor, ...], noise: Optional[Sequence[Tensor]] = None):
    """-> a function running one plain official update (no recording) on `batch`; for timing."""
    def update():
        with pinned_noise(off, noise):
            agent.update(iter([batch]), 0)
    return update

"""Both sides of one state-based DDPG update, for the parity harnesses of the DDPG backbone.

benchmarks/parity_ddpg.py (DDPG, PEAC), parity_ddpg_explore.py and parity_ddpg_skill.py (the baselines) and
update_throughput_ddpg.py share these: the sizes, our agent and the official one (harness/ceurl_state.py)
built alike, NAME_MAP (our module -> the official module), the batch and the pinned noise, our update with
its gradients recorded at each optimiser step, and the rows, their comparison and their table.
"""
from __future__ import annotations

import contextlib
import io
from dataclasses import dataclass
from typing import Callable, Dict, List, Optional, Sequence, Tuple

import numpy as np
import torch

from harness import ceurl_state as O
from harness.compare import GradRecorder, copy_params, deterministic_cpu  # noqa: F401  (for the harnesses)
from dreamer_peac.config import load_config
from dreamer_peac.backbones.ddpg.agent import DDPGAgent

Tensor = torch.Tensor
TOL = 1e-5
DISCOUNT = 0.99 ** 3          # the replay's n-step discount (replay_buffer.py:171-174, env discount 1)


@dataclass(frozen=True)
class Sizes:
    hidden: int = 1024        # ddpg.yaml / peac.yaml hidden_dim
    batch: int = 1024         # batch_size
    obs_dim: int = 24         # walker states
    act_dim: int = 6
    num_embodiments: int = 5  # walker_mass
    history: int = 10         # peac.yaml his_o_a


PAPER = Sizes()
SMALL = Sizes(hidden=64, batch=32)


@dataclass
class Row:
    method: str
    quantity: str
    err: float
    worst: str = ""

    @property
    def ok(self) -> bool:
        return self.err <= TOL


# ---------------------------------------------------------------------------------------------------
# Building both sides
# ---------------------------------------------------------------------------------------------------
def our_agent(name: str, phase: str, s: Sizes, extra: Sequence[str] = (), history: bool = True) -> DDPGAgent:
    """Our DDPGAgent of method `name` in `phase` on walker_mass states at the sizes `s` (the PEAC history
    length too unless `history` is off), `extra` overrides last."""
    words = ["backbone=ddpg", f"method={name}", "env.suite=walker_mass", f"phase={phase}", f"ddpg.hidden={s.hidden}",
             f"train.batch_size={s.batch}", *([f"ddpg.history={s.history}"] if history else []), "train.device=cpu",
             *(["snapshot=none"] if phase == "finetune" else [])]
    cfg = load_config(words + list(extra))
    return DDPGAgent(cfg, {"state": ((s.obs_dim,), np.float32)}, s.act_dim, s.num_embodiments, "cpu")


def build_ours(method: str, s: Sizes, extra: Sequence[str] = ()) -> DDPGAgent:
    """ddpg (phase train), peac (pretrain), peac_finetune (with method.finetune_disc=train: the official
    keeps training the fresh discriminator, so the two are compared with it training)."""
    name, phase = {"ddpg": ("ddpg", "train"), "peac": ("peac", "pretrain"),
                   "peac_finetune": ("peac", "finetune")}[method]
    if method == "peac_finetune":
        extra = ["method.finetune_disc=train", *extra]
    return our_agent(name, phase, s, extra)


def official_agent(off, klass, yaml_name: str, s: Sizes, reward_free: bool, history: bool = False,
                   use_tb: bool = True, **after):
    """The official agent `klass` with the constructor arguments of its configs/agent/<yaml_name>.yaml
    (ceurl_state.official_kwargs) at the sizes `s` (his_o_a too with `history`); `after`: arguments set
    after the yaml's (ones it lacks)."""
    over = dict(hidden_dim=s.hidden, batch_size=s.batch, **({"his_o_a": s.history} if history else {}))
    kw = O.official_kwargs(off, yaml_name, obs_dim=s.obs_dim, act_dim=s.act_dim, num_embodiments=s.num_embodiments,
                           reward_free=reward_free, use_tb=use_tb, **over)
    kw.update(after)
    with contextlib.redirect_stdout(io.StringIO()):      # PEACAgent prints its context dim
        return klass(**kw)


def build_official(off, method: str, s: Sizes, use_tb: bool = True):
    """The official DDPGAgent (ddpg) or PEACAgent (peac, peac_finetune)."""
    if method == "ddpg":
        return official_agent(off, off.ddpg.DDPGAgent, "ddpg", s, False, use_tb=use_tb)
    return official_agent(off, off.peac.PEACAgent, "peac", s, method == "peac", history=True, use_tb=use_tb)


# ---------------------------------------------------------------------------------------------------
# NAME_MAP: our module -> the official module (parameters below them keep their leaf names)
# ---------------------------------------------------------------------------------------------------
def name_map(method: str) -> List[Tuple[str, str]]:
    rows = [("actor.trunk.0", "actor.trunk.0"),          # Linear obs -> W
            ("actor.trunk.1", "actor.trunk.1"),          # LayerNorm
            ("actor.policy.0", "actor.policy.0"),        # Linear W -> W (ReLU after)
            ("actor.policy.2", "actor.policy.2")]        # Linear W -> A (tanh after)
    for c in ("critic", "critic_target"):
        rows += [(f"{c}.trunk.0", f"{c}.trunk.0"), (f"{c}.trunk.1", f"{c}.trunk.1"),
                 (f"{c}.q1.0", f"{c}.Q1.0"), (f"{c}.q1.2", f"{c}.Q1.2"),
                 (f"{c}.q2.0", f"{c}.Q2.0"), (f"{c}.q2.2", f"{c}.Q2.2")]
    if method != "ddpg":
        rows += [("method.context.gru", "task_model.model"),            # GRUCell(D+A -> W)
                 ("method.context.head", "task_model.context_head.1")]  # Linear W -> N after a ReLU
    return rows


def rename(ours: str, rows: Sequence[Tuple[str, str]], method: str) -> str:
    """Our parameter name -> the official one through `rows` [(our module, official module)]."""
    for mine, theirs in rows:
        if ours.startswith(mine + "."):
            return theirs + ours[len(mine):]
    raise KeyError(f"{method}: our parameter {ours} has no entry in the name map")


def official_name(ours: str, method: str) -> str:
    return rename(ours, name_map(method), method)


def our_params(agent: DDPGAgent) -> Dict[str, Tensor]:
    return dict(agent.nets.named_parameters())


def copy_official_into_ours(off_agent, ours: DDPGAgent, method: str) -> None:
    """Every official parameter -> ours; raises on a parameter of either side left out or a shape mismatch."""
    copy_params(O.named_parameters(off_agent), our_params(ours), lambda n: official_name(n, method), method)


# ---------------------------------------------------------------------------------------------------
# The batch and the noise
# ---------------------------------------------------------------------------------------------------
def make_batch(method: str, s: Sizes, seed: int = 0) -> Dict[str, Tensor]:
    """Our batch layout (dreamer_peac/backbones/ddpg/method.py): o_t, a_t, o_{t+3}, gamma^3, the true id, and for
    PEAC the 10 previous (obs, action) pairs; an n-step extrinsic reward unless pre-training."""
    g = torch.Generator().manual_seed(seed)
    B, D, A = s.batch, s.obs_dim, s.act_dim
    b = dict(obs=torch.randn(B, D, generator=g), action=torch.rand(B, A, generator=g) * 2 - 1,
             discount=torch.full((B,), DISCOUNT), next_obs=torch.randn(B, D, generator=g),
             embodiment_id=torch.randint(0, s.num_embodiments, (B,), generator=g))
    if method != "peac":
        b["reward"] = torch.rand(B, generator=g) * 3
    if method != "ddpg":
        b["his_obs"] = torch.randn(B, s.history, D, generator=g)
        b["his_action"] = torch.rand(B, s.history, A, generator=g) * 2 - 1
    return b


def make_noise(s: Sizes, seed: int = 1) -> Tuple[Tensor, Tensor]:
    """(eps_critic, eps_actor), standard normal (B,A). `coverage` reports how many entries hit the noise
    clip (|0.2 eps| > 0.3) and the action bound (|a| > 1 - 1e-6), so a table shows both were exercised."""
    g = torch.Generator().manual_seed(seed)
    return (torch.randn(s.batch, s.act_dim, generator=g), torch.randn(s.batch, s.act_dim, generator=g))


# ---------------------------------------------------------------------------------------------------
# Running our side with the same recording
# ---------------------------------------------------------------------------------------------------
def run_ours(agent: DDPGAgent, batch: Dict[str, Tensor], noise) -> Dict:
    out: Dict = {"grads": {}}
    rec = GradRecorder(our_params(agent), list(agent.optims.values()), grads=out["grads"])
    m = agent.method
    orig = m.losses if "losses" in type(m).__dict__ else None

    def losses(b):
        res = orig(b)
        if res[2] is not None:
            out["r_ce"] = res[2].detach().clone().reshape(-1)
        return res
    if orig is not None:
        m.losses = losses
    try:
        out["metrics"] = {k: v.detach().clone() for k, v in agent.update(batch, noise=noise).items()}
    finally:
        rec.close()
        if orig is not None:
            del m.losses
    out["params"] = {n: p.detach().clone() for n, p in our_params(agent).items()}
    return out


# ---------------------------------------------------------------------------------------------------
# Comparison
# ---------------------------------------------------------------------------------------------------
def rel_err(ours, official) -> float:
    a = torch.as_tensor(ours, dtype=torch.float64)
    b = torch.as_tensor(official, dtype=torch.float64)
    if a.shape != b.shape:
        return float("inf")
    return float((a - b).abs().max() / max(float(b.abs().max()), 1e-12))


def group(name: str) -> str:
    """actor.trunk.0.weight -> actor.trunk; method.context.gru.weight_ih -> method.context.gru."""
    parts = name.split(".")
    cut = 3 if parts[0] == "method" else 2
    return ".".join(parts[:cut])


def tensor_rows(method: str, kind: str, ours: Dict[str, Optional[Tensor]], off: Dict[str, Optional[Tensor]],
                names: Sequence[str], per_tensor: bool,
                name_of: Callable[[str, str], str] = official_name) -> List[Row]:
    """One row per module (the worst tensor named) or per tensor: `kind`/<module>, rel_err of ours against
    the official tensor of the same parameter (name_of(ours, method) in `off`)."""
    errs: Dict[str, Tuple[float, str]] = {}
    for n in names:
        a, b = ours.get(n), off.get(name_of(n, method))
        if a is None and b is None:
            continue
        e = float("inf") if (a is None or b is None) else rel_err(a, b)
        key = n if per_tensor else group(n)
        if key not in errs or e > errs[key][0]:
            errs[key] = (e, n.split(".")[-1] if not per_tensor else "")
    return [Row(method, f"{kind}/{k}", e, w) for k, (e, w) in errs.items()]


def print_table(rows: List[Row]) -> float:
    print(f"{'method':<14} {'row':<44} {'max_rel_err':>11}  status")
    for r in rows:
        worst = f"  (worst: {r.worst})" if r.worst else ""
        print(f"{r.method:<14} {r.quantity:<44} {r.err:11.2e}  {'PASS' if r.ok else 'DEVIATES'}{worst}")
    return max((r.err for r in rows), default=0.0)



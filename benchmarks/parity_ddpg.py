"""Parity of the state-based DDPG backbone with the official code (thu-ml/CEURL `DMC_state/`), number by number.

    python benchmarks/parity_ddpg.py --official /path/to/CEURL/DMC_state [--method ddpg|peac|peac_finetune|all]
        [--sizes paper|small] [--per-tensor]

For each method, fp32 on CPU, one thread, deterministic algorithms:
1. the official agent (benchmarks/official_state.py: its DDPGAgent / PEACAgent built from its own yaml,
   paper sizes by default: width 1024, batch 1024, walker 24-dim states, 6 actions, 5 embodiments,
   history 10) and ours (dreamer_peac.backbones.ddpg.agent.DDPGAgent from dreamer_peac.config with the same sizes)
   are built; every official weight (the critic target included) is copied into ours through NAME_MAP,
   which fails loudly if a parameter of either side is left without a counterpart or a shape differs;
2. one batch is fed to both, in each side's layout (ours: a dict with (B,) reward / discount / id; the
   official: the replay tuple with (B,1) fields), with the same two standard-normal noise draws: the
   target-policy smoothing of the critic target, then the actor's sample;
3. both run ONE full update (their own `update`, real Adam steps, the Polyak target). A step pre-hook on
   every optimiser of both sides records the gradient of each parameter at its step, i.e. after that
   loss's first backward (the actor's gradient flows through the critic as stepped just before, on both
   sides). The losses come from the update's metrics, PEAC's per-sample R_CE from the method (ours:
   `losses`' reward_before; the official: its `compute_intr_reward`);
4. each quantity is compared as rel_err = max|ours - official| / max(max|official|, 1e-12), rows are
   grouped by module (the worst tensor is named; --per-tensor prints every tensor), and a row PASSes at
   rel_err <= 1e-5.

Methods: `ddpg` (plain DDPG on an extrinsic n-step reward: our phase=train, the official
reward_free=false), `peac` (pre-training: R_CE reward, discriminator step first), `peac_finetune` (the
extrinsic reward while the fresh discriminator keeps training; our phase=finetune, the official
reward_free=false). The last line is `parity_max_rel_err=<max over all rows>`.
"""
from __future__ import annotations

import argparse
import contextlib
import platform
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Dict, List, Optional, Sequence, Tuple

import numpy as np
import torch

REPO = Path(__file__).resolve().parent.parent
for p in (str(REPO), str(REPO / "benchmarks")):
    if p not in sys.path:
        sys.path.insert(0, p)

import official_state as O  # noqa: E402
from dreamer_peac.config import load_config  # noqa: E402
from dreamer_peac.backbones.ddpg.agent import DDPGAgent  # noqa: E402

Tensor = torch.Tensor
METHODS = ("ddpg", "peac", "peac_finetune")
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
def our_overrides(method: str, s: Sizes) -> List[str]:
    name, phase = {"ddpg": ("ddpg", "train"), "peac": ("peac", "pretrain"),
                   "peac_finetune": ("peac", "finetune")}[method]
    over = ["backbone=ddpg", f"method={name}", "env.suite=walker_mass", f"phase={phase}",
            f"ddpg.hidden={s.hidden}", f"train.batch_size={s.batch}", f"ddpg.history={s.history}",
            "train.device=cpu"]
    if phase == "finetune":
        over.append("snapshot=none")
    return over


def build_ours(method: str, s: Sizes, extra: Sequence[str] = ()) -> DDPGAgent:
    cfg = load_config(our_overrides(method, s) + list(extra))
    return DDPGAgent(cfg, {"state": ((s.obs_dim,), np.float32)}, s.act_dim, s.num_embodiments, "cpu")


def build_official(off, method: str, s: Sizes, use_tb: bool = True):
    name = "ddpg" if method == "ddpg" else "peac"
    over = dict(hidden_dim=s.hidden, batch_size=s.batch)
    if name == "peac":
        over["his_o_a"] = s.history
    return O.build_official(off, name, obs_dim=s.obs_dim, act_dim=s.act_dim, num_embodiments=s.num_embodiments,
                            reward_free=(method == "peac"), use_tb=use_tb, **over)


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


def official_name(ours: str, method: str) -> str:
    for mine, theirs in name_map(method):
        if ours.startswith(mine + "."):
            return theirs + ours[len(mine):]
    raise KeyError(f"{method}: our parameter {ours} has no entry in NAME_MAP")


def our_params(agent: DDPGAgent) -> Dict[str, Tensor]:
    return dict(agent.nets.named_parameters())


def copy_official_into_ours(off_agent, ours: DDPGAgent, method: str) -> None:
    """Every official parameter -> ours; raises on a parameter of either side left out or a shape mismatch."""
    off_params = O.named_parameters(off_agent)
    mine = our_params(ours)
    used = set()
    with torch.no_grad():
        for name, p in mine.items():
            src = official_name(name, method)
            if src not in off_params:
                raise KeyError(f"{method}: {name} -> {src}, which the official agent does not have")
            if tuple(p.shape) != tuple(off_params[src].shape):
                raise RuntimeError(f"{method}: {name} {tuple(p.shape)} != official {src} "
                                   f"{tuple(off_params[src].shape)}")
            p.copy_(off_params[src])
            used.add(src)
    left = sorted(set(off_params) - used)
    if left:
        raise RuntimeError(f"{method}: official parameters with no counterpart in ours: {left}")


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
    names = {id(p): n for n, p in our_params(agent).items()}

    def hook(optimizer, args, kwargs):
        for group in optimizer.param_groups:
            for p in group["params"]:
                out["grads"][names[id(p)]] = None if p.grad is None else p.grad.detach().clone()
    handles = [o.register_step_pre_hook(hook) for o in agent.optims.values()]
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
        for h in handles:
            h.remove()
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


def _group(name: str) -> str:
    """actor.trunk.0.weight -> actor.trunk; method.context.gru.weight_ih -> method.context.gru."""
    parts = name.split(".")
    cut = 3 if parts[0] == "method" else 2
    return ".".join(parts[:cut])


def _tensor_rows(method: str, kind: str, ours: Dict[str, Optional[Tensor]], off: Dict[str, Optional[Tensor]],
                 names: Sequence[str], per_tensor: bool) -> List[Row]:
    errs: Dict[str, Tuple[float, str]] = {}
    for n in names:
        a, b = ours.get(n), off.get(official_name(n, method))
        if a is None and b is None:
            continue
        e = float("inf") if (a is None or b is None) else rel_err(a, b)
        key = n if per_tensor else _group(n)
        if key not in errs or e > errs[key][0]:
            errs[key] = (e, n.split(".")[-1] if not per_tensor else "")
    return [Row(method, f"{kind}/{k}", e, w) for k, (e, w) in errs.items()]


@torch.no_grad()
def coverage(agent: DDPGAgent, batch: Dict[str, Tensor], noise) -> Dict[str, float]:
    """Fractions of the (B,A) entries where the noise clip and the action bound are active (before the
    update; the critic target's a' on next_obs, the actor's a~ on obs)."""
    d = agent.cfg.ddpg
    out = {}
    for key, obs, eps in (("target", batch["next_obs"], noise[0]), ("actor", batch["obs"], noise[1])):
        raw = eps * d.stddev
        x = agent.actor(obs) + raw.clamp(-d.stddev_clip, d.stddev_clip)
        out[f"{key}_noise_clipped"] = float((raw.abs() > d.stddev_clip).float().mean())
        out[f"{key}_action_bounded"] = float((x.abs() > 1 - 1e-6).float().mean())
    return out


def compare_method(off, method: str, s: Sizes = PAPER, seed: int = 0, per_tensor: bool = False,
                   our_extra: Sequence[str] = (), report: Optional[Dict] = None) -> List[Row]:
    """The rows of one method. `our_extra`: config overrides for our side only (a deliberate deviation,
    to show the harness catches it); `report` (a dict) receives the clip/bound coverage."""
    torch.manual_seed(seed)
    off_agent = build_official(off, method, s)
    ours = build_ours(method, s, our_extra)
    copy_official_into_ours(off_agent, ours, method)
    batch = make_batch(method, s, seed)
    noise = make_noise(s, seed + 1)
    if report is not None:
        report[method] = coverage(ours, batch, noise)
    off_out = O.run_update(off, off_agent, O.official_batch(batch, history=method != "ddpg"), noise=noise)
    our_out = run_ours(ours, batch, noise)

    om, mm = off_out["metrics"], our_out["metrics"]
    rows = [Row(method, "loss/critic", rel_err(mm["critic_loss"], om["critic_loss"])),
            Row(method, "loss/actor", rel_err(mm["actor_loss"], om["actor_loss"]))]
    if method != "ddpg":
        rows.append(Row(method, "loss/context_ce", rel_err(mm["context_ce"], om["task_loss"])))
        # the per-sample R_CE: the reward in pre-training, computed (unused) when fine-tuning on ours
        if "r_ce" in off_out:
            rows.append(Row(method, "reward/r_ce[per sample]", rel_err(our_out["r_ce"], off_out["r_ce"])))
        elif method == "peac":
            rows.append(Row(method, "reward/r_ce[per sample]", float("inf"), "official gave none"))
    if method == "peac":
        rows.append(Row(method, "reward/batch_mean", rel_err(mm["batch_reward"], om["batch_reward"])))
    names = list(our_params(ours))
    trained = [n for n in names if not n.startswith("critic_target.")]
    rows += _tensor_rows(method, "grad", our_out["grads"], off_out["grads"], trained, per_tensor)
    missing = [n for n in trained
               if n not in our_out["grads"] or official_name(n, method) not in off_out["grads"]]
    if missing:
        rows.append(Row(method, "grad/recorded", float("inf"), ",".join(missing)))
    rows += _tensor_rows(method, "param_after_update", our_out["params"], off_out["params"], names, per_tensor)
    return rows


def print_table(rows: List[Row]) -> float:
    print(f"{'method':<14} {'row':<44} {'max_rel_err':>11}  status")
    for r in rows:
        worst = f"  (worst: {r.worst})" if r.worst else ""
        print(f"{r.method:<14} {r.quantity:<44} {r.err:11.2e}  {'PASS' if r.ok else 'DEVIATES'}{worst}")
    return max((r.err for r in rows), default=0.0)


@contextlib.contextmanager
def deterministic_cpu(threads: int = 1):
    """One thread and deterministic algorithms for the block (restored after)."""
    prev_threads, prev_det = torch.get_num_threads(), torch.are_deterministic_algorithms_enabled()
    torch.set_num_threads(threads)
    torch.use_deterministic_algorithms(True)
    try:
        yield
    finally:
        torch.set_num_threads(prev_threads)
        torch.use_deterministic_algorithms(prev_det)


def run(official: str, methods: Sequence[str], s: Sizes = PAPER, seed: int = 0, per_tensor: bool = False,
        our_extra: Sequence[str] = (), report: Optional[Dict] = None) -> List[Row]:
    off = O.load_official(official)
    rows: List[Row] = []
    with deterministic_cpu(1):
        for m in methods:
            rows += compare_method(off, m, s, seed, per_tensor, our_extra, report)
    return rows


def main(argv=None) -> float:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--official", required=True, help="the DMC_state/ folder of a thu-ml/CEURL checkout")
    p.add_argument("--method", default="all", choices=list(METHODS) + ["all"])
    p.add_argument("--sizes", default="paper", choices=["paper", "small"],
                   help="paper: width 1024, batch 1024 (the yaml); small: width 64, batch 32")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--per-tensor", action="store_true", help="one row per parameter tensor")
    args = p.parse_args(argv)
    methods = list(METHODS) if args.method == "all" else [args.method]
    s = PAPER if args.sizes == "paper" else SMALL
    print(f"official: {Path(args.official).resolve()}  torch {torch.__version__}  {platform.machine()}  fp32 CPU, "
          f"1 thread, deterministic; sizes {s}")
    report: Dict = {}
    rows = run(args.official, methods, s, args.seed, args.per_tensor, report=report)
    worst = print_table(rows)
    for m, cov in report.items():
        print(f"coverage[{m}]: " + ", ".join(f"{k} {v:.1%}" for k, v in cov.items()))
    print(f"parity_max_rel_err={worst:.3g}")
    return worst


if __name__ == "__main__":
    main()

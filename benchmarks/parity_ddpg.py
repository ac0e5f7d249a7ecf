"""Parity of the state-based DDPG backbone with the official code (thu-ml/CEURL `DMC_state/`), number by number.

    python benchmarks/parity_ddpg.py --official /path/to/CEURL/DMC_state [--method ddpg|peac|peac_finetune|all]
        [--sizes paper|small] [--per-tensor]

For each method, fp32 on CPU, one thread, deterministic algorithms:
1. the official agent (benchmarks/harness/ceurl_state.py: its DDPGAgent / PEACAgent built from its own yaml,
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
import platform
from pathlib import Path
from typing import Dict, List, Optional, Sequence

import torch

import harness  # noqa: F401  (the repository on sys.path)
from harness import ceurl_state as O
from harness.ddpg_parity import (PAPER, SMALL, TOL, Row, Sizes, build_official, build_ours,  # noqa: F401
                                 copy_official_into_ours, deterministic_cpu, make_batch, make_noise, official_name,
                                 our_params, print_table, rel_err, run_ours, tensor_rows)
from dreamer_peac.backbones.ddpg.agent import DDPGAgent

Tensor = torch.Tensor
METHODS = ("ddpg", "peac", "peac_finetune")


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
    rows += tensor_rows(method, "grad", our_out["grads"], off_out["grads"], trained, per_tensor)
    missing = [n for n in trained
               if n not in our_out["grads"] or official_name(n, method) not in off_out["grads"]]
    if missing:
        rows.append(Row(method, "grad/recorded", float("inf"), ",".join(missing)))
    rows += tensor_rows(method, "param_after_update", our_out["params"], off_out["params"], names, per_tensor)
    return rows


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

"""Update throughput of the DrQ backbone: our update against RL-ViGen's (algos/drq.py), and our PEAC update.

    python benchmarks/update_throughput.py --backbone drq --official DIR --size paper --rounds 2
    python benchmarks/update_throughput.py --backbone drq --official DIR --size cpu --rounds 5
    python benchmarks/update_throughput.py --backbone drq --official DIR --smoke     # width 32, batch 4
    python benchmarks/update_throughput.py --backbone drq --official DIR --size cpu --adam-ab   # + train.adam=fused
(or `python benchmarks/update_throughput_drq.py ...` with the same options.)

DIR: an RL-ViGen checkout or an export of `algos utils.py` (benchmarks/harness/rlvigen.py imports it; nothing of it
is copied here). Sizes: `paper` = width 1024, batch 256 (drq_config.yaml:22, :49); `cpu` = width 256, batch 64
(configs/drq/preset/cpu.yaml). 84x84 frames, 3 stacked (9 channels), 7 actions, fp32 on CPU, one thread
(--threads to change), all sides in one process on one prepared batch (random uint8 frames), so no side
times a replay sampler. Sides:
- `ours/drq`: DrQAgent.update(batch) (backbone=drq, method=drq, phase=train), drawing its own shifts and noise;
- `rlvigen/drq`: RL-ViGen's DrQAgent.update(iter([batch]), 0) (use_tb off, as its scripts pass), drawing its own;
- `ours/peac`: DrQAgent.update(batch) with method=peac phase=pretrain: the same DrQ update on the intrinsic
  reward, plus PEAC's context model (GRU over the 10 previous (feature, action) pairs, its Adam step) and the
  encoding of the 10 history stacks (B*10 frames stacks through the encoder, no grad) that it reads; its batch
  adds his_obs (B,10,9,84,84) uint8 and his_action (B,10,7) and has no reward.
Every side steps its real Adam optimisers and its Polyak target.

Timing is INTERLEAVED: each round runs every side `--reps` times, the order rotated from round to round, so a
drifting machine (other jobs on shared cores) slows every side alike. Printed per side: the median and the
fastest wall-clock ms per update, and the fastest process CPU ms. Ratios: rlvigen / ours (> 1: ours is
faster) and ours/peac / ours/drq (PEAC's cost on top of DrQ). Last lines, machine-readable:
`update_ms[<side>]=<median ms>`, `speedup[drq]=<rlvigen median / ours median>`, `peac_cost=<ratio>`; per
side also `cpu_ms[]` (fastest process CPU time), `page_faults[]` (median per update), `flops[]` and
`gemm_fraction[]` (benchmarks/harness/limit.py: FLOPs per update and its FLOP/s, on the fastest update,
against this machine's fp32 GEMM rate measured in the same run). `--allocator tuned` runs every side under
dreamer-peac's train.allocator default (the default here, system, is malloc as Python starts);
`--allocator shipped` runs each side in a worker process of its own as it ships (ours tuned, RL-ViGen system),
still interleaved (harness/procs.py), and `--processes` puts each side in its own worker under one setting.
"""
from __future__ import annotations

import argparse
import statistics
import sys
from typing import Callable, Dict

import torch

import harness  # noqa: F401  (the repository on sys.path)
from harness import rlvigen as P
from harness.limit import add_allocator_option, apply_allocator, gemm_rates, report_limit
from harness.machine import cpu_model, load_average
from harness.procs import close_sides, make_sides
from harness.timing import interleaved, warm_up

SIZES = {"paper": P.Sizes(1024, 256), "cpu": P.Sizes(256, 64), "smoke": P.Sizes(32, 4)}
HISTORY = 10                  # configs/drq/backbone.yaml ddpg.history (the paper's Robosuite PEAC table)


def peac_batch(s: P.Sizes, seed: int = 0) -> Dict[str, torch.Tensor]:
    b = P.make_batch(s, seed)
    del b["reward"]
    g = torch.Generator().manual_seed(seed + 7)
    b["his_obs"] = torch.randint(0, 256, (s.batch, HISTORY, 3 * P.STACK, P.SIZE, P.SIZE), dtype=torch.uint8,
                                 generator=g)
    b["his_action"] = torch.rand(s.batch, HISTORY, P.ACT, generator=g) * 2 - 1
    return b


def ours_update(s: P.Sizes, method: str, extra=()) -> Callable[[], None]:
    if method == "peac":
        agent = P.build_ours(s, [f"ddpg.history={HISTORY}", *extra], method="peac", phase="pretrain")
        batch = peac_batch(s)
    else:
        agent = P.build_ours(s, list(extra))
        batch = P.make_batch(s)
    return lambda: agent.update(batch)


def rlvigen_update(ns, s: P.Sizes) -> Callable[[], None]:
    agent = P.build_official(ns, s, use_tb=False)
    batch = P.official_batch(P.make_batch(s))
    return lambda: agent.update(iter([batch]), 0)


def parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--official", default="", help="RL-ViGen checkout or export (algos/drq.py, utils.py)")
    p.add_argument("--size", default="cpu", choices=["paper", "cpu"],
                   help="paper: width 1024, batch 256; cpu: width 256, batch 64")
    p.add_argument("--methods", default="drq,peac", help="our sides, comma-separated among drq,peac")
    p.add_argument("--rounds", type=int, default=3, help="interleaved rounds (every side once per round)")
    p.add_argument("--reps", type=int, default=1, help="timed updates per side per round")
    p.add_argument("--warmup", type=int, default=1, help="untimed updates per side first")
    p.add_argument("--threads", type=int, default=1)
    p.add_argument("--smoke", action="store_true", help="width 32, batch 4, one round")
    p.add_argument("--no-flops", action="store_true", help="skip the FLOP count and the GEMM rate")
    p.add_argument("--adam-ab", action="store_true",
                   help="also time each of our sides with train.adam=fused (side name suffixed ',fused')")
    add_allocator_option(p)
    return p


def sizes(args) -> P.Sizes:
    return SIZES["smoke" if args.smoke else args.size]


def builders(args) -> Dict[str, Callable[[], Callable[[], None]]]:
    """{side: a builder of that side's update closure}, in the order the sides are timed."""
    s = sizes(args)
    methods = [m for m in args.methods.split(",") if m]
    bad = [m for m in methods if m not in ("drq", "peac")]
    if bad or not methods:
        raise SystemExit(f"--methods: {bad or 'empty'}; choose among drq,peac")
    out: Dict[str, Callable[[], Callable[[], None]]] = {}
    fused = ["train.adam=fused"]
    if "drq" in methods:
        out["ours/drq"] = lambda: ours_update(s, "drq")
        if args.adam_ab:
            out["ours/drq,fused"] = lambda: ours_update(s, "drq", fused)
    if args.official:
        out["rlvigen/drq"] = lambda: rlvigen_update(P.load_rlvigen(args.official), s)
    if "peac" in methods:
        out["ours/peac"] = lambda: ours_update(s, "peac")
        if args.adam_ab:
            out["ours/peac,fused"] = lambda: ours_update(s, "peac", fused)
    return out


def main(argv=None) -> Dict[str, float]:
    argv = list(sys.argv[1:] if argv is None else argv)
    args = parser().parse_args(argv)
    apply_allocator(args.allocator)
    torch.set_num_threads(args.threads)
    s = sizes(args)
    rounds = 1 if args.smoke else args.rounds
    print(f"cpu: {cpu_model()}  torch {torch.__version__}  threads={torch.get_num_threads()}  fp32")
    print(f"size={'smoke' if args.smoke else args.size}: width {s.hidden}, batch {s.batch}, obs ({3 * P.STACK},"
          f"{P.SIZE},{P.SIZE}) uint8, {P.ACT} actions, PEAC history {HISTORY}")
    sides = make_sides(builders(args), args.allocator, "update_throughput_drq.py", argv, args.threads,
                       args.processes)
    if not args.no_flops:                             # the GEMM rate before the rounds too (best_gemm_rates)
        gemm_rates(threads=args.threads)
    warm_up(sides, args.warmup)
    print(f"rounds={rounds} reps={args.reps} (interleaved)")
    t = interleaved(sides, rounds, args.reps, faults=True)
    wall, cpu = t.wall, t.cpu
    print(f"{'side':<14} {'median ms':>10} {'min ms':>9} {'CPU median ms':>14} {'CPU min ms':>11} {'faults/update':>14}")
    for n in sides:
        print(f"{n:<14} {statistics.median(wall[n]):10.1f} {min(wall[n]):9.1f} {statistics.median(cpu[n]):14.1f} "
              f"{min(cpu[n]):11.1f} {statistics.median(t.faults[n]):14.0f}")
    print(f"load average: {load_average()} (other jobs share these cores)")
    out: Dict[str, float] = {}
    for n in sides:
        out[f"update_ms[{n}]"] = statistics.median(wall[n])
        print(f"update_ms[{n}]={statistics.median(wall[n]):.1f}")
    for n in sides:
        print(f"cpu_ms[{n}]={min(cpu[n]):.1f}")
        print(f"page_faults[{n}]={statistics.median(t.faults[n]):.0f}")
    if not args.no_flops:
        out.update(report_limit(sides, {n: min(wall[n]) for n in sides}, args.threads,
                                {n: min(cpu[n]) for n in sides}))
    med = {n: statistics.median(wall[n]) for n in sides}
    cmed = {n: statistics.median(cpu[n]) for n in sides}
    for key, (a, b) in (("speedup[drq]", ("rlvigen/drq", "ours/drq")), ("peac_cost", ("ours/peac", "ours/drq")),
                        ("speedup[drq,fused]", ("rlvigen/drq", "ours/drq,fused")),
                        ("fused_gain[drq]", ("ours/drq", "ours/drq,fused")),
                        ("fused_gain[peac]", ("ours/peac", "ours/peac,fused"))):
        if a in sides and b in sides:
            out[key] = med[a] / med[b]
            print(f"{key}={out[key]:.2f}  ({a} / {b}, median wall; min wall {min(wall[a]) / min(wall[b]):.2f}, "
                  f"median CPU {cmed[a] / cmed[b]:.2f})")
    close_sides(sides)
    return out


if __name__ == "__main__":
    main()

"""Update throughput of the state-based DDPG backbone: ours against the official DDPG and PEAC updates.

    python benchmarks/update_throughput_ddpg.py --official /path/to/CEURL/DMC_state --rounds 2
    python benchmarks/update_throughput_ddpg.py --official /path/to/CEURL/DMC_state --smoke   # tiny sizes
    python benchmarks/update_throughput_ddpg.py --profile 10      # torch.profiler top ops of our PEAC update
    python benchmarks/update_throughput_ddpg.py --size cpu --allocator tuned   # width 256, batch 256, tuned malloc
    python benchmarks/update_throughput_ddpg.py --size cpu --adam-ab   # ours also with train.adam=fused (an option)

Paper size (configs/agent/ddpg.yaml, peac.yaml): width 1024, batch 1024, walker states (24 dims), 6
actions, 5 embodiments, PEAC history 10; fp32 on CPU, one thread (--threads to change), both sides in
one process. Our side: dreamer_peac.backbones.ddpg.agent.DDPGAgent.update(batch) (method=ddpg phase=train, and
method=peac phase=pretrain); the official side: its own `update(replay_iter, step)` (use_tb off, as its
pretrain.yaml) fed one prepared batch through an iterator (benchmarks/harness/ceurl_state.py), so neither side
times its replay sampler. Both draw their exploration noise from torch's RNG and step their real Adam
optimisers.

Timing is INTERLEAVED: each round runs every side `--reps` times, the order rotated from round to round, so
a drifting machine (other jobs on shared cores) slows every side alike. A side's figure is its fastest
update (the least disturbed); the median and the process CPU time are printed too. The ratio is
official / ours (> 1: ours is faster). Last lines, machine-readable: `update_ms[<side>]=<min ms>` and
`speedup[<method>]=<ratio>`; per side also `cpu_ms[]` (fastest process CPU time), `page_faults[]` (median
per update), `flops[]` and `gemm_fraction[]` (benchmarks/harness/limit.py: the update's FLOPs and its FLOP/s
against this machine's fp32 GEMM rate, measured in the same run). `--allocator tuned` runs every side under
dreamer-peac's train.allocator default (the default here, system, is malloc as Python starts);
`--allocator shipped` runs each side in a worker process of its own as it ships (ours tuned, the official
system), still interleaved (harness/procs.py), and `--processes` puts each side in its own worker under one
setting.
"""
from __future__ import annotations

import argparse
import functools
import statistics
import sys
from typing import Callable, Dict

import torch

import harness  # noqa: F401  (the repository on sys.path)
from harness import ceurl_state as O
from harness import ddpg_parity as P
from harness.limit import add_allocator_option, apply_allocator, gemm_rates, report_limit
from harness.machine import cpu_name, load_average
from harness.procs import close_sides, make_sides
from harness.timing import interleaved, warm_up

SMOKE = P.Sizes(hidden=64, batch=64)
CPU = P.Sizes(hidden=256, batch=256)          # configs/ddpg/preset/cpu.yaml


def ours_update(method: str, s: P.Sizes, extra=()) -> Callable[[], None]:
    agent = P.build_ours(method, s, extra)
    batch = P.make_batch(method, s)
    return lambda: agent.update(batch)


def official_update(off, method: str, s: P.Sizes) -> Callable[[], None]:
    agent = P.build_official(off, method, s, use_tb=False)
    batch = O.official_batch(P.make_batch(method, s), history=method != "ddpg")
    return O.update_closure(off, agent, batch)


def profile_peac(s: P.Sizes, top: int) -> None:
    """torch.profiler: the top ops of one of our PEAC pre-training updates by self CPU time."""
    from torch.profiler import ProfilerActivity, profile
    update = ours_update("peac", s)
    update()                                   # warm-up (allocations, Adam state)
    with profile(activities=[ProfilerActivity.CPU]) as prof:
        update()
    print(prof.key_averages().table(sort_by="self_cpu_time_total", row_limit=top))


def parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--official", default="", help="the DMC_state/ folder of a thu-ml/CEURL checkout")
    p.add_argument("--methods", default="ddpg,peac", help="comma-separated among ddpg,peac")
    p.add_argument("--rounds", type=int, default=3, help="interleaved rounds (every side once per round)")
    p.add_argument("--reps", type=int, default=1, help="timed updates per side per round")
    p.add_argument("--warmup", type=int, default=1, help="untimed updates per side first")
    p.add_argument("--smoke", action="store_true", help=f"tiny sizes (width {SMOKE.hidden}, batch {SMOKE.batch})")
    p.add_argument("--size", default="paper", choices=["paper", "cpu"],
                   help="paper: width 1024, batch 1024; cpu: width 256, batch 256 (configs/ddpg/preset/cpu.yaml)")
    p.add_argument("--no-flops", action="store_true", help="skip the FLOP count and the GEMM rate")
    p.add_argument("--adam-ab", action="store_true",
                   help="also time each of our sides with train.adam=fused (side name suffixed ',fused')")
    p.add_argument("--threads", type=int, default=1)
    p.add_argument("--profile", type=int, default=0, metavar="TOP",
                   help="instead of timing: profile one of our PEAC updates, print the TOP ops")
    add_allocator_option(p)
    return p


def sizes(args) -> P.Sizes:
    return SMOKE if args.smoke else (CPU if args.size == "cpu" else P.PAPER)


def methods_of(args):
    methods = [m for m in args.methods.split(",") if m]
    bad = [m for m in methods if m not in ("ddpg", "peac")]
    if bad or not methods:
        raise SystemExit(f"--methods: {bad or 'empty'}; choose among ddpg,peac")
    return methods


@functools.lru_cache(maxsize=None)
def official(path: str):
    """The official DMC_state modules, imported once per process."""
    return O.load_official(path)


def builders(args) -> Dict[str, Callable[[], Callable[[], None]]]:
    """{side: a builder of that side's update closure}, in the order the sides are timed."""
    s = sizes(args)
    out: Dict[str, Callable[[], Callable[[], None]]] = {}
    for m in methods_of(args):
        out[f"ours/{m}"] = (lambda m: lambda: ours_update(m, s))(m)
        if args.adam_ab:
            out[f"ours/{m},fused"] = (lambda m: lambda: ours_update(m, s, ["train.adam=fused"]))(m)
        if args.official:
            out[f"official/{m}"] = (lambda m: lambda: official_update(official(args.official), m, s))(m)
    return out


def main(argv=None) -> Dict[str, float]:
    argv = list(sys.argv[1:] if argv is None else argv)
    args = parser().parse_args(argv)
    apply_allocator(args.allocator)
    torch.set_num_threads(args.threads)
    s = sizes(args)
    methods = methods_of(args)
    print(f"cpu: {cpu_name()}  torch {torch.__version__}  threads={torch.get_num_threads()}  fp32  "
          f"width={s.hidden} batch={s.batch} obs={s.obs_dim} act={s.act_dim} history={s.history}")
    if args.profile:
        profile_peac(s, args.profile)
        return {}
    sides = make_sides(builders(args), args.allocator, "update_throughput_ddpg.py", argv, args.threads,
                       args.processes)
    if not args.no_flops:                             # the GEMM rate before the rounds too (best_gemm_rates)
        gemm_rates(threads=args.threads)
    warm_up(sides, args.warmup, quiet=True)
    print(f"rounds={args.rounds} reps={args.reps} (interleaved)")
    t = interleaved(sides, args.rounds, args.reps, faults=True)
    wall, cpu = t.wall, t.cpu
    print(f"{'side':<16} {'min ms':>9} {'median ms':>10} {'CPU ms (min)':>13} {'CPU ms (median)':>16} "
          f"{'faults/update':>14}")
    for n in sides:
        print(f"{n:<16} {min(wall[n]):9.1f} {statistics.median(wall[n]):10.1f} {min(cpu[n]):13.1f} "
              f"{statistics.median(cpu[n]):16.1f} {statistics.median(t.faults[n]):14.0f}")
    print(f"load average: {load_average()} (other jobs share these cores)")
    out = {}
    for n in sides:
        out[f"update_ms[{n}]"] = min(wall[n])
        print(f"update_ms[{n}]={min(wall[n]):.1f}")
    for n in sides:
        print(f"cpu_ms[{n}]={min(cpu[n]):.1f}")
        print(f"page_faults[{n}]={statistics.median(t.faults[n]):.0f}")
    if not args.no_flops:
        out.update(report_limit(sides, {n: min(wall[n]) for n in sides}, args.threads,
                                {n: min(cpu[n]) for n in sides}))
    if args.official:
        for m in methods:
            ratio = min(wall[f"official/{m}"]) / min(wall[f"ours/{m}"])
            cpu_ratio = min(cpu[f"official/{m}"]) / min(cpu[f"ours/{m}"])
            out[f"speedup[{m}]"] = ratio
            print(f"speedup[{m}]={ratio:.2f}  (CPU time: {cpu_ratio:.2f})")
            if f"ours/{m},fused" in sides:      # train.adam=fused (an option: it rounds otherwise)
                out[f"speedup[{m},fused]"] = min(wall[f"official/{m}"]) / min(wall[f"ours/{m},fused"])
                print(f"speedup[{m},fused]={out[f'speedup[{m},fused]']:.2f}")
    close_sides(sides)
    return out


if __name__ == "__main__":
    main()

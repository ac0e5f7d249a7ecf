"""Update throughput: ours at one or more precisions, optionally against the official code's update.

    # ours in fp32 against the official update (fp32: it uses AMP on CUDA only), 16x50, paper preset,
    # and ours at the precision a user's run really uses (train.precision=auto: bf16 on a bf16 CPU)
    python benchmarks/update_throughput.py --preset paper --batch 16 --length 50 \
        --precision fp32,auto --official /path/to/CEURL/DMC_image --rounds 3
    # where our time goes (torch.profiler, top ops of one full update by self CPU time)
    python benchmarks/update_throughput.py --preset paper --precision auto --profile 15
    # how many aten ops one update dispatches outside compiled regions, eager and train.compile=true
    python benchmarks/update_throughput.py --preset small --count-ops [--compile]
    # the same count without inductor's code generation (the regions are the same; seconds, not minutes)
    python benchmarks/update_throughput.py --preset paper --count-ops --compile --compile-backend aot_eager
    # train.compile=true against eager, interleaved (the first, untimed update of the compiled side compiles)
    python benchmarks/update_throughput.py --preset paper --precision fp32 --compile-ab --rounds 3 --threads 1
    # backbone=drq: our DrQ update against RL-ViGen's algos/drq.py, and our PEAC-on-DrQ update
    # (runs benchmarks/update_throughput_drq.py with the options after --backbone drq)
    python benchmarks/update_throughput.py --backbone drq --official /path/to/RL-ViGen --size paper --rounds 2

Measurements are INTERLEAVED: each round runs every side once (`--reps` timed updates each, the order
rotated from round to round), so a machine that drifts (other jobs on shared cores) slows every side
alike. Each side's FASTEST update over all rounds is its figure (the least-disturbed run); the median is
printed too. The ratio is official_min / ours_min (> 1: ours is faster).

Random uint8 frames; method `dreamer`, phase `train` (world model with a reward head) unless --method /
--phase say otherwise (the official comparison is for dreamer/train: its DreamerAgent with the
fine-tuning settings). The last lines are machine-readable: `full_update_ms[<side>]=<min ms>`, and with
--official `speedup[<ours side>]=<ratio>`.
"""
from __future__ import annotations

import argparse
import contextlib
import os
import resource
import statistics
import sys
import time
import types
from typing import Callable, Dict

import numpy as np
import torch

import harness  # noqa: F401  (the repository on sys.path)
from harness import ceurl_image
from harness.limit import add_allocator_option, apply_allocator, gemm_rates, report_limit
from harness.machine import cpu_model, load_average
from harness.procs import close_sides, make_sides
from harness.scripts import run_script, take_option
from harness.timing import interleaved, warm_up
from dreamer_peac.backbones.dreamer.agent import Agent  # noqa: E402
from dreamer_peac.config import load_config  # noqa: E402
from dreamer_peac.precision import resolve_precision, use_channels_last, use_channels_last_batches  # noqa: E402

A, N, STATE_DIM = 6, 4, 24


def make_batch(B, T, A, N, obs, state_dim, device, reward=True):
    g = torch.Generator().manual_seed(0)
    b = dict(action=torch.rand(B, T, A, generator=g) * 2 - 1,
             is_first=torch.zeros(B, T, dtype=torch.bool),
             embodiment_id=torch.randint(0, N, (B, 1), generator=g).expand(B, T).clone())
    b["is_first"][:, 0] = True
    if obs == "pixels":
        b["image"] = torch.randint(0, 256, (B, T, 3, 64, 64), dtype=torch.uint8, generator=g)
    else:
        b["state"] = torch.randn(B, T, state_dim, generator=g)
    if reward:
        b["reward"] = torch.rand(B, T, generator=g)
    return {k: v.to(device) for k, v in b.items()}


def build_ours(args, precision: str, device, compile_: bool = None) -> Agent:
    compile_ = args.compile if compile_ is None else compile_
    over = [f"preset={args.preset}", f"method={args.method}", f"phase={args.phase}",
            f"train.precision={precision}", f"model.obs={args.obs}", f"train.compile={compile_}",
            f"train.device={device.type}"]
    if args.phase == "finetune":
        over.append("snapshot=none")
    cfg = load_config(over)
    obs_space = {"image": ((3, 64, 64), np.uint8)} if args.obs == "pixels" else \
        {"state": ((STATE_DIM,), np.float32)}
    return Agent(cfg, obs_space, A, N, device)


def use_backend(backend: str) -> None:
    """Every compiled region of ours uses `backend` (world_model.compile_options, which the agent reads)."""
    from dreamer_peac.backbones.dreamer import world_model
    world_model.compile_options = lambda device: dict(dynamic=False, backend=backend)


def official_sizes(preset: str):
    """None at the paper preset (the official config as it is); otherwise the official config resized to our
    preset's sizes (ceurl_image.official_config's fields), so both sides run the same architecture."""
    if preset == "paper":
        return None
    m = load_config([f"preset={preset}"])
    return types.SimpleNamespace(deter=m.model.rssm.deter, hidden=m.model.rssm.hidden, stoch=m.model.rssm.stoch,
                                 classes=m.model.rssm.classes, depth=m.model.encoder.cnn_depth,
                                 layers=m.model.head_layers, units=m.model.head_units,
                                 disc_units=m.method.disc_units, skill_units=m.method.skill_units,
                                 num_embodiments=N, act_dim=A)


def build_official_update(args, device) -> Callable[[], None]:
    """-> a closure running one official `agent.update` (real optimisers) on the same batch."""
    if (args.method, args.phase, args.obs) != ("dreamer", "train", "pixels"):
        raise SystemExit("--official compares method=dreamer phase=train obs=pixels only")
    off = ceurl_image.load_official(args.official)
    with contextlib.redirect_stdout(open(os.devnull, "w")):
        agent = ceurl_image.build_official(off, "dreamer", official_sizes(args.preset), act_dim=A,
                                           device=device.type, precision=32, num_embodiments=N)
    data = ceurl_image.official_batch(make_batch(args.batch, args.length, A, N, "pixels", STATE_DIM, device))
    data = {k: v.to(device) for k, v in data.items()}
    step = [0]

    def update():
        with contextlib.redirect_stdout(open(os.devnull, "w")):
            agent.update(data, step[0])
        step[0] += 1
    return update


PHASES = {"wm.loss": "world-model forward (encoder, RSSM observe, decoder, heads)",
          "method.wm_losses": "method losses on the world model (e.g. PEAC's discriminator)",
          "method.aux_losses": "method regressors (LBS head, DIAYN discriminator) forward",
          "behavior.losses": "imagination rollout + reward + returns + actor/critic losses forward",
          "agent._step": "every backward pass, clipping and optimiser steps"}


def profile(agent: Agent, batch, top: int) -> None:
    """Top ops of one update by self time, and the time of each phase (labelled by wrapping the agent's
    public pieces with record_function here; nothing in the agent is edited)."""
    from torch.profiler import ProfilerActivity, profile as tprofile, record_function

    def label(obj, attr, name):
        fn = getattr(obj, attr)

        def wrapped(*a, **k):
            with record_function(name):
                return fn(*a, **k)
        setattr(obj, attr, wrapped)

    for name in PHASES:
        owner, attr = name.split(".")
        label({"wm": agent.wm, "method": agent.method, "behavior": agent.behavior, "agent": agent}[owner],
              attr, name)
    acts = [ProfilerActivity.CPU] + ([ProfilerActivity.CUDA] if agent.device.type == "cuda" else [])
    with tprofile(activities=acts, record_shapes=False) as prof:
        agent.update(batch)
    key = "self_cuda_time_total" if agent.device.type == "cuda" else "self_cpu_time_total"
    events = prof.key_averages()
    print(events.table(sort_by=key, row_limit=top))
    total = sum(e.self_cpu_time_total for e in events)
    print(f"{'phase':<20} {'CPU total ms':>12} {'share':>6}  what")
    for e in events:
        if e.key in PHASES:
            print(f"{e.key:<20} {e.cpu_time_total / 1000:12.1f} {e.cpu_time_total / total:6.1%}  {PHASES[e.key]}")


# profiler events that open a compiled region (dynamo frame, AOTAutograd forward/backward, inductor graph)
COMPILED_MARKERS = ("Torch-Compiled Region", "CompiledFunction", "## Call CompiledFxGraph")


def count_ops(agent: Agent, batch) -> Dict[str, object]:
    """The top-level aten ops of one `agent.update(batch)` outside compiled regions (torch.profiler).

    An op is counted when it is an `aten::` event with no `aten::` ancestor (aten::linear counts once, not
    its addmm) and no compiled-region ancestor (COMPILED_MARKERS: inside, inductor's kernels and extern
    calls run as one graph). Backward ops are counted likewise: the autograd engine runs them at top level.
    Each is roughly one dispatch from Python or the autograd engine (and one kernel launch on a GPU).
    -> {"outside": n, "regions": outermost compiled-region calls (forward and backward),
        "by_op": {name: n} (largest first)}."""
    from torch.profiler import ProfilerActivity, profile as tprofile
    with tprofile(activities=[ProfilerActivity.CPU]) as prof:
        agent.update(batch)
    by_op: Dict[str, int] = {}
    regions = 0
    stack = [(e, False) for e in prof.events() if e.cpu_parent is None]
    while stack:
        e, inside = stack.pop()
        aten = e.name.startswith("aten::")
        marker = e.name.startswith(COMPILED_MARKERS)
        if marker and not inside:
            regions += 1
        if aten and not inside:
            by_op[e.name] = by_op.get(e.name, 0) + 1
        stack.extend((c, inside or aten or marker) for c in e.cpu_children)
    by_op = dict(sorted(by_op.items(), key=lambda kv: -kv[1]))
    return {"outside": sum(by_op.values()), "regions": regions, "by_op": by_op}


def parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--preset", default="paper", choices=["paper", "small", "cpu"])
    p.add_argument("--batch", type=int, default=16)
    p.add_argument("--length", type=int, default=50)
    p.add_argument("--precision", default="fp32",
                   help="comma-separated among auto,fp32,bf16,fp16; auto = what train.precision=auto picks "
                        "(the precision a user's run uses)")
    p.add_argument("--device", default="cpu", choices=["cpu", "cuda"])
    p.add_argument("--rounds", type=int, default=3, help="interleaved rounds (each side once per round)")
    p.add_argument("--reps", type=int, default=1, help="timed updates per side per round")
    p.add_argument("--warmup", type=int, default=1, help="untimed updates per side first")
    p.add_argument("--official", default="", help="a CEURL DMC_image/ checkout: also time its update")
    p.add_argument("--method", default="dreamer")
    p.add_argument("--phase", default="train", choices=["train", "pretrain", "finetune"])
    p.add_argument("--obs", default="pixels", choices=["pixels", "state"])
    p.add_argument("--compile", action="store_true", help="train.compile=true for every side of ours")
    p.add_argument("--compile-ab", action="store_true",
                   help="also time each precision of ours with train.compile=true (side `ours[<prec>,compiled]`), "
                        "interleaved with the eager side; the compile happens in the warm-up")
    p.add_argument("--nchw-batches", action="store_true",
                   help="also time ours[fp32] with NCHW training batches (CPU fp32 makes them channels_last): "
                        "an A/B of that layout")
    p.add_argument("--threads", type=int, default=0)
    p.add_argument("--profile", type=int, default=0, metavar="TOP",
                   help="instead of timing: profile one full update of the first precision, print TOP ops")
    p.add_argument("--count-ops", action="store_true",
                   help="instead of timing: count the top-level aten ops of one update outside compiled "
                        "regions (count_ops), for the first precision, after --warmup updates")
    p.add_argument("--compile-backend", default="",
                   help="with --compile: torch.compile's backend for every region (e.g. aot_eager: dynamo and "
                        "AOTAutograd cut the same regions as inductor but generate no code, so --count-ops "
                        "counts the ops outside them in seconds instead of a long inductor compile)")
    p.add_argument("--adam", default="device", choices=["device", "foreach", "fused"],
                   help="the agent's Adam implementation: device (precision.adam_options: fused on CUDA, foreach "
                        "on the CPU), or foreach / fused on any device (e.g. the CUDA choice counted on a CPU)")
    p.add_argument("--no-flops", action="store_true", help="skip the FLOP count and the GEMM rate (CPU only)")
    add_allocator_option(p)
    return p


def precisions_of(args):
    precisions = [x for x in args.precision.split(",") if x]
    bad = [x for x in precisions if x not in ("auto", "fp32", "bf16", "fp16")]
    if bad or not precisions:
        raise SystemExit(f"--precision: {bad or 'empty'}; choose among auto,fp32,bf16,fp16")
    return precisions


def builders(args) -> Dict[str, Callable[[], Callable[[], None]]]:
    """{side: a builder of that side's update closure} for the timing, in the order the sides are timed."""
    device = torch.device(args.device)
    batch = [None]

    def the_batch():
        if batch[0] is None:
            batch[0] = make_batch(args.batch, args.length, A, N, args.obs, STATE_DIM, device,
                                  reward=args.phase != "pretrain")
        return batch[0]

    def ours(prec, compile_=None, nchw=False):
        def build():
            agent = build_ours(args, prec, device, compile_=compile_)
            if nchw:
                agent.wm.channels_last = False
            b = the_batch()
            return lambda: agent.update(b)
        return build

    out: Dict[str, Callable[[], Callable[[], None]]] = {}
    for prec in precisions_of(args):
        resolved = resolve_precision(prec, device)
        label = f"ours[{prec}={resolved}]" if prec == "auto" else f"ours[{resolved}]"
        out[label] = ours(prec)
        if args.compile_ab and not args.compile:
            out[label[:-1] + ",compiled]"] = ours(prec, compile_=True)
        if (args.nchw_batches and args.obs == "pixels" and resolved == "fp32" and use_channels_last_batches(device, resolved)
                and not use_channels_last(device, resolved)):
            out[label[:-1] + ",nchw]"] = ours(prec, nchw=True)
    if args.official:
        out["official[fp32]"] = lambda: build_official_update(args, device)
    return out


def main(argv=None):
    argv = list(sys.argv[1:] if argv is None else argv)
    backbone = take_option(argv, "--backbone")
    if backbone == "drq":
        rc, _ = run_script("update_throughput_drq.py", argv)
        if rc:
            raise SystemExit(rc)
        return
    if backbone not in (None, "dreamer"):
        raise SystemExit(f"--backbone {backbone!r}: choices dreamer, drq (ddpg: "
                             "benchmarks/update_throughput_ddpg.py)")
    args = parser().parse_args(argv)
    apply_allocator(args.allocator)
    if args.threads:
        torch.set_num_threads(args.threads)
    device = torch.device(args.device)
    precisions = precisions_of(args)
    if args.compile_backend:
        use_backend(args.compile_backend)
    if args.adam != "device":
        from dreamer_peac.backbones.dreamer import agent as agent_module
        agent_module.adam_options = lambda device, kind=args.adam: {kind: True}
    if args.count_ops or args.profile:
        batch = make_batch(args.batch, args.length, A, N, args.obs, STATE_DIM, device,
                           reward=args.phase != "pretrain")
        agent = build_ours(args, precisions[0], device)
        label = (f"ours[{precisions[0]}={agent.precision}]" if precisions[0] == "auto"
                 else f"ours[{agent.precision}]")
        if args.count_ops:
            t = time.perf_counter()
            for _ in range(max(args.warmup, 1)):      # the first update compiles (train.compile)
                agent.update(batch)
            warm_s = time.perf_counter() - t
            c = count_ops(agent, batch)
            top = ", ".join(f"{k.split('::')[1]} {v}" for k, v in list(c["by_op"].items())[:12])
            print(f"{label} preset={args.preset} batch={args.batch}x{args.length} method={args.method} "
                  f"phase={args.phase} compile={args.compile}: warm-up {warm_s:.1f} s")
            print(f"top ops outside compiled regions: {top}")
            print(f"compiled_region_calls={c['regions']}")
            print(f"aten_ops_outside_compiled={c['outside']}")
            return
        for _ in range(max(args.warmup, 1)):
            agent.update(batch)
        print(f"profile of one full update, {label}, preset={args.preset} batch={args.batch}x{args.length}")
        profile(agent, batch, args.profile)
        return
    sides = make_sides(builders(args), args.allocator, "update_throughput.py", argv,
                       args.threads or torch.get_num_threads(), args.processes)
    if device.type == "cuda":
        torch.cuda.reset_peak_memory_stats()
    if device.type == "cpu" and not args.no_flops:    # the GEMM rate before the rounds too (best_gemm_rates)
        gemm_rates(threads=torch.get_num_threads())
    warm_up(sides, args.warmup)
    print(f"cpu: {cpu_model()}; torch {torch.__version__}")
    print(f"device={device} preset={args.preset} batch={args.batch}x{args.length} threads={torch.get_num_threads()} "
          f"method={args.method} phase={args.phase} rounds={args.rounds} reps={args.reps} (interleaved)")
    t = interleaved(sides, args.rounds, args.reps, sync=torch.cuda.synchronize if device.type == "cuda" else None,
                    faults=True)
    times, cpu = t.wall, t.cpu
    print(f"{'side':<24} {'min ms':>9} {'median ms':>10} {'updates/s (min)':>16} {'CPU ms (min)':>13} "
          f"{'faults/update':>14}")
    for name, ts in times.items():
        print(f"{name:<24} {min(ts):9.1f} {statistics.median(ts):10.1f} {1000 / min(ts):16.3f} {min(cpu[name]):13.1f} "
              f"{statistics.median(t.faults[name]):14.0f}")
    print(f"load average: {load_average()} (other jobs share these cores)")
    if device.type == "cuda":
        print(f"peak_cuda_memory_mb={torch.cuda.max_memory_allocated() / 2**20:.0f}")
    print(f"peak_rss_mb={resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024:.0f}")
    for name, ts in times.items():
        print(f"full_update_ms[{name}]={min(ts):.1f}")
    for name in times:
        print(f"page_faults[{name}]={statistics.median(t.faults[name]):.0f}")
    if device.type == "cpu" and not args.no_flops:
        report_limit(sides, {n: min(ts) for n, ts in times.items()}, torch.get_num_threads(),
                     {n: min(cpu[n]) for n in times})
    if args.official:
        ref = min(times["official[fp32]"])
        for name, ts in times.items():
            if name.startswith("ours"):
                print(f"speedup[{name}]={ref / min(ts):.2f}")
        ref_cpu = min(cpu["official[fp32]"])
        for name in times:
            if name.startswith("ours"):
                print(f"cpu_speedup[{name}]={ref_cpu / min(cpu[name]):.2f}")
    close_sides(sides)


if __name__ == "__main__":
    main()

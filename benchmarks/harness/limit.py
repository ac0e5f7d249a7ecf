"""How close an update comes to what this CPU can do, and the process's malloc setting for every side.

- `gemm_rate`: the machine's fp32 GEMM rate, measured now: a large square matmul (torch.mm, n = 2048 by
  default) on the thread count the benchmark times with (one by default), the fastest of a few calls.
- `update_flops`: the floating-point operations of one call (torch.utils.flop_counter.FlopCounterMode:
  matmuls, convolutions and their backward passes; the element-wise ops, the optimiser and the losses are
  not counted, so the fraction below is that of the GEMM-like arithmetic).
- `limit_lines`: per side, GFLOP per update and the achieved FLOP/s (FLOPs / the side's fastest update)
  as a fraction of the measured GEMM rate.
- `add_allocator_option` / `apply_allocator`: `--allocator system|tuned`, dreamer_peac.allocator applied to
  the whole benchmark process, so every side (ours and the official) runs under the same malloc setting.
"""
from __future__ import annotations

import time
from typing import Callable, Dict, List, Sequence

import torch


def gemm_rate(n: int = 2048, threads: int = 1, calls: int = 5) -> float:
    """fp32 FLOP/s of an n x n x n torch.mm on `threads` threads (the fastest of `calls`)."""
    before = torch.get_num_threads()
    torch.set_num_threads(threads)
    try:
        g = torch.Generator().manual_seed(0)
        a, b = torch.randn(n, n, generator=g), torch.randn(n, n, generator=g)
        out = torch.empty(n, n)
        torch.mm(a, b, out=out)                                   # warm-up
        best = float("inf")
        for _ in range(calls):
            t = time.perf_counter()
            torch.mm(a, b, out=out)
            best = min(best, time.perf_counter() - t)
    finally:
        torch.set_num_threads(before)
    return 2.0 * n ** 3 / best


def update_flops(fn: Callable[[], object]) -> int:
    """FLOPs of one call of `fn` as torch's flop counter sees them (matmul / conv, forward and backward)."""
    from torch.utils.flop_counter import FlopCounterMode

    with FlopCounterMode(display=False) as counter:
        fn()
    return int(counter.get_total_flops())


def limit_lines(flops: Dict[str, int], best_ms: Dict[str, float], rate: float, threads: int) -> List[str]:
    """Printable lines: the GEMM rate, then per side GFLOP/update, GFLOP/s and the fraction of the rate;
    the machine-readable `flops[<side>]=` and `gemm_fraction[<side>]=` last."""
    lines = [f"fp32 GEMM rate (2048^3 torch.mm, {threads} thread{'s' if threads != 1 else ''}, fastest of 5): "
             f"{rate / 1e9:.1f} GFLOP/s"]
    for n, f in flops.items():
        achieved = f / (best_ms[n] / 1000)
        lines.append(f"{n:<16} {f / 1e9:8.2f} GFLOP/update  {achieved / 1e9:7.1f} GFLOP/s  "
                     f"{100 * achieved / rate:5.1f}% of the GEMM rate (fastest update)")
    for n, f in flops.items():
        lines.append(f"flops[{n}]={f}")
        lines.append(f"gemm_fraction[{n}]={f / (best_ms[n] / 1000) / rate:.3f}")
    return lines


def report_limit(sides: Dict[str, Callable[[], object]], best_ms: Dict[str, float], threads: int,
                 names: Sequence[str] = ()) -> Dict[str, float]:
    """Count each side's FLOPs (one more call each, after the timing), measure the GEMM rate, print
    `limit_lines`. -> {gemm_fraction[<side>]: fraction}."""
    flops = {n: update_flops(sides[n]) for n in (names or sides)}
    rate = gemm_rate(threads=threads)
    for line in limit_lines(flops, best_ms, rate, threads):
        print(line, flush=True)
    return {f"gemm_fraction[{n}]": f / (best_ms[n] / 1000) / rate for n, f in flops.items()}


def add_allocator_option(parser) -> None:
    parser.add_argument("--allocator", default="system", choices=("system", "tuned"),
                        help="malloc for the whole process, every side alike: system (as Python starts) or "
                             "tuned (dreamer_peac.allocator: glibc mallopt M_MMAP_MAX=0, M_TRIM_THRESHOLD, "
                             "M_TOP_PAD=1G, the train.allocator default of dreamer-peac's commands)")


def apply_allocator(mode: str) -> str:
    """Apply `mode` to this process, print and return the line saying what holds."""
    from dreamer_peac import allocator

    line = allocator.apply(mode) + " [every side of this benchmark]"
    print(line, flush=True)
    return line

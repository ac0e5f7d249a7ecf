"""How close an update comes to what this CPU can do, and the process's malloc setting for every side.

- `gemm_rate`: the machine's fp32 GEMM rate, measured now: a large square matmul (torch.mm, n = 2048 by
  default) on the thread count the benchmark times with (one by default), the fastest of a few calls.
- `update_flops`: the floating-point operations of one call (torch.utils.flop_counter.FlopCounterMode:
  matmuls, convolutions and their backward passes; the element-wise ops, the optimiser and the losses are
  not counted, so the fraction below is that of the GEMM-like arithmetic).
- `limit_lines`: per side, GFLOP per update and the achieved FLOP/s (FLOPs / the side's fastest update)
  as a fraction of the measured GEMM rate; also by process CPU time (FLOPs / the least CPU time against
  the GEMM's FLOPs per CPU second), the figure a loaded machine disturbs less.
- `add_allocator_option` / `apply_allocator`: `--allocator system|tuned`, dreamer_peac.allocator applied to
  the whole benchmark process, so every side (ours and the official) runs under the same malloc setting.
"""
from __future__ import annotations

import time
from typing import Callable, Dict, List, Optional, Sequence

import torch


def gemm_rates(n: int = 2048, threads: int = 1, calls: int = 5) -> Dict[str, float]:
    """fp32 FLOP/s of an n x n x n torch.mm on `threads` threads, the fastest of `calls`, by the wall clock
    and by the process CPU time ({"wall": ..., "cpu": ...}; on a loaded machine the CPU figure is the
    steadier one, as it leaves out the time the process waits for a core)."""
    before = torch.get_num_threads()
    torch.set_num_threads(threads)
    try:
        g = torch.Generator().manual_seed(0)
        a, b = torch.randn(n, n, generator=g), torch.randn(n, n, generator=g)
        out = torch.empty(n, n)
        torch.mm(a, b, out=out)                                   # warm-up
        wall = cpu = float("inf")
        for _ in range(calls):
            w, c = time.perf_counter(), time.process_time()
            torch.mm(a, b, out=out)
            wall, cpu = min(wall, time.perf_counter() - w), min(cpu, time.process_time() - c)
    finally:
        torch.set_num_threads(before)
    flops = 2.0 * n ** 3
    out = {"wall": flops / wall, "cpu": flops / max(cpu, 1e-9)}
    seen = _BEST.setdefault((n, threads), {"wall": 0.0, "cpu": 0.0})
    for k, v in out.items():
        seen[k] = max(seen[k], v)
    return out


_BEST: Dict[tuple, Dict[str, float]] = {}      # (n, threads) -> the fastest rates measured in this process


def best_gemm_rates(n: int = 2048, threads: int = 1) -> Dict[str, float]:
    """The fastest rates of every `gemm_rates(n, threads)` so far in this process (a benchmark measures
    before its rounds and after them: a rate that another process on the machine slowed once is not kept)."""
    return dict(_BEST[(n, threads)])


def gemm_rate(n: int = 2048, threads: int = 1, calls: int = 5) -> float:
    """fp32 FLOP/s of an n x n x n torch.mm by the wall clock (`gemm_rates`)."""
    return gemm_rates(n, threads, calls)["wall"]


def update_flops(fn: Callable[[], object]) -> int:
    """FLOPs of one call of `fn` as torch's flop counter sees them (matmul / conv, forward and backward)."""
    if callable(getattr(fn, "flops", None)):         # a side in a worker (harness/procs.py) counts its own
        return int(fn.flops())
    from torch.utils.flop_counter import FlopCounterMode

    with FlopCounterMode(display=False) as counter:
        fn()
    return int(counter.get_total_flops())


def limit_lines(flops: Dict[str, int], best_ms: Dict[str, float], rate: float, threads: int,
                best_cpu_ms: Optional[Dict[str, float]] = None, cpu_rate: Optional[float] = None) -> List[str]:
    """Printable lines: the GEMM rate, then per side GFLOP/update, GFLOP/s and the fraction of the rate
    (wall: the fastest update against the wall-clock rate; cpu, when given: the least process CPU time
    against the CPU-time rate); the machine-readable `flops[<side>]=`, `gemm_fraction[<side>]=` (wall) and
    `gemm_fraction_cpu[<side>]=` last."""
    s = "s" if threads != 1 else ""
    lines = [f"fp32 GEMM rate (2048^3 torch.mm, {threads} thread{s}, fastest of 5): {rate / 1e9:.1f} GFLOP/s wall"
             + (f", {cpu_rate / 1e9:.1f} GFLOP/s per CPU second" if cpu_rate else "")]
    frac = {n: f / (best_ms[n] / 1000) / rate for n, f in flops.items()}
    frac_cpu = ({n: f / (best_cpu_ms[n] / 1000) / cpu_rate for n, f in flops.items()}
                if best_cpu_ms and cpu_rate else {})
    for n, f in flops.items():
        achieved = f / (best_ms[n] / 1000)
        line = (f"{n:<16} {f / 1e9:8.2f} GFLOP/update  {achieved / 1e9:7.1f} GFLOP/s  "
                f"{100 * frac[n]:5.1f}% of the GEMM rate (fastest update)")
        if n in frac_cpu:
            line += f", {100 * frac_cpu[n]:5.1f}% by CPU time"
        lines.append(line)
    for n, f in flops.items():
        lines.append(f"flops[{n}]={f}")
        lines.append(f"gemm_fraction[{n}]={frac[n]:.3f}")
        if n in frac_cpu:
            lines.append(f"gemm_fraction_cpu[{n}]={frac_cpu[n]:.3f}")
    return lines


def report_limit(sides: Dict[str, Callable[[], object]], best_ms: Dict[str, float], threads: int,
                 best_cpu_ms: Optional[Dict[str, float]] = None, names: Sequence[str] = ()) -> Dict[str, float]:
    """Count each side's FLOPs (one more call each, after the timing), measure the GEMM rate, print
    `limit_lines` against the fastest GEMM rate of this process (`best_gemm_rates`: a benchmark also
    measures it before its rounds with `gemm_rates`). -> {gemm_fraction[<side>]: fraction (wall)}."""
    flops = {n: update_flops(sides[n]) for n in (names or sides)}
    now = gemm_rates(threads=threads)
    rates = best_gemm_rates(threads=threads)
    if rates["wall"] > now["wall"] * 1.02:
        print(f"fp32 GEMM rate now {now['wall'] / 1e9:.1f} GFLOP/s wall; the fastest measured in this run "
              f"(before the rounds) is used", flush=True)
    for line in limit_lines(flops, best_ms, rates["wall"], threads, best_cpu_ms, rates["cpu"]):
        print(line, flush=True)
    return {f"gemm_fraction[{n}]": f / (best_ms[n] / 1000) / rates["wall"] for n, f in flops.items()}


def add_allocator_option(parser) -> None:
    parser.add_argument("--allocator", default="system", choices=("system", "tuned", "shipped"),
                        help="malloc, every side alike: system (as Python starts) or tuned "
                             "(dreamer_peac.allocator: glibc mallopt M_MMAP_MAX=0, M_TRIM_THRESHOLD, "
                             "M_TOP_PAD=1G, the train.allocator default of dreamer-peac's commands); shipped: "
                             "each side as it ships (ours tuned, the official system), each side in a worker "
                             "process of its own (harness/procs.py)")
    parser.add_argument("--processes", action="store_true",
                        help="each side in a worker process of its own under --allocator (implied by shipped)")


def apply_allocator(mode: str) -> str:
    """Apply `mode` to this process, print and return the line saying what holds."""
    from dreamer_peac import allocator

    if mode == "shipped":
        line = "allocator: shipped (each side in its own worker: ours tuned, the official system)"
        print(line, flush=True)
        return line
    line = allocator.apply(mode) + " [every side of this benchmark]"
    print(line, flush=True)
    return line

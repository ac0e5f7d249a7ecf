"""Timing two or more sides fairly on a shared machine: interleaved rounds, the order rotated each round.

A machine that drifts (other jobs on shared cores) then slows every side alike. Each call of a side is timed
by the wall clock and by the process CPU time (all threads; less sensitive than the wall clock to other
jobs), and, when asked, by the page faults it caused (minor + major, from getrusage, read outside the timed
window). A side may return a `Measured` (a side running in a worker process, harness/procs.py): its own
figures then stand for the call, not this process's clocks.
"""
from __future__ import annotations

import contextlib
import io
import resource
import time
from dataclasses import dataclass, field
from typing import Callable, Dict, Iterator, List, Optional, Sequence, Tuple

Side = Callable[[], object]


@dataclass
class Measured:
    """What a side measured of its own call: wall ms, CPU ms and page faults of the process it ran in."""
    wall_ms: float
    cpu_ms: float
    faults: int


def rounds(names: Sequence[str], n: int) -> Iterator[Tuple[int, List[str]]]:
    """(r, the order of round r) for r < n: the names rotated left by r."""
    names = list(names)
    for r in range(n):
        k = r % len(names) if names else 0
        yield r, names[k:] + names[:k]


def page_faults() -> int:
    """Minor + major page faults of this process so far."""
    u = resource.getrusage(resource.RUSAGE_SELF)
    return u.ru_minflt + u.ru_majflt


@dataclass
class Timings:
    """Per side, one entry per timed call: wall ms, process CPU ms, page faults (when measured)."""
    wall: Dict[str, List[float]] = field(default_factory=dict)
    cpu: Dict[str, List[float]] = field(default_factory=dict)
    faults: Dict[str, List[int]] = field(default_factory=dict)


def say(line: str) -> None:
    print(line, flush=True)


def interleaved(sides: Dict[str, Side], n_rounds: int, reps: int = 1, sync: Optional[Callable[[], None]] = None,
                faults: bool = False, log: Optional[Callable[[str], None]] = say) -> Timings:
    """Round-robin timing: each round calls every side `reps` times, in the order `rounds` gives. `sync`
    (e.g. torch.cuda.synchronize) runs before the clock starts and before it stops. After each round `log`
    gets `round r/n: <side> <its last wall ms> ms ...` in the round's order (None: silent)."""
    t = Timings({n: [] for n in sides}, {n: [] for n in sides}, {n: [] for n in sides} if faults else {})
    for r, order in rounds(list(sides), n_rounds):
        for n in order:
            for _ in range(reps):
                f0 = page_faults() if faults else 0
                if sync is not None:
                    sync()
                w0, c0 = time.perf_counter(), time.process_time()
                got = sides[n]()
                if sync is not None:
                    sync()
                w1, c1 = time.perf_counter(), time.process_time()
                if isinstance(got, Measured):
                    t.wall[n].append(got.wall_ms)
                    t.cpu[n].append(got.cpu_ms)
                    if faults:
                        t.faults[n].append(got.faults)
                    continue
                t.wall[n].append((w1 - w0) * 1000)
                t.cpu[n].append((c1 - c0) * 1000)
                if faults:
                    t.faults[n].append(page_faults() - f0)
        if log is not None:
            log(f"round {r + 1}/{n_rounds}: " + "  ".join(f"{n} {t.wall[n][-1]:.0f} ms" for n in order))
    return t


def warm_up(sides: Dict[str, Side], n: int, announce: bool = True, quiet: bool = False) -> None:
    """`n` untimed calls of each side. `announce`: a line per side with its warm-up seconds; `quiet`: what
    the sides print goes nowhere (and nothing is announced)."""
    for name, fn in sides.items():
        t = time.perf_counter()
        with contextlib.redirect_stdout(io.StringIO()) if quiet else contextlib.nullcontext():
            for _ in range(n):
                fn()
        if announce and not quiet:
            print(f"warm-up {name}: {time.perf_counter() - t:.1f} s ({n} updates)", flush=True)


def env_steps_per_s(env, actions) -> float:
    """Agent steps per second of `env.step` over `actions` (an episode that ends is reset, unseeded)."""
    t0 = time.perf_counter()
    for a in actions:
        _, _, term, trunc, _ = env.step(a)
        if term or trunc:
            env.reset()
    return len(actions) / (time.perf_counter() - t0)

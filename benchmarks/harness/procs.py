"""Sides that run in worker processes of their own, each under its own malloc setting.

The allocator setting (`dreamer_peac.allocator`) holds for a whole process, so "ours as it ships (tuned
malloc) against the official as it ships (glibc's default)" cannot be timed in one process. Here each side
lives in a worker process started once (`python benchmarks/harness/procs.py --worker ...`): the worker applies
its allocator before anything else is imported, imports the benchmark script by its path, builds the side
as the script's own main does, `builders(parser().parse_args(argv))[name]()` (argv: the benchmark's own
command line), and then waits for commands on its stdin.
The parent's `ProcessSide` is a side like any other (`timing.interleaved` calls it): a call asks the worker
for one timed call and returns what the worker measured there (`timing.Measured`: wall ms, the worker's CPU
ms, its page faults), so the rounds stay interleaved (one side runs at a time) and the CPU time and the page
faults are the worker's own. `ProcessSide.flops()` counts one call's FLOPs in the worker
(`limit.update_flops`).

Commands, one per line: `call` -> {"wall_ms", "cpu_ms", "faults"}; `flops` -> {"flops"}; `quit`. Replies
are one JSON line each on the worker's original stdout; everything the side prints goes to stderr.

`make_sides(builders, mode, ...)`: the in-process sides (`mode` system | tuned: every side under that
setting, the process's own) or worker sides (`mode` shipped: ours tuned, the official system; or
`processes=True` with system | tuned: every side under that setting, each in its own worker).
"""
from __future__ import annotations

import argparse
import importlib.util
import json
import os
import resource
import subprocess
import sys
import time
from pathlib import Path
from typing import Callable, Dict, List, Mapping, Optional, Sequence

if __package__ in (None, ""):                       # run as a script: the worker
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from harness import BENCHMARKS  # noqa: E402
from harness.timing import Measured, Side  # noqa: E402

MODES = ("system", "tuned", "shipped")


def is_official(name: str) -> bool:
    """A side of an official code base: every side whose name does not start with `ours`."""
    return not name.startswith("ours")


def allocator_of(name: str, mode: str) -> str:
    """The setting side `name` runs under: `mode` itself, or with `shipped` what each side ships with."""
    if mode == "shipped":
        return "system" if is_official(name) else "tuned"
    return mode


class WorkerError(RuntimeError):
    pass


class ProcessSide:
    """Side `name` of benchmark `script` (a file in benchmarks/, or an absolute path) in a worker of its own
    (module doc)."""

    def __init__(self, script: str, name: str, argv: Sequence[str], allocator: str, threads: int = 1):
        self.script, self.name, self.allocator = script, name, allocator
        cmd = [sys.executable, str(Path(__file__).resolve()), "--worker", "--script", script, "--side", name,
               "--allocator", allocator, "--threads", str(threads), "--", *argv]
        env = dict(os.environ, PYTHONUNBUFFERED="1")
        self.proc = subprocess.Popen(cmd, stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True, env=env)
        ready = self._reply()
        self.pid, self.allocator_line = ready["pid"], ready["allocator"]

    def _reply(self) -> dict:
        line = self.proc.stdout.readline()
        if not line:
            rc = self.proc.wait()
            raise WorkerError(f"worker for side {self.name!r} of {self.script} exited with status {rc} "
                              "(its error is above, on stderr)")
        return json.loads(line)

    def _ask(self, command: str) -> dict:
        if self.proc.poll() is not None:
            raise WorkerError(f"worker for side {self.name!r} is gone (status {self.proc.returncode})")
        self.proc.stdin.write(command + "\n")
        self.proc.stdin.flush()
        return self._reply()

    def __call__(self) -> Measured:
        r = self._ask("call")
        return Measured(r["wall_ms"], r["cpu_ms"], r["faults"])

    def flops(self) -> int:
        return int(self._ask("flops")["flops"])

    def close(self) -> None:
        if self.proc.poll() is None:
            try:
                self.proc.stdin.write("quit\n")
                self.proc.stdin.flush()
            except BrokenPipeError:
                pass
            try:
                self.proc.wait(timeout=30)
            except subprocess.TimeoutExpired:
                self.proc.kill()

    def __del__(self):
        try:
            self.close()
        except Exception:
            pass


def make_sides(builders: Mapping[str, Callable[[], Side]], mode: str, script: str, argv: Sequence[str],
               threads: int = 1, processes: bool = False) -> Dict[str, Side]:
    """{name: side}: in this process (`builders[name]()`), or worker sides (`mode == "shipped"` or
    `processes`), each building `script`'s side `name` from `argv` under `allocator_of(name, mode)`."""
    if mode not in MODES:
        raise ValueError(f"--allocator {mode!r}: choose among {', '.join(MODES)}")
    if mode != "shipped" and not processes:
        return {n: b() for n, b in builders.items()}
    sides: Dict[str, Side] = {}
    for n in builders:
        sides[n] = ProcessSide(script, n, argv, allocator_of(n, mode), threads)
        print(f"side {n}: worker pid {sides[n].pid}, {sides[n].allocator_line}", flush=True)
    return sides


def close_sides(sides: Mapping[str, Side]) -> None:
    for s in sides.values():
        if isinstance(s, ProcessSide):
            s.close()


def _load_script(script: str):
    path = Path(script) if Path(script).is_absolute() else BENCHMARKS / script
    if not path.is_file():
        raise FileNotFoundError(f"no benchmark {path}")
    spec = importlib.util.spec_from_file_location(f"_bench_{path.stem}", path)
    mod = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = mod
    spec.loader.exec_module(mod)
    if not (hasattr(mod, "parser") and hasattr(mod, "builders")):
        raise AttributeError(f"{script} has no parser() and builders(args): it cannot run a side in a worker")
    return mod


def _faults() -> int:
    u = resource.getrusage(resource.RUSAGE_SELF)
    return u.ru_minflt + u.ru_majflt


def worker(argv: Optional[List[str]] = None) -> int:
    p = argparse.ArgumentParser(description="one side of a benchmark in a worker (harness/procs.py)")
    p.add_argument("--worker", action="store_true")
    p.add_argument("--script", required=True)
    p.add_argument("--side", required=True)
    p.add_argument("--allocator", required=True, choices=("system", "tuned"))
    p.add_argument("--threads", type=int, default=1)
    p.add_argument("rest", nargs=argparse.REMAINDER)
    args = p.parse_args(argv)
    rest = args.rest[1:] if args.rest[:1] == ["--"] else args.rest
    proto = os.fdopen(os.dup(1), "w")               # replies only; all else printed goes to stderr
    os.dup2(2, 1)
    from dreamer_peac import allocator              # before torch: the setting covers the whole worker
    line = allocator.apply(args.allocator)
    import torch
    torch.set_num_threads(args.threads)
    mod = _load_script(args.script)
    fn = mod.builders(mod.parser().parse_args(rest))[args.side]()

    def reply(obj) -> None:
        proto.write(json.dumps(obj) + "\n")
        proto.flush()

    reply({"pid": os.getpid(), "allocator": line})
    for command in sys.stdin:
        command = command.strip()
        if command == "call":
            f0 = _faults()
            w0, c0 = time.perf_counter(), time.process_time()
            fn()
            if torch.cuda.is_initialized():
                torch.cuda.synchronize()
            w1, c1 = time.perf_counter(), time.process_time()
            reply({"wall_ms": (w1 - w0) * 1000, "cpu_ms": (c1 - c0) * 1000, "faults": _faults() - f0})
        elif command == "flops":
            from harness.limit import update_flops
            reply({"flops": update_flops(fn)})
        elif command == "quit":
            break
        else:
            reply({"error": f"unknown command {command!r}"})
    return 0


if __name__ == "__main__":
    sys.exit(worker())

"""Running another benchmark's command line, for a flag of one benchmark that hands over to another
(`update_throughput.py --backbone drq`, `parity_official.py --backbone ddpg`, `env_throughput.py --robosuite`).

The other script runs in a child interpreter, so that no benchmark imports another's module; what it prints
comes through line by line as it is printed (its stderr goes straight to ours); it runs in our working
directory with our environment, so relative paths in its arguments mean what they mean here.
"""
from __future__ import annotations

import os
import subprocess
import sys
from typing import List, Optional, Sequence, Tuple

from harness import BENCHMARKS


def run_script(name: str, argv: Sequence[str], echo: bool = True) -> Tuple[int, List[str]]:
    """`python benchmarks/<name> <argv>` -> (its exit status, its stdout lines); `echo`: each line is printed
    here too as it arrives."""
    path = BENCHMARKS / name
    if not path.is_file():
        raise FileNotFoundError(f"no benchmark {path}")
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    lines: List[str] = []
    with subprocess.Popen([sys.executable, str(path), *argv], stdout=subprocess.PIPE, text=True, env=env) as proc:
        for line in proc.stdout:
            line = line.rstrip("\n")
            lines.append(line)
            if echo:
                print(line, flush=True)
    return proc.returncode, lines


def take_option(argv: List[str], flag: str) -> Optional[str]:
    """Remove `flag VALUE` from `argv` (edited in place) -> VALUE ('' when it is missing), None without `flag`."""
    if flag not in argv:
        return None
    i = argv.index(flag)
    value = argv[i + 1] if i + 1 < len(argv) else ""
    del argv[i:i + 2]
    return value

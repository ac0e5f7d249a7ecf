"""The shared floor of benchmarks/: what more than one benchmark needs, so that each script is its question
and its table. No module here imports a benchmark script (procs' worker loads one by its path, in a worker
process of its own, to run one side of it).

- machine: the CPU model, the torch description, the load average, the commit;
- timing: interleaved rounds of two or more sides (wall-clock, process CPU time, page faults), warm-up;
- limit: an update's FLOPs against this machine's measured fp32 GEMM rate; the --allocator option (every side);
- procs: sides in worker processes of their own, each under its own malloc setting (--allocator shipped);
- isolation: importing an official clone's modules and leaving sys.modules / sys.path as they were;
- compare: deterministic CPU blocks and the optimiser step hooks that record gradients;
- episodes: the held-out episode loop of the learning studies (accuracy of q(e | h) on fresh episodes);
- records: a study's record (`report`), its CSV and curve, training runs through the CLI;
- scripts: running another benchmark's command line (a flag that hands over to it);
- the official sides that several benchmarks drive: ceurl_image (CEURL DMC_image), ceurl_state (CEURL
  DMC_state), ddpg_parity (both sides of a state-based DDPG update), rlvigen (RL-ViGen's DrQ).

A benchmark is run as `python benchmarks/NAME.py`, which puts benchmarks/ first on sys.path; importing this
package puts the repository root there too (for dreamer_peac and envs).
"""
from __future__ import annotations

import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[2]
BENCHMARKS = REPO / "benchmarks"
if str(REPO) not in sys.path:
    sys.path.insert(0, str(REPO))

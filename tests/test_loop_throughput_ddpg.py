"""benchmarks/loop_throughput_ddpg.py --smoke: both PEAC pre-training loops (ours, and the official
pretrain.py Workspace with its replay loader) run past the 4000 seed frames at tiny sizes and report
frames/s. Skipped unless CEURL_DMC_STATE points to the DMC_state/ folder of a thu-ml/CEURL checkout:
    CEURL_DMC_STATE=/path/to/CEURL/DMC_state .venv/bin/python -m pytest -q tests/test_loop_throughput_ddpg.py
About a minute on 2 cores (each side's 4000 seed frames in a fresh process).
"""
from __future__ import annotations

import os
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parent.parent
OFFICIAL = os.environ.get("CEURL_DMC_STATE", "")
needs_official = pytest.mark.skipif(not (OFFICIAL and (Path(OFFICIAL) / "pretrain.py").exists()),
                                reason="set CEURL_DMC_STATE to a CEURL DMC_state/ checkout "
                                       "(git clone https://github.com/thu-ml/CEURL)")

if str(REPO / "benchmarks") not in sys.path:
    sys.path.insert(0, str(REPO / "benchmarks"))


@needs_official
def test_smoke_both_loops():
    import loop_throughput_ddpg as L
    out = L.main(["--official", OFFICIAL, "--smoke"])
    assert out["fps[ours]"] > 0 and out["fps[official]"] > 0
    assert out["speedup"] > 0


def test_tree_cpu_counts_children():
    """The CPU time of a child process (the official DataLoader workers) is counted in the tree."""
    import subprocess
    import time

    import loop_throughput_ddpg as L
    before = L.tree_cpu_seconds()
    child = subprocess.Popen([sys.executable, "-c", "import time\nt = time.process_time()\n"
                              "while time.process_time() - t < 0.6: pass\ntime.sleep(30)"])
    try:
        deadline = time.time() + 20
        while L.tree_cpu_seconds() - before < 0.5 and time.time() < deadline:
            time.sleep(0.2)          # this process sleeps: what is counted is the child's
        assert L.tree_cpu_seconds() - before >= 0.5
    finally:
        child.kill()
        child.wait()

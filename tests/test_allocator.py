"""train.allocator: the glibc malloc setting applied at start-up (dreamer_peac/allocator.py)."""
import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from dreamer_peac import allocator
from dreamer_peac.config import ConfigError, load_config

REPO = Path(__file__).resolve().parents[1]
ENV = {**os.environ, "PYTHONPATH": str(REPO)}
GLIBC = allocator._libc() is not None and allocator.mallinfo2() is not None

# A fresh process: apply the mode, then a 64 MiB block is allocated, freed and allocated again; prints the
# mmapped blocks it added while held (mallinfo2 hblks) and the minor page faults of the second allocation.
PROBE = """
import json, resource, sys
import numpy as np
from dreamer_peac import allocator
line = allocator.apply(sys.argv[1])
def faults():
    return resource.getrusage(resource.RUSAGE_SELF).ru_minflt
h0 = allocator.mallinfo2()["hblks"]
a = np.ones(64 << 17)
held = allocator.mallinfo2()["hblks"] - h0
del a
f0 = faults()
b = np.ones(64 << 17)
print(json.dumps(dict(line=line, mmapped=held, faults=faults() - f0)))
"""


def probe(mode):
    out = subprocess.run([sys.executable, "-c", PROBE, mode], cwd=REPO, capture_output=True, text=True,
                         env=ENV, check=True)
    return json.loads(out.stdout.strip().splitlines()[-1])


@pytest.mark.skipif(not GLIBC, reason="needs glibc 2.33+ (mallinfo2)")
def test_tuned_keeps_large_blocks_in_the_heap():
    system, tuned = probe("system"), probe("tuned")
    assert system["line"].startswith("allocator: system")
    assert tuned["line"].startswith("allocator: tuned (glibc mallopt M_MMAP_MAX=0")
    assert system["mmapped"] == 1 and tuned["mmapped"] == 0       # mmap no longer serves the block
    # freed into the heap and reused: the second allocation touches pages already mapped
    assert system["faults"] > 100 and tuned["faults"] * 10 < system["faults"], (system, tuned)


def test_mode_from_words_and_config_check():
    assert allocator.mode_from_words(["train.frames=10"]) == "tuned"
    assert allocator.mode_from_words(["train.allocator=system"]) == "system"
    assert load_config([]).train.allocator == "tuned"
    with pytest.raises(ConfigError, match="train.allocator"):
        load_config(["train.allocator=jemalloc"])
    with pytest.raises(ValueError, match="train.allocator"):
        allocator.apply("jemalloc")


def test_non_glibc_is_a_noop_with_a_note(monkeypatch):
    monkeypatch.setattr(allocator, "_libc", lambda: None)
    monkeypatch.setattr(allocator, "_applied", None)
    line = allocator.apply("tuned")
    assert "not applied" in line and "not glibc" in line and allocator.applied() is None


RUN = ["backbone=ddpg", "method=ddpg", "env.suite=walker_mass", "env.episode_frames=60", "ddpg.hidden=16",
       "train.batch_size=8", "train.seed_frames=240", "train.frames=120", "logger.progress=false",
       "logger.tensorboard=false"]


@pytest.mark.parametrize("mode", ["tuned", "system"])
def test_recorded_in_run_log(tmp_path, mode):
    words = RUN + ([f"train.allocator={mode}"] if mode == "system" else [])
    subprocess.run([sys.executable, "-m", "dreamer_peac.cli", "train", *words, f"run_dir={tmp_path / 'r'}"],
                   cwd=REPO, check=True, capture_output=True, env=ENV)
    log = (tmp_path / "r" / "run.log").read_text()
    assert f"allocator: {mode}" in log, log

"""What a benchmark says about the machine it ran on: the CPU, torch, the load, the commit."""
from __future__ import annotations

import os
import platform
import subprocess

from harness import REPO


def _cpuinfo() -> str:
    try:
        with open("/proc/cpuinfo") as f:
            return f.read()
    except OSError:
        return ""


def cpu_name() -> str:
    """The CPU as /proc/cpuinfo names it (`model name`), else as platform names it."""
    for line in _cpuinfo().splitlines():
        if line.startswith("model name"):
            return line.split(":", 1)[1].strip()
    return platform.processor() or platform.machine()


def cpu_units() -> list:
    """The widest vector / matrix units the CPU has (at most two of AMX, AVX512-BF16, AVX-512, AVX2)."""
    flags = set(next((l.split(":", 1)[1].split() for l in _cpuinfo().splitlines() if l.startswith("flags")), []))
    return [u for u, f in (("AMX", "amx_tile"), ("AVX512-BF16", "avx512_bf16"), ("AVX-512", "avx512f"),
                           ("AVX2", "avx2")) if f in flags][:2]


def cpu_model() -> str:
    """The CPU's name, its core count and its widest vector / matrix units."""
    units = cpu_units()
    return f"{cpu_name()}, {os.cpu_count()} cores{', ' + '/'.join(units) if units else ''}"


def torch_version() -> str:
    import torch
    return torch.__version__


def machine() -> str:
    """One line for a study's record: cores, CPU, native bf16 or not, torch."""
    from dreamer_peac.precision import cpu_has_native_bf16

    bf16 = "native bf16" if cpu_has_native_bf16() else "no native bf16"
    return f"{os.cpu_count()} CPU cores, {cpu_name()} ({bf16}), torch {torch_version()}"


def load_average() -> str:
    """The 1, 5 and 15 minute load averages (other jobs on shared cores)."""
    try:
        with open("/proc/loadavg") as f:
            return " ".join(f.read().split()[:3])
    except OSError:
        return " ".join(f"{x:.2f}" for x in os.getloadavg())


def git_commit() -> str:
    """The short commit of this checkout."""
    try:
        out = subprocess.run(["git", "rev-parse", "--short", "HEAD"], cwd=REPO, capture_output=True, text=True)
        return out.stdout.strip() or "(not a git checkout)"
    except OSError:
        return "(git not available)"


def our_commit() -> str:
    """The short commit, with a mark when dreamer_peac/ has uncommitted changes."""
    try:
        sha = subprocess.run(["git", "-C", str(REPO), "rev-parse", "--short", "HEAD"], capture_output=True,
                             text=True, check=True).stdout.strip()
        dirty = subprocess.run(["git", "-C", str(REPO), "status", "--porcelain", "--", "dreamer_peac"],
                               capture_output=True, text=True).stdout.strip()
        return sha + (" (dreamer_peac/ modified)" if dirty else "")
    except (OSError, subprocess.CalledProcessError):
        return "unknown"

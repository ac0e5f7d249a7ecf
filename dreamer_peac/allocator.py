"""The process's malloc setting (`train.allocator`): what glibc does with large freed blocks.

By default glibc serves an allocation above its mmap threshold with a fresh `mmap` and gives it back with
`munmap` when freed, and trims the top of the heap once more than M_TRIM_THRESHOLD of it is free. A
training update allocates and frees the same large activations every step, so each step maps them again
and touches every page anew: a minor page fault per 4 KiB page (about 1.75 million per DrQ update at the
paper size). `tuned` keeps that memory in the process:

    M_MMAP_MAX = 0        no allocation is served by mmap (MALLOC_MMAP_MAX_=0)
    M_TRIM_THRESHOLD = 2 GiB - 1   the heap top is not given back below that (MALLOC_TRIM_THRESHOLD_=16G;
                          mallopt takes a C int, so its largest value stands for 16G)
    M_TOP_PAD = 1 GiB     each heap growth asks for 1 GiB more than needed (MALLOC_TOP_PAD_=1G)

the same as those environment variables, set with `mallopt` through ctypes so that a command need not be
started under them. `system` leaves malloc as the platform ships it. The numbers an update computes do not
change; only where its memory comes from. On a platform without glibc the setting is a no-op, said so in
the line `apply` returns (and the run's run.log).

Each arena's settings apply from the call on; the earlier, the more of the process they cover, so the
command line applies it right after parsing (cli.py) and the trainer again (idempotent) for the runs a
sweep starts in other processes.
"""
from __future__ import annotations

import ctypes
import ctypes.util
import platform
from typing import Optional

CHOICES = ("tuned", "system")
M_TRIM_THRESHOLD, M_TOP_PAD, M_MMAP_MAX = -1, -2, -4      # glibc malloc.h
TUNED = ((M_MMAP_MAX, 0, "M_MMAP_MAX=0"), (M_TRIM_THRESHOLD, 2**31 - 1, "M_TRIM_THRESHOLD=2G"),
         (M_TOP_PAD, 1 << 30, "M_TOP_PAD=1G"))

_applied: Optional[str] = None     # the mode this process runs with, once applied


def _libc():
    """glibc's handle, or None where the C library is not glibc (macOS, musl, Windows)."""
    if platform.system() != "Linux" or platform.libc_ver()[0] != "glibc":
        return None
    try:
        libc = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6")
    except OSError:
        return None
    return libc if hasattr(libc, "mallopt") else None


def apply(mode: str) -> str:
    """Apply `mode` (tuned | system) to this process -> one line saying what holds now.

    `system` after `tuned` cannot give the process its old malloc back (glibc's dynamic mmap threshold,
    once set, stays off): the line says so."""
    global _applied
    if mode not in CHOICES:
        raise ValueError(f"train.allocator={mode!r} is not one of {list(CHOICES)}")
    if mode == "system":
        if _applied == "tuned":
            return ("allocator: system asked, but this process already runs with the tuned glibc malloc "
                    "(applied at start-up); start the command with train.allocator=system to run without it")
        _applied = _applied or "system"
        return "allocator: system (malloc as the platform ships it)"
    libc = _libc()
    if libc is None:
        return (f"allocator: tuned asked, not applied: this C library is not glibc "
                f"({platform.system()} {platform.libc_ver()[0] or 'unknown libc'}); malloc as the platform ships it")
    libc.mallopt.argtypes = [ctypes.c_int, ctypes.c_int]
    libc.mallopt.restype = ctypes.c_int
    failed = []
    for param, value, name in TUNED:
        if libc.mallopt(param, value) != 1:
            failed.append(name)
    if failed:
        return f"allocator: tuned asked, mallopt refused {', '.join(failed)}; malloc partly as the platform ships it"
    _applied = "tuned"
    return "allocator: tuned (glibc mallopt " + " ".join(n for _, _, n in TUNED) + ")"


def mode_from_words(words) -> str:
    """train.allocator from a command's key=value words (the last one wins); `tuned` when not given."""
    mode = "tuned"
    for w in words or ():
        key, sep, value = str(w).partition("=")
        if sep and key == "train.allocator":
            mode = value
    return mode


def applied() -> Optional[str]:
    """The mode this process runs with, or None before any `apply`."""
    return _applied


class MallInfo2(ctypes.Structure):
    """glibc's struct mallinfo2 (2.33+): sizes in bytes."""
    _fields_ = [(n, ctypes.c_size_t) for n in ("arena", "ordblks", "smblks", "hblks", "hblkhd", "usmblks",
                                                 "fsmblks", "uordblks", "fordblks", "keepcost")]


def mallinfo2() -> Optional[dict]:
    """glibc's mallinfo2() as a dict (hblks: blocks served by mmap; hblkhd: their bytes), or None."""
    libc = _libc()
    if libc is None or not hasattr(libc, "mallinfo2"):
        return None
    libc.mallinfo2.restype = MallInfo2
    info = libc.mallinfo2()
    return {n: int(getattr(info, n)) for n, _ in MallInfo2._fields_}

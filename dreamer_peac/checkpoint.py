"""Atomic checkpoints, pre-training snapshots and RNG capture.

    runs/<name>/checkpoints/ckpt_<step:012d>.pt   the latest two (resume)
    runs/<name>/snapshots/<frame>.pt              pre-training snapshots (fine-tuning starts here)

Every file is written to a temporary name in the same folder, flushed and fsync'ed, renamed over the
final name with os.replace (atomic on POSIX), and the folder is fsync'ed, so a crash leaves either the
old file or the new one under the final name, never a partial one.

A file holds the caller's state dict plus `format_version` and, for checkpoints, `checkpoint_step`.
The state must have a `config` entry (the resolved config as a dict). Files are read with
`torch.load(weights_only=False)`: only load checkpoints you wrote yourself.

`load_latest()`: None when there is no checkpoint. When the newest file is unreadable and an older
valid one exists, a loud warning names the bad file and the older one is used; when no readable
checkpoint exists, CheckpointError names the bad path.
"""
from __future__ import annotations

import os
import random
import re
import sys
import tempfile
import warnings
from pathlib import Path
from typing import Callable, List, Optional

import numpy as np
import torch

FORMAT_VERSION = 1
KEEP = 2
_CKPT_RE = re.compile(r"^ckpt_(\d+)\.pt$")
_TMP_PREFIX = ".tmp-"


class CheckpointError(RuntimeError):
    """A checkpoint or snapshot that is missing, unreadable or from an incompatible format."""


class CheckpointWarning(UserWarning):
    """Something went wrong but an older checkpoint could be used instead."""


# ----------------------------------------------------------------------------------------------
# Files
# ----------------------------------------------------------------------------------------------
def _fsync_dir(path: Path) -> None:
    fd = os.open(path, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def atomic_torch_save(obj, path) -> None:
    """torch.save `obj` to `path` through a temporary file, fsync and os.replace."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=_TMP_PREFIX + path.name + ".", dir=path.parent)
    try:
        with os.fdopen(fd, "wb") as f:
            torch.save(obj, f)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        try:
            os.unlink(tmp)
        except FileNotFoundError:
            pass
        raise
    _fsync_dir(path.parent)


def _read(path: Path) -> dict:
    try:
        data = torch.load(path, map_location="cpu", weights_only=False)
    except Exception as exc:
        raise CheckpointError(f"cannot read {path}: {type(exc).__name__}: {exc}") from exc
    if not isinstance(data, dict) or "format_version" not in data:
        raise CheckpointError(f"{path} is not a dreamer-peac checkpoint (no format_version)")
    if data["format_version"] > FORMAT_VERSION:
        raise CheckpointError(f"{path} has format version {data['format_version']}; this code reads "
                              f"up to {FORMAT_VERSION} (written by a newer dreamer-peac?)")
    return data


def _payload(state: dict, **meta) -> dict:
    if not isinstance(state, dict):
        raise TypeError(f"state must be a dict, got {type(state).__name__}")
    if "config" not in state:
        raise ValueError("a checkpoint state needs a 'config' entry (the resolved config as a dict)")
    clash = [k for k in ("format_version", *meta) if k in state]
    if clash:
        raise ValueError(f"state may not use the reserved keys {clash}")
    return {**state, "format_version": FORMAT_VERSION, **meta}


# ----------------------------------------------------------------------------------------------
# Checkpointer
# ----------------------------------------------------------------------------------------------
class Checkpointer:
    """Resume checkpoints in `run_dir/checkpoints` (latest two) and snapshots in `run_dir/snapshots`."""

    def __init__(self, run_dir, log: Optional[Callable[[str], None]] = None):
        self.run_dir = Path(run_dir)
        self.dir = self.run_dir / "checkpoints"
        self.snapshot_dir = self.run_dir / "snapshots"
        self.dir.mkdir(parents=True, exist_ok=True)
        self._log = log or (lambda msg: print(msg, file=sys.stderr, flush=True))
        for stale in self.dir.glob(_TMP_PREFIX + "*"):   # left by a crash during a write
            stale.unlink()

    def paths(self) -> List[Path]:
        """Checkpoint files, oldest first (by step)."""
        found = [(int(m.group(1)), p) for p in self.dir.iterdir() if (m := _CKPT_RE.match(p.name))]
        return [p for _, p in sorted(found)]

    def path(self, step: int) -> Path:
        return self.dir / f"ckpt_{int(step):012d}.pt"

    def save(self, state: dict, step: int) -> Path:
        """Write `state` atomically as ckpt_<step>.pt and keep the last two checkpoints.

        Checkpoints with a larger step than `step` belong to a timeline that was abandoned (the run
        resumed from an older one) and are removed too.
        """
        path = self.path(step)
        atomic_torch_save(_payload(state, checkpoint_step=int(step)), path)
        older = [p for p in self.paths() if _step_of(p) <= step]
        newer = [p for p in self.paths() if _step_of(p) > step]
        for p in older[:-KEEP] + newer:
            p.unlink()
        return path

    def load_latest(self) -> Optional[dict]:
        """The newest readable checkpoint (None if there is none); see the module docstring."""
        paths = self.paths()
        if not paths:
            return None
        errors = []
        for p in reversed(paths):
            try:
                data = _read(p)
            except CheckpointError as exc:
                errors.append(exc)
                continue
            if errors:
                msg = (f"WARNING: newest checkpoint is unreadable ({'; '.join(map(str, errors))}); "
                       f"resuming from the older {p} instead")
                warnings.warn(msg, CheckpointWarning, stacklevel=2)
                self._log(msg)
            return data
        raise CheckpointError("no readable checkpoint in " + str(self.dir) + ": "
                              + "; ".join(map(str, errors)))

    def save_snapshot(self, state: dict, frame: int) -> Path:
        """Write `state` atomically as snapshots/<frame>.pt."""
        path = self.snapshot_dir / f"{int(frame)}.pt"
        atomic_torch_save(_payload(state, snapshot_frame=int(frame)), path)
        return path

    @staticmethod
    def load_snapshot(path) -> dict:
        return load_snapshot(path)

    def snapshots(self) -> List[Path]:
        """Snapshot files, by frame."""
        if not self.snapshot_dir.is_dir():
            return []
        return sorted((p for p in self.snapshot_dir.glob("*.pt") if p.stem.isdigit()),
                      key=lambda p: int(p.stem))


def _step_of(path: Path) -> int:
    return int(_CKPT_RE.match(path.name).group(1))


def load_snapshot(path) -> dict:
    """Read a snapshot (or checkpoint) file; CheckpointError lists the snapshots near a missing path."""
    path = Path(path)
    if not path.is_file():
        near = []
        for folder in (path, path / "snapshots", path.parent, path.parent / "snapshots"):
            if folder.is_dir():
                near += sorted(str(p) for p in folder.glob("*.pt"))
        hint = ("snapshots nearby: " + ", ".join(sorted(set(near)))) if near else "no snapshots nearby"
        raise CheckpointError(f"no snapshot file at {path}; {hint}")
    return _read(path)


# ----------------------------------------------------------------------------------------------
# RNG
# ----------------------------------------------------------------------------------------------
def capture_rng() -> dict:
    """States of Python's random, numpy's global RNG, torch CPU and (if available) every CUDA device."""
    state = {"python": random.getstate(), "numpy": np.random.get_state(),
             "torch": torch.get_rng_state()}
    if torch.cuda.is_available():
        state["cuda"] = torch.cuda.get_rng_state_all()
    return state


def restore_rng(state: dict) -> None:
    """Restore what `capture_rng` returned (CUDA states only where CUDA is available)."""
    random.setstate(state["python"])
    np.random.set_state(state["numpy"])
    torch.set_rng_state(state["torch"])
    cuda = state.get("cuda")
    if cuda is not None and torch.cuda.is_available():
        n = min(len(cuda), torch.cuda.device_count())
        if n != len(cuda):
            warnings.warn(f"checkpoint has {len(cuda)} CUDA RNG states, this machine {n} devices",
                          CheckpointWarning, stacklevel=2)
        for i in range(n):
            torch.cuda.set_rng_state(cuda[i], i)


def validate_compat(ckpt_cfg: dict, cfg: dict, shape_keys) -> List[str]:
    """Dotted `shape_keys` whose values differ between two config dicts (empty if compatible)."""
    def get(d, dotted):
        for part in dotted.split("."):
            if not isinstance(d, dict) or part not in d:
                return None
            d = d[part]
        return d
    return [k for k in shape_keys if get(ckpt_cfg, k) != get(cfg, k)]

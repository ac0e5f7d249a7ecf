"""Atomic checkpoints, pre-training snapshots and RNG capture.

    runs/<name>/checkpoints/ckpt_<step:012d>.pt   the latest two (resume)
    runs/<name>/snapshots/<frame>.pt              pre-training snapshots (fine-tuning starts here)

Every file is written to a temporary name in the same folder, flushed and fsync'ed, renamed over the
final name with os.replace (atomic on POSIX), and the folder is fsync'ed, so a crash leaves either the
old file or the new one under the final name, never a partial one.

A file holds the caller's state dict plus `format_version` and, for checkpoints, `checkpoint_step`.
The state must have a `config` entry (the resolved config as a dict).

Safe to share. A file holds tensors and plain containers only: dicts, lists, tuples, str, int, float,
bool, None, bytes (numpy arrays are stored as tensors, numpy scalars as Python numbers, and RNG states
as tensors and numbers; anything else is a TypeError when saving, naming the entry). Files are read
with `torch.load(weights_only=True)`, whose unpickler builds nothing but those, so opening a snapshot
from someone else cannot run code. A file that needs more (one written by dreamer-peac before format
2, whose numpy RNG state was pickled as an ndarray, or a crafted one) is refused with
`UnsafeFileError`, which names the objects it would have built (read statically from the pickle, not
executed) and the flag that loads it anyway: `--trust-file` on the command line, `trust=True` here,
or DREAMER_PEAC_TRUST_FILES=1 in the environment (what `--trust-file` sets, so that the runs and
workers it starts inherit it). Full unpickling can run any code stored in the file: trust only files
you wrote or whose source you trust.

`load_latest()`: None when there is no checkpoint. When the newest file is unreadable and an older
valid one exists, a loud warning names the bad file and the older one is used; when no readable
checkpoint exists, CheckpointError names the bad path. A refused (unsafe) file is never skipped for an
older one: its UnsafeFileError is raised.
"""
from __future__ import annotations

import contextlib
import os
import pickle
import random
import re
import sys
import tempfile
import warnings
from collections import OrderedDict
from pathlib import Path
from typing import Callable, List, Optional

import numpy as np
import torch

FORMAT_VERSION = 2   # 2: tensors and plain containers only (read with weights_only=True)
KEEP = 2
TRUST_ENV = "DREAMER_PEAC_TRUST_FILES"
TRUST_FLAG = "--trust-file"
_CKPT_RE = re.compile(r"^ckpt_(\d+)\.pt$")
_TMP_PREFIX = ".tmp-"


class CheckpointError(RuntimeError):
    """A checkpoint or snapshot that is missing, unreadable or from an incompatible format."""


class UnsafeFileError(CheckpointError):
    """A file that only full unpickling could load (which can run code stored in it); not loaded."""


class CheckpointWarning(UserWarning):
    """Something went wrong but an older checkpoint could be used instead."""


def trusted_by_default() -> bool:
    """Whether files that need full unpickling are loaded without `trust=` (DREAMER_PEAC_TRUST_FILES)."""
    return os.environ.get(TRUST_ENV, "").strip().lower() in ("1", "true", "yes", "on")


def set_trust_files(on: bool) -> None:
    """Make `trust=None` mean `on` in this process and in the processes it starts (--trust-file)."""
    if on:
        os.environ[TRUST_ENV] = "1"
    else:
        os.environ.pop(TRUST_ENV, None)


@contextlib.contextmanager
def trusting_files():
    """`set_trust_files(True)` for the duration of a command; the previous setting comes back after."""
    before = os.environ.get(TRUST_ENV)
    set_trust_files(True)
    try:
        yield
    finally:
        if before is None:
            os.environ.pop(TRUST_ENV, None)
        else:
            os.environ[TRUST_ENV] = before


# ----------------------------------------------------------------------------------------------
# What a file may hold
# ----------------------------------------------------------------------------------------------
_SCALARS = (str, int, float, bool, bytes, type(None))


def plain(obj, where: str = "state"):
    """`obj` as tensors and plain containers (see the module docstring); TypeError names what is not."""
    t = type(obj)
    if t in _SCALARS or t is torch.Tensor or t is torch.nn.Parameter:
        return obj
    if t in (dict, OrderedDict):
        out = t()
        for k, v in obj.items():
            if type(k) not in (str, int):
                raise TypeError(f"{where} has a key {k!r} of type {type(k).__name__}; keys must be str or int")
            out[k] = plain(v, f"{where}[{k!r}]")
        return out
    if t in (list, tuple):
        return t(plain(v, f"{where}[{i}]") for i, v in enumerate(obj))
    if isinstance(obj, np.ndarray):
        if obj.dtype == object:
            raise TypeError(f"{where} is a numpy array of Python objects; a checkpoint holds numbers only")
        return torch.from_numpy(np.array(obj))   # a copy: the saved tensor owns its memory
    if isinstance(obj, np.generic):
        return obj.item()
    if torch.is_tensor(obj):   # a tensor subclass: store the plain tensor
        return obj.as_subclass(torch.Tensor)
    raise TypeError(f"{where} is a {t.__module__}.{t.__qualname__}; snapshots and checkpoints hold tensors "
                    f"and plain containers only (dict, list, tuple, str, int, float, bool, None), so that "
                    f"loading one cannot run code")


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


def _unsafe_globals(path: Path) -> List[str]:
    """The Python objects a file's pickle would build beyond what weights_only allows (static read)."""
    try:
        return sorted(torch.serialization.get_unsafe_globals_in_checkpoint(str(path)))
    except Exception:  # noqa: BLE001 - not a zip checkpoint, or cut short: the caller says unreadable
        return []


def _read(path: Path, trust: Optional[bool] = None) -> dict:
    """Load a file with weights_only=True; see the module docstring for `trust`."""
    trust = trusted_by_default() if trust is None else bool(trust)
    try:
        data = torch.load(path, map_location="cpu", weights_only=True)
    except pickle.UnpicklingError as exc:
        unsafe = _unsafe_globals(path)
        if not unsafe:   # weights_only's error on a file that is simply not a valid pickle
            raise CheckpointError(f"cannot read {path}: {type(exc).__name__}: {exc}") from None
        if not trust:
            shown = ", ".join(unsafe[:6]) + (f" and {len(unsafe) - 6} more" if len(unsafe) > 6 else "")
            raise UnsafeFileError(
                f"{path} was not loaded: it holds Python objects beyond tensors and plain containers "
                f"({shown}), and unpickling them can run code stored in the file. Files written by this "
                f"version of dreamer-peac hold none; those written before format {FORMAT_VERSION} pickled "
                f"numpy RNG states. If you wrote the file yourself or trust its source, pass {TRUST_FLAG} "
                f"(or set {TRUST_ENV}=1; trust=True in Python) to load it with full unpickling.") from None
        warnings.warn(f"{path}: loading with full unpickling ({TRUST_FLAG}); it holds {', '.join(unsafe)}",
                      CheckpointWarning, stacklevel=3)
        try:
            data = torch.load(path, map_location="cpu", weights_only=False)
        except Exception as exc2:
            raise CheckpointError(f"cannot read {path}: {type(exc2).__name__}: {exc2}") from exc2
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
    return plain({**state, "format_version": FORMAT_VERSION, **meta})


# ----------------------------------------------------------------------------------------------
# Checkpointer
# ----------------------------------------------------------------------------------------------
class Checkpointer:
    """Resume checkpoints in `run_dir/checkpoints` (latest two) and snapshots in `run_dir/snapshots`."""

    def __init__(self, run_dir, log: Optional[Callable[[str], None]] = None, trust: Optional[bool] = None):
        self.run_dir = Path(run_dir)
        self.trust = trust   # None: trusted_by_default() at load time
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

    def load_latest(self, trust: Optional[bool] = None) -> Optional[dict]:
        """The newest readable checkpoint (None if there is none); see the module docstring."""
        paths = self.paths()
        if not paths:
            return None
        trust = self.trust if trust is None else trust
        errors = []
        for p in reversed(paths):
            try:
                data = _read(p, trust)
            except UnsafeFileError:
                raise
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

    def load_snapshot(self, path, trust: Optional[bool] = None) -> dict:
        return load_snapshot(path, self.trust if trust is None else trust)

    def snapshots(self) -> List[Path]:
        """Snapshot files, by frame."""
        if not self.snapshot_dir.is_dir():
            return []
        return sorted((p for p in self.snapshot_dir.glob("*.pt") if p.stem.isdigit()),
                      key=lambda p: int(p.stem))


def _step_of(path: Path) -> int:
    return int(_CKPT_RE.match(path.name).group(1))


def load_snapshot(path, trust: Optional[bool] = None) -> dict:
    """Read a snapshot (or checkpoint) file; CheckpointError lists the snapshots near a missing path.
    `trust`: see the module docstring (None: trusted_by_default())."""
    path = Path(path)
    if not path.is_file():
        near = []
        for folder in (path, path / "snapshots", path.parent, path.parent / "snapshots"):
            if folder.is_dir():
                near += sorted(str(p) for p in folder.glob("*.pt"))
        hint = ("snapshots nearby: " + ", ".join(sorted(set(near)))) if near else "no snapshots nearby"
        raise CheckpointError(f"no snapshot file at {path}; {hint}")
    return _read(path, trust)


# ----------------------------------------------------------------------------------------------
# RNG
# ----------------------------------------------------------------------------------------------
def capture_rng() -> dict:
    """States of Python's random, numpy's global RNG, torch CPU and (if available) every CUDA device,
    as tensors and plain containers (numpy's MT19937 key as an int64 tensor)."""
    np_state = np.random.get_state(legacy=False)
    np_state["state"] = dict(np_state["state"], key=torch.from_numpy(np_state["state"]["key"].astype(np.int64)))
    state = {"python": random.getstate(), "numpy": np_state, "torch": torch.get_rng_state()}
    if torch.cuda.is_available():
        state["cuda"] = torch.cuda.get_rng_state_all()
    return state


def restore_rng(state: dict) -> None:
    """Restore what `capture_rng` returned (CUDA states only where CUDA is available)."""
    random.setstate(state["python"])
    np_state = state["numpy"]
    if isinstance(np_state, dict):   # format 2; format 1 files hold numpy's legacy tuple
        key = np_state["state"]["key"]
        key = key.numpy() if torch.is_tensor(key) else np.asarray(key)
        np_state = dict(np_state, state=dict(np_state["state"], key=key.astype(np.uint32)))
    np.random.set_state(np_state)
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

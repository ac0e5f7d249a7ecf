"""What each phase starts from: its default overrides, and fine-tuning's base config from a snapshot.

Shared by the command line (cli.py), the protocol grid (protocol.py) and Ray sweeps (sweep.py), so
that none of them imports another. A config is layered as

    phase defaults -> (fine-tuning: the snapshot's own config) -> the user's key=value overrides
"""
from __future__ import annotations

from pathlib import Path
from typing import Dict, List, Optional, Sequence, Tuple

from .config import Config, ConfigError

# Phase defaults, applied before the user's overrides.
PHASE_DEFAULTS: Dict[str, List[str]] = {
    "train": ["phase=train"],
    # reward-free: no evaluation during pre-training (as in the official code)
    "pretrain": ["phase=pretrain", "train.eval_every=0"],
    # 100k frames of fine-tuning, evaluated every 10k frames; no snapshots
    "finetune": ["phase=finetune", "train.frames=100010", "train.eval_every=10000", "train.snapshot_frames=[]"],
}


def pick(words: Sequence[str], keys: Sequence[str]) -> Tuple[Dict[str, str], List[str]]:
    """Pull `key=value` words for non-config keys (e.g. seeds=0,1,2) out of the overrides."""
    picked, rest = {}, []
    for w in words:
        key, sep, value = w.partition("=")
        if sep and key in keys:
            picked[key] = value
        else:
            rest.append(w)
    return picked, rest


def resolve_snapshot_path(p: str) -> str:
    """Accept RUN/snapshots/2000000 as well as RUN/snapshots/2000000.pt."""
    path = Path(p)
    if not path.exists() and path.with_suffix(".pt").exists():
        path = path.with_suffix(".pt")
    return str(path)


def finetune_base(overrides: Sequence[str], resuming: bool) -> Tuple[Optional[Config], List[str]]:
    """Fine-tuning starts from the snapshot's own config (model, method, suite), then the overrides.

    Returns (base config, overrides with `snapshot=` resolved to the file). Everything that the
    snapshot decides is checked here, before a run folder exists: the file loads, the overrides
    name the snapshot's method, and the target suite trains on the snapshot's embodiments.
    """
    from .checkpoint import load_snapshot
    from .config import config_from_dict, load_config
    from .trainer import check_snapshot_suite

    overrides = list(overrides)
    picked, _ = pick(overrides, ["snapshot"])
    if resuming and "snapshot" not in picked:
        return None, overrides
    if "snapshot" not in picked:
        raise ConfigError("finetune needs snapshot=PATH (e.g. runs/pretrain-.../snapshots/2000000)")
    path = resolve_snapshot_path(picked["snapshot"])
    snap = load_snapshot(path)
    base = config_from_dict(snap["config"])
    base.run_dir = ""
    # where and in which precision to train is the reader's choice (a GPU fp16 snapshot fine-tunes on a
    # CPU): the defaults here, then the user's train.device= / train.precision= overrides
    defaults = Config().train
    base.train.device, base.train.precision = defaults.device, defaults.precision
    # the overrides must not name another method: a snapshot holds one method's modules
    probe = load_config(overrides, base=base)
    if probe.method.name != base.method.name:
        raise ConfigError(f"the snapshot was pre-trained with method {base.method.name!r}; "
                          f"it cannot be fine-tuned as {probe.method.name!r}")
    import envs

    check_snapshot_suite(snap, envs.get_suite(probe.env.suite))
    overrides = [o for o in overrides if not o.startswith("snapshot=")] + [f"snapshot={path}"]
    return base, overrides

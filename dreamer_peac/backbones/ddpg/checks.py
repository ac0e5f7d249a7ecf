"""The DDPG backbone's own config checks (the model-free family's settings are the ddpg.* keys); the
registry row hands them to config.validate. Pure Python: no torch, no config import."""
from __future__ import annotations

from typing import Any, Optional, Sequence


def key(cfg: Any, dotted: str) -> Any:
    for part in dotted.split("."):
        cfg = getattr(cfg, part)
    return cfg


def bounds(cfg: Any, positive: Sequence[str], nonnegative: Sequence[str]) -> Optional[str]:
    """The first of `positive` that is not > 0, or of `nonnegative` that is < 0, as an error message."""
    for k in positive:
        if key(cfg, k) <= 0:
            return f"{k} must be > 0, got {key(cfg, k)}"
    for k in nonnegative:
        if key(cfg, k) < 0:
            return f"{k} must be >= 0, got {key(cfg, k)}"
    return None


POSITIVE = ("ddpg.hidden", "ddpg.nstep", "ddpg.shards")
NONNEGATIVE = ("ddpg.history", "drq.pad")


def check_config(cfg: Any) -> Optional[str]:
    return bounds(cfg, POSITIVE, NONNEGATIVE)

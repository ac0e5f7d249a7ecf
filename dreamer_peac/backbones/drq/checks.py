"""The DrQ backbone's own config checks: the model-free family's ddpg.* keys and the drq.* keys; the
registry row hands them to config.validate. Pure Python: no torch, no config import."""
from __future__ import annotations

from typing import Any, Optional

from ..ddpg import checks as ddpg_checks

POSITIVE = ddpg_checks.POSITIVE + ("drq.feature_dim", "drq.frame_stack", "drq.conv_channels", "drq.init_temperature")


def check_config(cfg: Any) -> Optional[str]:
    problem = ddpg_checks.bounds(cfg, POSITIVE, ddpg_checks.NONNEGATIVE)
    if problem:
        return problem
    if not cfg.drq.log_std_min < cfg.drq.log_std_max:
        return f"drq.log_std_min ({cfg.drq.log_std_min}) must be below drq.log_std_max ({cfg.drq.log_std_max})"
    if cfg.env.image_size < 16:
        return f"backbone=drq needs env.image_size >= 16 (the paper's 84), got {cfg.env.image_size}"
    return None

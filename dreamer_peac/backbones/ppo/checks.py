"""The PPO backbone's own config checks (the ppo.* keys). Pure Python: no torch, no config import.

`check_ppo(ppo)` takes a PPOConfig (backbones/ppo/config.py); `check_config(cfg)` takes a whole config
holding one as `cfg.ppo`, as the registry rows of the other backbones hand their checks to config.validate.
Each returns a one-line problem, or None.
"""
from __future__ import annotations

from typing import Any, Optional

from .config import ACTIVATIONS, INTRINSIC_MODES, MU_ACTIVATIONS, SCHEDULES, TIMEOUT_BOOTSTRAP

POSITIVE_INT = ("num_envs", "steps_per_env", "epochs", "mini_batches", "terrain_levels", "terrain_tracks",
                "method_hidden", "method_epochs", "peac_history", "peac_hidden")
POSITIVE = ("clip", "lr", "desired_kl", "max_grad_norm", "init_std", "method_lr")
NONNEGATIVE = ("value_coef", "entropy_coef", "min_std", "intrinsic_scale", "nthread", "eval_steps")
CHOICES = {"schedule": SCHEDULES, "activation": ACTIVATIONS, "mu_activation": MU_ACTIVATIONS,
           "timeout_bootstrap": TIMEOUT_BOOTSTRAP, "intrinsic_mode": INTRINSIC_MODES,
           "obs": ("proprio", "oracle"), "reward": ("reference", "shaped")}


def check_ppo(ppo: Any) -> Optional[str]:
    for key in POSITIVE_INT:
        if getattr(ppo, key) <= 0:
            return f"ppo.{key} must be > 0, got {getattr(ppo, key)}"
    for key in POSITIVE:
        if not getattr(ppo, key) > 0:
            return f"ppo.{key} must be > 0, got {getattr(ppo, key)}"
    for key in NONNEGATIVE:
        if not getattr(ppo, key) >= 0:
            return f"ppo.{key} must be >= 0, got {getattr(ppo, key)}"
    for key, allowed in CHOICES.items():
        if getattr(ppo, key) not in allowed:
            return f"ppo.{key}={getattr(ppo, key)!r} is not one of {list(allowed)}"
    for key in ("gamma", "lam"):
        if not 0.0 <= getattr(ppo, key) <= 1.0:
            return f"ppo.{key} must be in [0, 1], got {getattr(ppo, key)}"
    for key in ("actor_hidden", "critic_hidden"):
        sizes = list(getattr(ppo, key))
        if not sizes or any(int(s) <= 0 for s in sizes):
            return f"ppo.{key} must be a non-empty list of positive widths, got {sizes}"
    samples = ppo.num_envs * ppo.steps_per_env
    if samples % ppo.mini_batches:
        return (f"ppo.num_envs * ppo.steps_per_env = {ppo.num_envs} * {ppo.steps_per_env} = {samples} samples "
                f"do not divide into ppo.mini_batches={ppo.mini_batches} equal mini-batches")
    return None


def check_config(cfg: Any) -> Optional[str]:
    """check_ppo, then the suite: PPO steps the batched A1 env (envs/a1_batch.py), which only A1 suites have."""
    problem = check_ppo(cfg.ppo)
    if problem:
        return problem
    import envs

    try:
        suite = envs.get_suite(cfg.env.suite)
    except ValueError:
        return None          # an unknown suite: the run checks name the valid ones
    if suite.kind != "a1":
        a1 = ", ".join(n for n, s in envs.SUITES.items() if s.kind == "a1")
        pixels = "" if "state" in suite.observations else " serving pixels only (PPO learns from states)"
        return (f"backbone=ppo steps the batched A1 env and runs the A1 suites only ({a1}); "
                f"suite {suite.name} is a {suite.kind} suite{pixels}")
    return None

"""Run folders: naming, fresh start or resume, and the config that a resumed run may change.

Nothing is written before the config has been checked against the suites and methods
(`check_run`): a bad suite, task, embodiment selection, method or snapshot leaves no folder behind.

"Run the same command again" resumes: when the run folder already holds a checkpoint, the saved
config is the base and this command's overrides are applied on top of it. Keys that change a
model's shape (config.SHAPE_KEYS) are refused; other changes are applied with a printed notice.
"""
from __future__ import annotations

import json
import os
import shutil
from pathlib import Path
from typing import Callable, List, Optional, Sequence, Tuple

from .backbones.registry import is_default
from .config import (Config, ConfigError, diff_keys, get_key, load_config,
                     load_saved_config, save_config, shape_changes)

RUNS_ROOT = Path("runs")


def run_tag(backbone: str, method: str) -> str:
    """The method's name in run and grid folders: `peac` on the Dreamer, `ddpg-peac` on another backbone
    (plain `ddpg` for the backbone's own from-scratch agent)."""
    if is_default(backbone) or method == backbone:
        return method
    return f"{backbone}-{method}"


def default_run_name(cfg: Config) -> str:
    tag = run_tag(cfg.backbone, cfg.method.name)
    if cfg.phase == "pretrain":
        return f"pretrain-{tag}-{cfg.env.suite}-s{cfg.seed}"
    name = f"{cfg.phase}-{tag}-{cfg.env.suite}-{cfg.env.task}-s{cfg.seed}"
    if cfg.phase == "finetune":
        name += f"-from{Path(cfg.snapshot).stem}"
    return name


def check_run(cfg: Config, resuming: bool = False) -> None:
    """Every check that needs no compute: suite, task (pre-training picks its own), embodiment
    selections, that the backbone learns from an observation the suite serves, method, and that a
    fine-tuning snapshot file exists (not on resume: the checkpoint holds everything then). Raises
    ConfigError naming the fix."""
    import envs

    from .backbones.registry import check_method, check_suite

    try:
        suite = envs.get_suite(cfg.env.suite)
        if cfg.phase != "pretrain":
            suite.check_task(cfg.env.task)
        suite.resolve_ids(cfg.env.embodiments)
        suite.resolve_ids(cfg.env.eval_embodiments)
        check_suite(cfg.backbone, cfg.model.obs, suite)
    except ConfigError:
        raise
    except ValueError as exc:  # the registry's errors name the valid choices
        raise ConfigError(str(exc)) from None
    try:
        check_method(cfg.backbone, cfg.method.name)
    except ValueError as exc:
        raise ConfigError(str(exc)) from None
    if cfg.phase == "pretrain" and not getattr(_method_class(cfg), "pretrains", True):
        raise ConfigError(f"method {cfg.method.name!r} has no intrinsic reward and cannot pre-train; "
                          f"use `train` (from scratch) or pick a pre-training method")
    if cfg.phase == "finetune" and not resuming and not Path(cfg.snapshot).is_file():
        raise ConfigError(f"snapshot={cfg.snapshot}: no such file (give RUN/snapshots/FRAMES or its .pt path)")


def _method_class(cfg: Config):
    from .backbones.registry import methods_of

    return methods_of(cfg.backbone)[cfg.method.name]


def has_checkpoint(run_dir: Path) -> bool:
    return any((run_dir / "checkpoints").glob("ckpt_*.pt"))


def prepare_run(overrides: Sequence[str], defaults: Sequence[str] = (), base: Optional[Config] = None,
                resume_dir: Optional[str] = None, log: Callable[[str], None] = print) -> Tuple[Config, Path, bool]:
    """Decide the run folder and the config; returns (config, run_dir, resumed).

    `defaults` are phase defaults applied before the user's overrides (not re-applied on --resume).
    `base` is a config to start from instead of the dataclass defaults (fine-tuning starts from the
    snapshot's config).
    """
    overrides = list(overrides)
    if resume_dir is not None:
        run_dir = Path(resume_dir)
        if not (run_dir / "config.yaml").exists():
            raise ConfigError(f"--resume {run_dir}: no config.yaml there, so it is not a run folder")
        layers: List[str] = overrides
    else:
        layers = list(defaults) + overrides
        fresh = load_config(layers, base=base)
        run_dir = Path(fresh.run_dir) if fresh.run_dir else RUNS_ROOT / default_run_name(fresh)

    saved_path = run_dir / "config.yaml"
    if saved_path.exists() and has_checkpoint(run_dir):
        old = load_saved_config(saved_path)
        cfg = load_config(layers, base=old)
        cfg.run_dir = str(run_dir)
        check_run(cfg, resuming=True)
        changed = [k for k in diff_keys(old, cfg) if k != "run_dir"]
        refused = shape_changes(old, cfg)
        if refused:
            detail = ", ".join(refused)
            raise ConfigError(
                f"cannot resume {run_dir} with a changed model or data layout ({detail}). "
                f"Start a new run folder (run_dir=...) or drop these overrides.")
        for k in changed:
            log(f"notice: resuming {run_dir} with {k} changed: {get_key(old, k)!r} -> {get_key(cfg, k)!r}")
        save_config(cfg, saved_path)
        return cfg, run_dir, True

    if resume_dir is not None:
        raise ConfigError(f"--resume {run_dir}: the folder has no checkpoint to resume from")
    cfg = fresh
    cfg.run_dir = str(run_dir)
    check_run(cfg)  # before anything is written
    run_dir.mkdir(parents=True, exist_ok=True)
    # a folder without a checkpoint holds nothing to resume: its replay and logs would be stale
    for stale in ("replay", "checkpoints"):
        shutil.rmtree(run_dir / stale, ignore_errors=True)
    for stale in ("metrics.jsonl", "eval.jsonl", "eval.csv"):
        (run_dir / stale).unlink(missing_ok=True)
    save_config(cfg, saved_path)
    return cfg, run_dir, False


def truncate_jsonl(path: Path, key: str, limit: float) -> int:
    """Drop records whose `key` is past `limit` (written after the checkpoint we resume from)."""
    if not path.exists():
        return 0
    kept, dropped = [], 0
    for line in path.read_text().splitlines():
        try:
            rec = json.loads(line)
        except json.JSONDecodeError:
            dropped += 1
            continue
        if rec.get(key, 0) > limit:
            dropped += 1
        else:
            kept.append(line)
    # In place (same inode), not write-and-rename: a logger that already holds the file open for
    # appending (O_APPEND) must keep writing into the file the run folder shows.
    with open(path, "r+") as f:
        f.write("".join(k + "\n" for k in kept))
        f.truncate()
        f.flush()
        os.fsync(f.fileno())
    return dropped

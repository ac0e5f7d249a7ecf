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
    name the snapshot's backbone (it is taken from the snapshot when not given) and method, the target
    suite trains on the snapshot's embodiments, and every tensor the hand-over copies fits
    (`check_handover`).
    """
    from .checkpoint import load_snapshot
    from .config import config_from_dict, load_config
    from .rundir import check_run
    from .trainer import check_snapshot_suite

    overrides = list(overrides)
    picked, _ = pick(overrides, ["snapshot", "backbone"])
    if resuming and "snapshot" not in picked:
        return None, overrides
    if "snapshot" not in picked:
        raise ConfigError("finetune needs snapshot=PATH (e.g. runs/pretrain-.../snapshots/2000000)")
    path = resolve_snapshot_path(picked["snapshot"])
    snap = load_snapshot(path)
    base = config_from_dict(snap["config"])
    base.run_dir = ""
    # a snapshot holds one backbone's modules: another backbone= is refused before it is layered in
    if picked.get("backbone", base.backbone) != base.backbone:
        raise ConfigError(f"snapshot {path} was pre-trained on backbone={base.backbone} (method "
                          f"{base.method.name!r}); fine-tuning it needs backbone={base.backbone}, not "
                          f"backbone={picked['backbone']} (without backbone= the snapshot's is used)")
    # where and in which precision to train is the reader's choice (a GPU fp16 snapshot fine-tunes on a
    # CPU): the defaults here, then the user's train.device= / train.precision= overrides
    defaults = Config().train
    base.train.device, base.train.precision = defaults.device, defaults.precision
    overrides = [o for o in overrides if not o.startswith("snapshot=")] + [f"snapshot={path}"]
    # the overrides must not name another method: a snapshot holds one method's modules
    probe = load_config(PHASE_DEFAULTS["finetune"] + overrides, base=base)
    if probe.method.name != base.method.name:
        raise ConfigError(f"the snapshot was pre-trained with method {base.method.name!r}; "
                          f"it cannot be fine-tuned as {probe.method.name!r}")
    import envs

    if not resuming:
        check_run(probe)   # suite, task, embodiments, observations: their own messages come first
    check_snapshot_suite(snap, envs.get_suite(probe.env.suite))
    if not resuming:
        check_handover(probe, snap, base)
    return base, overrides


def check_handover(cfg: Config, snapshot: dict, snapshot_cfg: Config) -> None:
    """ConfigError unless every tensor of the modules that `cfg`'s agent copies from `snapshot` has the
    snapshot's shape. The agent is built as the run will build it (its first training env gives the
    observation and action sizes), on the meta device: shapes only, no weights, no compute. The message
    names the shape keys (config.SHAPE_KEYS) that differ from the snapshot's config, with both values."""
    import torch
    import envs
    from envs.rendering import ensure_backend

    from .backbones.contract import module_mismatches
    from .backbones.registry import make_agent
    from .config import shape_changes
    from .trainer import env_factory, observation_spec

    from .backbones.registry import get

    suite = envs.get_suite(cfg.env.suite)
    row = get(cfg.backbone)
    if row.env_spec is not None:     # a backbone with its own batched env knows its sizes without one
        obs_spec, act_dim = row.env_spec(cfg)
    else:
        ensure_backend()
        env = env_factory(cfg, reward_free=False)(suite.resolve_ids(cfg.env.embodiments)[0])
        try:
            obs_spec, act_dim = observation_spec(env, cfg), int(env.action_space.shape[0])
        finally:
            env.close()
    with torch.device("meta"):
        agent = make_agent(cfg, obs_spec, act_dim, suite.num_train, torch.device("meta"))
    bad = module_mismatches(agent.nets, snapshot.get("agent", {}), agent.transfer_modules())
    if not bad:
        return
    detail = "; ".join(bad[:3]) + (f"; {len(bad) - 3} more" if len(bad) > 3 else "")
    keys = shape_changes(snapshot_cfg, cfg, skip=("phase",))
    what = f"with {', '.join(keys)}" if keys else "with this config"
    raise ConfigError(f"cannot fine-tune snapshot {cfg.snapshot} {what}: the modules it hands over do not fit "
                      f"({detail}); drop the override, or pre-train a snapshot with it")

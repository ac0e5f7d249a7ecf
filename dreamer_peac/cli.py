"""`dreamer-peac` command line: argument parsing only; the work is in trainer, protocol, analysis.

Config overrides are `key=value` words (dotted: `model.rssm.deter=200`). Shorthands:
`suite=` (env.suite), `task=` (env.task), `embodiments=` (env.embodiments), `frames=` (train.frames).
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import List, Optional, Sequence

from .config import ConfigError

ALIASES = {"suite": "env.suite", "task": "env.task", "embodiments": "env.embodiments", "frames": "train.frames"}

# Phase defaults, applied before the user's overrides.
PHASE_DEFAULTS = {
    "train": ["phase=train"],
    # reward-free: no evaluation during pre-training (as in the official code)
    "pretrain": ["phase=pretrain", "train.eval_every=0"],
    # 100k frames of fine-tuning, evaluated every 10k frames; no snapshots
    "finetune": ["phase=finetune", "train.frames=100010", "train.eval_every=10000", "train.snapshot_frames=[]"],
}


def expand_aliases(words: Sequence[str]) -> List[str]:
    out = []
    for w in words:
        key, sep, value = w.partition("=")
        out.append(f"{ALIASES.get(key, key)}{sep}{value}" if sep else w)
    return out


def _split(words: Sequence[str], keys: Sequence[str]):
    """Pull `key=value` words for non-config keys (e.g. seeds=0,1,2) out of the overrides."""
    picked, rest = {}, []
    for w in words:
        key, sep, value = w.partition("=")
        if sep and key in keys:
            picked[key] = value
        else:
            rest.append(w)
    return picked, rest


def cmd_run(phase: str, args) -> int:
    from .rundir import prepare_run
    from .trainer import train

    overrides = expand_aliases(args.overrides)
    base = None
    if phase == "finetune":
        base, overrides = finetune_base(overrides, resuming=args.resume is not None)
    cfg, run_dir, resumed = prepare_run(overrides, PHASE_DEFAULTS[phase], base=base, resume_dir=args.resume)
    print(f"{'resuming' if resumed else 'starting'} {phase} run in {run_dir}")
    train(cfg, run_dir, resumed)
    return 0


def finetune_base(overrides: List[str], resuming: bool):
    """Fine-tuning starts from the snapshot's own config (model, method, suite), then the overrides."""
    from .checkpoint import load_snapshot
    from .config import config_from_dict, load_config
    from .methods import METHODS

    picked, _ = _split(overrides, ["snapshot"])
    if resuming and "snapshot" not in picked:
        return None, overrides
    if "snapshot" not in picked:
        raise ConfigError("finetune needs snapshot=PATH (e.g. runs/pretrain-.../snapshots/2000000)")
    path = resolve_snapshot_path(picked["snapshot"])
    snap = load_snapshot(path)
    base = config_from_dict(snap["config"])
    base.run_dir = ""
    # the overrides must not name another method: a snapshot holds one method's modules
    probe = load_config(overrides, base=base)
    if probe.method.name != base.method.name:
        raise ConfigError(f"the snapshot was pre-trained with method {base.method.name!r}; "
                          f"it cannot be fine-tuned as {probe.method.name!r}")
    if probe.method.name not in METHODS:
        raise ConfigError(f"unknown method {probe.method.name!r}; choices: {sorted(METHODS)}")
    overrides = [o for o in overrides if not o.startswith("snapshot=")] + [f"snapshot={path}"]
    return base, overrides


def resolve_snapshot_path(p: str) -> str:
    """Accept RUN/snapshots/2000000 as well as RUN/snapshots/2000000.pt."""
    path = Path(p)
    if not path.exists() and path.with_suffix(".pt").exists():
        path = path.with_suffix(".pt")
    return str(path)


def cmd_protocol(args) -> int:
    from .protocol import run_protocol

    picked, rest = _split(expand_aliases(args.overrides), ["seeds", "tasks"])
    seeds = [int(s) for s in picked.get("seeds", "0").split(",") if s != ""]
    tasks = picked["tasks"].split(",") if "tasks" in picked else None
    # `finetune.KEY=VALUE` applies to the fine-tuning runs only (e.g. finetune.train.frames=50000)
    ft = expand_aliases([w[len("finetune."):] for w in rest if w.startswith("finetune.")])
    rest = [w for w in rest if not w.startswith("finetune.")]
    run_protocol(rest, seeds=seeds, tasks=tasks, root=args.root, finetune_overrides=ft)
    return 0


def cmd_eval(args) -> int:
    from .analysis_eval import eval_snapshot

    eval_snapshot(resolve_snapshot_path(args.snapshot), embodiments=args.embodiments, episodes=args.episodes,
                  out_dir=args.out, task=args.task)
    return 0


def cmd_tsne(args) -> int:
    from .analysis_eval import tsne_snapshot

    picked, rest = _split(args.overrides, ["snapshot", "embodiments", "episodes", "out", "deter_only",
                                           "max_steps", "perplexity"])
    if rest:
        raise ConfigError(f"tsne takes snapshot=, embodiments=, episodes=, out=, deter_only=, max_steps=, "
                          f"perplexity=; got {rest}")
    if "snapshot" not in picked:
        raise ConfigError("tsne needs snapshot=PATH")
    tsne_snapshot(resolve_snapshot_path(picked["snapshot"]), embodiments=picked.get("embodiments", "unseen"),
                  episodes=int(picked.get("episodes", 2)), out_dir=picked.get("out"),
                  deter_only=picked.get("deter_only", "false").lower() in ("1", "true", "yes"),
                  max_steps=int(picked["max_steps"]) if "max_steps" in picked else None,
                  perplexity=float(picked.get("perplexity", 30)))
    return 0


def cmd_report(argv: List[str]) -> int:
    from .analysis.report import report_main

    return report_main(argv)


def cmd_env_demo(args) -> int:
    from envs.demo import main as demo_main

    demo_main(out_dir=args.out)
    return 0


def cmd_demo(args) -> int:
    from .protocol import run_demo

    run_demo(root=args.root)
    return 0


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="dreamer-peac", description="Cross-embodiment unsupervised RL (PEAC) on a "
                                "DreamerV2 world model. Config overrides are key=value words.")
    sub = p.add_subparsers(dest="command", required=True)
    for phase, text in [("train", "DreamerV2 on a task's extrinsic reward"),
                        ("pretrain", "reward-free pre-training on a suite's training embodiments"),
                        ("finetune", "fine-tune a snapshot on a task (snapshot=PATH task=NAME)")]:
        sp = sub.add_parser(phase, help=text)
        sp.add_argument("overrides", nargs="*", help="key=value config overrides")
        sp.add_argument("--resume", metavar="RUN_DIR", help="resume this run folder")
    sp = sub.add_parser("protocol", help="pretrain per seed, then fine-tune every task (seeds=0,1,2; "
                                         "tasks=a,b; finetune.KEY=VALUE for the fine-tuning runs only)")
    sp.add_argument("overrides", nargs="*")
    sp.add_argument("--root", default="runs/protocol", help="folder for the grid's runs")
    sp = sub.add_parser("eval", help="evaluate a snapshot or checkpoint on chosen embodiments")
    sp.add_argument("--snapshot", required=True)
    sp.add_argument("--embodiments", default="all", help="train | unseen | all | ids like 0,3")
    sp.add_argument("--episodes", type=int, default=5)
    sp.add_argument("--task", default=None, help="task to score (default: the run's task)")
    sp.add_argument("--out", default=None, help="output folder (default: beside the snapshot)")
    sp = sub.add_parser("tsne", help="t-SNE of latent states (snapshot=PATH embodiments=unseen episodes=K)")
    sp.add_argument("overrides", nargs="*")
    sub.add_parser("report", help="tables, rliable aggregates and curves from fine-tuning runs",
                   add_help=False)
    sp = sub.add_parser("env-demo", help="write a strip of frames from every embodiment")
    sp.add_argument("--out", default="runs/env_demo")
    sp = sub.add_parser("demo", help="the small embedded default: tiny pretrain -> finetune -> eval -> report")
    sp.add_argument("--root", default="runs/demo")
    return p


def main(argv: Optional[Sequence[str]] = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    if argv and argv[0] == "report":  # the report has its own argparse
        return _guard(lambda: cmd_report(argv[1:]))
    args = build_parser().parse_args(argv)
    handlers = {"train": lambda: cmd_run("train", args), "pretrain": lambda: cmd_run("pretrain", args),
                "finetune": lambda: cmd_run("finetune", args), "protocol": lambda: cmd_protocol(args),
                "eval": lambda: cmd_eval(args), "tsne": lambda: cmd_tsne(args),
                "env-demo": lambda: cmd_env_demo(args), "demo": lambda: cmd_demo(args)}
    return _guard(handlers[args.command])


def _guard(fn) -> int:
    """User errors (bad config, unknown suite or task, missing or corrupt snapshot, no GL backend) end
    with one clear line and exit code 2. Set DREAMER_PEAC_DEBUG=1 to see the traceback instead."""
    import os

    from .trainer import RunError

    try:
        return fn()
    except (ValueError, RunError, FileNotFoundError, RuntimeError) as exc:
        if os.environ.get("DREAMER_PEAC_DEBUG") or not _is_user_error(exc):
            raise
        print(f"dreamer-peac: error: {exc}", file=sys.stderr)
        return 2


def _is_user_error(exc: BaseException) -> bool:
    from envs.rendering import RenderBackendError

    from .checkpoint import CheckpointError
    from .trainer import RunError

    return isinstance(exc, (ValueError, RunError, FileNotFoundError, CheckpointError, RenderBackendError))


if __name__ == "__main__":
    sys.exit(main())

"""`dreamer-peac` command line: argument parsing only; the work is in trainer, protocol, analysis.

Config overrides are `key=value` words (dotted: `model.rssm.deter=200`). Shorthands:
`suite=` (env.suite), `task=` (env.task), `embodiments=` (env.embodiments), `frames=` (train.frames).
"""
from __future__ import annotations

import argparse
import sys
from typing import List, Optional, Sequence

from .config import ConfigError
from .phases import PHASE_DEFAULTS, finetune_base, pick, resolve_snapshot_path

TRUST_FLAG = "--trust-file"   # checkpoint.TRUST_FLAG (not imported here: it pulls in torch)
ALIASES = {"suite": "env.suite", "task": "env.task", "embodiments": "env.embodiments", "frames": "train.frames"}


def expand_aliases(words: Sequence[str]) -> List[str]:
    out = []
    for w in words:
        key, sep, value = w.partition("=")
        out.append(f"{ALIASES.get(key, key)}{sep}{value}" if sep else w)
    return out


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


def grid_words(words: Sequence[str], list_keys: Sequence[str]):
    """Split a grid command's words: comma lists (seeds=0,1,2), `finetune.KEY=VALUE` words (the
    fine-tuning runs only, e.g. finetune.train.frames=50000) and the config overrides for every run.
    Returns (lists: {key: [values]}, finetune overrides, overrides)."""
    picked, rest = pick(expand_aliases(words), list_keys)
    lists = {k: [v for v in value.split(",") if v != ""] for k, value in picked.items()}
    ft = expand_aliases([w[len("finetune."):] for w in rest if w.startswith("finetune.")])
    rest = [w for w in rest if not w.startswith("finetune.")]
    return lists, ft, rest


def int_list(key: str, values: Sequence[str]) -> List[int]:
    try:
        return [int(v) for v in values]
    except ValueError:
        raise ConfigError(f"{key}= takes comma-separated integers (e.g. {key}=0,1,2); got {','.join(values)}") from None


def grid_seeds(lists) -> Optional[List[int]]:
    """seeds= of a grid command; None when not given (the paper's count: protocol.paper_seeds)."""
    return int_list("seeds", lists["seeds"]) if "seeds" in lists else None


def grid_unseen(lists) -> str:
    """unseen= of a grid command (auto | finetune | zero_shot; protocol.py), one value."""
    values = lists.get("unseen", ["auto"])
    if len(values) != 1:
        raise ConfigError(f"unseen= takes one of auto, finetune, zero_shot; got {','.join(values) or 'nothing'}")
    return values[0]


def cmd_protocol(args) -> int:
    import envs

    from .config import load_config
    from .protocol import paper_seeds, run_protocol

    lists, ft, rest = grid_words(args.overrides, ["seeds", "tasks", "unseen"])
    seeds = grid_seeds(lists)
    if seeds is None:
        probe = load_config(PHASE_DEFAULTS["pretrain"] + rest)
        seeds, why = paper_seeds(probe.backbone, envs.get_suite(probe.env.suite))
        print(f"[protocol] seeds={','.join(map(str, seeds))}: {why} (give seeds= to choose)")
    run_protocol(rest, seeds=seeds, tasks=lists.get("tasks"), root=args.root, finetune_overrides=ft,
                 unseen=grid_unseen(lists))
    return 0


def cmd_sweep(args) -> int:
    from .sweep import SweepOptions, run_sweep

    lists, ft, rest = grid_words(args.overrides, ["methods", "suites", "seeds", "tasks", "backbones", "unseen"])
    for key in ("methods", "suites"):
        if not lists.get(key):
            raise ConfigError(f"sweep needs {key}=a,b (e.g. methods=peac_lbs,lbs suites=walker_mass)")
    opts = SweepOptions(root=args.root, address=args.address, gpus_per_run=args.gpus_per_run,
                        cpus_per_run=args.cpus_per_run, retries=args.retries, dry_run=args.dry_run,
                        refresh_s=args.refresh, report=not args.no_report, report_reps=args.reps)
    return run_sweep(lists["methods"], lists["suites"], grid_seeds(lists),
                     tasks=lists.get("tasks"), overrides=rest, finetune_overrides=ft, opts=opts,
                     backbones=lists.get("backbones") or (), unseen=grid_unseen(lists))


def cmd_eval(args) -> int:
    from .analysis.snapshot_eval import eval_snapshot

    eval_snapshot(resolve_snapshot_path(args.snapshot), embodiments=args.embodiments, episodes=args.episodes,
                  out_dir=args.out, task=args.task, device=args.device, precision=args.precision)
    return 0


def cmd_tsne(args) -> int:
    from .analysis.snapshot_eval import tsne_snapshot

    picked, rest = pick(args.overrides, ["snapshot", "embodiments", "episodes", "out", "deter_only",
                                           "max_steps", "perplexity", "device", "precision"])
    if rest:
        raise ConfigError(f"tsne takes snapshot=, embodiments=, episodes=, out=, deter_only=, max_steps=, "
                          f"perplexity=, device=, precision=; got {rest}")
    if "snapshot" not in picked:
        raise ConfigError("tsne needs snapshot=PATH")
    tsne_snapshot(resolve_snapshot_path(picked["snapshot"]), embodiments=picked.get("embodiments", "unseen"),
                  episodes=int(picked.get("episodes", 2)), out_dir=picked.get("out"),
                  deter_only=picked.get("deter_only", "false").lower() in ("1", "true", "yes"),
                  max_steps=int(picked["max_steps"]) if "max_steps" in picked else None,
                  perplexity=float(picked.get("perplexity", 30)),
                  device=picked.get("device", "auto"), precision=picked.get("precision", "auto"))
    return 0


def cmd_report(argv: List[str]) -> int:
    from .analysis.report import report_main

    return report_main(argv)


def cmd_env_demo(args) -> int:
    from envs.demo import main as demo_main

    demo_main(out_dir=args.out, suites=[x for x in args.suites.split(",") if x] or None)
    return 0


def cmd_demo(args) -> int:
    from .protocol import run_demo

    run_demo(root=args.root)
    return 0


def add_trust_flag(sp: argparse.ArgumentParser) -> None:
    sp.add_argument(TRUST_FLAG, dest="trust_file", action="store_true",
                    help="also load snapshot / checkpoint files that hold more than tensors and plain data "
                         "(e.g. written by an older dreamer-peac) with full unpickling, WHICH CAN RUN CODE "
                         "STORED IN THE FILE: only for files you wrote or whose source you trust")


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
        add_trust_flag(sp)
    sp = sub.add_parser("protocol", help="pretrain per seed, then fine-tune every task (seeds=0,1,2, default "
                                         "the paper's count; tasks=a,b; unseen=auto|finetune|zero_shot; "
                                         "finetune.KEY=VALUE for the fine-tuning runs only)")
    sp.add_argument("overrides", nargs="*")
    sp.add_argument("--root", default="runs/protocol", help="folder for the grid's runs")
    add_trust_flag(sp)
    sp = sub.add_parser("sweep", help="the grid [backbones x] methods x suites x seeds (then every task) on Ray, "
                                      "then the report (methods=a,b suites=x,y seeds=0,1,2; backbones=dreamer,ddpg, "
                                      "tasks=, finetune.KEY=VALUE and config overrides as for protocol)")
    sp.add_argument("overrides", nargs="*")
    sp.add_argument("--root", default="runs/sweep", help="the sweep folder (runs, sweep.csv, report/)")
    sp.add_argument("--address", default=None, help="an existing Ray cluster, HOST:PORT (default: $RAY_ADDRESS, "
                                                     "else a local Ray on this machine)")
    sp.add_argument("--gpus-per-run", type=float, default=0.0, help="GPUs each run asks for (0.5 packs two "
                                                                     "runs on one GPU); default 0: CPU runs")
    sp.add_argument("--cpus-per-run", type=float, default=1.0, help="CPUs each run asks for; also its torch "
                                                                     "threads unless train.threads is given")
    sp.add_argument("--retries", type=int, default=3, help="retries of a run whose worker died (default 3)")
    sp.add_argument("--refresh", type=float, default=10.0, help="seconds between table refreshes")
    sp.add_argument("--dry-run", action="store_true", help="print the graph (runs, dependencies, resources)")
    sp.add_argument("--no-report", action="store_true", help="skip the report at the end")
    sp.add_argument("--reps", type=int, default=2000, help="bootstrap replicates of the report's intervals")
    add_trust_flag(sp)
    sp = sub.add_parser("eval", help="evaluate a snapshot or checkpoint on chosen embodiments")
    sp.add_argument("--snapshot", required=True)
    sp.add_argument("--embodiments", default="all", help="train | unseen | all | ids like 0,3")
    sp.add_argument("--episodes", type=int, default=5)
    sp.add_argument("--task", default=None, help="task to score (default: the run's task)")
    sp.add_argument("--out", default=None, help="output folder (default: beside the snapshot)")
    sp.add_argument("--device", default="auto", choices=("auto", "cpu", "cuda"),
                    help="where to run (default auto; the snapshot's own train.device is not used)")
    sp.add_argument("--precision", default="auto", choices=("auto", "fp32", "bf16", "fp16"),
                    help="autocast precision (default auto; the snapshot's own train.precision is not used)")
    add_trust_flag(sp)
    sp = sub.add_parser("tsne", help="t-SNE of latent states (snapshot=PATH embodiments=unseen episodes=K; "
                                     "device= and precision= default to auto)")
    sp.add_argument("overrides", nargs="*")
    add_trust_flag(sp)
    sub.add_parser("report", help="tables, rliable aggregates and curves from fine-tuning runs",
                   add_help=False)
    sp = sub.add_parser("env-demo", help="write a strip of frames from every embodiment")
    sp.add_argument("--out", default="runs/env_demo")
    sp.add_argument("--suites", default="", help="comma-separated suites (default: every DMC suite)")
    sp = sub.add_parser("demo", help="the small embedded default: tiny pretrain -> finetune -> eval -> report")
    sp.add_argument("--root", default="runs/demo")
    sub.add_parser("methods", help="list every method: name, paper name, group, what it is, reference")
    return p


def main(argv: Optional[Sequence[str]] = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    if argv and argv[0] == "report":  # the report has its own argparse
        return _guard(lambda: cmd_report(argv[1:]))
    if argv[:1] == ["methods"]:
        from .backbones.registry import describe_methods
        print("\n".join(describe_methods()))
        return 0
    args = build_parser().parse_args(argv)
    apply_allocator(getattr(args, "overrides", None) or [])
    handlers = {"train": lambda: cmd_run("train", args), "pretrain": lambda: cmd_run("pretrain", args),
                "finetune": lambda: cmd_run("finetune", args), "protocol": lambda: cmd_protocol(args),
                "sweep": lambda: cmd_sweep(args),
                "eval": lambda: cmd_eval(args), "tsne": lambda: cmd_tsne(args),
                "env-demo": lambda: cmd_env_demo(args), "demo": lambda: cmd_demo(args)}
    if getattr(args, "trust_file", False):
        from .checkpoint import trusting_files

        with trusting_files():   # in the environment, so the runs and workers this command starts inherit it
            return _guard(handlers[args.command])
    return _guard(handlers[args.command])


def apply_allocator(words: Sequence[str]) -> None:
    """train.allocator (tuned unless a word says train.allocator=system) for this process, right after
    parsing; the trainer applies the run's own value again and writes the line to run.log."""
    from . import allocator

    mode = allocator.mode_from_words(words)
    if mode in allocator.CHOICES:   # a bad value is the config check's one-line error
        allocator.apply(mode)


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

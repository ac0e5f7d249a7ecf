"""The paper's protocol as one command: pretrain once per seed, then fine-tune every task from it.

    <root>/<method>-<suite>/s<seed>/pretrain          reward-free pre-training run
    <root>/<method>-<suite>/s<seed>/finetune-<task>   fine-tuning runs (eval.jsonl / eval.csv)

Every stage is an ordinary resumable run, so running the same protocol command again after a crash
continues where it stopped; finished runs are skipped.
"""
from __future__ import annotations

from pathlib import Path
from typing import List, Optional, Sequence

from .config import ConfigError, load_config


def latest_snapshot(run_dir: Path) -> Path:
    snaps = sorted((run_dir / "snapshots").glob("*.pt"), key=lambda p: int(p.stem))
    if not snaps:
        raise ConfigError(f"{run_dir} has no snapshots; did pre-training finish?")
    return snaps[-1]


def run_protocol(overrides: Sequence[str], seeds: Sequence[int], tasks: Optional[Sequence[str]] = None,
                 root: str = "runs/protocol", finetune_overrides: Sequence[str] = ()) -> List[Path]:
    """Returns the fine-tuning run folders."""
    import envs

    from .cli import PHASE_DEFAULTS, finetune_base
    from .rundir import prepare_run
    from .trainer import train

    overrides = list(overrides)
    probe = load_config(PHASE_DEFAULTS["pretrain"] + overrides)
    suite = envs.get_suite(probe.env.suite)
    tasks = list(tasks) if tasks else list(suite.tasks)
    for task in tasks:  # every check before any compute
        suite.check_task(task)
    if not seeds:
        raise ConfigError("seeds= is empty; give e.g. seeds=0,1,2")
    grid = Path(root) / f"{probe.method.name}-{probe.env.suite}"
    finetune_dirs = []
    for seed in seeds:
        pre_dir = grid / f"s{seed}" / "pretrain"
        cfg, run_dir, resumed = prepare_run(overrides + [f"seed={seed}", f"run_dir={pre_dir}"],
                                            PHASE_DEFAULTS["pretrain"])
        print(f"[protocol] seed {seed}: pretrain in {run_dir}")
        train(cfg, run_dir, resumed)
        snapshot = latest_snapshot(run_dir)
        for task in tasks:
            ft_dir = grid / f"s{seed}" / f"finetune-{task}"
            words = [f"snapshot={snapshot}", f"env.task={task}", f"seed={seed}", f"run_dir={ft_dir}",
                     *finetune_overrides]
            base, words = finetune_base(words, resuming=False)
            cfg, run_dir, resumed = prepare_run(words, PHASE_DEFAULTS["finetune"], base=base)
            print(f"[protocol] seed {seed}: finetune {task} in {run_dir}")
            train(cfg, run_dir, resumed)
            finetune_dirs.append(run_dir)
    return finetune_dirs


# The small embedded default of the README: the whole pipeline in a few minutes on a CPU.
DEMO_PRETRAIN = [
    "method=peac_lbs", "preset=small", "env.suite=walker_mass", "env.episode_frames=200",
    "train.frames=3000", "train.seed_frames=1000", "train.train_every=20", "train.log_every=1000",
    "train.snapshot_frames=[]", "train.replay_capacity=100000",
]
DEMO_FINETUNE = ["train.frames=1000", "train.seed_frames=400", "train.eval_every=1000", "train.eval_episodes=1"]


def run_demo(root: str = "runs/demo") -> None:
    from .analysis.report import run_report

    dirs = run_protocol(DEMO_PRETRAIN, seeds=[0], tasks=["stand"], root=root, finetune_overrides=DEMO_FINETUNE)
    out = Path(root) / "report"
    run_report(Path(root), out)
    print(f"[demo] fine-tuning results: {dirs[0] / 'eval.csv'}; report: {out}")

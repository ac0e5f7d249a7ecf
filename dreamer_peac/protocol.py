"""The paper's protocol as one command: pretrain once per seed, then fine-tune every task from it.

    <root>/<method>-<suite>/s<seed>/pretrain          reward-free pre-training run
                                                      (<method>-<suite>-symmetric under protocol.variant=symmetric)
    <root>/<method>-<suite>/s<seed>/finetune-<task>   fine-tuning runs (eval.jsonl / eval.csv)
    (<method> is ddpg-<method> on the DDPG backbone: dreamer_peac/rundir.py run_tag)

Every stage is an ordinary resumable run, so running the same protocol command again after a crash
continues where it stopped; finished runs are skipped without building anything (`is_finished`).
`plan_protocol` (the stages and their order) and `run_stage` are shared with Ray sweeps (sweep.py).
"""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import List, Optional, Sequence

from .config import ConfigError, load_config, load_saved_config
from .phases import PHASE_DEFAULTS, finetune_base


@dataclass(frozen=True)
class Stage:
    """One run of the grid. A fine-tuning stage starts from the final snapshot of `after`."""
    run_dir: Path
    phase: str                       # "pretrain" | "finetune"
    method: str
    suite: str
    seed: int
    task: str                        # fine-tuning task ("" for pre-training)
    words: tuple                     # config overrides of this run (fine-tuning: without snapshot=)
    after: Optional[Path] = None     # the pre-training run folder this one depends on

    @property
    def name(self) -> str:
        return f"{self.method}-{self.suite}/s{self.seed}/" + ("pretrain" if self.phase == "pretrain"
                                                             else f"finetune-{self.task}")


def grid_dir(root: Path, method: str, suite: str, variant: str = "official") -> Path:
    """<root>/<method>-<suite>, with a -<variant> suffix for a variant other than the default official one,
    so the two protocol variants never share (and never skip as finished) each other's runs."""
    return Path(root) / (f"{method}-{suite}" if variant == "official" else f"{method}-{suite}-{variant}")


def latest_snapshot(run_dir: Path) -> Path:
    snaps = sorted((p for p in (Path(run_dir) / "snapshots").glob("*.pt") if p.stem.isdigit()),
                   key=lambda p: int(p.stem))
    if not snaps:
        raise ConfigError(f"{run_dir} has no snapshots; did pre-training finish?")
    return snaps[-1]


def plan_protocol(overrides: Sequence[str], seeds: Sequence[int], tasks: Optional[Sequence[str]] = None,
                  root: str = "runs/protocol", finetune_overrides: Sequence[str] = ()) -> List[Stage]:
    """The stages of one method x suite grid, each pre-training before its fine-tunings.

    Checks everything that needs no compute first: the config, the suite, every task, the seeds.
    """
    import envs

    from .rundir import check_run

    overrides = list(overrides)
    if not seeds:
        raise ConfigError("seeds= is empty; give e.g. seeds=0,1,2")
    probe = load_config(PHASE_DEFAULTS["pretrain"] + overrides)
    check_run(probe)
    suite = envs.get_suite(probe.env.suite)
    tasks = list(tasks) if tasks else list(suite.tasks)
    for task in tasks:
        try:
            suite.check_task(task)
        except ValueError as exc:
            raise ConfigError(str(exc)) from None
    # the fine-tuning words must make a valid config too (the snapshot's config is the base later)
    load_config(PHASE_DEFAULTS["finetune"] + overrides + ["snapshot=x", f"env.task={tasks[0]}",
                                                          *finetune_overrides])
    from .rundir import run_tag

    tag = run_tag(probe.backbone, probe.method.name)   # ddpg-peac on the DDPG backbone
    grid = grid_dir(Path(root), tag, probe.env.suite, probe.protocol.variant)
    stages = []
    for seed in seeds:
        pre_dir = grid / f"s{seed}" / "pretrain"
        stages.append(Stage(pre_dir, "pretrain", tag, probe.env.suite, seed, "",
                            tuple(overrides + [f"seed={seed}", f"run_dir={pre_dir}"])))
        for task in tasks:
            ft_dir = grid / f"s{seed}" / f"finetune-{task}"
            stages.append(Stage(ft_dir, "finetune", tag, probe.env.suite, seed, task,
                                tuple([f"env.task={task}", f"seed={seed}", f"run_dir={ft_dir}",
                                       *finetune_overrides]), after=pre_dir))
    return stages


def stage_words(stage: Stage):
    """(base config, overrides) of a stage; a fine-tuning stage reads its snapshot here."""
    if stage.phase == "pretrain":
        return None, list(stage.words)
    return finetune_base([f"snapshot={latest_snapshot(stage.after)}", *stage.words], resuming=False)


def is_finished(stage: Stage) -> bool:
    """True when the run folder's latest checkpoint is at (or past) the frames this stage asks for.
    Reads config.yaml and checkpoint names only: nothing is built, nothing is written."""
    from .rundir import has_checkpoint

    run_dir = Path(stage.run_dir)
    if not (run_dir / "config.yaml").exists() or not has_checkpoint(run_dir):
        return False
    done = max(int(p.stem.split("_")[1]) for p in (run_dir / "checkpoints").glob("ckpt_*.pt"))
    words = [w for w in stage.words if not w.startswith("snapshot=")]
    try:
        wanted = load_config(PHASE_DEFAULTS[stage.phase] + words, base=load_saved_config(run_dir / "config.yaml"))
    except ConfigError:
        return False
    if stage.phase == "pretrain" and not any((run_dir / "snapshots").glob("*.pt")):
        return False
    return done >= wanted.train.frames


def run_stage(stage: Stage, log=print) -> Path:
    """Run (or resume) one stage to its end; a finished one is left as it is."""
    from .rundir import prepare_run
    from .trainer import train

    if is_finished(stage):
        log(f"[protocol] {stage.name}: already complete in {stage.run_dir}")
        return Path(stage.run_dir)
    base, words = stage_words(stage)
    cfg, run_dir, resumed = prepare_run(words, PHASE_DEFAULTS[stage.phase], base=base)
    log(f"[protocol] {stage.name}: {'resuming' if resumed else 'starting'} {stage.phase} in {run_dir}")
    train(cfg, run_dir, resumed)
    return run_dir


def run_protocol(overrides: Sequence[str], seeds: Sequence[int], tasks: Optional[Sequence[str]] = None,
                 root: str = "runs/protocol", finetune_overrides: Sequence[str] = ()) -> List[Path]:
    """Runs the grid one stage after another. Returns the fine-tuning run folders."""
    stages = plan_protocol(overrides, seeds, tasks, root, finetune_overrides)
    return [run_dir for stage in stages for run_dir in [run_stage(stage)] if stage.phase == "finetune"]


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

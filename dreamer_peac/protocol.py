"""The paper's protocol as one command: pretrain once per seed, then fine-tune every task from it.

    <root>/<method>-<suite>/s<seed>/pretrain          reward-free pre-training run
                                                      (<method>-<suite>-symmetric under protocol.variant=symmetric)
    <root>/<method>-<suite>/s<seed>/finetune-<task>   fine-tuning runs on the training embodiments, evaluated
                                                      on every embodiment (eval.jsonl / eval.csv)
    <root>/<method>-<suite>/s<seed>/finetune-<task>-on-<unseen>
                                                      (unseen=finetune; the default on the Robosuite suites)
                                                      the same snapshot and budget fine-tuned on the suite's
                                                      unseen embodiments alone (Robosuite: Jaco), evaluated there
    (<method> is ddpg-<method> on the DDPG backbone: dreamer_peac/rundir.py run_tag)

Fine-tuning starts from the snapshot at the pre-training budget (`budget_frame`: 2,000,000 of the default
train.frames=2,000,010, the official train_finetune.sh's snapshot_ts=2000000), not from the final one.

Unseen embodiments. The paper's DMC tables evaluate the runs fine-tuned on the training embodiments on
the unseen ones (zero-shot, as the official finetune.py does); on Robosuite it "directly fine-tune[s]
our pre-trained models in one unseen embodiment: Jaco" (peac-neurips2024.tex, appendix Robosuite).
`unseen=finetune` adds that stage, `unseen=zero_shot` leaves it out; `auto` (the default) is finetune on
the Robosuite suites and zero_shot elsewhere. The zero-shot evaluation on Jaco of the runs fine-tuned on
the three arms is always there; the report keeps the two apart (analysis/robosuite_table.py).

Seeds: `paper_seeds` gives the count of the paper's table where the grid reproduces one (state-based DMC:
10, image-based DMC: 3, Robosuite: 3), the default of `seeds=`.

Every stage is an ordinary resumable run, so running the same protocol command again after a crash
continues where it stopped; finished runs are skipped without building anything (`is_finished`).
`plan_protocol` (the stages and their order) and `run_stage` are shared with Ray sweeps (sweep.py).
"""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import List, Optional, Sequence, Tuple

from .config import ConfigError, load_config, load_saved_config
from .phases import PHASE_DEFAULTS, finetune_base


@dataclass(frozen=True)
class Stage:
    """One run of the grid. A fine-tuning stage starts from the snapshot of `after` at its pre-training
    budget (`budget_snapshot`)."""
    run_dir: Path
    phase: str                       # "pretrain" | "finetune"
    method: str
    suite: str
    seed: int
    task: str                        # fine-tuning task ("" for pre-training)
    words: tuple                     # config overrides of this run (fine-tuning: without snapshot=)
    after: Optional[Path] = None     # the pre-training run folder this one depends on
    on: str = ""                     # fine-tuning on the suite's unseen embodiments: their label ("jaco");
                                     # "" on its training embodiments

    @property
    def name(self) -> str:
        return f"{self.method}-{self.suite}/s{self.seed}/" + ("pretrain" if self.phase == "pretrain"
                                                             else finetune_dir_name(self.task, self.on))


def finetune_dir_name(task: str, on: str = "") -> str:
    """finetune-<task>, or finetune-<task>-on-<unseen> for a stage fine-tuned on the unseen embodiments."""
    return f"finetune-{task}" + (f"-on-{on}" if on else "")


UNSEEN_CHOICES = ("auto", "finetune", "zero_shot")


def finetunes_unseen(choice: str, suite) -> bool:
    """Whether the grid adds a fine-tuning stage on the suite's unseen embodiments (module doc)."""
    if choice not in UNSEEN_CHOICES:
        raise ConfigError(f"unseen={choice!r} is not one of {list(UNSEEN_CHOICES)} (finetune: also fine-tune each "
                          f"snapshot on the unseen embodiments alone; zero_shot: only evaluate there)")
    wanted = suite.kind == "robosuite" if choice == "auto" else choice == "finetune"
    if wanted and not suite.unseen_ids:
        if choice == "auto":
            return False
        raise ConfigError(f"unseen=finetune: suite {suite.name!r} has no unseen embodiments")
    return wanted


def unseen_label(suite) -> str:
    """The unseen embodiments' name in a run folder: the one unseen embodiment's name ("jaco"), else "unseen"."""
    ids = suite.unseen_ids
    return suite.embodiment(ids[0]).name.lower() if len(ids) == 1 else "unseen"


def paper_seeds(backbone: str, suite) -> Tuple[List[int], str]:
    """(seeds, why): the default of `seeds=` for a grid of `backbone` on `suite` (the registry's row says
    which of the paper's tables the backbone reproduces)."""
    from .backbones import registry

    return registry.paper_seeds(backbone, suite)


def budget_frame(cfg) -> int:
    """The pre-training budget a fine-tuning starts from: the last frame of train.snapshot_frames within
    train.frames (2,000,000 for the default 2,000,010, whose extra 10 frames only let the official loop reach
    the 2M snapshot); train.frames itself where the list has none (the final snapshot)."""
    listed = [f for f in cfg.train.snapshot_frames if 0 < f <= cfg.train.frames]
    return max(listed) if listed else cfg.train.frames


def check_budget(cfg) -> int:
    """budget_frame, refused where it would leave more than an episode of the pre-training out."""
    budget = budget_frame(cfg)
    if cfg.train.frames - budget >= cfg.env.episode_frames:
        raise ConfigError(
            f"pre-training runs to train.frames={cfg.train.frames}, {cfg.train.frames - budget} frames past the last "
            f"snapshot frame {budget} of train.snapshot_frames; fine-tuning starts from the snapshot at the budget: "
            f"add {cfg.train.frames} to train.snapshot_frames or set train.frames={budget + 10}")
    return budget


def budget_snapshot(run_dir: Path) -> Path:
    """The snapshot of a pre-training run folder at its budget (`budget_frame` of its config.yaml)."""
    run_dir = Path(run_dir)
    cfg = load_saved_config(run_dir / "config.yaml")
    budget = budget_frame(cfg)
    snaps = {int(p.stem): p for p in (run_dir / "snapshots").glob("*.pt") if p.stem.isdigit()}
    if budget in cfg.train.snapshot_frames:
        if budget in snaps:
            return snaps[budget]
    else:   # no listed frame: the final snapshot, saved at the first step at or past train.frames
        later = sorted(f for f in snaps if f >= budget)
        if later:
            return snaps[later[0]]
    raise ConfigError(f"{run_dir / 'snapshots' / f'{budget}.pt'} is missing: fine-tuning starts from the snapshot at "
                      f"the pre-training budget ({budget} frames; there are {sorted(snaps) or 'none'}); "
                      f"did pre-training finish?")


def grid_dir(root: Path, method: str, suite: str, variant: str = "official") -> Path:
    """<root>/<method>-<suite>, with a -<variant> suffix for a variant other than the default official one,
    so the two protocol variants never share (and never skip as finished) each other's runs."""
    return Path(root) / (f"{method}-{suite}" if variant == "official" else f"{method}-{suite}-{variant}")


def plan_protocol(overrides: Sequence[str], seeds: Optional[Sequence[int]], tasks: Optional[Sequence[str]] = None,
                  root: str = "runs/protocol", finetune_overrides: Sequence[str] = (),
                  unseen: str = "auto") -> List[Stage]:
    """The stages of one method x suite grid, each pre-training before its fine-tunings.

    seeds None: the paper's count for the backbone and suite (`paper_seeds`). unseen: "auto" | "finetune" |
    "zero_shot" (module doc). Checks everything that needs no compute first: the config, the suite, every
    task, the seeds, the snapshot at the budget.
    """
    import envs

    from .rundir import check_run

    overrides = list(overrides)
    if seeds is not None and not seeds:
        raise ConfigError("seeds= is empty; give e.g. seeds=0,1,2")
    probe = load_config(PHASE_DEFAULTS["pretrain"] + overrides)
    check_run(probe)
    check_budget(probe)
    suite = envs.get_suite(probe.env.suite)
    if seeds is None:
        seeds = paper_seeds(probe.backbone, suite)[0]
    on_unseen = finetunes_unseen(unseen, suite)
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
            ft_dir = grid / f"s{seed}" / finetune_dir_name(task)
            stages.append(Stage(ft_dir, "finetune", tag, probe.env.suite, seed, task,
                                tuple([f"env.task={task}", f"seed={seed}", f"run_dir={ft_dir}",
                                       *finetune_overrides]), after=pre_dir))
            if on_unseen:   # the same snapshot and budget, fine-tuned and evaluated on the unseen embodiments
                on = unseen_label(suite)
                un_dir = grid / f"s{seed}" / finetune_dir_name(task, on)
                stages.append(Stage(un_dir, "finetune", tag, probe.env.suite, seed, task,
                                    tuple([f"env.task={task}", f"seed={seed}", f"run_dir={un_dir}",
                                           "env.eval_embodiments=unseen", *finetune_overrides,
                                           "env.embodiments=unseen"]), after=pre_dir, on=on))
    return stages


def stage_words(stage: Stage):
    """(base config, overrides) of a stage; a fine-tuning stage reads its snapshot (at the budget) here."""
    if stage.phase == "pretrain":
        return None, list(stage.words)
    return finetune_base([f"snapshot={budget_snapshot(stage.after)}", *stage.words], resuming=False)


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


def run_protocol(overrides: Sequence[str], seeds: Optional[Sequence[int]], tasks: Optional[Sequence[str]] = None,
                 root: str = "runs/protocol", finetune_overrides: Sequence[str] = (),
                 unseen: str = "auto") -> List[Path]:
    """Runs the grid one stage after another. Returns the fine-tuning run folders."""
    stages = plan_protocol(overrides, seeds, tasks, root, finetune_overrides, unseen)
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

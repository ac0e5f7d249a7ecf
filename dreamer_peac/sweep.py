"""A grid of methods x suites x seeds on Ray: each pre-training, then its fine-tunings, then the report.

    pretrain(method, suite, seed) --final snapshot--> finetune(method, suite, seed, task)  per task
    every run done (or failed) --> report over the sweep folder (in the driver)

Runs are Ray tasks: Ray places them (`--cpus-per-run`, `--gpus-per-run`), starts a fine-tuning when
its pre-training's result is ready, and retries a task whose worker died (SIGKILL, a lost node) up to
`--retries` times. A run is an ordinary resumable run folder (protocol.py names it), so a retry
resumes from its last checkpoint. An exception raised inside a run (a bad config value, a non-finite
loss) is not retried: the run is marked failed with its error, its fine-tunings are skipped with the
reason, and the rest of the grid goes on. Runs found finished (protocol.is_finished) are not
submitted at all, so running the same sweep again continues it and a finished sweep does no work.

The sweep folder must be one that every Ray node sees at the same path (a shared filesystem on a
cluster): fine-tunings read their pre-training's snapshot from it, and the table reads the run folders.

Devices. A run that asks for no GPU sees none: Ray 2.60 leaves CUDA_VISIBLE_DEVICES alone for tasks
with zero GPUs (ray/_private/utils.py set_visible_accelerator_ids, RAY_ACCEL_ENV_VAR_OVERRIDE_ON_ZERO),
so such a task would see every GPU and take cuda:0 through train.device=auto; its worker starts with
CUDA_VISIBLE_DEVICES="" (runtime_env), and `claim_devices` sets it again. A run with GPUs sees only
those Ray gave it (Ray sets CUDA_VISIBLE_DEVICES to them) and gets a fresh worker process (max_calls=1;
Ray applies that default only to `ray.remote(num_gpus=...)`, not to `.options(num_gpus=...)`,
ray/remote_function.py:116-130), so no run inherits another's CUDA context or cached memory, and zero-GPU
workers (another runtime_env) are never handed a GPU run, nor GPU-run workers anything else. MuJoCo's EGL device is the run's GPU
(MUJOCO_EGL_DEVICE_ID, envs/rendering.py assign_egl_device; robosuite too, envs/robosuite_env.py).
Each attempt's line in sweep_attempts.jsonl records its Ray GPU ids, CUDA_VISIBLE_DEVICES, EGL device
and Ray node.

Files: <root>/<method>-<suite>/s<seed>/{pretrain,finetune-<task>,finetune-<task>-on-<unseen>}/ (runs), each with
sweep_attempts.jsonl (one line per attempt: sweep id, attempt, host, pid, resumed from frame);
<root>/sweep.csv (the live table); <root>/report/ (the report).
"""
from __future__ import annotations

import csv
import json
import os
import socket
import sys
import time
import uuid
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Dict, List, Optional, Sequence

from .config import ConfigError
from .protocol import Stage, is_finished, plan_protocol, run_stage

ATTEMPTS = "sweep_attempts.jsonl"
COLUMNS = ("run", "state", "frames", "target_frames", "fps", "eval_return", "attempts", "note")


@dataclass
class SweepOptions:
    root: str = "runs/sweep"
    address: Optional[str] = None       # HOST:PORT of a Ray cluster; None: $RAY_ADDRESS, else a local Ray
    gpus_per_run: float = 0.0
    cpus_per_run: float = 1.0
    retries: int = 3                    # Ray max_retries: re-runs of a task whose worker died
    dry_run: bool = False
    refresh_s: float = 10.0
    report: bool = True
    report_reps: int = 2000             # bootstrap replicates of the report's intervals


# ----------------------------------------------------------------------------------------------
# The graph
# ----------------------------------------------------------------------------------------------
def plan_sweep(methods: Sequence[str], suites: Sequence[str], seeds: Optional[Sequence[int]],
               tasks: Optional[Sequence[str]], overrides: Sequence[str], finetune_overrides: Sequence[str],
               opts: SweepOptions, backbones: Sequence[str] = (), unseen: str = "auto") -> List[Stage]:
    """Every stage of the grid (backbones x methods x suites x seeds, then every task, and with `unseen` the
    fine-tunings on the unseen embodiments: protocol.py), checked before anything runs (as `protocol` checks
    its own). `backbones` empty: the overrides' backbone (default the Dreamer). seeds None: the paper's count
    for each backbone and suite (protocol.paper_seeds)."""
    keys = ("method", "method.name", "env.suite") + (("backbone",) if backbones else ())
    clash = [w for w in overrides if w.split("=", 1)[0] in keys]
    if clash:
        raise ConfigError(f"sweep takes methods=, suites= (and backbones=) lists; drop {clash}")
    if len(set(backbones)) != len(backbones):
        raise ConfigError("backbones= must not repeat a value")
    if len(set(methods)) != len(methods) or len(set(suites)) != len(suites) or \
            (seeds is not None and len(set(seeds)) != len(seeds)):
        raise ConfigError("methods=, suites= and seeds= must not repeat a value")
    if opts.cpus_per_run <= 0 or opts.gpus_per_run < 0 or opts.retries < 0:
        raise ConfigError("--cpus-per-run must be > 0, --gpus-per-run and --retries >= 0")
    extra = run_words(overrides, opts)
    # a fine-tuning starts from its snapshot's config, which holds the pre-training's words
    ft_extra = run_words(list(overrides) + list(finetune_overrides), opts)
    root = str(Path(opts.root).resolve())  # workers may start in another folder
    stages: List[Stage] = []
    for backbone in backbones or [None]:
        pick = [f"backbone={backbone}"] if backbone else []
        for method in methods:
            for suite in suites:
                stages += plan_protocol(list(overrides) + extra + pick + [f"method={method}", f"env.suite={suite}"],
                                        seeds, tasks, root, list(finetune_overrides) + ft_extra, unseen)
    return stages


def run_words(words: Sequence[str], opts: SweepOptions) -> List[str]:
    """What a sweep adds to each run, unless the user set it: torch threads = the CPUs asked for, and no
    per-run progress bar (the sweep's table replaces it)."""
    keys = {w.split("=", 1)[0] for w in words}
    out = []
    if "train.threads" not in keys:
        out.append(f"train.threads={max(1, int(opts.cpus_per_run))}")
    if "logger.progress" not in keys:
        out.append("logger.progress=false")
    return out


def describe(stages: Sequence[Stage], opts: SweepOptions) -> str:
    """The graph as text: one line per run with what it waits for, its resources and its state now."""
    lines = [f"{len(stages)} runs under {Path(opts.root).resolve()}; each asks for {opts.cpus_per_run:g} CPU, "
             f"{opts.gpus_per_run:g} GPU; a dead worker is retried up to {opts.retries} times"]
    names = {s.run_dir: s.name for s in stages}
    for s in stages:
        after = f"after {names[s.after]}" if s.after is not None else "first"
        state = "done" if is_finished(s) else ("resumes" if _has_checkpoint(s.run_dir) else "new")
        lines.append(f"  {s.name:<48} {after:<40} [{state}]")
    lines.append("  then: report over the sweep folder")
    return "\n".join(lines)


# ----------------------------------------------------------------------------------------------
# One run, inside a Ray worker
# ----------------------------------------------------------------------------------------------
def task_options(opts: SweepOptions) -> dict:
    """The Ray options of every run (see the module docstring, Devices)."""
    import torch

    from .checkpoint import TRUST_ENV, trusted_by_default

    # a runtime_env of their own for GPU runs as well: Ray hands a task only to workers started for its
    # runtime_env, so a GPU run never lands on a worker that ran anything else before (max_calls=1 ends each)
    env_vars = {"DREAMER_PEAC_SWEEP_WORKER": "gpu" if opts.gpus_per_run > 0 else "cpu"}
    if opts.gpus_per_run == 0:
        env_vars["CUDA_VISIBLE_DEVICES"] = ""
    if trusted_by_default():   # --trust-file: the runs load what the driver was told to trust
        env_vars[TRUST_ENV] = "1"
    options = dict(num_cpus=opts.cpus_per_run, num_gpus=opts.gpus_per_run, max_retries=opts.retries,
                   # an exception inside a run is a real failure (no retry), except running out of GPU memory,
                   # which a run packed beside another (--gpus-per-run < 1) may not hit on its next try
                   retry_exceptions=[torch.cuda.OutOfMemoryError])
    if opts.gpus_per_run > 0:
        options["max_calls"] = 1
    options["runtime_env"] = {"env_vars": env_vars}
    return options


def claim_devices() -> dict:
    """In the run's Ray worker, before the run touches CUDA or GL: hide every GPU from a run that Ray gave
    none, and point MuJoCo's EGL at the GPU of a run that has one. -> what the run sees."""
    import ray

    gpus = [str(g) for g in ray.get_runtime_context().get_accelerator_ids().get("GPU", [])]
    if not gpus:
        os.environ["CUDA_VISIBLE_DEVICES"] = ""
    else:
        try:
            from envs.rendering import ensure_backend

            ensure_backend()   # the backend, and with EGL the device of CUDA_VISIBLE_DEVICES's first GPU
        except Exception:  # noqa: BLE001 - the run itself meets the same error and reports it
            pass
    return dict(gpus=gpus, cuda_visible_devices=os.environ.get("CUDA_VISIBLE_DEVICES"),
                egl_device=os.environ.get("MUJOCO_EGL_DEVICE_ID"), node=ray.get_runtime_context().get_node_id())


def execute(stage: Stage, sweep_id: str, upstream: Optional[dict] = None) -> dict:
    """Run one stage to its end (resuming its checkpoint if any) and note the attempt in its folder.
    `upstream` is the pre-training's result: Ray passes it only once that task has finished."""
    seen = claim_devices()
    run_dir = Path(stage.run_dir)
    run_dir.mkdir(parents=True, exist_ok=True)
    attempts = [a for a in read_attempts(run_dir) if a.get("sweep") == sweep_id and "pid" in a]
    note = dict(sweep=sweep_id, attempt=len(attempts) + 1, host=socket.gethostname(), pid=os.getpid(),
                started=time.time(), resumed_from=_checkpoint_frame(run_dir), **seen)
    with open(run_dir / ATTEMPTS, "a") as f:
        f.write(json.dumps(note) + "\n")
    try:
        run_stage(stage, log=lambda msg: None)
    except Exception as exc:
        with open(run_dir / ATTEMPTS, "a") as f:
            f.write(json.dumps(dict(sweep=sweep_id, attempt=note["attempt"], error=error_text(exc))) + "\n")
        raise
    return dict(run_dir=str(run_dir), frames=_checkpoint_frame(run_dir))


def read_attempts(run_dir: Path) -> List[dict]:
    path = Path(run_dir) / ATTEMPTS
    if not path.exists():
        return []
    out = []
    for line in path.read_text().splitlines():
        try:
            out.append(json.loads(line))
        except json.JSONDecodeError:
            continue  # a line cut by a kill
    return out


# ----------------------------------------------------------------------------------------------
# The driver
# ----------------------------------------------------------------------------------------------
def run_sweep(methods: Sequence[str], suites: Sequence[str], seeds: Optional[Sequence[int]],
              tasks: Optional[Sequence[str]] = None, overrides: Sequence[str] = (),
              finetune_overrides: Sequence[str] = (), opts: SweepOptions = SweepOptions(),
              backbones: Sequence[str] = (), unseen: str = "auto") -> int:
    """Returns 0 when every run is done, 1 when some failed or were skipped (the table says why)."""
    stages = plan_sweep(methods, suites, seeds, tasks, overrides, finetune_overrides, opts, backbones, unseen)
    if opts.dry_run:
        print(describe(stages, opts))
        return 0
    try:
        import ray
    except ImportError:
        raise ConfigError("sweep needs Ray: pip install ray==2.60.0 (setup.cfg pins it)") from None

    root = Path(opts.root).resolve()
    root.mkdir(parents=True, exist_ok=True)
    started_ray = connect(opts.address)
    try:
        table = Table(stages, root / "sweep.csv", uuid.uuid4().hex[:12])
        submit(stages, table, opts)
        table.follow(opts.refresh_s)
        final = table.render()
        if final != table.shown:  # a terminal already shows it
            print(final, flush=True)
        reported = report(root, table, opts) if opts.report else True
        bad = [r for r in table.rows.values() if r.state != "done"]
        for r in bad:
            print(f"[sweep] {r.stage.name}: {r.state}: {r.note}", file=sys.stderr)
        return 1 if bad or not reported else 0
    finally:
        if started_ray:
            ray.shutdown()


def connect(address: Optional[str]) -> bool:
    """Join the given cluster, or $RAY_ADDRESS's, or start Ray on this machine. Returns whether this
    call started the connection (an already connected process, e.g. a test session, keeps its own)."""
    import ray

    if ray.is_initialized():
        return False
    address = address or os.environ.get("RAY_ADDRESS") or "local"
    # workers' output stays in their run.log and Ray's session logs; the driver shows the table
    ray.init(address=address, log_to_driver=False)
    return True


def submit(stages: Sequence[Stage], table: "Table", opts: SweepOptions) -> None:
    """One Ray task per unfinished run; a fine-tuning takes its pre-training's result as an argument,
    so Ray starts it only once that one has finished."""
    import ray

    task = ray.remote(**task_options(opts))(execute)   # max_calls is an argument of ray.remote only
    refs: Dict[Path, object] = {}
    for stage in stages:
        row = table.rows[stage.run_dir]
        if is_finished(stage):
            row.state = "done"
            continue
        upstream = refs.get(stage.after) if stage.after is not None else None
        row.ref = refs[stage.run_dir] = task.remote(stage, table.sweep_id, upstream)
        row.state = "waiting" if upstream is not None else "queued"


def report(root: Path, table: "Table", opts: SweepOptions) -> bool:
    """The report over the sweep folder; a failure is printed (the runs stay as they are), not raised."""
    from .analysis.report import run_report

    if not any(r.state == "done" and r.stage.phase == "finetune" for r in table.rows.values()):
        print("[sweep] no fine-tuning run finished; no report", file=sys.stderr)
        return True
    try:
        summary = run_report(root, root / "report", reps=opts.report_reps, log=lambda msg: None)
    except Exception as exc:  # noqa: BLE001 - hours of runs must not end in a traceback
        print(f"[sweep] the report failed ({type(exc).__name__}: {exc}); the runs are complete, retry with "
              f"`dreamer-peac report {root}`", file=sys.stderr)
        return False
    print(f"[sweep] report of {summary.get('runs_used')} fine-tuning runs: {root / 'report'}")
    return True


@dataclass
class Row:
    stage: Stage
    state: str = "queued"     # queued | waiting | running | done | failed | skipped
    note: str = ""
    ref: object = None


class Table:
    """One row per run: state, frames done, frames/s, last eval return; printed and written as CSV."""

    def __init__(self, stages: Sequence[Stage], csv_path: Path, sweep_id: str):
        self.rows = {s.run_dir: Row(s) for s in stages}
        self.csv_path = csv_path
        self.sweep_id = sweep_id
        self.shown = ""  # the table as last drawn on a terminal

    def follow(self, refresh_s: float) -> None:
        """Wait for every submitted run, refreshing the table; returns when none is left."""
        import ray

        live = sys.stdout.isatty()
        last = None
        while True:
            pending = {r.ref: r for r in self.rows.values() if r.ref is not None and r.state not in
                       ("done", "failed", "skipped")}
            if not pending:
                self.write_csv()
                return
            ready, _ = ray.wait(list(pending), num_returns=1, timeout=refresh_s)
            for ref in ready:
                self.settle(pending[ref], ref)
            self.update_running()
            self.write_csv()
            text = self.render()
            if live:
                print("\033[2J\033[H" + text, flush=True)
                self.shown = text
            else:
                states = {r.stage.name: r.state for r in self.rows.values()}
                for name, state in states.items():
                    if last is None or last.get(name) != state:
                        print(f"[sweep] {name}: {state}", flush=True)
                last = states

    def settle(self, row: Row, ref) -> None:
        import ray

        try:
            ray.get(ref)
            row.state = "done"
        except Exception as exc:  # noqa: BLE001 - every failure is recorded, none stops the sweep
            up = self.rows.get(row.stage.after) if row.stage.after is not None else None
            if up is not None and up.ref is not None and up.state not in ("done", "failed", "skipped"):
                self.settle(up, up.ref)  # ready: its dependant has already ended
            if up is not None and up.state in ("failed", "skipped"):
                row.state, row.note = "skipped", f"pre-training {up.stage.name} {up.state}: {up.note}"
            else:
                row.state, row.note = "failed", error_text(exc)
        if row.state != "done":  # its fine-tunings fail with the same error: say why instead
            for other in self.rows.values():
                if other.stage.after == row.stage.run_dir and other.state not in ("done", "failed"):
                    other.state, other.note = "skipped", f"pre-training {row.stage.name} {row.state}: {row.note}"

    def update_running(self) -> None:
        for r in self.rows.values():
            if r.state in ("queued", "waiting") and any(a.get("sweep") == self.sweep_id
                                                         for a in read_attempts(r.stage.run_dir)):
                r.state = "running"

    def line(self, r: Row) -> dict:
        prog = progress(r.stage.run_dir)
        mine = [a for a in read_attempts(r.stage.run_dir) if a.get("sweep") == self.sweep_id]
        starts = [a for a in mine if "pid" in a]
        attempts = len(starts)
        note = r.note or retry_note(mine)
        if r.state == "running" and prog["fps"] == "" and starts:  # before the run's first log line
            elapsed = time.time() - starts[-1]["started"]
            prog["fps"] = max(0, prog["frames"] - starts[-1]["resumed_from"]) / max(elapsed, 1e-9)
        return dict(run=r.stage.name, state=r.state, frames=prog["frames"], target_frames=prog["target"],
                    fps=prog["fps"], eval_return=prog["eval_return"], attempts=attempts, note=note)

    def lines(self) -> List[dict]:
        return [self.line(r) for r in self.rows.values()]

    def render(self) -> str:
        rows = self.lines()
        head = f"{'run':<44} {'state':<8} {'frames':>17} {'fps':>7} {'eval_return':>11} {'tries':>5}  note"
        out = [head]
        for d in rows:
            frames = f"{d['frames']}/{d['target_frames'] or '?'}"
            fps = f"{d['fps']:.0f}" if d["fps"] != "" else ""
            ret = f"{d['eval_return']:.1f}" if d["eval_return"] != "" else ""
            out.append(f"{d['run']:<44} {d['state']:<8} {frames:>17} {fps:>7} {ret:>11} {d['attempts']:>5}  "
                       f"{d['note'][:110]}")
        return "\n".join(out)

    def write_csv(self) -> None:
        tmp = self.csv_path.with_suffix(".csv.tmp")
        with open(tmp, "w", newline="") as f:
            w = csv.DictWriter(f, fieldnames=COLUMNS)
            w.writeheader()
            w.writerows(self.lines())
        tmp.replace(self.csv_path)


def retry_note(attempts: Sequence[dict]) -> str:
    """What the table says about a run that Ray started again: which tries died without a result (a
    killed worker, a lost node) and where the last one resumed from. Empty for a run tried once."""
    starts = [a for a in attempts if "pid" in a]
    if len(starts) < 2:
        return ""
    failed = {a.get("attempt") for a in attempts if "error" in a}
    died = [a for a in starts[:-1] if a.get("attempt") not in failed]
    last = starts[-1]

    def where(a):
        return f"node {str(a.get('node') or '')[:8]}" if a.get("node") else f"host {a.get('host')}"

    lost = ",".join(str(a.get("attempt")) for a in died) or "?"
    place = f" on {where(died[-1])}" if died else ""
    return (f"retried: try {lost} lost{place} (worker or node died); try {last.get('attempt')} on "
            f"{where(last)} resumed at frame {last.get('resumed_from', 0)}")


def error_text(exc: BaseException) -> str:
    """The run's own exception (inside Ray's wrapper), as one line."""
    cause = getattr(exc, "cause", None)
    err = cause if isinstance(cause, BaseException) else exc
    text = str(err).strip().splitlines()
    return f"{type(err).__name__}: {text[-1] if text else ''}"


# ----------------------------------------------------------------------------------------------
# Reading a run folder (cheap: file names, the last lines of the logs)
# ----------------------------------------------------------------------------------------------
def _has_checkpoint(run_dir: Path) -> bool:
    return any((Path(run_dir) / "checkpoints").glob("ckpt_*.pt"))


def _checkpoint_frame(run_dir: Path) -> int:
    steps = [int(p.stem.split("_")[1]) for p in (Path(run_dir) / "checkpoints").glob("ckpt_*.pt")]
    return max(steps, default=0)


def _last_json(path: Path, tail_bytes: int = 65536) -> List[dict]:
    if not path.exists():
        return []
    with open(path, "rb") as f:
        f.seek(max(0, f.seek(0, 2) - tail_bytes))
        lines = f.read().decode(errors="replace").splitlines()
    out = []
    for line in lines:
        try:
            out.append(json.loads(line))
        except json.JSONDecodeError:
            continue
    return out


def progress(run_dir: Path) -> dict:
    """frames done, target frames, last frames/s and the last evaluation's mean return of a run folder."""
    run_dir = Path(run_dir)
    metrics = _last_json(run_dir / "metrics.jsonl")
    frames = max([_checkpoint_frame(run_dir)] + [int(m.get("step", 0)) for m in metrics])
    fps = next((float(m["fps"]) for m in reversed(metrics) if "fps" in m), "")
    target = ""
    cfg = run_dir / "config.yaml"
    if cfg.exists():
        try:
            import yaml

            target = int(yaml.safe_load(cfg.read_text())["train"]["frames"])
        except Exception:  # noqa: BLE001 - a table cell, never an error
            target = ""
    evals = _last_json(run_dir / "eval.jsonl")
    ret = ""
    if evals:
        last = max(e.get("frame", 0) for e in evals)
        vals = [float(e["return_mean"]) for e in evals if e.get("frame") == last and "return_mean" in e]
        ret = sum(vals) / len(vals) if vals else ""
    return dict(frames=frames, target=target, fps=fps, eval_return=ret)

"""Turn fine-tuning run folders into the paper's evidence: tables, rliable aggregates, learning curves.

    dreamer-peac report RUNS_DIR [--out DIR] [--experts PATH] [--best] [--reps N]

Input: every ``eval.jsonl`` below RUNS_DIR (one record per (embodiment, eval frame), see
docs/contracts.md). The run's method / suite / task / seed / phase are read from the records; where a
record lacks them, from the run's ``config.yaml`` (``method.name``, ``env.suite``, ``env.task``, ``seed``,
``phase``).

Scores
  * run score (per split): the mean of ``return_mean`` over the split's embodiments at the run's final
    eval frame (``use_best``: at the frame whose split mean is highest, i.e. "the best policy" as in the
    paper's detailed tables). Only *complete* frames count: a frame where some of the split's
    embodiments have no record (an eval cut short) is passed over, with a warning.
  * normalised score: run score / expert return of (suite, task), from configs/experts.yaml or
    ``--experts``. Tasks without an expert are reported raw, with a warning; never dropped.

Outputs (under OUT)
  tables/per_task_{train,unseen}.{md,csv}   methods x (suite/task) mean over seeds + normalised average
  tables/per_suite_{train,unseen}.{md,csv}  methods x suite mean +- std over all (task, seed) runs (the
                                            layout of the paper's generalisation table)
  tables/per_task_long.csv, tables/run_scores.csv
  aggregates.{md,csv}                       median / IQM / mean / optimality gap + 95% stratified
                                            bootstrap CIs (rliable), per split
  figures/aggregate_<split>[_raw_<suite>].png  rliable interval-estimate figure
  curves/<suite>__<task>.png, curves/curves.csv  eval return vs fine-tuning frames, seed bands
  report.md, report.json                    index, warnings and everything skipped (with the reason)

Aggregates: per method, a (runs x tasks) matrix of normalised scores over the (suite, task) columns that
every method has (the intersection; columns only some methods have are left out of the aggregate with a
warning, as a comparison over different task sets is not a comparison). Tasks without expert returns get
their own raw-return aggregates per suite (median / IQM / mean only). Where a task has fewer seeds than
another, the matrix keeps the lowest seeds up to the smallest count (stratified bootstrap needs a
rectangular matrix), with a warning.
"""
from __future__ import annotations

import argparse
import json
import math
import warnings as _warnings
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable, Dict, Iterable, List, Mapping, Optional, Sequence, Tuple

import numpy as np
import pandas as pd
import yaml

REPO_ROOT = Path(__file__).resolve().parents[2]
DEFAULT_EXPERTS = REPO_ROOT / "configs" / "experts.yaml"
SPLITS = ("train", "unseen")
METRICS = ("Median", "IQM", "Mean", "Optimality Gap")
RAW_METRICS = ("Median", "IQM", "Mean")
REQUIRED_FIELDS = ("frame", "embodiment_id", "split", "return_mean")
ID_FIELDS = ("method", "suite", "task", "seed")

DISPLAY_NAMES = {
    "dreamer": "Dreamer", "lbs": "LBS", "diayn": "DIAYN", "peac": "PEAC", "peac_lbs": "PEAC-LBS",
    "peac_diayn": "PEAC-DIAYN", "lbs_context": "LBS-Context", "diayn_context": "DIAYN-Context",
    "icm": "ICM", "rnd": "RND", "plan2explore": "Plan2Explore", "apt": "APT", "aps": "APS", "cic": "CIC",
    "lsd": "LSD", "choreographer": "Choreographer",
}


class ReportError(ValueError):
    """Input the report cannot go on with (an unreadable experts file, a missing runs folder)."""


class RunSkipped(Exception):
    """A run folder that cannot be used; the message is the reason."""


def _headless_matplotlib() -> None:
    """Select the Agg backend unless the caller already imported pyplot (then leave their choice)."""
    import sys
    import matplotlib
    if "matplotlib.pyplot" not in sys.modules:
        matplotlib.use("Agg")


def display_name(method: str) -> str:
    return DISPLAY_NAMES.get(method, method)


# ----------------------------------------------------------------------------------------------
# Loading
# ----------------------------------------------------------------------------------------------
@dataclass
class Run:
    path: Path
    method: str
    suite: str
    task: str
    seed: int
    phase: str
    records: pd.DataFrame              # frame, embodiment_id, embodiment_name, split, return_mean

    @property
    def key(self) -> Tuple[str, str, str, int]:
        return (self.method, self.suite, self.task, self.seed)


@dataclass
class LoadResult:
    runs: List[Run] = field(default_factory=list)
    skipped: List[Dict[str, str]] = field(default_factory=list)        # {"path", "reason"}
    skipped_lines: List[Dict[str, object]] = field(default_factory=list)  # {"path", "line", "reason"}
    warnings: List[str] = field(default_factory=list)
    found: int = 0


def read_eval_jsonl(path: Path) -> Tuple[List[dict], List[Tuple[int, str]]]:
    """Parse an eval.jsonl. Returns (records, problems); a problem is (line number, reason).

    Blank lines are ignored. A line that is not a JSON object, lacks a required field or has a
    non-finite / non-numeric return or frame is left out and reported.
    """
    records, problems = [], []
    with open(path, "r", encoding="utf-8", errors="replace") as fh:
        for lineno, line in enumerate(fh, 1):
            if not line.strip():
                continue
            try:
                rec = json.loads(line)
            except json.JSONDecodeError as exc:
                problems.append((lineno, f"not valid JSON ({exc.msg}, column {exc.colno})"))
                continue
            if not isinstance(rec, dict):
                problems.append((lineno, "not a JSON object"))
                continue
            missing = [k for k in REQUIRED_FIELDS if k not in rec or rec[k] is None]
            if missing:
                problems.append((lineno, f"missing field(s) {missing}"))
                continue
            try:
                frame = int(rec["frame"])
                eid = int(rec["embodiment_id"])
                ret = float(rec["return_mean"])
            except (TypeError, ValueError):
                problems.append((lineno, "frame / embodiment_id / return_mean is not a number"))
                continue
            if not math.isfinite(ret):
                problems.append((lineno, f"return_mean is {ret}"))
                continue
            split = str(rec["split"])
            if split not in SPLITS:
                problems.append((lineno, f"split {split!r} is not one of {list(SPLITS)}"))
                continue
            rec = dict(rec, frame=frame, embodiment_id=eid, return_mean=ret, split=split)
            records.append(rec)
    return records, problems


def _read_config(run_dir: Path) -> dict:
    """The identifying keys of a run's config.yaml (plain YAML read; {} if absent or unreadable)."""
    path = run_dir / "config.yaml"
    if not path.exists():
        return {}
    try:
        data = yaml.safe_load(path.read_text()) or {}
    except (yaml.YAMLError, OSError):
        return {}
    if not isinstance(data, dict):
        return {}
    out = {}
    method = data.get("method")
    if isinstance(method, dict) and method.get("name") is not None:
        out["method"] = str(method["name"])
    env = data.get("env")
    if isinstance(env, dict):
        if env.get("suite") is not None:
            out["suite"] = str(env["suite"])
        if env.get("task") is not None:
            out["task"] = str(env["task"])
    if data.get("seed") is not None:
        out["seed"] = data["seed"]
    if data.get("phase") is not None:
        out["phase"] = str(data["phase"])
    return out


def load_run(run_dir: Path, lines_log: Optional[List[Dict[str, object]]] = None,
             warn: Optional[List[str]] = None) -> Run:
    """Read one run folder. Raises RunSkipped(reason) when it cannot be used.

    Identity fields come from the records (they must agree within the file; a file that mixes
    methods, suites, tasks or seeds is skipped); config.yaml fills in what the records lack. A record
    repeated for the same (frame, embodiment) keeps the last one.
    """
    run_dir = Path(run_dir)
    path = run_dir / "eval.jsonl"
    lines_log = [] if lines_log is None else lines_log
    warn = [] if warn is None else warn
    try:
        records, problems = read_eval_jsonl(path)
    except OSError as exc:
        raise RunSkipped(f"cannot read {path}: {exc}") from None
    for lineno, reason in problems:
        lines_log.append({"path": str(path), "line": lineno, "reason": reason})
    if not records:
        raise RunSkipped("eval.jsonl has no usable records" + (f" ({len(problems)} bad line(s))" if problems else ""))
    cfg = _read_config(run_dir)
    ident = {}
    for key in ID_FIELDS + ("phase",):
        values = sorted({str(r[key]) for r in records if r.get(key) is not None})
        if len(values) > 1:
            what = {"suite": "suites", "method": "methods", "task": "tasks", "seed": "seeds",
                    "phase": "phases"}[key]
            raise RunSkipped(f"eval.jsonl mixes {what} {values}; one run folder must hold one run")
        if values:
            ident[key] = values[0]
            if key in cfg and str(cfg[key]) != values[0]:
                warn.append(f"{run_dir}: {key} is {values[0]!r} in eval.jsonl but {cfg[key]!r} in "
                            f"config.yaml; using eval.jsonl")
        elif key in cfg:
            ident[key] = str(cfg[key])
    missing = [k for k in ID_FIELDS if k not in ident]
    if missing:
        raise RunSkipped(f"no {missing} in eval.jsonl records nor in config.yaml")
    try:
        seed = int(ident["seed"])
    except ValueError:
        raise RunSkipped(f"seed {ident['seed']!r} is not an integer") from None
    df = pd.DataFrame({
        "frame": [r["frame"] for r in records],
        "embodiment_id": [r["embodiment_id"] for r in records],
        "embodiment_name": [str(r.get("embodiment_name", r["embodiment_id"])) for r in records],
        "split": [r["split"] for r in records],
        "return_mean": [r["return_mean"] for r in records],
    })
    n = len(df)
    df = df.drop_duplicates(subset=["frame", "embodiment_id"], keep="last").reset_index(drop=True)
    if len(df) < n:
        warn.append(f"{run_dir}: {n - len(df)} repeated (frame, embodiment) record(s); kept the last of each")
    return Run(path=run_dir, method=ident["method"], suite=ident["suite"], task=ident["task"], seed=seed,
               phase=ident.get("phase", "finetune"), records=df)


PRUNE_DIRS = {"replay", "checkpoints", "snapshots", "tensorboard", "tb", "wandb", "__pycache__"}


def find_run_dirs(runs_dir: Path) -> List[Path]:
    """Every folder at or below runs_dir that holds an eval.jsonl, sorted. A run's bulky subfolders
    (replay/, checkpoints/, snapshots/, TensorBoard and wandb folders) are not searched."""
    import os
    found = []
    for root, dirs, files in os.walk(Path(runs_dir)):
        dirs[:] = sorted(d for d in dirs if d not in PRUNE_DIRS)
        if "eval.jsonl" in files and (Path(root) / "eval.jsonl").is_file():
            found.append(Path(root))
    return sorted(found)


def load_runs(runs_dir: Path, phases: Sequence[str] = ("finetune",)) -> LoadResult:
    """Load every run below runs_dir. Nothing raises for bad input: it lands in skipped / warnings."""
    runs_dir = Path(runs_dir)
    res = LoadResult()
    if not runs_dir.is_dir():
        raise ReportError(f"runs folder {runs_dir} does not exist or is not a folder")
    dirs = find_run_dirs(runs_dir)
    res.found = len(dirs)
    if not dirs:
        res.warnings.append(f"no eval.jsonl found below {runs_dir}: nothing to report")
    seen: Dict[Tuple, Path] = {}
    for d in dirs:
        try:
            run = load_run(d, res.skipped_lines, res.warnings)
        except RunSkipped as exc:
            res.skipped.append({"path": str(d), "reason": str(exc)})
            continue
        if run.phase not in phases:
            res.skipped.append({"path": str(d), "reason": f"phase={run.phase} is not a reported phase "
                                                         f"{list(phases)} (use --phases to include it)"})
            continue
        if run.key in seen:
            res.skipped.append({"path": str(d), "reason": f"duplicate of {seen[run.key]} (same method, suite, "
                                                         f"task and seed {run.key})"})
            continue
        seen[run.key] = d
        res.runs.append(run)
    return res


# ----------------------------------------------------------------------------------------------
# Experts
# ----------------------------------------------------------------------------------------------
@dataclass
class Expert:
    value: Optional[float]
    source: str = ""
    status: str = "verified"


@dataclass
class Experts:
    table: Dict[str, Dict[str, Expert]]
    sources: Dict[str, str]
    path: Optional[Path] = None

    def get(self, suite: str, task: str) -> Optional[Expert]:
        tasks = self.table.get(suite, {})
        return tasks.get(task, tasks.get("*"))

    def value(self, suite: str, task: str) -> Optional[float]:
        e = self.get(suite, task)
        return None if e is None else e.value


def parse_experts(data: object, where: str = "experts file") -> Experts:
    """Validate the YAML structure (see configs/experts.yaml) into an Experts table."""
    if not isinstance(data, dict) or not isinstance(data.get("experts"), dict):
        raise ReportError(f"{where}: expected a mapping with an 'experts:' section (suite -> task -> return)")
    sources = {str(k): str(v) for k, v in (data.get("sources") or {}).items()}
    table: Dict[str, Dict[str, Expert]] = {}
    for suite, tasks in data["experts"].items():
        if not isinstance(tasks, dict):
            raise ReportError(f"{where}: experts.{suite} must map task names to returns")
        table[str(suite)] = {}
        for task, entry in tasks.items():
            if isinstance(entry, dict):
                if "return" not in entry:
                    raise ReportError(f"{where}: experts.{suite}.{task} has no 'return' key")
                raw, source, status = entry["return"], str(entry.get("source", "")), entry.get("status")
            else:
                raw, source, status = entry, "", None
            if raw is None:
                value = None
                status = status or "placeholder"
            else:
                try:
                    value = float(raw)
                except (TypeError, ValueError):
                    raise ReportError(f"{where}: experts.{suite}.{task} = {raw!r} is not a number") from None
                if not math.isfinite(value) or value <= 0:
                    raise ReportError(f"{where}: experts.{suite}.{task} = {value} must be a positive number")
                status = status or "verified"
            if status not in ("verified", "unverified", "placeholder"):
                raise ReportError(f"{where}: experts.{suite}.{task}: status {status!r} is not one of "
                                  f"verified / unverified / placeholder")
            table[str(suite)][str(task)] = Expert(value, sources.get(source, source), str(status))
    return Experts(table, sources)


def load_experts(path: Optional[Path] = None) -> Experts:
    path = Path(path) if path is not None else DEFAULT_EXPERTS
    if not path.exists():
        raise ReportError(f"experts file {path} does not exist")
    try:
        data = yaml.safe_load(path.read_text())
    except yaml.YAMLError as exc:
        raise ReportError(f"experts file {path} is not valid YAML: {exc}") from None
    out = parse_experts(data, where=str(path))
    out.path = path
    return out


# ----------------------------------------------------------------------------------------------
# Scores
# ----------------------------------------------------------------------------------------------
def split_curve(run: Run, split: str, warn: Optional[List[str]] = None) -> pd.Series:
    """Mean return over the split's embodiments per eval frame (complete frames only), indexed by frame."""
    df = run.records[run.records["split"] == split]
    if df.empty:
        return pd.Series(dtype=float)
    ids = set(df["embodiment_id"])
    counts = df.groupby("frame")["embodiment_id"].nunique()
    complete = counts[counts == len(ids)].index
    if warn is not None and len(complete) < len(counts):
        bad = sorted(set(counts.index) - set(complete))
        warn.append(f"{run.path}: {split} eval incomplete at frame(s) {bad[:5]}{'...' if len(bad) > 5 else ''} "
                    f"(not every one of embodiments {sorted(ids)} has a record); those frames are passed over")
    df = df[df["frame"].isin(complete)]
    return df.groupby("frame")["return_mean"].mean().sort_index()


def run_score(run: Run, split: str, use_best: bool = False,
              warn: Optional[List[str]] = None) -> Optional[Tuple[float, int]]:
    """(score, frame): the split mean at the final (or best) complete eval frame; None if no such frame."""
    curve = split_curve(run, split, warn)
    if curve.empty:
        return None
    frame = int(curve.idxmax()) if use_best else int(curve.index[-1])
    return float(curve.loc[frame]), frame


def score_frame(runs: Iterable[Run], use_best: bool = False, warn: Optional[List[str]] = None) -> pd.DataFrame:
    """Long table of run scores: method, suite, task, seed, split, frame, return, n_embodiments, path."""
    rows = []
    for run in runs:
        for split in SPLITS:
            s = run_score(run, split, use_best, warn)
            if s is None:
                continue
            n_emb = run.records.loc[run.records["split"] == split, "embodiment_id"].nunique()
            rows.append(dict(method=run.method, suite=run.suite, task=run.task, seed=run.seed, split=split,
                             frame=s[1], **{"return": s[0]}, n_embodiments=int(n_emb), path=str(run.path)))
    cols = ["method", "suite", "task", "seed", "split", "frame", "return", "n_embodiments", "path"]
    return pd.DataFrame(rows, columns=cols)


def normalise(scores: pd.DataFrame, experts: Experts) -> Tuple[pd.DataFrame, List[Tuple[str, str]]]:
    """Add `expert` and `normalised` (NaN where the task has no expert). Returns (df, tasks without expert)."""
    df = scores.copy()
    ex = [experts.value(s, t) for s, t in zip(df["suite"], df["task"])]
    df["expert"] = [np.nan if v is None else v for v in ex]
    df["normalised"] = df["return"] / df["expert"]
    missing = sorted({(s, t) for s, t, v in zip(df["suite"], df["task"], ex) if v is None})
    return df, missing


SUITE_ORDER = ("walker_mass", "quadruped_mass", "quadruped_damping")
TASK_ORDER = ("stand", "walk", "run", "flip", "jump")


def task_sort_key(st: Tuple[str, str]):
    """The paper's column order: walker-mass, quadruped-mass, quadruped-damping; stand, walk, run, flip/jump."""
    s, t = st
    return (SUITE_ORDER.index(s) if s in SUITE_ORDER else len(SUITE_ORDER), s,
            TASK_ORDER.index(t) if t in TASK_ORDER else len(TASK_ORDER), t)


def task_label(suite: str, task: str) -> str:
    return f"{suite}/{task}"


def per_task_table(scores: pd.DataFrame, split: str) -> Tuple[pd.DataFrame, pd.DataFrame]:
    """(wide, long) per-task tables for one split.

    wide: one row per method; one column per suite/task holding the mean over seeds of the run score;
    then `Normalised average` (mean over the method's tasks that have an expert, of the mean normalised
    score over seeds) and `n_normalised_tasks`.
    long: method, suite, task, mean, std, n_seeds, expert, normalised_mean, normalised_std.
    """
    df = scores[scores["split"] == split]
    if df.empty:
        return pd.DataFrame(), pd.DataFrame()
    g = df.groupby(["method", "suite", "task"], sort=True)
    long = g.agg(mean=("return", "mean"), std=("return", lambda x: float(np.std(x, ddof=0))),
                 n_seeds=("seed", "nunique"), expert=("expert", "first"),
                 normalised_mean=("normalised", "mean"),
                 normalised_std=("normalised", lambda x: float(np.std(x, ddof=0)))).reset_index()
    long.insert(0, "split", split)
    tasks = sorted({(s, t) for s, t in zip(long["suite"], long["task"])}, key=task_sort_key)
    methods = sorted(long["method"].unique())
    wide = pd.DataFrame(index=methods, columns=[task_label(*st) for st in tasks], dtype=float)
    for r in long.itertuples():
        wide.loc[r.method, task_label(r.suite, r.task)] = r.mean
    avg, n_norm = [], []
    for m in methods:
        vals = long.loc[(long["method"] == m) & long["normalised_mean"].notna(), "normalised_mean"]
        avg.append(float(vals.mean()) if len(vals) else np.nan)
        n_norm.append(int(len(vals)))
    wide["Normalised average"] = avg
    wide["n_normalised_tasks"] = n_norm
    wide.index.name = "method"
    return wide, long


def per_suite_table(scores: pd.DataFrame, split: str) -> pd.DataFrame:
    """Like the paper's generalisation table: per method and suite, the mean and std of the run scores
    over all of the suite's (task, seed) runs, as "mean +- std" strings, plus the numbers in long form
    (a wide table of strings; the numbers, long form, are in `wide.attrs["long"]`)."""
    df = scores[scores["split"] == split]
    if df.empty:
        return pd.DataFrame()
    g = df.groupby(["method", "suite"])["return"]
    long = g.agg(mean="mean", std=lambda x: float(np.std(x, ddof=0)), n_runs="count").reset_index()
    suites = sorted(long["suite"].unique(), key=lambda x: task_sort_key((x, "")))
    wide = pd.DataFrame(index=sorted(long["method"].unique()), columns=suites, dtype=object)
    for r in long.itertuples():
        wide.loc[r.method, r.suite] = f"{r.mean:.1f} +- {r.std:.1f}"
    wide = wide.fillna("-")
    wide.index.name = "method"
    wide.attrs["long"] = long
    return wide


def score_matrices(scores: pd.DataFrame, split: str, value: str = "normalised",
                   tasks: Optional[Sequence[Tuple[str, str]]] = None,
                   warn: Optional[List[str]] = None) -> Tuple[Dict[str, np.ndarray], List[Tuple[str, str]]]:
    """Per method a (runs x tasks) matrix of `value` over the given (suite, task) columns.

    Default columns: those with a finite `value` that every method has (intersection), with a warning
    naming what was left out. A column with fewer seeds than another is handled by keeping the lowest
    seeds up to the smallest count over the method's columns (warned).
    """
    warn = [] if warn is None else warn
    df = scores[(scores["split"] == split) & np.isfinite(scores[value].astype(float))]
    if df.empty:
        return {}, []
    methods = sorted(df["method"].unique())
    have = {m: {(s, t) for s, t in zip(df.loc[df["method"] == m, "suite"], df.loc[df["method"] == m, "task"])}
            for m in methods}
    if tasks is None:
        common = set.intersection(*have.values())
        union = set.union(*have.values())
        for m in methods:
            extra = sorted(have[m] - common)
            if extra:
                warn.append(f"{split} aggregate: {m} has {[task_label(*x) for x in extra]} that not every method "
                            f"has; left out of the aggregate (they stay in the per-task tables)")
        if union and not common:
            warn.append(f"{split} aggregate: the methods share no task; no aggregate for this split")
        tasks = sorted(common, key=task_sort_key)
    tasks = list(tasks)
    mats: Dict[str, np.ndarray] = {}
    for m in methods:
        cols = []
        for s, t in tasks:
            v = df[(df["method"] == m) & (df["suite"] == s) & (df["task"] == t)].sort_values("seed")
            cols.append(v[value].to_numpy(dtype=float))
        if not cols or any(len(c) == 0 for c in cols):
            continue
        n = min(len(c) for c in cols)
        if any(len(c) != n for c in cols):
            counts = {task_label(*st): len(c) for st, c in zip(tasks, cols)}
            warn.append(f"{split} aggregate: {m} has unequal seed counts {counts}; keeping the lowest {n} "
                        f"seed(s) of each task for the stratified bootstrap")
        mats[m] = np.stack([c[:n] for c in cols], axis=1)
    return mats, tasks


def _agg_all(x: np.ndarray) -> np.ndarray:
    from rliable import metrics
    return np.array([metrics.aggregate_median(x), metrics.aggregate_iqm(x), metrics.aggregate_mean(x),
                     metrics.aggregate_optimality_gap(x)])


def _agg_raw(x: np.ndarray) -> np.ndarray:
    from rliable import metrics
    return np.array([metrics.aggregate_median(x), metrics.aggregate_iqm(x), metrics.aggregate_mean(x)])


def aggregate_metrics(matrices: Mapping[str, np.ndarray], reps: int = 2000, seed: int = 0,
                      raw: bool = False, ci: float = 0.95) -> Tuple[Dict[str, np.ndarray], Dict[str, np.ndarray]]:
    """rliable point estimates and stratified-bootstrap CIs (percentile) per method.

    Returns (points {method: (M,)}, cis {method: (2, M)}) with metrics METRICS (or RAW_METRICS).
    rliable 1.2 draws from numpy's global RNG, so it is seeded here and restored afterwards.
    """
    from rliable import library as rly
    if not matrices:
        return {}, {}
    state = np.random.get_state()
    np.random.seed(seed)
    try:
        with _warnings.catch_warnings():
            _warnings.simplefilter("ignore", RuntimeWarning)
            points, cis = rly.get_interval_estimates(dict(matrices), _agg_raw if raw else _agg_all, reps=reps,
                                                     confidence_interval_size=ci)
    finally:
        np.random.set_state(state)
    return points, cis


def aggregate_frame(points: Mapping[str, np.ndarray], cis: Mapping[str, np.ndarray],
                    matrices: Mapping[str, np.ndarray], split: str, group: str) -> pd.DataFrame:
    rows = []
    for m, p in points.items():
        names = METRICS if len(p) == len(METRICS) else RAW_METRICS
        for i, name in enumerate(names):
            rows.append(dict(split=split, group=group, method=m, metric=name, value=float(p[i]),
                             ci_low=float(cis[m][0, i]), ci_high=float(cis[m][1, i]),
                             n_runs=int(matrices[m].shape[0]), n_tasks=int(matrices[m].shape[1])))
    return pd.DataFrame(rows, columns=["split", "group", "method", "metric", "value", "ci_low", "ci_high",
                                       "n_runs", "n_tasks"])


# ----------------------------------------------------------------------------------------------
# Writing
# ----------------------------------------------------------------------------------------------
def _fmt(v: object, digits: int = 1) -> str:
    if isinstance(v, (int, np.integer)):
        return str(int(v))
    try:
        f = float(v)
    except (TypeError, ValueError):
        return str(v)
    return "-" if not math.isfinite(f) else f"{f:.{digits}f}"


def markdown_table(df: pd.DataFrame, index_name: str = "Method", bold_max: Sequence[str] = (),
                   digits: Mapping[str, int] | None = None) -> str:
    """A GitHub Markdown table (no tabulate dependency). Columns in bold_max get their best in bold."""
    digits = dict(digits or {})
    cols = list(df.columns)
    best = {}
    for c in bold_max:
        col = pd.to_numeric(df[c], errors="coerce")
        if col.notna().sum() > 1:
            best[c] = col.max()
    lines = ["| " + " | ".join([index_name] + [str(c) for c in cols]) + " |",
             "|" + "---|" * (len(cols) + 1)]
    for idx, row in df.iterrows():
        cells = [str(idx)]
        for c in cols:
            s = _fmt(row[c], digits.get(c, 1))
            if c in best and s != "-" and float(row[c]) == best[c]:
                s = f"**{s}**"
            cells.append(s)
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def _save(fig, path: Path) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=120, bbox_inches="tight")
    import matplotlib.pyplot as plt
    plt.close(fig)
    return path


def plot_aggregates(points, cis, path: Path, title: str, raw: bool = False) -> Path:
    _headless_matplotlib()
    from rliable import plot_utils
    methods = sorted(points)
    labels = [display_name(m) for m in methods]
    pts = {display_name(m): points[m] for m in methods}
    ivs = {display_name(m): cis[m] for m in methods}
    names = list(RAW_METRICS if raw else METRICS)
    row_height = max(0.45, 1.5 / len(labels))
    height = row_height * len(labels)
    fig, _ = plot_utils.plot_interval_estimates(pts, ivs, metric_names=names, algorithms=labels,
                                                xlabel="Return" if raw else "Expert Normalized Score",
                                                row_height=row_height, xlabel_y_coordinate=-0.55 / height)
    fig.suptitle(title, y=1 + 0.6 / height, fontsize="x-large")
    return _save(fig, path)


def curve_frame(runs: Iterable[Run]) -> pd.DataFrame:
    """Seed-aggregated learning curves: method, suite, task, split, frame, mean, std, n_seeds."""
    rows = []
    for run in runs:
        for split in SPLITS:
            c = split_curve(run, split)
            for f, v in c.items():
                rows.append((run.method, run.suite, run.task, split, run.seed, int(f), float(v)))
    df = pd.DataFrame(rows, columns=["method", "suite", "task", "split", "seed", "frame", "return"])
    if df.empty:
        return pd.DataFrame(columns=["method", "suite", "task", "split", "frame", "mean", "std", "n_seeds"])
    out = df.groupby(["method", "suite", "task", "split", "frame"])["return"].agg(
        mean="mean", std=lambda x: float(np.std(x, ddof=0)), n_seeds="count").reset_index()
    return out


def plot_curves(curves: pd.DataFrame, suite: str, task: str, path: Path) -> Path:
    _headless_matplotlib()
    import matplotlib.pyplot as plt
    d = curves[(curves["suite"] == suite) & (curves["task"] == task)]
    splits = [s for s in SPLITS if (d["split"] == s).any()]
    fig, axes = plt.subplots(1, len(splits), figsize=(5.2 * len(splits), 3.6), squeeze=False)
    methods = sorted(d["method"].unique())
    colors = {m: plt.get_cmap("tab10")(i % 10) for i, m in enumerate(methods)}
    for ax, split in zip(axes[0], splits):
        for m in methods:
            c = d[(d["split"] == split) & (d["method"] == m)].sort_values("frame")
            if c.empty:
                continue
            x, y, s = c["frame"].to_numpy(), c["mean"].to_numpy(), c["std"].to_numpy()
            n = int(c["n_seeds"].max())
            ax.plot(x, y, color=colors[m], label=f"{display_name(m)} (n={n})", marker="o" if len(x) < 3 else None)
            ax.fill_between(x, y - s, y + s, color=colors[m], alpha=0.2, linewidth=0)
        ax.set_title(f"{suite} {task}: {split} embodiments")
        ax.set_xlabel("fine-tuning frames")
        ax.set_ylabel("eval return")
        ax.grid(alpha=0.3)
        ax.legend(fontsize="small")
    fig.text(0.5, -0.04, "line: mean over seeds; band: +-1 std over seeds", ha="center", fontsize="small")
    fig.tight_layout()
    return _save(fig, path)


def is_rawgroup(group: str) -> bool:
    return group.startswith("raw:")


def _task_slug(suite: str, task: str) -> str:
    return f"{suite}__{task}".replace("/", "_").replace(" ", "_")


def run_report(runs_dir, out_dir=None, experts_path=None, use_best: bool = False, reps: int = 2000,
               log: Callable[[str], None] = print, phases: Sequence[str] = ("finetune",), seed: int = 0) -> dict:
    """Read every fine-tuning run below runs_dir and write tables, aggregates and curves to out_dir.

    Returns a summary dict: runs_found, runs_used, methods, tasks, written (paths), skipped
    ({path, reason}), skipped_lines ({path, line, reason}), warnings, aggregates (rows as dicts).
    Never raises for bad runs; raises ReportError for an unusable runs folder or experts file.
    """
    runs_dir = Path(runs_dir)
    out = Path(out_dir) if out_dir is not None else runs_dir / "report"
    experts = load_experts(experts_path)
    loaded = load_runs(runs_dir, phases)
    warn = list(loaded.warnings)
    written: List[str] = []
    summary = dict(runs_dir=str(runs_dir), out_dir=str(out), experts=str(experts.path), use_best=use_best,
                   runs_found=loaded.found, runs_used=len(loaded.runs), methods=[], tasks=[], written=written,
                   skipped=loaded.skipped, skipped_lines=loaded.skipped_lines, warnings=warn, aggregates=[])
    out.mkdir(parents=True, exist_ok=True)

    scores = score_frame(loaded.runs, use_best, warn)
    scores, missing = normalise(scores, experts)
    for s, t in missing:
        e = experts.get(s, t)
        why = "marked placeholder (no published figure)" if e is not None else "not in the experts file"
        warn.append(f"no expert return for {task_label(s, t)} ({why}): its runs are reported raw")
    unverified = sorted({task_label(s, t) for s, t in zip(scores["suite"], scores["task"])
                         if (e := experts.get(s, t)) is not None and e.value is not None and e.status == "unverified"})
    if unverified:
        warn.append(f"expert returns for {unverified} are marked unverified in {experts.path}; "
                    f"check them before quoting normalised numbers")
    summary["methods"] = sorted(scores["method"].unique().tolist()) if len(scores) else []
    summary["tasks"] = sorted({task_label(s, t) for s, t in zip(scores["suite"], scores["task"])})

    md: List[str] = [f"# Report: {runs_dir}\n",
                     f"Runs used: {len(loaded.runs)} of {loaded.found} found. Score per run: mean over the split's "
                     f"embodiments at the {'best' if use_best else 'final'} eval frame. Experts: {experts.path}.\n"]
    tables = out / "tables"
    tables.mkdir(exist_ok=True)
    if len(scores):
        p = tables / "run_scores.csv"
        scores.to_csv(p, index=False)
        written.append(str(p))
    longs = []
    for split in SPLITS:
        wide, long = per_task_table(scores, split)
        if wide.empty:
            continue
        longs.append(long)
        p = tables / f"per_task_{split}.csv"
        wide.to_csv(p)
        written.append(str(p))
        shown = wide.rename(index=display_name)
        text = markdown_table(shown, bold_max=[c for c in shown.columns if c != "n_normalised_tasks"],
                              digits={"Normalised average": 2, "n_normalised_tasks": 0})
        title = (f"## Per-task {'best' if use_best else 'final'} return, {split} embodiments "
                 f"(mean over seeds)\n\n")
        p = tables / f"per_task_{split}.md"
        p.write_text(title + text)
        written.append(str(p))
        md += [title + text]
        suite_tab = per_suite_table(scores, split)
        p = tables / f"per_suite_{split}.csv"
        suite_tab.attrs["long"].to_csv(p, index=False)
        written.append(str(p))
        title = (f"## Per-suite {'best' if use_best else 'final'} return, {split} embodiments "
                 f"(mean +- std over all tasks and seeds)\n\n")
        text = markdown_table(suite_tab.rename(index=display_name))
        p = tables / f"per_suite_{split}.md"
        p.write_text(title + text)
        written.append(str(p))
        md += [title + text]
    if longs:
        p = tables / "per_task_long.csv"
        pd.concat(longs).to_csv(p, index=False)
        written.append(str(p))

    # aggregates: normalised over tasks with experts; raw per suite for the others
    aggs = []
    figs = out / "figures"
    for split in SPLITS:
        groups = [("normalised", scores[scores["normalised"].notna()], "normalised", False)]
        raw = scores[scores["normalised"].isna()]
        for suite in sorted(raw["suite"].unique()):
            groups.append((f"raw:{suite}", raw[raw["suite"] == suite], "return", True))
        for group, sub, value, is_raw in groups:
            mats, tasks = score_matrices(sub, split, value, warn=warn)
            if not mats:
                continue
            points, cis = aggregate_metrics(mats, reps=reps, seed=seed, raw=is_raw)
            aggs.append(aggregate_frame(points, cis, mats, split, group))
            name = f"aggregate_{split}" + ("" if not is_raw else f"_raw_{group.split(':', 1)[1]}")
            title = (f"{split} embodiments, {group}: {len(tasks)} task(s), "
                     f"{next(iter(mats.values())).shape[0]} run(s) per task")
            try:
                written.append(str(plot_aggregates(points, cis, figs / f"{name}.png", title, raw=is_raw)))
            except Exception as exc:  # a figure failing must not lose the numbers
                warn.append(f"could not draw {name}.png: {type(exc).__name__}: {exc}")
    if aggs:
        agg = pd.concat(aggs, ignore_index=True)
        p = out / "aggregates.csv"
        agg.to_csv(p, index=False)
        written.append(str(p))
        lines = ["## Aggregate metrics (rliable, 95% stratified bootstrap CIs)\n"]
        for (split, group), d in agg.groupby(["split", "group"], sort=False):
            wide = pd.DataFrame(index=sorted(d["method"].unique()))
            for metric in d["metric"].unique():
                dm = d[d["metric"] == metric].set_index("method")
                wide[metric] = [f"{dm.loc[m, 'value']:.2f} [{dm.loc[m, 'ci_low']:.2f}, {dm.loc[m, 'ci_high']:.2f}]"
                                if not is_rawgroup(group) else
                                f"{dm.loc[m, 'value']:.1f} [{dm.loc[m, 'ci_low']:.1f}, {dm.loc[m, 'ci_high']:.1f}]"
                                for m in wide.index]
            wide["runs x tasks"] = [f"{int(d[d['method'] == m]['n_runs'].iloc[0])} x "
                                    f"{int(d[d['method'] == m]['n_tasks'].iloc[0])}" for m in wide.index]
            lines.append(f"### {split} embodiments, {group}\n\n" + markdown_table(wide.rename(index=display_name)))
        p = out / "aggregates.md"
        p.write_text("\n".join(lines))
        written.append(str(p))
        md += lines
        summary["aggregates"] = agg.to_dict(orient="records")

    curves = curve_frame(loaded.runs)
    if len(curves):
        cdir = out / "curves"
        cdir.mkdir(exist_ok=True)
        p = cdir / "curves.csv"
        curves.to_csv(p, index=False)
        written.append(str(p))
        for s, t in sorted({(s, t) for s, t in zip(curves["suite"], curves["task"])}):
            try:
                written.append(str(plot_curves(curves, s, t, cdir / f"{_task_slug(s, t)}.png")))
            except Exception as exc:
                warn.append(f"could not draw the curves of {task_label(s, t)}: {type(exc).__name__}: {exc}")

    md.append("## Figures\n\n" + "".join(f"- {Path(w).relative_to(out)}\n" for w in written if w.endswith(".png")))
    md.append("\n## Warnings\n\n" + ("".join(f"- {w}\n" for w in warn) or "none\n"))
    md.append("\n## Skipped runs\n\n" + ("".join(f"- {s['path']}: {s['reason']}\n" for s in loaded.skipped) or "none\n"))
    md.append("\n## Skipped lines\n\n" + ("".join(f"- {s['path']}:{s['line']}: {s['reason']}\n"
                                                  for s in loaded.skipped_lines) or "none\n"))
    p = out / "report.md"
    p.write_text("\n".join(md))
    written.append(str(p))
    p = out / "report.json"
    written.append(str(p))
    p.write_text(json.dumps(summary, indent=2, default=str))

    for w in warn:
        log(f"warning: {w}")
    for s in loaded.skipped:
        log(f"skipped run {s['path']}: {s['reason']}")
    for s in loaded.skipped_lines:
        log(f"skipped line {s['path']}:{s['line']}: {s['reason']}")
    log(f"report: {len(loaded.runs)} run(s) of {loaded.found} found; wrote {len(written)} file(s) to {out}")
    return summary


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="dreamer-peac report",
                                description="Tables, rliable aggregates and learning curves from fine-tuning runs.")
    p.add_argument("runs_dir", metavar="RUNS_DIR", help="folder searched recursively for run folders with eval.jsonl")
    p.add_argument("--out", default=None, help="output folder (default: RUNS_DIR/report)")
    p.add_argument("--experts", default=None, help=f"expert returns YAML (default: {DEFAULT_EXPERTS})")
    p.add_argument("--best", action="store_true", help="score each run at its best eval frame instead of its last")
    p.add_argument("--reps", type=int, default=2000, help="bootstrap replications (default 2000)")
    p.add_argument("--phases", default="finetune",
                   help="comma-separated run phases to report (default: finetune; e.g. finetune,train)")
    p.add_argument("--seed", type=int, default=0, help="bootstrap seed")
    return p


def report_main(argv: Optional[List[str]] = None) -> int:
    """CLI entry: 0 when at least one run was reported, 1 when none was usable, 2 on unusable input."""
    args = build_parser().parse_args(argv)
    phases = tuple(x.strip() for x in args.phases.split(",") if x.strip())
    try:
        summary = run_report(args.runs_dir, args.out, args.experts, use_best=args.best, reps=args.reps,
                             phases=phases, seed=args.seed)
    except ReportError as exc:
        print(f"error: {exc}")
        return 2
    return 0 if summary["runs_used"] else 1


if __name__ == "__main__":  # pragma: no cover
    raise SystemExit(report_main())

"""Reading run folders: every ``eval.jsonl`` below a folder, with the run's identity and protocol variant.

A run's method / suite / task / seed / phase are read from its eval.jsonl records; where a record lacks
them, from the run's ``config.yaml`` (``method.name``, ``env.suite``, ``env.task``, ``seed``, ``phase``).
The protocol variant (``protocol.variant``: ``official``, ``corrected`` (the official fine-tuning with the
baselines' corrected forms) or ``symmetric``) is read from
config.yaml only. A run whose config.yaml has no such key (or no config.yaml at all) predates the key
and is labelled ``unknown``: nothing says which fine-tuning rules it ran under.

The backbone is read like the identity: from the records' ``backbone`` field (evaluate.py writes it), else
config.yaml ``backbone``, else ``dreamer`` (the only one before the key). A method name can exist on several backbones (``peac`` on the Dreamer and on DDPG), so the runs of a
backbone other than the Dreamer carry it in their variant label, ``<backbone>/<variant>`` (e.g.
``ddpg/official``): they get their own rows and are never pooled with, or taken for duplicates of, the
Dreamer's runs. Nothing else in the report depends on the backbone.

The embodiments a run fine-tuned on are config.yaml ``env.embodiments`` (``train`` when absent). A run
fine-tuned on the suite's training embodiments (all or some) is an ordinary run. A run fine-tuned on
embodiments unseen in pre-training (``unseen``, e.g. Robosuite's Jaco alone, `protocol` unseen=finetune)
is a transfer run (``Run.finetuned_on`` names those embodiments): ``load_runs`` keeps it apart
(``LoadResult.transfer``), so it never joins the tables of the ordinary runs, whose unseen columns are
zero-shot evaluations; the Robosuite table reads it (robosuite_table.py).
"""
from __future__ import annotations

import json
import math
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Dict, List, Optional, Sequence, Tuple

import pandas as pd
import yaml

from ..backbones import registry

SPLITS = ("train", "unseen")
REQUIRED_FIELDS = ("frame", "embodiment_id", "split", "return_mean")
ID_FIELDS = ("method", "suite", "task", "seed")
VARIANTS = ("official", "corrected", "symmetric", "unknown")
UNKNOWN_VARIANT = "unknown"
DEFAULT_BACKBONE = registry.DEFAULT   # a run whose config and records name no backbone ran on it
PRUNE_DIRS = {"replay", "checkpoints", "snapshots", "tensorboard", "tb", "wandb", "__pycache__"}


class ReportError(ValueError):
    """Input the report cannot go on with (an unreadable experts file, a missing runs folder)."""


class RunSkipped(Exception):
    """A run folder that cannot be used; the message is the reason."""


@dataclass
class Run:
    path: Path
    method: str
    suite: str
    task: str
    seed: int
    phase: str
    records: pd.DataFrame              # frame, embodiment_id, embodiment_name, split, return_mean
    variant: str = UNKNOWN_VARIANT     # protocol.variant of config.yaml; "unknown" where it has none
    finetuned_on: str = ""             # a transfer run: the names of the embodiments it fine-tuned on, one of
                                       # them unseen in pre-training ("Jaco"); "" for an ordinary run
    finetuned_ids: Tuple[int, ...] = ()  # their ids

    @property
    def arm(self) -> Tuple[str, str]:
        """The table row the run belongs to: (method, variant)."""
        return (self.method, self.variant)

    @property
    def key(self) -> Tuple[str, str, str, str, int, str]:
        return (self.method, self.variant, self.suite, self.task, self.seed, self.finetuned_on)


@dataclass
class LoadResult:
    runs: List[Run] = field(default_factory=list)
    transfer: List[Run] = field(default_factory=list)  # fine-tuned on unseen embodiments (module doc)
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


def read_config(run_dir: Path) -> dict:
    """The identifying keys of a run's config.yaml (plain YAML read; {} if absent or unreadable):
    method, suite, task, seed, phase, variant, backbone and embodiments (the fine-tuning ones), each only
    where the file has it."""
    path = Path(run_dir) / "config.yaml"
    if not path.exists():
        return {}
    try:
        data = yaml.safe_load(path.read_text()) or {}
    except (yaml.YAMLError, OSError):
        return {}
    if not isinstance(data, dict):
        return {}
    out = {}
    for key, (section, name) in {"method": ("method", "name"), "suite": ("env", "suite"),
                                 "task": ("env", "task"), "variant": ("protocol", "variant"),
                                 "embodiments": ("env", "embodiments")}.items():
        sub = data.get(section)
        if isinstance(sub, dict) and sub.get(name) is not None:
            out[key] = str(sub[name])
    if data.get("seed") is not None:
        out["seed"] = data["seed"]
    if data.get("phase") is not None:
        out["phase"] = str(data["phase"])
    if data.get("backbone") is not None:
        out["backbone"] = str(data["backbone"])
    return out


def variant_label(variant: str, backbone: str) -> str:
    """The arm's variant label: the protocol variant, prefixed by the backbone unless it is the Dreamer."""
    return variant if registry.is_default(backbone) else f"{backbone}/{variant}"


def finetuning_embodiments(suite: str, selection: Optional[str], records: pd.DataFrame) -> Tuple[str, Tuple[int, ...]]:
    """(names joined by "+", ids) of the embodiments a run fine-tuned on (config.yaml env.embodiments) when
    one of them is unseen in pre-training; ("", ()) for a run on the training embodiments, all or some.
    The suite registry says which ids are unseen; for a suite it does not know, `unseen` means the ids
    the records mark unseen."""
    sel = "train" if selection is None else str(selection).strip().lower()
    if sel == "train":
        return "", ()
    import envs.registry as registry

    spec = registry.SUITES.get(suite)
    if spec is not None:
        try:
            ids = spec.resolve_ids(sel)
        except ValueError:
            return "", ()
        if all(i < spec.num_train for i in ids):
            return "", ()
        return "+".join(spec.embodiment(i).name for i in ids), tuple(ids)
    if sel != "unseen":
        return "", ()
    unseen = records[records["split"] == "unseen"].drop_duplicates("embodiment_id").sort_values("embodiment_id")
    if unseen.empty:
        return "", ()
    return "+".join(unseen["embodiment_name"].astype(str)), tuple(int(i) for i in unseen["embodiment_id"])


def load_run(run_dir: Path, lines_log: Optional[List[Dict[str, object]]] = None,
             warn: Optional[List[str]] = None) -> Run:
    """Read one run folder. Raises RunSkipped(reason) when it cannot be used.

    Identity fields come from the records (they must agree within the file; a file that mixes
    methods, suites, tasks, seeds, phases or backbones is skipped); config.yaml fills in what the records lack. A record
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
    cfg = read_config(run_dir)
    ident = {}
    for key in ID_FIELDS + ("phase", "backbone"):
        values = sorted({str(r[key]) for r in records if r.get(key) is not None})
        if len(values) > 1:
            what = {"suite": "suites", "method": "methods", "task": "tasks", "seed": "seeds",
                    "phase": "phases", "backbone": "backbones"}[key]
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
    on, on_ids = finetuning_embodiments(ident["suite"], cfg.get("embodiments"), df)
    return Run(path=run_dir, method=ident["method"], suite=ident["suite"], task=ident["task"], seed=seed,
               phase=ident.get("phase", "finetune"), records=df,
               variant=variant_label(cfg.get("variant", UNKNOWN_VARIANT), ident.get("backbone", DEFAULT_BACKBONE)),
               finetuned_on=on, finetuned_ids=on_ids)


def find_run_dirs(runs_dir: Path) -> List[Path]:
    """Every folder at or below runs_dir that holds an eval.jsonl, sorted. A run's bulky subfolders
    (replay/, checkpoints/, snapshots/, TensorBoard and wandb folders) are not searched."""
    found = []
    for root, dirs, files in os.walk(Path(runs_dir)):
        dirs[:] = sorted(d for d in dirs if d not in PRUNE_DIRS)
        if "eval.jsonl" in files and (Path(root) / "eval.jsonl").is_file():
            found.append(Path(root))
    return sorted(found)


def variant_warnings(runs: Sequence[Run]) -> List[str]:
    """What a reader must know about the protocol variants of the runs used."""
    out = []
    variants = sorted({r.variant for r in runs})
    if len(variants) > 1:
        out.append(f"the runs come from protocol variants {variants}: each (method, variant) has its own "
                   f"rows and aggregates; runs of different variants are never pooled into one number")
    unknown = [r for r in runs if r.variant.split("/")[-1] == UNKNOWN_VARIANT]
    if unknown:
        out.append(f"{len(unknown)} run(s) have no protocol.variant in config.yaml (they predate the key, e.g. "
                   f"{unknown[0].path}); they are labelled '{UNKNOWN_VARIANT}'")
    return out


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
            what = "suite, task and seed" + (", fine-tuned on the same embodiments" if run.finetuned_on else "")
            res.skipped.append({"path": str(d), "reason": f"duplicate of {seen[run.key]} (same method, variant, "
                                                         f"{what} {run.key})"})
            continue
        seen[run.key] = d
        (res.transfer if run.finetuned_on else res.runs).append(run)
    res.warnings += variant_warnings(res.runs + res.transfer)
    return res

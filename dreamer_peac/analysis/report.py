"""Turn fine-tuning run folders into the paper's evidence: tables, rliable aggregates, learning curves.

    dreamer-peac report RUNS_DIR [--out DIR] [--experts PATH] [--best] [--reps N]

This module only ties the parts together; each part is its own module:
  runs.py        every eval.jsonl below RUNS_DIR (docs/contracts.md), the run's identity and its
                 protocol variant (config.yaml `protocol.variant`; "unknown" for runs that predate it;
                 `<backbone>/<variant>` for a backbone other than the Dreamer)
  experts.py     expert returns (configs/experts.yaml or --experts), the normalisation denominators
  scores.py      run scores (last, and with --best the best frame of each group of seeds, chosen on
                 the training embodiments only), normalised scores, seed-aggregated curves
  layout.py      the paper's row order and groups (skill discovery, exploration, other) and column order
  tables.py      per-task and per-suite tables      aggregates.py  rliable metrics with bootstrap CIs
  robosuite_table.py  the paper's Robosuite table of the DrQ arms (task x robot arm, Train / Test means;
                 Jaco fine-tuned (the paper's Test) and Jaco zero-shot in columns of their own)
  figures.py     aggregate and curve figures

A table row is an arm, (method, protocol variant): runs of different variants are never pooled. Runs
fine-tuned on unseen embodiments (transfer runs, runs.py; `protocol` unseen=finetune) are kept out of every
table but the Robosuite one, where they make the fine-tuned Jaco columns.

Two scores per run and split (scores.py):
  last  the mean over the split's embodiments at the run's final complete eval frame (always written)
  best  (--best) per (method, variant, suite, task): the eval frame of the highest seed-mean return on
        the TRAINING embodiments; every seed's training and unseen returns at that same frame (the
        official scripts' rule; unseen returns never take part in the choice)

Outputs (under OUT; the last scores)
  tables/per_task_{train,unseen}.{md,csv}   arms x (suite/task) mean over seeds + normalised average
  tables/per_suite_{train,unseen}.{md,csv}  arms x suite mean +- std over all (task, seed) runs (the
                                            layout of the paper's generalisation table)
  tables/per_task_long.csv, tables/run_scores.csv
  tables/robosuite_drq.{md,csv}             (DrQ runs on robosuite suites) DrQ arms x (task, robot arm):
                                            mean over seeds of the raw return on that arm at the scored
                                            frame, then Robosuite Train = mean of the training-arm cells,
                                            Robosuite Test (Jaco, fine-tuned) = mean of the Jaco cells of the
                                            runs fine-tuned on Jaco alone (the paper's Test), Robosuite Test
                                            (Jaco, zero-shot) = mean of the Jaco cells of the runs fine-tuned
                                            on the training arms; robosuite_drq_long.csv (with the rule of
                                            each cell)
  aggregates.{md,csv}                       median / IQM / mean / optimality gap + 95% stratified
                                            bootstrap CIs (rliable), per split
  figures/aggregate_<split>[_raw_<suite>].png  rliable interval-estimate figure
  curves/<suite>__<task>.png, curves/curves.csv  eval return vs fine-tuning frames, seed bands
  report.md, report.json                    index, warnings and everything skipped (with the reason)
  best/ (--best)                            tables/, aggregates.{md,csv} and figures/ as above at the best
                                            frame, and selection.csv (per group: the frame, the seed-mean
                                            training return there, the seeds, the candidate frames)

Aggregates: normalised scores over the (suite, task) columns every arm has (columns only some arms have
are left out with a warning: a comparison over different task sets is not a comparison). Tasks without
an expert return get raw-return aggregates per suite (median / IQM / mean only).
"""
from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import Callable, List, Optional, Sequence, Tuple

import pandas as pd

from .aggregates import aggregate_frame, aggregate_metrics, aggregates_markdown, score_matrices
from .experts import DEFAULT_EXPERTS, Experts, load_experts
from .figures import plot_aggregates, plot_curves
from .layout import arm_backbone, arm_sort_key, display_name, task_label, task_slug, task_sort_key
from .robosuite_table import (ROBOSUITE_BACKBONE, embodiment_scores, is_robosuite, robosuite_markdown,
                              robosuite_table, transfer_scores)
from .runs import SPLITS, ReportError, load_runs
from .scores import best_scores, curve_frame, final_scores, normalise, score_frame
from .tables import arm_markdown, per_suite_table, per_task_table

__all__ = ["run_report", "report_main", "build_parser", "ReportError", "load_runs", "load_experts",
           "score_frame"]


LAST_RULE = ("'last' = each run's mean return over the split's embodiments at its final complete eval frame.")
BEST_RULE = ("'best' = per (method, variant, suite, task), the eval frame with the highest seed-mean return on "
             "the training embodiments (over the frames every seed has; the earliest on a tie); each seed's "
             "training and unseen returns are taken at that same frame. Unseen returns never take part in the "
             "choice (the rule of the official scripts).")


def selection_markdown(selection: pd.DataFrame) -> str:
    """The best frame of each group of seeds, as a Markdown table."""
    if selection.empty:
        return "none\n"
    head = "| method | variant | task | best frame | seed-mean train return | seeds | candidate frames |\n"
    head += "|---|---|---|---:|---:|---|---:|\n"
    rows = sorted(selection.itertuples(), key=lambda r: (arm_sort_key((r.method, r.variant)),
                                                         task_sort_key((r.suite, r.task))))
    return head + "".join(f"| {display_name(r.method)} | {r.variant} | {task_label(r.suite, r.task)} | {r.frame} | "
                          f"{r.train_seed_mean:.1f} | {r.seeds} | {r.n_candidate_frames} |\n" for r in rows)


def _expert_warnings(scores: pd.DataFrame, experts: Experts, missing) -> List[str]:
    out = []
    for s, t in missing:
        why = "marked placeholder (no published figure)" if experts.get(s, t) is not None else "not in the experts file"
        out.append(f"no expert return for {task_label(s, t)} ({why}): its runs are reported raw")
    unverified = sorted({task_label(s, t) for s, t in zip(scores["suite"], scores["task"])
                         if (e := experts.get(s, t)) is not None and e.value is not None and e.status == "unverified"})
    if unverified:
        out.append(f"expert returns for {unverified} are marked unverified in {experts.path}; "
                   f"check them before quoting normalised numbers")
    return out


def _write(path: Path, written: List[str], text: Optional[str] = None, frame: Optional[pd.DataFrame] = None,
           index: bool = False) -> Path:
    """Write text or a CSV frame to path and record it in `written`."""
    if frame is not None:
        frame.to_csv(path, index=index)
    else:
        path.write_text(text)
    written.append(str(path))
    return path


SCORE_TITLES = {"final": "last", "best": "best"}


def write_tables(scores: pd.DataFrame, tables: Path, which: str, written: List[str]) -> List[str]:
    """tables/*.csv and *.md of one score ("final" or "best"); returns the Markdown sections for report.md."""
    tables.mkdir(parents=True, exist_ok=True)
    name = SCORE_TITLES[which]
    md, longs = [], []
    if len(scores):
        _write(tables / "run_scores.csv", written, frame=scores)
    for split in SPLITS:
        wide, long = per_task_table(scores, split)
        if wide.empty:
            continue
        longs.append(long)
        _write(tables / f"per_task_{split}.csv", written, frame=wide, index=True)
        text = (f"## Per-task {name} return, {split} embodiments (mean over seeds)\n\n" +
                arm_markdown(wide, bold_max=[c for c in wide.columns if c != "n_normalised_tasks"],
                             digits={"Normalised average": 2, "n_normalised_tasks": 0}))
        _write(tables / f"per_task_{split}.md", written, text)
        suite_tab = per_suite_table(scores, split)
        _write(tables / f"per_suite_{split}.csv", written, frame=suite_tab.attrs["long"])
        suite_text = (f"## Per-suite {name} return, {split} embodiments (mean +- std over all tasks and seeds)\n\n" +
                      arm_markdown(suite_tab))
        _write(tables / f"per_suite_{split}.md", written, suite_text)
        md += [text, suite_text]
    if longs:
        _write(tables / "per_task_long.csv", written, frame=pd.concat(longs))
    return md


def write_aggregates(scores: pd.DataFrame, out: Path, reps: int, seed: int, warn: List[str],
                     written: List[str], which: str = "final") -> Optional[pd.DataFrame]:
    """Normalised aggregates over tasks with experts, raw ones per suite for the others; figures too."""
    aggs = []
    for split in SPLITS:
        groups = [("normalised", scores[scores["normalised"].notna()], "normalised", False)]
        raw = scores[scores["normalised"].isna()]
        groups += [(f"raw:{suite}", raw[raw["suite"] == suite], "return", True) for suite in sorted(raw["suite"].unique())]
        for group, sub, value, is_raw in groups:
            mats, tasks = score_matrices(sub, split, value, warn=warn)
            if not mats:
                continue
            points, cis = aggregate_metrics(mats, reps=reps, seed=seed, raw=is_raw)
            aggs.append(aggregate_frame(points, cis, mats, split, group))
            name = f"aggregate_{split}" + ("" if not is_raw else f"_raw_{group.split(':', 1)[1]}")
            title = (f"{SCORE_TITLES[which]} scores, {split} embodiments, {group}: {len(tasks)} task(s), "
                     f"{next(iter(mats.values())).shape[0]} run(s) per task")
            try:
                written.append(str(plot_aggregates(points, cis, out / "figures" / f"{name}.png", title, raw=is_raw)))
            except Exception as exc:  # a figure failing must not lose the numbers
                warn.append(f"could not draw {name}.png: {type(exc).__name__}: {exc}")
    if not aggs:
        return None
    agg = pd.concat(aggs, ignore_index=True)
    _write(out / "aggregates.csv", written, frame=agg)
    return agg


def write_robosuite(runs, scores: pd.DataFrame, tables: Path, which: str, warn: List[str],
                    written: List[str], transfer=()) -> List[str]:
    """tables/robosuite_drq.{md,csv} (and _long.csv) where DrQ runs on robosuite suites were scored.
    transfer: the runs fine-tuned on an unseen arm, scored here by the same rule (`which`)."""
    emb = embodiment_scores(runs, scores)
    if transfer:
        emb = pd.concat([emb, transfer_scores(transfer, use_best=which == "best", warn=warn)], ignore_index=True)
    wide, long = robosuite_table(emb, warn=warn)
    if wide.empty:
        return []
    tables.mkdir(parents=True, exist_ok=True)
    _write(tables / "robosuite_drq.csv", written, frame=wide, index=True)
    _write(tables / "robosuite_drq_long.csv", written, frame=long)
    text = robosuite_markdown(wide, SCORE_TITLES[which])
    _write(tables / "robosuite_drq.md", written, text)
    return [text]


def write_a1(scores: pd.DataFrame, tables: Path, which: str, written: List[str]) -> List[str]:
    """tables/a1_disabled_ppo.{md,csv} where PPO runs on A1 suites were scored (a1_table.py)."""
    from .a1_table import a1_markdown, a1_table

    wide = a1_table(scores)
    if wide.empty:
        return []
    tables.mkdir(parents=True, exist_ok=True)
    _write(tables / "a1_disabled_ppo.csv", written, frame=wide, index=True)
    text = a1_markdown(wide, SCORE_TITLES[which])
    _write(tables / "a1_disabled_ppo.md", written, text)
    return [text]


def write_score_set(scores: pd.DataFrame, out: Path, which: str, reps: int, seed: int, warn: List[str],
                    written: List[str], runs=(), transfer=()) -> Tuple[List[str], Optional[pd.DataFrame]]:
    """Tables and aggregates of one score ("final" under OUT, "best" under OUT/best): (Markdown, aggregates).
    runs: the loaded runs, for the per-embodiment returns of the Robosuite table; transfer: the runs
    fine-tuned on unseen embodiments (the Robosuite table's fine-tuned Jaco columns)."""
    out.mkdir(parents=True, exist_ok=True)
    md = write_tables(scores, out / "tables", which, written)
    md += write_robosuite(runs, scores, out / "tables", which, warn, written, transfer)
    md += write_a1(scores, out / "tables", which, written)
    agg = write_aggregates(scores, out, reps, seed, warn, written, which)
    if agg is not None:
        lines = aggregates_markdown(agg)
        lines[0] = lines[0].replace("## Aggregate metrics", f"## Aggregate metrics, {SCORE_TITLES[which]} scores", 1)
        _write(out / "aggregates.md", written, "\n".join(lines))
        md += lines
    return md, agg


def write_curves(runs, cdir: Path, warn: List[str], written: List[str]) -> None:
    curves = curve_frame(runs)
    if not len(curves):
        return
    cdir.mkdir(exist_ok=True)
    _write(cdir / "curves.csv", written, frame=curves)
    for s, t in sorted(set(zip(curves["suite"], curves["task"]))):
        try:
            written.append(str(plot_curves(curves, s, t, cdir / f"{task_slug(s, t)}.png")))
        except Exception as exc:
            warn.append(f"could not draw the curves of {task_label(s, t)}: {type(exc).__name__}: {exc}")


def run_report(runs_dir, out_dir=None, experts_path=None, use_best: bool = False, reps: int = 2000,
               log: Callable[[str], None] = print, phases: Sequence[str] = ("finetune",), seed: int = 0) -> dict:
    """Read every fine-tuning run below runs_dir and write tables, aggregates and curves to out_dir.

    use_best: also the best-frame scores (module doc) under out_dir/best/, beside the last ones.
    Returns a summary dict: runs_found, runs_used, transfer_runs_used (fine-tuned on Jaco alone, in the
    Robosuite table only), methods, variants, tasks, written (paths), skipped
    ({path, reason}), skipped_lines ({path, line, reason}), warnings, aggregates (rows as dicts, last
    scores); with use_best also best_rule (text), best_selection and aggregates_best (rows as dicts).
    Never raises for bad runs; raises ReportError for an unusable runs folder or experts file.
    """
    runs_dir = Path(runs_dir)
    out = Path(out_dir) if out_dir is not None else runs_dir / "report"
    experts = load_experts(experts_path)
    loaded = load_runs(runs_dir, phases)
    warn = list(loaded.warnings)
    # transfer runs only make the Robosuite table's fine-tuned columns (DrQ arms on robosuite suites)
    in_table = [is_robosuite(r.suite) and arm_backbone(r.arm) == ROBOSUITE_BACKBONE for r in loaded.transfer]
    tabled = [r for r, keep in zip(loaded.transfer, in_table) if keep]
    untabled = [r for r, keep in zip(loaded.transfer, in_table) if not keep]
    if untabled:
        warn.append(f"{len(untabled)} run(s) fine-tuned on unseen embodiments are in no table (only the DrQ "
                    f"Robosuite table has fine-tuned unseen-arm columns), e.g. {untabled[0].path} "
                    f"(fine-tuned on {untabled[0].finetuned_on})")
    written: List[str] = []
    out.mkdir(parents=True, exist_ok=True)

    scores, missing = normalise(final_scores(loaded.runs, warn), experts)
    warn += _expert_warnings(scores, experts, missing)
    summary = dict(runs_dir=str(runs_dir), out_dir=str(out), experts=str(experts.path), use_best=use_best,
                   runs_found=loaded.found, runs_used=len(loaded.runs), transfer_runs_used=len(tabled),
                   methods=sorted(scores["method"].unique().tolist()),
                   variants=sorted(scores["variant"].unique().tolist()),
                   tasks=sorted({task_label(s, t) for s, t in zip(scores["suite"], scores["task"])}),
                   written=written, skipped=loaded.skipped, skipped_lines=loaded.skipped_lines, warnings=warn,
                   aggregates=[], best_rule=BEST_RULE if use_best else None, best_selection=[],
                   aggregates_best=[])

    md: List[str] = [f"# Report: {runs_dir}\n",
                     f"Runs used: {len(loaded.runs)} of {loaded.found} found"
                     + (f", and {len(tabled)} fine-tuned on an unseen Robosuite arm (Jaco) alone, used in the "
                        f"Robosuite table's fine-tuned Jaco columns only" if tabled else "") +
                     f". Experts: {experts.path}. "
                     f"Variant: the run's protocol.variant (config.yaml; 'unknown' where the run predates it), "
                     f"prefixed by its backbone where that is not the Dreamer (e.g. ddpg/official, drq/official).\n",
                     f"Scores: {LAST_RULE}" + (f" {BEST_RULE}" if use_best else
                                               " (`--best` adds the best-frame scores under best/.)") + "\n"]
    if use_best:
        md.append("# Last scores\n")
    sec, agg = write_score_set(scores, out, "final", reps, seed, warn, written, loaded.runs, tabled)
    md += sec
    if agg is not None:
        summary["aggregates"] = agg.to_dict(orient="records")
    if use_best:
        best, selection = best_scores(loaded.runs, warn)
        best, _ = normalise(best, experts)
        (out / "best").mkdir(parents=True, exist_ok=True)
        _write(out / "best" / "selection.csv", written, frame=selection)
        summary["best_selection"] = selection.to_dict(orient="records")
        md += ["# Best scores\n", BEST_RULE + "\n", "## Selected frames\n\n" + selection_markdown(selection)]
        sec, agg_best = write_score_set(best, out / "best", "best", reps, seed, warn, written, loaded.runs, tabled)
        md += sec
        if agg_best is not None:
            summary["aggregates_best"] = agg_best.to_dict(orient="records")
    write_curves(loaded.runs, out / "curves", warn, written)

    md.append("# Index\n\n## Figures\n\n" +
              "".join(f"- {Path(w).relative_to(out)}\n" for w in written if w.endswith(".png")))
    md.append("\n## Warnings\n\n" + ("".join(f"- {w}\n" for w in warn) or "none\n"))
    md.append("\n## Skipped runs\n\n" + ("".join(f"- {s['path']}: {s['reason']}\n" for s in loaded.skipped) or "none\n"))
    md.append("\n## Skipped lines\n\n" + ("".join(f"- {s['path']}:{s['line']}: {s['reason']}\n"
                                                  for s in loaded.skipped_lines) or "none\n"))
    _write(out / "report.md", written, "\n".join(md))
    written.append(str(out / "report.json"))
    (out / "report.json").write_text(json.dumps(summary, indent=2, default=str))

    for w in warn:
        log(f"warning: {w}")
    for s in loaded.skipped:
        log(f"skipped run {s['path']}: {s['reason']}")
    for s in loaded.skipped_lines:
        log(f"skipped line {s['path']}:{s['line']}: {s['reason']}")
    log(f"report: {len(loaded.runs)} run(s) of {loaded.found} found"
        + (f" (and {len(tabled)} fine-tuned on Jaco alone)" if tabled else "") + f"; wrote {len(written)} file(s) to {out}")
    return summary


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="dreamer-peac report",
                                description="Tables, rliable aggregates and learning curves from fine-tuning runs.")
    p.add_argument("runs_dir", metavar="RUNS_DIR", help="folder searched recursively for run folders with eval.jsonl")
    p.add_argument("--out", default=None, help="output folder (default: RUNS_DIR/report)")
    p.add_argument("--experts", default=None, help=f"expert returns YAML (default: {DEFAULT_EXPERTS})")
    p.add_argument("--best", action="store_true",
                   help="also score the runs at the best eval frame of each group of seeds, chosen on the seed-mean "
                        "training return (written under OUT/best/, beside the last-frame scores)")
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

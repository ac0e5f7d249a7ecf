"""Per-task and per-suite tables in the paper's layout, as CSV and Markdown.

Rows are arms, (method, protocol variant), in the paper's order, grouped (layout.PAPER_LAYOUT); the
Markdown puts a bold group heading row above each group and a `Variant` column after the method name.

    per-task cell (arm, suite/task) = mean over seeds of the run score
    Normalised average (arm)        = mean over the arm's tasks with an expert of
                                      (mean over seeds of the normalised score)
    per-suite cell (arm, suite)     = mean +- std (ddof 0) of the run scores over all the suite's (task, seed)
"""
from __future__ import annotations

import math
from typing import List, Mapping, Optional, Sequence, Tuple

import numpy as np
import pandas as pd

from .layout import arm_group, display_name, sort_arms, task_label, task_sort_key
from .scores import std0

ARM = ["method", "variant"]


def per_task_table(scores: pd.DataFrame, split: str) -> Tuple[pd.DataFrame, pd.DataFrame]:
    """(wide, long) per-task tables for one split.

    wide: one row per arm (index (method, variant), paper order); one column per suite/task holding
    the mean over seeds of the run score; then `Normalised average` and `n_normalised_tasks`.
    long: split, method, variant, suite, task, mean, std, n_seeds, expert, normalised_mean, normalised_std.
    """
    df = scores[scores["split"] == split]
    if df.empty:
        return pd.DataFrame(), pd.DataFrame()
    g = df.groupby(ARM + ["suite", "task"], sort=True)
    long = g.agg(mean=("return", "mean"), std=("return", std0), n_seeds=("seed", "nunique"),
                 expert=("expert", "first"), normalised_mean=("normalised", "mean"),
                 normalised_std=("normalised", std0)).reset_index()
    long.insert(0, "split", split)
    tasks = sorted({(s, t) for s, t in zip(long["suite"], long["task"])}, key=task_sort_key)
    arms = sort_arms(zip(long["method"], long["variant"]))
    wide = pd.DataFrame(index=pd.MultiIndex.from_tuples(arms, names=ARM),
                        columns=[task_label(*st) for st in tasks], dtype=float)
    for r in long.itertuples():
        wide.loc[(r.method, r.variant), task_label(r.suite, r.task)] = r.mean
    avg, n_norm = [], []
    for m, v in arms:
        vals = long.loc[(long["method"] == m) & (long["variant"] == v) & long["normalised_mean"].notna(),
                        "normalised_mean"]
        avg.append(float(vals.mean()) if len(vals) else np.nan)
        n_norm.append(int(len(vals)))
    wide["Normalised average"] = avg
    wide["n_normalised_tasks"] = n_norm
    return wide, long


def per_suite_table(scores: pd.DataFrame, split: str) -> pd.DataFrame:
    """Like the paper's generalisation table: per arm and suite, "mean +- std" of the run scores over all
    the suite's (task, seed) runs (a wide table of strings; the numbers, long form, are in
    `wide.attrs["long"]`: method, variant, suite, mean, std, n_runs)."""
    df = scores[scores["split"] == split]
    if df.empty:
        return pd.DataFrame()
    long = df.groupby(ARM + ["suite"])["return"].agg(mean="mean", std=std0, n_runs="count").reset_index()
    suites = sorted(long["suite"].unique(), key=lambda x: task_sort_key((x, "")))
    arms = sort_arms(zip(long["method"], long["variant"]))
    wide = pd.DataFrame(index=pd.MultiIndex.from_tuples(arms, names=ARM), columns=suites, dtype=object)
    for r in long.itertuples():
        wide.loc[(r.method, r.variant), r.suite] = f"{r.mean:.1f} +- {r.std:.1f}"
    wide = wide.fillna("-")
    wide.attrs["long"] = long
    return wide


def _fmt(v: object, digits: int = 1) -> str:
    if isinstance(v, (int, np.integer)):
        return str(int(v))
    try:
        f = float(v)
    except (TypeError, ValueError):
        return str(v)
    return "-" if not math.isfinite(f) else f"{f:.{digits}f}"


def markdown_table(df: pd.DataFrame, index_name: str = "Method", bold_max: Sequence[str] = (),
                   digits: Optional[Mapping[str, int]] = None, groups: Optional[Sequence[str]] = None) -> str:
    """A GitHub Markdown table (no tabulate dependency). Columns in bold_max get their best in bold.
    groups: one group name per row; a bold heading row is put wherever the group changes."""
    digits = dict(digits or {})
    cols = list(df.columns)
    best = {}
    for c in bold_max:
        col = pd.to_numeric(df[c], errors="coerce")
        if col.notna().sum() > 1:
            best[c] = col.max()
    lines = ["| " + " | ".join([index_name] + [str(c) for c in cols]) + " |",
             "|" + "---|" * (len(cols) + 1)]
    previous = None
    for i, (idx, row) in enumerate(df.iterrows()):
        if groups is not None and groups[i] != previous:
            previous = groups[i]
            lines.append("| " + " | ".join([f"**{previous}**"] + [""] * len(cols)) + " |")
        cells = [str(idx)]
        for c in cols:
            s = _fmt(row[c], digits.get(c, 1))
            if c in best and s != "-" and float(row[c]) == best[c]:
                s = f"**{s}**"
            cells.append(s)
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def arm_markdown(wide: pd.DataFrame, bold_max: Sequence[str] = (), digits: Optional[Mapping[str, int]] = None) -> str:
    """markdown_table of a table indexed by (method, variant): the method's paper name, a Variant column
    and the paper's group headings."""
    arms: List[Tuple[str, str]] = list(wide.index)
    shown = wide.reset_index(drop=True)
    shown.insert(0, "Variant", [v for _, v in arms])
    shown.index = [display_name(m) for m, _ in arms]
    return markdown_table(shown, bold_max=bold_max, digits=digits, groups=[arm_group(a) for a in arms])

"""Run scores and learning curves from loaded runs.

    split curve(frame)  = mean over the split's embodiments of return_mean at that eval frame, over
                          complete frames only (every embodiment of the split has a record there)
    run score (split)   = split curve at the run's final frame (use_best: at its argmax, "the best policy"
                          as in the paper's detailed tables)
    normalised score    = run score / expert return of (suite, task); NaN where the task has no expert
"""
from __future__ import annotations

from typing import Iterable, List, Optional, Tuple

import numpy as np
import pandas as pd

from .experts import Experts
from .runs import SPLITS, Run

SCORE_COLUMNS = ["method", "variant", "suite", "task", "seed", "split", "frame", "return", "n_embodiments", "path"]
CURVE_KEYS = ["method", "variant", "suite", "task", "split", "frame"]


def std0(x) -> float:
    """Population standard deviation (ddof=0), the spread the tables print."""
    return float(np.std(x, ddof=0))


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
    """Long table of run scores, one row per (run, split): SCORE_COLUMNS."""
    rows = []
    for run in runs:
        for split in SPLITS:
            s = run_score(run, split, use_best, warn)
            if s is None:
                continue
            n_emb = run.records.loc[run.records["split"] == split, "embodiment_id"].nunique()
            rows.append(dict(method=run.method, variant=run.variant, suite=run.suite, task=run.task, seed=run.seed,
                             split=split, frame=s[1], **{"return": s[0]}, n_embodiments=int(n_emb),
                             path=str(run.path)))
    return pd.DataFrame(rows, columns=SCORE_COLUMNS)


def normalise(scores: pd.DataFrame, experts: Experts) -> Tuple[pd.DataFrame, List[Tuple[str, str]]]:
    """Add `expert` and `normalised` (NaN where the task has no expert). Returns (df, tasks without expert)."""
    df = scores.copy()
    ex = [experts.value(s, t) for s, t in zip(df["suite"], df["task"])]
    df["expert"] = [np.nan if v is None else v for v in ex]
    df["normalised"] = df["return"] / df["expert"]
    missing = sorted({(s, t) for s, t, v in zip(df["suite"], df["task"], ex) if v is None})
    return df, missing


def curve_frame(runs: Iterable[Run]) -> pd.DataFrame:
    """Seed-aggregated learning curves: CURVE_KEYS + mean, std, n_seeds (one row per arm, task, split, frame)."""
    rows = []
    for run in runs:
        for split in SPLITS:
            for f, v in split_curve(run, split).items():
                rows.append((run.method, run.variant, run.suite, run.task, split, int(f), float(v)))
    df = pd.DataFrame(rows, columns=CURVE_KEYS + ["return"])
    if df.empty:
        return pd.DataFrame(columns=CURVE_KEYS + ["mean", "std", "n_seeds"])
    return df.groupby(CURVE_KEYS)["return"].agg(mean="mean", std=std0, n_seeds="count").reset_index()

"""Run scores and learning curves from loaded runs.

    split curve(frame)  = mean over the split's embodiments of return_mean at that eval frame, over
                          complete frames only (every embodiment of the split has a record there)
    last score (split)  = the run's split curve at its final complete eval frame ("final" in the tables)
    best frame (group)  = for a group of seeds (method, variant, suite, task): the eval frame f that
                          maximises the seed-mean TRAINING curve,
                              f* = argmax_f mean_seeds train_curve_seed(f),
                          over the frames every seed of the group has a complete training eval at (the
                          earliest on a tie). Unseen returns never enter the choice.
    best score (split)  = each seed's split curve at f*, for the training and the unseen split alike
    normalised score    = run score / expert return of (suite, task); NaN where the task has no expert

The best rule is the one of the official scripts (CEURL DMC_state/result.py at commit 73a970f, deleted
later: :72 keeps the seeds with the full 11 evaluations, :80-81 average the training and the unseen
curves over seeds, :82 takes the argmax of the seed-mean training curve, :85-90 print both at that one
index). It reads run folders only, so it is the same for every backbone.
"""
from __future__ import annotations

from typing import Iterable, List, Optional, Tuple

import numpy as np
import pandas as pd

from .experts import Experts
from .runs import SPLITS, Run

SCORE_COLUMNS = ["method", "variant", "suite", "task", "seed", "split", "score", "frame", "return", "n_embodiments",
                 "path"]
GROUP_KEYS = ["method", "variant", "suite", "task"]
SELECTION_COLUMNS = GROUP_KEYS + ["frame", "train_seed_mean", "n_seeds", "seeds", "n_candidate_frames"]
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


def run_score(run: Run, split: str, warn: Optional[List[str]] = None) -> Optional[Tuple[float, int]]:
    """(score, frame): the split mean at the run's final complete eval frame; None if no such frame."""
    curve = split_curve(run, split, warn)
    if curve.empty:
        return None
    frame = int(curve.index[-1])
    return float(curve.loc[frame]), frame


def _score_row(run: Run, split: str, which: str, frame: int, value: float) -> dict:
    n_emb = run.records.loc[run.records["split"] == split, "embodiment_id"].nunique()
    return dict(method=run.method, variant=run.variant, suite=run.suite, task=run.task, seed=run.seed,
                split=split, score=which, frame=int(frame), **{"return": float(value)},
                n_embodiments=int(n_emb), path=str(run.path))


def final_scores(runs: Iterable[Run], warn: Optional[List[str]] = None) -> pd.DataFrame:
    """The "last" scores: one row per (run, split) at the run's final complete eval frame (SCORE_COLUMNS)."""
    rows = []
    for run in runs:
        for split in SPLITS:
            s = run_score(run, split, warn)
            if s is not None:
                rows.append(_score_row(run, split, "final", s[1], s[0]))
    return pd.DataFrame(rows, columns=SCORE_COLUMNS)


def _group_label(key: Tuple[str, str, str, str]) -> str:
    m, v, s, t = key
    return f"{m} ({v}) {s}/{t}"


def best_scores(runs: Iterable[Run], warn: Optional[List[str]] = None) -> Tuple[pd.DataFrame, pd.DataFrame]:
    """The "best" scores (module doc): (scores, selection).

    scores: one row per (run, split) at its group's best frame f* (SCORE_COLUMNS, score="best").
    selection: one row per group (SELECTION_COLUMNS): f*, the seed-mean training return there, the seeds
    and how many frames were candidates. A group whose seeds share no complete training eval frame has
    no best frame (a warning says so); a seed without an unseen eval at f* has no unseen best row."""
    warn = [] if warn is None else warn
    groups: dict = {}
    for run in runs:
        groups.setdefault((run.method, run.variant, run.suite, run.task), []).append(run)
    rows, sel = [], []
    for key in sorted(groups):
        members = sorted(groups[key], key=lambda r: r.seed)
        curves = {r.seed: split_curve(r, "train") for r in members}
        lacking = [seed for seed, c in curves.items() if c.empty]
        if lacking:
            warn.append(f"best: {_group_label(key)} seed(s) {lacking} have no complete training eval; "
                        f"they take no part in the choice and have no best score")
        members = [r for r in members if not curves[r.seed].empty]
        if not members:
            continue
        table = pd.DataFrame({r.seed: curves[r.seed] for r in members})          # frame x seed
        common = table.dropna().sort_index()
        if common.empty:
            warn.append(f"best: {_group_label(key)} seeds {[r.seed for r in members]} share no training eval "
                        f"frame; no best frame (their 'final' scores stand)")
            continue
        if len(common) < len(table):
            warn.append(f"best: {_group_label(key)} frames {sorted(set(table.index) - set(common.index))[:5]} are "
                        f"not complete for every seed; the choice is over the {len(common)} frame(s) they share")
        mean = common.mean(axis=1)
        frame = int(mean.idxmax())                                   # the first maximum: earliest frame
        sel.append(dict(zip(GROUP_KEYS, key), frame=frame, train_seed_mean=float(mean.loc[frame]),
                        n_seeds=len(members), seeds=",".join(str(r.seed) for r in members),
                        n_candidate_frames=int(len(common))))
        for r in members:
            rows.append(_score_row(r, "train", "best", frame, curves[r.seed].loc[frame]))
            unseen = split_curve(r, "unseen")
            if unseen.empty:
                continue
            if frame in unseen.index:
                rows.append(_score_row(r, "unseen", "best", frame, unseen.loc[frame]))
            else:
                warn.append(f"best: {r.path} has no complete unseen eval at the selected frame {frame}; "
                            f"no unseen best score for it")
    return pd.DataFrame(rows, columns=SCORE_COLUMNS), pd.DataFrame(sel, columns=SELECTION_COLUMNS)


def score_frame(runs: Iterable[Run], use_best: bool = False, warn: Optional[List[str]] = None) -> pd.DataFrame:
    """Long table of run scores, one row per (run, split): SCORE_COLUMNS; the last scores, or with
    use_best the best scores (best_scores)."""
    return best_scores(runs, warn)[0] if use_best else final_scores(runs, warn)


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

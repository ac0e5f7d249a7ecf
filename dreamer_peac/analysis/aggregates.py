"""rliable aggregate metrics with 95% stratified bootstrap CIs (Agarwal et al. 2021), per arm.

For each arm (method, protocol variant) a (runs x tasks) matrix X of scores; then with rliable:

    Median = median over tasks of the task means     Mean = mean of X
    IQM    = mean of the middle 50% of all entries    Optimality Gap = mean of max(0, 1 - X)

(the optimality gap only for normalised scores). CIs: percentile stratified bootstrap over the runs of
each task. Columns default to the (suite, task) pairs every arm has (the intersection); a task with
fewer seeds than another keeps the lowest seeds up to the smallest count (a rectangular matrix is what
the stratified bootstrap needs). Both are warned about.

Each arm's bootstrap is seeded from (seed, its label) alone, so its CI does not depend on which other
arms the folder holds. rliable 1.2 draws from numpy's global RNG: it is seeded and restored here.
"""
from __future__ import annotations

import warnings as _warnings
import zlib
from typing import Dict, List, Mapping, Optional, Sequence, Tuple

import numpy as np
import pandas as pd

from .layout import arm_group, arm_label, display_name, sort_arms, task_label, task_sort_key
from .tables import markdown_table

METRICS = ("Median", "IQM", "Mean", "Optimality Gap")
RAW_METRICS = ("Median", "IQM", "Mean")
Arm = Tuple[str, str]


def is_rawgroup(group: str) -> bool:
    return group.startswith("raw:")


def score_matrices(scores: pd.DataFrame, split: str, value: str = "normalised",
                   tasks: Optional[Sequence[Tuple[str, str]]] = None,
                   warn: Optional[List[str]] = None) -> Tuple[Dict[Arm, np.ndarray], List[Tuple[str, str]]]:
    """Per arm (method, variant) a (runs x tasks) matrix of `value` over the given (suite, task) columns
    (default: the intersection over arms), in the paper's row order. Unequal seed counts: warned, cut."""
    warn = [] if warn is None else warn
    df = scores[(scores["split"] == split) & np.isfinite(scores[value].astype(float))]
    if df.empty:
        return {}, []
    arms = sort_arms(zip(df["method"], df["variant"]))
    of_arm = {a: df[(df["method"] == a[0]) & (df["variant"] == a[1])] for a in arms}
    have = {a: set(zip(d["suite"], d["task"])) for a, d in of_arm.items()}
    if tasks is None:
        common = set.intersection(*have.values())
        for a in arms:
            extra = sorted(have[a] - common)
            if extra:
                warn.append(f"{split} aggregate: {arm_label(a)} has {[task_label(*x) for x in extra]} that not "
                            f"every method has; left out of the aggregate (they stay in the per-task tables)")
        if not common:
            warn.append(f"{split} aggregate: the methods share no task; no aggregate for this split")
        tasks = sorted(common, key=task_sort_key)
    tasks = list(tasks)
    mats: Dict[Arm, np.ndarray] = {}
    for a in arms:
        d = of_arm[a]
        cols = [d[(d["suite"] == s) & (d["task"] == t)].sort_values("seed")[value].to_numpy(dtype=float)
                for s, t in tasks]
        if not cols or any(len(c) == 0 for c in cols):
            continue
        n = min(len(c) for c in cols)
        if any(len(c) != n for c in cols):
            counts = {task_label(*st): len(c) for st, c in zip(tasks, cols)}
            warn.append(f"{split} aggregate: {arm_label(a)} has unequal seed counts {counts}; keeping the lowest "
                        f"{n} seed(s) of each task for the stratified bootstrap")
        mats[a] = np.stack([c[:n] for c in cols], axis=1)
    return mats, tasks


def _agg_all(x: np.ndarray) -> np.ndarray:
    from rliable import metrics
    return np.array([metrics.aggregate_median(x), metrics.aggregate_iqm(x), metrics.aggregate_mean(x),
                     metrics.aggregate_optimality_gap(x)])


def _agg_raw(x: np.ndarray) -> np.ndarray:
    return _agg_all(x)[:len(RAW_METRICS)]


def arm_seed(seed: int, arm) -> int:
    """A bootstrap seed of one arm: (seed + crc32 of its label) mod 2^32 (stable across runs and folders)."""
    return (int(seed) + zlib.crc32(repr(tuple(arm)).encode())) % 2 ** 32


def aggregate_metrics(matrices: Mapping[Arm, np.ndarray], reps: int = 2000, seed: int = 0,
                      raw: bool = False, ci: float = 0.95) -> Tuple[Dict[Arm, np.ndarray], Dict[Arm, np.ndarray]]:
    """rliable point estimates and stratified-bootstrap CIs (percentile) per arm.

    Returns (points {arm: (M,)}, cis {arm: (2, M)}) with metrics METRICS (or RAW_METRICS).
    """
    from rliable import library as rly
    points, cis = {}, {}
    state = np.random.get_state()
    try:
        for arm, x in matrices.items():
            np.random.seed(arm_seed(seed, arm))
            with _warnings.catch_warnings():
                _warnings.simplefilter("ignore", RuntimeWarning)
                p, c = rly.get_interval_estimates({arm: x}, _agg_raw if raw else _agg_all, reps=reps,
                                                  confidence_interval_size=ci)
            points[arm], cis[arm] = p[arm], c[arm]
    finally:
        np.random.set_state(state)
    return points, cis


def aggregate_frame(points: Mapping[Arm, np.ndarray], cis: Mapping[Arm, np.ndarray],
                    matrices: Mapping[Arm, np.ndarray], split: str, group: str) -> pd.DataFrame:
    """Long rows: split, group, method, variant, metric, value, ci_low, ci_high, n_runs, n_tasks."""
    rows = []
    for (m, v), p in points.items():
        names = METRICS if len(p) == len(METRICS) else RAW_METRICS
        for i, name in enumerate(names):
            rows.append(dict(split=split, group=group, method=m, variant=v, metric=name, value=float(p[i]),
                             ci_low=float(cis[(m, v)][0, i]), ci_high=float(cis[(m, v)][1, i]),
                             n_runs=int(matrices[(m, v)].shape[0]), n_tasks=int(matrices[(m, v)].shape[1])))
    return pd.DataFrame(rows, columns=["split", "group", "method", "variant", "metric", "value", "ci_low",
                                       "ci_high", "n_runs", "n_tasks"])


def aggregates_markdown(agg: pd.DataFrame) -> List[str]:
    """One Markdown table per (split, group) of aggregate_frame rows: "value [low, high]" per metric."""
    lines = ["## Aggregate metrics (rliable, 95% stratified bootstrap CIs)\n"]
    for (split, group), d in agg.groupby(["split", "group"], sort=False):
        digits = 1 if is_rawgroup(group) else 2
        arms = sort_arms(zip(d["method"], d["variant"]))
        by_arm = {a: d[(d["method"] == a[0]) & (d["variant"] == a[1])].set_index("metric") for a in arms}
        wide = pd.DataFrame({"Variant": [v for _, v in arms]}, index=[display_name(m) for m, _ in arms])
        for metric in d["metric"].unique():
            wide[metric] = [f"{r.loc[metric, 'value']:.{digits}f} [{r.loc[metric, 'ci_low']:.{digits}f}, "
                            f"{r.loc[metric, 'ci_high']:.{digits}f}]" for r in by_arm.values()]
        wide["runs x tasks"] = [f"{int(r['n_runs'].iloc[0])} x {int(r['n_tasks'].iloc[0])}" for r in by_arm.values()]
        lines.append(f"### {split} embodiments, {group}\n\n" +
                     markdown_table(wide, groups=[arm_group(a) for a in arms]))
    return lines

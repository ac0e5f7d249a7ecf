"""The paper's A1-disabled table (its "Results of Robosuite and Isaacgym" table, Isaac Gym part): one row
per arm of the PPO backbone (ICM, RND, LBS, PEAC, then plain PPO; layout.BACKBONE_LAYOUTS), one column per
task (run, climb, leap, crawl, tilt), each cell the mean over seeds of the run score on the training
embodiments (the mean over the 12 embodiments of the evaluation return, per report's rule).

These numbers come from MuJoCo (envs/a1_batch.py, the reference's barrier tracks rebuilt in MuJoCo) and
are NOT comparable with the paper's Isaac Gym numbers: the simulator, its contacts and the terrain differ
(docs/backbones/ppo.md). The table's heading says so.
"""
from __future__ import annotations

import pandas as pd

from .layout import A1_BACKBONE, arm_backbone
from .tables import arm_markdown, per_task_table

A1_TASKS = ("run", "climb", "leap", "crawl", "tilt")
NOTE = ("MuJoCo numbers (envs/a1_batch.py), not comparable with the paper's Isaac Gym table: another "
        "simulator, contact model and terrain build")


def is_a1(suite: str) -> bool:
    import envs

    try:
        return envs.get_suite(suite).kind == "a1"
    except ValueError:
        return False


def a1_table(scores: pd.DataFrame, split: str = "train") -> pd.DataFrame:
    """Wide table (index (method, variant), columns the five tasks in the paper's order) of the PPO arms on
    A1 suites; empty when there are none."""
    if scores.empty:
        return pd.DataFrame()
    keep = [is_a1(s) and arm_backbone((m, v)) == A1_BACKBONE
            for s, m, v in zip(scores["suite"], scores["method"], scores["variant"])]
    sub = scores[keep]
    if sub.empty:
        return pd.DataFrame()
    wide, _ = per_task_table(sub, split)
    if wide.empty:
        return wide
    cols = {}
    for c in wide.columns:
        task = c.split("/")[-1] if "/" in c else c
        if task in A1_TASKS:
            cols.setdefault(task, []).append(c)
    out = pd.DataFrame(index=wide.index)
    for task in A1_TASKS:
        out[task] = wide[cols[task]].mean(axis=1) if task in cols else float("nan")
    return out


def a1_markdown(wide: pd.DataFrame, score_name: str) -> str:
    return (f"## A1-disabled, {score_name} return, training embodiments (mean over seeds)\n\n"
            f"{NOTE}.\n\n" + arm_markdown(wide, bold_max=list(A1_TASKS), digits={t: 2 for t in A1_TASKS}))

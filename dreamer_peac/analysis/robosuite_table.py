"""The paper's Robosuite tables for the DrQ arms: one cell per (task, robot arm), and the Train / Test means.

The paper's detailed table (`table_app_robosuite` in /work/shared/paper/peac-neurips2024.tex) has a column
per task (Door, Lift, TwoArmPegInHole, "PegInHole" here) and robot arm (Panda, IIWA, Kinova3 trained on;
Jaco unseen); its summary (`table_robosuite_isaacgym`) has "Robosuite Train", the mean of the 9 training-arm
cells, and "Robosuite Test", the mean of the 3 Jaco cells. Both hold raw cumulative rewards (no expert
normalisation). Here, for every DrQ arm (method, variant `drq/...`) and robosuite suite:

    cell (arm, task, robot)  = mean over seeds of the run's return on that robot at the run's scored frame
                               (the frame of its "last" score, or with --best its group's best frame:
                               the same frame the per-task tables use, scores.py)
    Robosuite Train (arm)    = mean of the arm's cells of training robots (split train)
    Robosuite Test (arm)     = mean of the arm's cells of unseen robots (split unseen)

An arm without every cell another arm has gets a warning: its means are over the cells it has
(n_train_cells / n_test_cells say how many). Rows follow layout.BACKBONE_LAYOUTS["drq"] (ICM, RND, LBS,
PEAC, then plain DrQ); the Dreamer's (and any other backbone's) runs on the same suites are not in it.
"""
from __future__ import annotations

from typing import Dict, List, Optional, Sequence, Tuple

import numpy as np
import pandas as pd

from .layout import ROBOSUITE_BACKBONE, arm_backbone, arm_label, sort_arms
from .runs import Run
from .scores import std0

# suite -> the paper's task name, in the paper's column order
ROBOSUITE_TASKS: Dict[str, str] = {"robosuite_door": "Door", "robosuite_lift": "Lift",
                                   "robosuite_peg_in_hole": "PegInHole"}
ROBOT_ORDER = ("Panda", "IIWA", "Kinova3", "Jaco")
TRAIN_COL, TEST_COL = "Robosuite Train", "Robosuite Test"
COUNT_COLS = ("n_train_cells", "n_test_cells")
EMB_COLUMNS = ["method", "variant", "suite", "task", "seed", "split", "score", "frame", "embodiment_id",
               "embodiment_name", "return", "path"]


def is_robosuite(suite: str) -> bool:
    return suite in ROBOSUITE_TASKS or suite.startswith("robosuite_")


def embodiment_scores(runs: Sequence[Run], scores: pd.DataFrame) -> pd.DataFrame:
    """Per score row (run, split, frame) of `scores` (scores.SCORE_COLUMNS), one row per embodiment of that
    split: its return_mean at that frame (EMB_COLUMNS). The frame is a complete one, so every embodiment of
    the split has a record there."""
    by_path = {str(r.path): r for r in runs}
    rows = []
    for s in scores.itertuples(index=False):
        run = by_path.get(s.path)
        if run is None:
            continue
        rec = run.records
        rec = rec[(rec["split"] == s.split) & (rec["frame"] == s.frame)].sort_values("embodiment_id")
        for e in rec.itertuples(index=False):
            rows.append((s.method, s.variant, s.suite, s.task, s.seed, s.split, s.score, int(s.frame),
                         int(e.embodiment_id), str(e.embodiment_name), float(e.return_mean), s.path))
    return pd.DataFrame(rows, columns=EMB_COLUMNS)


def task_name(suite: str) -> str:
    return ROBOSUITE_TASKS.get(suite, suite)


def _cell_key(suite: str, task: str, split: str, robot: str) -> Tuple:
    si = list(ROBOSUITE_TASKS).index(suite) if suite in ROBOSUITE_TASKS else len(ROBOSUITE_TASKS)
    ri = ROBOT_ORDER.index(robot) if robot in ROBOT_ORDER else len(ROBOT_ORDER)
    return (si, suite, task, ri, 0 if split == "train" else 1, robot)


def robosuite_table(emb: pd.DataFrame, backbone: str = ROBOSUITE_BACKBONE,
                    warn: Optional[List[str]] = None) -> Tuple[pd.DataFrame, pd.DataFrame]:
    """(wide, long) Robosuite table of the arms of `backbone` on robosuite suites (module doc).

    wide: index (method, variant) in the paper's order; a column per (task, robot) cell ("Door Panda"),
    then Robosuite Train, Robosuite Test, n_train_cells, n_test_cells.
    long: method, variant, suite, task, split, embodiment_name, column, mean, std, n_seeds, seeds.
    """
    warn = [] if warn is None else warn
    if emb.empty:
        return pd.DataFrame(), pd.DataFrame()
    keep = [arm_backbone((m, v)) == backbone and is_robosuite(s)
            for m, v, s in zip(emb["method"], emb["variant"], emb["suite"])]
    df = emb[keep]
    if df.empty:
        return pd.DataFrame(), pd.DataFrame()
    long = (df.groupby(["method", "variant", "suite", "task", "split", "embodiment_name"], sort=True)
            .agg(mean=("return", "mean"), std=("return", std0), n_seeds=("seed", "nunique"),
                 seeds=("seed", lambda x: ",".join(str(v) for v in sorted(set(x)))))
            .reset_index())
    cells = sorted({(r.suite, r.task, r.split, r.embodiment_name) for r in long.itertuples()},
                   key=lambda c: _cell_key(*c))
    suite_tasks: Dict[str, set] = {}
    robot_splits: Dict[Tuple[str, str, str], set] = {}
    for s, t, sp, robot in cells:
        suite_tasks.setdefault(s, set()).add(t)
        robot_splits.setdefault((s, t, robot), set()).add(sp)

    def label(s: str, t: str, sp: str, robot: str) -> str:
        name = task_name(s) if len(suite_tasks[s]) == 1 else f"{task_name(s)}/{t}"
        out = f"{name} {robot}"
        return out if len(robot_splits[(s, t, robot)]) == 1 else f"{out} ({sp})"

    columns = {c: label(*c) for c in cells}
    long.insert(6, "column", [columns[(r.suite, r.task, r.split, r.embodiment_name)] for r in long.itertuples()])
    arms = sort_arms(zip(long["method"], long["variant"]))
    wide = pd.DataFrame(index=pd.MultiIndex.from_tuples(arms, names=["method", "variant"]),
                        columns=[columns[c] for c in cells], dtype=float)
    for r in long.itertuples():
        wide.loc[(r.method, r.variant), r.column] = r.mean
    train_cols = [columns[c] for c in cells if c[2] == "train"]
    test_cols = [columns[c] for c in cells if c[2] != "train"]
    wide[TRAIN_COL] = wide[train_cols].mean(axis=1, skipna=True) if train_cols else np.nan
    wide[TEST_COL] = wide[test_cols].mean(axis=1, skipna=True) if test_cols else np.nan
    wide[COUNT_COLS[0]] = wide[train_cols].notna().sum(axis=1).astype(int) if train_cols else 0
    wide[COUNT_COLS[1]] = wide[test_cols].notna().sum(axis=1).astype(int) if test_cols else 0
    for arm in arms:
        lacking = [c for c in train_cols + test_cols if not np.isfinite(wide.loc[arm, c])]
        if lacking:
            warn.append(f"robosuite table: {arm_label(arm)} has no runs for {lacking}; its {TRAIN_COL} / "
                        f"{TEST_COL} means are over the cells it has, not comparable with the other rows")
    return wide, long


def robosuite_markdown(wide: pd.DataFrame, score_name: str) -> str:
    """The table as a Markdown section for report.md and tables/robosuite_drq.md."""
    from .tables import arm_markdown
    cells = [c for c in wide.columns if c not in COUNT_COLS]
    head = (f"## Robosuite, DrQ: {score_name} return per task and robot arm (mean over seeds, raw returns)\n\n"
            f"The layout of the paper's table_app_robosuite; {TRAIN_COL} = mean of the training-arm cells "
            f"(Panda, IIWA, Kinova3; 9 cells in the paper's three tasks), {TEST_COL} = mean of the unseen-arm "
            f"cells (Jaco; 3 in the paper), as in table_robosuite_isaacgym.\n\n")
    return head + arm_markdown(wide, bold_max=cells, digits={c: 0 for c in COUNT_COLS})

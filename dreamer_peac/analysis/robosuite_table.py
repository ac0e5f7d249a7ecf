"""The paper's Robosuite tables for the DrQ arms: one cell per (task, robot arm), and the Train / Test means.

The paper's detailed table (`table_app_robosuite` in /work/shared/paper/peac-neurips2024.tex) has a column
per task (Door, Lift, TwoArmPegInHole, "PegInHole" here) and robot arm (Panda, IIWA, Kinova3 trained on;
Jaco unseen); its summary (`table_robosuite_isaacgym`) has "Robosuite Train", the mean of the 9 training-arm
cells, and "Robosuite Test", the mean of the 3 Jaco cells. Both hold raw cumulative rewards (no expert
normalisation). The paper's Jaco numbers come from fine-tuning the pre-trained snapshot on Jaco alone
("we also directly fine-tune our pre-trained models in one unseen embodiment: Jaco", appendix Robosuite).
Two rules give a Jaco number here, and the table keeps both, each in its own, named columns:

    fine-tuned  a transfer run (runs.py): the snapshot fine-tuned on Jaco alone, with the same budget
                (`protocol` unseen=finetune, the default on the Robosuite suites), evaluated on Jaco.
                The paper's rule: "<Task> Jaco (fine-tuned)" cells, "Robosuite Test (Jaco, fine-tuned)".
    zero-shot   the run fine-tuned on Panda, IIWA and Kinova3, evaluated on Jaco, which it never trained
                on: "<Task> Jaco (zero-shot)" cells, "Robosuite Test (Jaco, zero-shot)".

For every DrQ arm (method, variant `drq/...`) and robosuite suite:

    cell (arm, task, robot, rule) = mean over seeds of the run's return on that robot at the run's scored
                               frame: its "last" frame, or with --best its group's best frame (scores.py;
                               for a transfer run the best frame is chosen on the seed-mean return of the arm
                               it fine-tuned on, Jaco, which plays the training arms' part there)
    Robosuite Train (arm)    = mean of the arm's training-robot cells
    Robosuite Test (Jaco, fine-tuned) (arm) = mean of its fine-tuned unseen-robot cells
    Robosuite Test (Jaco, zero-shot)  (arm) = mean of its zero-shot cells

An arm without every cell another arm has gets a warning: its means are over the cells it has
(n_train_cells / n_test_cells / n_zero_shot_cells say how many). Rows follow layout.BACKBONE_LAYOUTS["drq"]
(ICM, RND, LBS, PEAC, then plain DrQ); the Dreamer's (and any other backbone's) runs on the same suites are
not in it.
"""
from __future__ import annotations

from dataclasses import replace
from typing import Dict, List, Optional, Sequence, Tuple

import numpy as np
import pandas as pd

from .layout import ROBOSUITE_BACKBONE, arm_backbone, arm_label, sort_arms
from .runs import Run
from .scores import best_scores, final_scores, std0

# suite -> the paper's task name, in the paper's column order
ROBOSUITE_TASKS: Dict[str, str] = {"robosuite_door": "Door", "robosuite_lift": "Lift",
                                   "robosuite_peg_in_hole": "PegInHole"}
ROBOT_ORDER = ("Panda", "IIWA", "Kinova3", "Jaco")
TRAIN_RULE, FINETUNED_RULE, ZERO_SHOT_RULE = "train", "fine-tuned", "zero-shot"
RULE_ORDER = (TRAIN_RULE, FINETUNED_RULE, ZERO_SHOT_RULE)
# what made each number, for the long table and the Markdown header
RULE_TEXT = {
    TRAIN_RULE: "the run fine-tuned on the training arms (Panda, IIWA, Kinova3), evaluated on this arm",
    FINETUNED_RULE: "the snapshot fine-tuned on this unseen arm alone (the same snapshot and budget), evaluated "
                    "on it: the paper's rule",
    ZERO_SHOT_RULE: "the run fine-tuned on the training arms, evaluated zero-shot on this unseen arm",
}
TRAIN_COL = "Robosuite Train"
TEST_COL = "Robosuite Test (Jaco, fine-tuned)"
ZERO_SHOT_COL = "Robosuite Test (Jaco, zero-shot)"
COUNT_COLS = ("n_train_cells", "n_test_cells", "n_zero_shot_cells")
EMB_COLUMNS = ["method", "variant", "suite", "task", "seed", "split", "rule", "score", "frame", "embodiment_id",
               "embodiment_name", "return", "path"]


def is_robosuite(suite: str) -> bool:
    return suite in ROBOSUITE_TASKS or suite.startswith("robosuite_")


def embodiment_scores(runs: Sequence[Run], scores: pd.DataFrame) -> pd.DataFrame:
    """Per score row (run, split, frame) of `scores` (scores.SCORE_COLUMNS), one row per embodiment of that
    split: its return_mean at that frame (EMB_COLUMNS; rule "train" for the training split, "zero-shot" for
    the unseen one). The frame is a complete one, so every embodiment of the split has a record there."""
    by_path = {str(r.path): r for r in runs}
    rows = []
    for s in scores.itertuples(index=False):
        run = by_path.get(s.path)
        if run is None:
            continue
        rec = run.records
        rec = rec[(rec["split"] == s.split) & (rec["frame"] == s.frame)].sort_values("embodiment_id")
        rule = TRAIN_RULE if s.split == "train" else ZERO_SHOT_RULE
        for e in rec.itertuples(index=False):
            rows.append((s.method, s.variant, s.suite, s.task, s.seed, s.split, rule, s.score, int(s.frame),
                         int(e.embodiment_id), str(e.embodiment_name), float(e.return_mean), s.path))
    return pd.DataFrame(rows, columns=EMB_COLUMNS)


def transfer_scores(runs: Sequence[Run], use_best: bool = False, warn: Optional[List[str]] = None) -> pd.DataFrame:
    """EMB_COLUMNS rows (rule "fine-tuned") of transfer runs (runs.py: fine-tuned on unseen embodiments):
    the return on each embodiment it fine-tuned on, at its last complete frame of those embodiments, or with
    use_best at its group's best frame chosen on their seed-mean return (the best rule of scores.py with
    them in the training split's part). Records of the other embodiments it was evaluated on are not used."""
    views, originals = [], {}
    for run in runs:
        rec = run.records[run.records["embodiment_id"].isin(run.finetuned_ids)]
        if rec.empty:
            if warn is not None:
                warn.append(f"{run.path}: fine-tuned on {run.finetuned_on} but never evaluated there; not in the "
                            f"Robosuite table")
            continue
        views.append(replace(run, records=rec.assign(split="train")))
        originals[str(run.path)] = rec
    if not views:
        return pd.DataFrame(columns=EMB_COLUMNS)
    scores = best_scores(views, warn)[0] if use_best else final_scores(views, warn)
    rows = []
    for s in scores[scores["split"] == "train"].itertuples(index=False):
        rec = originals[s.path]
        for e in rec[rec["frame"] == s.frame].sort_values("embodiment_id").itertuples(index=False):
            rows.append((s.method, s.variant, s.suite, s.task, s.seed, str(e.split), FINETUNED_RULE, s.score,
                         int(s.frame), int(e.embodiment_id), str(e.embodiment_name), float(e.return_mean), s.path))
    return pd.DataFrame(rows, columns=EMB_COLUMNS)


def task_name(suite: str) -> str:
    return ROBOSUITE_TASKS.get(suite, suite)


def _cell_key(suite: str, task: str, rule: str, robot: str, split: str) -> Tuple:
    si = list(ROBOSUITE_TASKS).index(suite) if suite in ROBOSUITE_TASKS else len(ROBOSUITE_TASKS)
    ri = ROBOT_ORDER.index(robot) if robot in ROBOT_ORDER else len(ROBOT_ORDER)
    return (si, suite, task, 0 if split == "train" else 1, ri, robot, RULE_ORDER.index(rule))


def robosuite_table(emb: pd.DataFrame, backbone: str = ROBOSUITE_BACKBONE,
                    warn: Optional[List[str]] = None) -> Tuple[pd.DataFrame, pd.DataFrame]:
    """(wide, long) Robosuite table of the arms of `backbone` on robosuite suites (module doc).

    emb: EMB_COLUMNS rows of the ordinary runs (embodiment_scores) and of the transfer runs (transfer_scores).
    wide: index (method, variant) in the paper's order; a column per (task, robot, rule) cell ("Door Panda",
    "Door Jaco (fine-tuned)", "Door Jaco (zero-shot)"), then Robosuite Train, Robosuite Test (Jaco,
    fine-tuned), Robosuite Test (Jaco, zero-shot) and the cell counts.
    long: method, variant, suite, task, split, rule, embodiment_name, column, mean, std, n_seeds, seeds,
    how (RULE_TEXT).
    """
    warn = [] if warn is None else warn
    if emb.empty:
        return pd.DataFrame(), pd.DataFrame()
    keep = [arm_backbone((m, v)) == backbone and is_robosuite(s)
            for m, v, s in zip(emb["method"], emb["variant"], emb["suite"])]
    df = emb[keep]
    if df.empty:
        return pd.DataFrame(), pd.DataFrame()
    long = (df.groupby(["method", "variant", "suite", "task", "split", "rule", "embodiment_name"], sort=True)
            .agg(mean=("return", "mean"), std=("return", std0), n_seeds=("seed", "nunique"),
                 seeds=("seed", lambda x: ",".join(str(v) for v in sorted(set(x)))))
            .reset_index())
    cells = sorted({(r.suite, r.task, r.rule, r.embodiment_name, r.split) for r in long.itertuples()},
                   key=lambda c: _cell_key(*c))
    suite_tasks: Dict[str, set] = {}
    for s, t, *_ in cells:
        suite_tasks.setdefault(s, set()).add(t)

    def label(s: str, t: str, rule: str, robot: str, split: str) -> str:
        name = task_name(s) if len(suite_tasks[s]) == 1 else f"{task_name(s)}/{t}"
        return f"{name} {robot}" + ("" if rule == TRAIN_RULE else f" ({rule})")

    columns = {c: label(*c) for c in cells}
    long.insert(7, "column", [columns[(r.suite, r.task, r.rule, r.embodiment_name, r.split)]
                              for r in long.itertuples()])
    long["how"] = [RULE_TEXT[r] for r in long["rule"]]
    arms = sort_arms(zip(long["method"], long["variant"]))
    wide = pd.DataFrame(index=pd.MultiIndex.from_tuples(arms, names=["method", "variant"]),
                        columns=[columns[c] for c in cells], dtype=float)
    for r in long.itertuples():
        wide.loc[(r.method, r.variant), r.column] = r.mean
    groups = {TRAIN_COL: [columns[c] for c in cells if c[2] == TRAIN_RULE and c[4] == "train"],
              TEST_COL: [columns[c] for c in cells if c[2] == FINETUNED_RULE and c[4] == "unseen"],
              ZERO_SHOT_COL: [columns[c] for c in cells if c[2] == ZERO_SHOT_RULE]}
    for col, cols in groups.items():
        wide[col] = wide[cols].mean(axis=1, skipna=True) if cols else np.nan
    for count, cols in zip(COUNT_COLS, groups.values()):
        wide[count] = wide[cols].notna().sum(axis=1).astype(int) if cols else 0
    all_cells = [columns[c] for c in cells]
    for arm in arms:
        lacking = [c for c in all_cells if not np.isfinite(wide.loc[arm, c])]
        if lacking:
            warn.append(f"robosuite table: {arm_label(arm)} has no runs for {lacking}; its {', '.join(groups)} "
                        f"means are over the cells it has, not comparable with the other rows")
    if not groups[TEST_COL]:
        warn.append(f"robosuite table: no run fine-tuned on Jaco alone (`protocol` unseen=finetune, the default "
                    f"on the Robosuite suites), so {TEST_COL}, the paper's Test column, is empty; {ZERO_SHOT_COL} "
                    f"is the zero-shot evaluation of the runs fine-tuned on the training arms")
    return wide, long


def robosuite_markdown(wide: pd.DataFrame, score_name: str) -> str:
    """The table as a Markdown section for report.md and tables/robosuite_drq.md."""
    from .tables import arm_markdown
    cells = [c for c in wide.columns if c not in COUNT_COLS]
    head = (f"## Robosuite, DrQ: {score_name} return per task and robot arm (mean over seeds, raw returns)\n\n"
            f"The layout of the paper's table_app_robosuite, as table_robosuite_isaacgym sums it up. Which rule "
            f"made each number:\n\n"
            f"- `<Task> <arm>` (Panda, IIWA, Kinova3) and {TRAIN_COL} (their mean; 9 cells in the paper's three "
            f"tasks): {RULE_TEXT[TRAIN_RULE]}.\n"
            f"- `<Task> Jaco (fine-tuned)` and {TEST_COL} (their mean; 3 in the paper): "
            f"{RULE_TEXT[FINETUNED_RULE]} (`protocol` unseen=finetune).\n"
            f"- `<Task> Jaco (zero-shot)` and {ZERO_SHOT_COL}: {RULE_TEXT[ZERO_SHOT_RULE]}; not the paper's "
            f"Test column.\n\n")
    return head + arm_markdown(wide, bold_max=cells, digits={c: 0 for c in COUNT_COLS})

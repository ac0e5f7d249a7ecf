"""dreamer-peac report on DrQ Robosuite runs: the paper's Robosuite table (task x robot arm, Train / Test)."""
import json
from pathlib import Path

import pandas as pd
import pytest
import yaml

from dreamer_peac.analysis import layout as L
from dreamer_peac.analysis import report as R

ROBOTS = (("Panda", "train"), ("IIWA", "train"), ("Kinova3", "train"), ("Jaco", "unseen"))
OFFSET = {"Panda": 0.0, "IIWA": 10.0, "Kinova3": 20.0, "Jaco": 30.0}
BASE = {("peac", "robosuite_door"): 200.0, ("peac", "robosuite_lift"): 100.0,
        ("icm", "robosuite_door"): 150.0, ("icm", "robosuite_lift"): 80.0}
TASK = {"robosuite_door": "door", "robosuite_lift": "lift", "robosuite_peg_in_hole": "peg_in_hole"}
SEEDS = (0, 1)


def write_run(root, name, records, config=None):
    d = Path(root) / name
    d.mkdir(parents=True)
    if config is not None:
        (d / "config.yaml").write_text(yaml.safe_dump(config))
    with open(d / "eval.jsonl", "w") as f:
        for r in records:
            f.write(json.dumps(r) + "\n")
    return d


def robosuite_run(root, name, method, suite, seed, value, backbone="drq", config_backbone=True,
                  record_backbone=True):
    """value(robot, frame) -> the return on that robot at that frame; frames 10000 and 20000."""
    ident = dict(method=method, suite=suite, task=TASK[suite], seed=seed, phase="finetune")
    if record_backbone:
        ident["backbone"] = backbone
    records = [dict(frame=f, embodiment_id=i, embodiment_name=robot, split=split, return_mean=value(robot, f),
                    return_std=0.0, episodes=2, returns=[value(robot, f)] * 2, **ident)
               for f in (10000, 20000) for i, (robot, split) in enumerate(ROBOTS)]
    cfg = {"phase": "finetune", "seed": seed, "method": {"name": method}, "protocol": {"variant": "official"},
           "env": {"suite": suite, "task": TASK[suite]}}
    if config_backbone:
        cfg["backbone"] = backbone
    return write_run(root, name, records, cfg)


def drq_value(method, suite, seed):
    """Final frame: base + robot offset + 5 seed. Frame 10000: half of base + offset, except PEAC on Door,
    which peaks there (300 + offset + seed), for --best."""
    base = BASE[(method, suite)]

    def value(robot, frame):
        if frame == 20000:
            return base + OFFSET[robot] + 5.0 * seed
        if (method, suite) == ("peac", "robosuite_door"):
            return 300.0 + OFFSET[robot] + seed
        return base / 2 + OFFSET[robot]
    return value


@pytest.fixture()
def runs(tmp_path):
    root = tmp_path / "runs"
    for method in ("peac", "icm"):
        for suite in ("robosuite_door", "robosuite_lift"):
            for seed in SEEDS:
                robosuite_run(root, f"finetune-drq-{method}-{suite}-s{seed}", method, suite, seed,
                              drq_value(method, suite, seed))
    # the Dreamer's PEAC on the same suite and seeds: far higher returns, and it must stay out of the DrQ rows
    for seed in SEEDS:
        robosuite_run(root, f"finetune-peac-robosuite_door-s{seed}", "peac", "robosuite_door", seed,
                      lambda robot, frame: 1000.0 + OFFSET[robot], backbone="dreamer")
    return root


# the hand-computed cells: mean over the two seeds (0 and 5 added) of base + offset at the final frame
FINAL = {
    ("peac", "Door"): (202.5, 212.5, 222.5, 232.5), ("peac", "Lift"): (102.5, 112.5, 122.5, 132.5),
    ("icm", "Door"): (152.5, 162.5, 172.5, 182.5), ("icm", "Lift"): (82.5, 92.5, 102.5, 112.5),
}
# Train: mean of the 6 Panda / IIWA / Kinova3 cells; Test: mean of the 2 Jaco cells
FINAL_TRAIN_TEST = {"peac": (975.0 / 6, (232.5 + 132.5) / 2), "icm": (765.0 / 6, (182.5 + 112.5) / 2)}
COLUMNS = ["Door Panda", "Door IIWA", "Door Kinova3", "Door Jaco", "Lift Panda", "Lift IIWA", "Lift Kinova3",
           "Lift Jaco", "Robosuite Train", "Robosuite Test", "n_train_cells", "n_test_cells"]


def md_rows(text):
    lines = [line for line in text.splitlines() if line.startswith("| ")]
    return [line.split(" | ")[0].lstrip("| ") for line in lines][1:]


def test_robosuite_table_cells_order_and_means(runs, tmp_path):
    out = tmp_path / "out"
    logs = []
    summary = R.run_report(runs, out, reps=50, log=logs.append)
    assert summary["runs_used"] == 10 and summary["skipped"] == []
    assert summary["variants"] == ["drq/official", "official"]
    wide = pd.read_csv(out / "tables" / "robosuite_drq.csv", index_col=["method", "variant"])
    assert list(wide.columns) == COLUMNS
    assert list(wide.index) == [("icm", "drq/official"), ("peac", "drq/official")]     # ICM before PEAC
    for method in ("peac", "icm"):
        for task in ("Door", "Lift"):
            got = [wide.loc[(method, "drq/official"), f"{task} {robot}"] for robot, _ in ROBOTS]
            assert got == pytest.approx(FINAL[(method, task)]), (method, task)
        train, test = FINAL_TRAIN_TEST[method]
        assert wide.loc[(method, "drq/official"), "Robosuite Train"] == pytest.approx(train)
        assert wide.loc[(method, "drq/official"), "Robosuite Test"] == pytest.approx(test)
        assert wide.loc[(method, "drq/official"), "n_train_cells"] == 6
        assert wide.loc[(method, "drq/official"), "n_test_cells"] == 2
    assert wide.loc[("peac", "drq/official"), "Robosuite Train"] == pytest.approx(162.5)
    assert wide.loc[("icm", "drq/official"), "Robosuite Test"] == pytest.approx(147.5)

    long = pd.read_csv(out / "tables" / "robosuite_drq_long.csv")
    jaco = long[(long.method == "peac") & (long.column == "Door Jaco")].iloc[0]
    assert jaco["split"] == "unseen" and jaco["n_seeds"] == 2 and jaco["std"] == pytest.approx(2.5)
    assert set(long["variant"]) == {"drq/official"}                 # no Dreamer row in the Robosuite table

    # the Dreamer's PEAC runs have their own row in the per-task tables, not pooled with DrQ's PEAC
    per_task = pd.read_csv(out / "tables" / "per_task_train.csv", index_col=["method", "variant"])
    assert list(per_task.index) == [("peac", "official"), ("icm", "drq/official"), ("peac", "drq/official")]
    assert per_task.loc[("peac", "official"), "robosuite_door/door"] == pytest.approx(1010.0)
    assert per_task.loc[("peac", "drq/official"), "robosuite_door/door"] == pytest.approx(212.5)

    md = (out / "tables" / "robosuite_drq.md").read_text()
    assert md_rows(md) == ["**DRQ: Robosuite**", "ICM", "PEAC"]
    assert "| PEAC | drq/official | **202.5** | **212.5** |" in md and "| ICM | drq/official | 152.5 |" in md
    assert "raw returns" in md
    report_md = (out / "report.md").read_text()
    assert "## Robosuite, DrQ: last return per task and robot arm" in report_md
    assert str(out / "tables" / "robosuite_drq.md") in summary["written"]


def test_robosuite_table_at_the_best_frame(runs, tmp_path):
    out = tmp_path / "out"
    R.run_report(runs, out, use_best=True, reps=50, log=lambda s: None)
    best = pd.read_csv(out / "best" / "tables" / "robosuite_drq.csv", index_col=["method", "variant"])
    # PEAC on Door: the seed-mean training return peaks at 10000 (310.5 > 212.5); Jaco is read at that frame
    door = [best.loc[("peac", "drq/official"), f"Door {robot}"] for robot, _ in ROBOTS]
    assert door == pytest.approx((300.5, 310.5, 320.5, 330.5))
    lift = [best.loc[("peac", "drq/official"), f"Lift {robot}"] for robot, _ in ROBOTS]
    assert lift == pytest.approx(FINAL[("peac", "Lift")])
    assert best.loc[("peac", "drq/official"), "Robosuite Train"] == pytest.approx(1269.0 / 6)
    assert best.loc[("peac", "drq/official"), "Robosuite Test"] == pytest.approx((330.5 + 132.5) / 2)
    assert best.loc[("icm", "drq/official"), "Robosuite Train"] == pytest.approx(765.0 / 6)
    # the last-frame table is unchanged beside it
    last = pd.read_csv(out / "tables" / "robosuite_drq.csv", index_col=["method", "variant"])
    assert last.loc[("peac", "drq/official"), "Door Panda"] == pytest.approx(202.5)
    assert "## Robosuite, DrQ: best return" in (out / "report.md").read_text()


def test_drq_rows_follow_the_papers_robosuite_order(tmp_path):
    root = tmp_path / "runs"
    methods = ["drq", "peac", "lbs", "rnd", "icm"]                  # written in reverse of the paper's order
    for i, method in enumerate(methods):
        for suite in ("robosuite_door", "robosuite_lift", "robosuite_peg_in_hole"):
            if method == "drq" and suite != "robosuite_door":
                continue                                              # plain DrQ only on Door: warned about
            robosuite_run(root, f"r{i}-{suite}", method, suite, 0, lambda robot, frame, i=i: 10.0 * i + OFFSET[robot])
    out = tmp_path / "out"
    summary = R.run_report(root, out, reps=50, log=lambda s: None)
    wide = pd.read_csv(out / "tables" / "robosuite_drq.csv", index_col=["method", "variant"])
    assert [m for m, _ in wide.index] == ["icm", "rnd", "lbs", "peac", "drq"]
    assert list(wide.columns[:12]) == [f"{t} {r}" for t in ("Door", "Lift", "PegInHole") for r, _ in ROBOTS]
    assert wide.loc[("icm", "drq/official"), "n_train_cells"] == 9 and wide.loc[("icm", "drq/official"), "n_test_cells"] == 3
    # icm (i=4): every train cell 40 + offset of Panda / IIWA / Kinova3 -> 50; Jaco 70
    assert wide.loc[("icm", "drq/official"), "Robosuite Train"] == pytest.approx(50.0)
    assert wide.loc[("icm", "drq/official"), "Robosuite Test"] == pytest.approx(70.0)
    assert wide.loc[("drq", "drq/official"), "n_train_cells"] == 3
    assert any("robosuite table: DrQ [drq/official] has no runs for" in w for w in summary["warnings"])
    md = (out / "tables" / "robosuite_drq.md").read_text()
    assert md_rows(md) == ["**DRQ: Robosuite**", "ICM", "RND", "LBS", "PEAC", "**DRQ: Other**", "DrQ"]


def test_layout_of_the_drq_backbone():
    assert L.display_name("drq") == "DrQ"
    assert L.arm_group(("peac", "drq/official")) == "DRQ: Robosuite"
    assert L.arm_group(("drq", "drq/official")) == "DRQ: Other"
    arms = [("drq", "drq/official"), ("peac", "drq/official"), ("peac", "ddpg/official"), ("icm", "drq/official"),
            ("peac", "official"), ("lbs", "drq/official"), ("rnd", "drq/official")]
    assert L.sort_arms(arms) == [("peac", "official"), ("peac", "ddpg/official"), ("icm", "drq/official"),
                                 ("rnd", "drq/official"), ("lbs", "drq/official"), ("peac", "drq/official"),
                                 ("drq", "drq/official")]


def test_backbone_is_read_from_the_records(tmp_path):
    root = tmp_path / "runs"
    # no backbone key in config.yaml: the records' backbone field says drq
    robosuite_run(root, "a", "peac", "robosuite_door", 0, drq_value("peac", "robosuite_door", 0),
                  config_backbone=False)
    d = robosuite_run(root, "b", "peac", "robosuite_door", 1, drq_value("peac", "robosuite_door", 1),
                      config_backbone=False)
    lines = (d / "eval.jsonl").read_text().splitlines()
    lines[0] = json.dumps(dict(json.loads(lines[0]), backbone="dreamer"))
    (d / "eval.jsonl").write_text("\n".join(lines) + "\n")
    loaded = R.load_runs(root)
    assert [r.variant for r in loaded.runs] == ["drq/official"]
    assert [s["path"] for s in loaded.skipped] == [str(d)] and "mixes backbones" in loaded.skipped[0]["reason"]


def test_no_drq_runs_no_robosuite_table(tmp_path):
    root = tmp_path / "runs"
    robosuite_run(root, "dreamer", "peac", "robosuite_door", 0, lambda robot, frame: 5.0, backbone="dreamer")
    out = tmp_path / "out"
    R.run_report(root, out, reps=50, log=lambda s: None)
    assert not (out / "tables" / "robosuite_drq.csv").exists()
    assert "Robosuite, DrQ" not in (out / "report.md").read_text()

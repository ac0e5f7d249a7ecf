"""dreamer-peac report on DrQ Robosuite runs: the paper's Robosuite table (task x robot arm, Train / Test), with
the Jaco cells of the runs fine-tuned on Jaco alone (the paper's Test) and of the zero-shot evaluation of the
runs fine-tuned on the three arms in columns of their own."""
import json
from pathlib import Path

import numpy as np
import pytest

# the analysis extra (pandas, rliable) is optional on a bare GPU node (setup.sh --offline): skip there
pd = pytest.importorskip("pandas")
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
                  record_backbone=True, on_jaco=False):
    """value(robot, frame) -> the return on that robot at that frame; frames 10000 and 20000. on_jaco: a run
    fine-tuned on Jaco alone (env.embodiments=unseen, as `protocol` writes it), evaluated on Jaco only."""
    ident = dict(method=method, suite=suite, task=TASK[suite], seed=seed, phase="finetune")
    if record_backbone:
        ident["backbone"] = backbone
    records = [dict(frame=f, embodiment_id=i, embodiment_name=robot, split=split, return_mean=value(robot, f),
                    return_std=0.0, episodes=2, returns=[value(robot, f)] * 2, **ident)
               for f in (10000, 20000) for i, (robot, split) in enumerate(ROBOTS) if not on_jaco or robot == "Jaco"]
    cfg = {"phase": "finetune", "seed": seed, "method": {"name": method}, "protocol": {"variant": "official"},
           "env": {"suite": suite, "task": TASK[suite]}}
    if on_jaco:
        cfg["env"].update(embodiments="unseen", eval_embodiments="unseen")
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


def jaco_value(method, suite, seed):
    """The run fine-tuned on Jaco alone: base + 60 + 5 seed at the final frame; at frame 10000 half of base + 60,
    except PEAC on Door, which peaks there (400 + seed), for --best (chosen on its own Jaco curve)."""
    base = BASE[(method, suite)]

    def value(robot, frame):
        assert robot == "Jaco"
        if frame == 20000:
            return base + 60.0 + 5.0 * seed
        if (method, suite) == ("peac", "robosuite_door"):
            return 400.0 + seed
        return base / 2 + 60.0
    return value


@pytest.fixture()
def runs(tmp_path):
    root = tmp_path / "runs"
    for method in ("peac", "icm"):
        for suite in ("robosuite_door", "robosuite_lift"):
            for seed in SEEDS:
                robosuite_run(root, f"finetune-drq-{method}-{suite}-s{seed}", method, suite, seed,
                              drq_value(method, suite, seed))
                robosuite_run(root, f"finetune-drq-{method}-{suite}-s{seed}-on-jaco", method, suite, seed,
                              jaco_value(method, suite, seed), on_jaco=True)
    # the Dreamer's PEAC on the same suite and seeds: far higher returns, and it must stay out of the DrQ rows
    for seed in SEEDS:
        robosuite_run(root, f"finetune-peac-robosuite_door-s{seed}", "peac", "robosuite_door", seed,
                      lambda robot, frame: 1000.0 + OFFSET[robot], backbone="dreamer")
    # and one Dreamer run fine-tuned on Jaco alone: no table of the Dreamer has such a column
    robosuite_run(root, "finetune-peac-robosuite_door-s0-on-jaco", "peac", "robosuite_door", 0,
                  lambda robot, frame: 2000.0, backbone="dreamer", on_jaco=True)
    return root


# the hand-computed cells: mean over the two seeds (0 and 5 added) of base + offset at the final frame
# (Panda, IIWA, Kinova3, then Jaco zero-shot), and of base + 60 for Jaco fine-tuned
FINAL = {
    ("peac", "Door"): (202.5, 212.5, 222.5, 232.5), ("peac", "Lift"): (102.5, 112.5, 122.5, 132.5),
    ("icm", "Door"): (152.5, 162.5, 172.5, 182.5), ("icm", "Lift"): (82.5, 92.5, 102.5, 112.5),
}
FINAL_JACO = {("peac", "Door"): 262.5, ("peac", "Lift"): 162.5, ("icm", "Door"): 212.5, ("icm", "Lift"): 142.5}
# Train: mean of the 6 Panda / IIWA / Kinova3 cells; Test fine-tuned / zero-shot: means of the 2 Jaco cells
FINAL_TRAIN_TEST = {"peac": (975.0 / 6, (262.5 + 162.5) / 2, (232.5 + 132.5) / 2),
                    "icm": (765.0 / 6, (212.5 + 142.5) / 2, (182.5 + 112.5) / 2)}
TEST_FT, TEST_ZS = "Robosuite Test (Jaco, fine-tuned)", "Robosuite Test (Jaco, zero-shot)"
COLUMNS = ["Door Panda", "Door IIWA", "Door Kinova3", "Door Jaco (fine-tuned)", "Door Jaco (zero-shot)",
           "Lift Panda", "Lift IIWA", "Lift Kinova3", "Lift Jaco (fine-tuned)", "Lift Jaco (zero-shot)",
           "Robosuite Train", TEST_FT, TEST_ZS, "n_train_cells", "n_test_cells", "n_zero_shot_cells"]
TRAIN_ROBOTS = ROBOTS[:3]


def md_rows(text):
    lines = [line for line in text.splitlines() if line.startswith("| ")]
    return [line.split(" | ")[0].lstrip("| ") for line in lines][1:]


def test_robosuite_table_cells_order_and_means(runs, tmp_path):
    out = tmp_path / "out"
    logs = []
    summary = R.run_report(runs, out, reps=50, log=logs.append)
    assert summary["runs_used"] == 10 and summary["skipped"] == []
    assert summary["transfer_runs_used"] == 8                       # the DrQ runs fine-tuned on Jaco alone
    assert summary["variants"] == ["drq/official", "official"]
    wide = pd.read_csv(out / "tables" / "robosuite_drq.csv", index_col=["method", "variant"])
    assert list(wide.columns) == COLUMNS
    assert list(wide.index) == [("icm", "drq/official"), ("peac", "drq/official")]     # ICM before PEAC
    for method in ("peac", "icm"):
        for task in ("Door", "Lift"):
            got = [wide.loc[(method, "drq/official"), f"{task} {robot}"] for robot, _ in TRAIN_ROBOTS]
            got.append(wide.loc[(method, "drq/official"), f"{task} Jaco (zero-shot)"])
            assert got == pytest.approx(FINAL[(method, task)]), (method, task)
            assert wide.loc[(method, "drq/official"), f"{task} Jaco (fine-tuned)"] == pytest.approx(
                FINAL_JACO[(method, task)])
        train, test, zero_shot = FINAL_TRAIN_TEST[method]
        assert wide.loc[(method, "drq/official"), "Robosuite Train"] == pytest.approx(train)
        assert wide.loc[(method, "drq/official"), TEST_FT] == pytest.approx(test)
        assert wide.loc[(method, "drq/official"), TEST_ZS] == pytest.approx(zero_shot)
        assert wide.loc[(method, "drq/official"), "n_train_cells"] == 6
        assert wide.loc[(method, "drq/official"), "n_test_cells"] == 2
        assert wide.loc[(method, "drq/official"), "n_zero_shot_cells"] == 2
    assert wide.loc[("peac", "drq/official"), "Robosuite Train"] == pytest.approx(162.5)
    assert wide.loc[("icm", "drq/official"), TEST_ZS] == pytest.approx(147.5)
    assert wide.loc[("icm", "drq/official"), TEST_FT] == pytest.approx(177.5)

    long = pd.read_csv(out / "tables" / "robosuite_drq_long.csv")
    jaco = long[(long.method == "peac") & (long.column == "Door Jaco (zero-shot)")].iloc[0]
    assert jaco["split"] == "unseen" and jaco["n_seeds"] == 2 and jaco["std"] == pytest.approx(2.5)
    assert jaco["rule"] == "zero-shot" and "evaluated zero-shot" in jaco["how"]
    tuned = long[(long.method == "peac") & (long.column == "Door Jaco (fine-tuned)")].iloc[0]
    assert tuned["rule"] == "fine-tuned" and tuned["n_seeds"] == 2 and "alone" in tuned["how"]
    assert set(long["variant"]) == {"drq/official"}                 # no Dreamer row in the Robosuite table
    # the runs fine-tuned on Jaco stay out of the other tables: the unseen per-task table is the zero-shot one
    unseen = pd.read_csv(out / "tables" / "per_task_unseen.csv", index_col=["method", "variant"])
    assert unseen.loc[("peac", "drq/official"), "robosuite_door/door"] == pytest.approx(232.5)
    assert unseen.loc[("peac", "official"), "robosuite_door/door"] == pytest.approx(1030.0)
    assert any("in no table" in w and "-on-jaco" in w for w in summary["warnings"])   # the Dreamer's one

    # the Dreamer's PEAC runs have their own row in the per-task tables, not pooled with DrQ's PEAC
    per_task = pd.read_csv(out / "tables" / "per_task_train.csv", index_col=["method", "variant"])
    assert list(per_task.index) == [("peac", "official"), ("icm", "drq/official"), ("peac", "drq/official")]
    assert per_task.loc[("peac", "official"), "robosuite_door/door"] == pytest.approx(1010.0)
    assert per_task.loc[("peac", "drq/official"), "robosuite_door/door"] == pytest.approx(212.5)

    md = (out / "tables" / "robosuite_drq.md").read_text()
    assert md_rows(md) == ["**DRQ: Robosuite**", "ICM", "PEAC"]
    assert "| PEAC | drq/official | **202.5** | **212.5** |" in md and "| ICM | drq/official | 152.5 |" in md
    assert "raw returns" in md
    header = md.splitlines()[[i for i, line in enumerate(md.splitlines()) if line.startswith("| ")][0]]
    assert f"| {TEST_FT} | {TEST_ZS} |" in header and "| Door Jaco (fine-tuned) | Door Jaco (zero-shot) |" in header
    # the report says which rule made each number
    assert "fine-tuned on this unseen arm alone" in md and "the paper's rule" in md
    assert "evaluated zero-shot on this unseen arm; not the paper's Test column" in md
    report_md = (out / "report.md").read_text()
    assert "## Robosuite, DrQ: last return per task and robot arm" in report_md
    assert "8 fine-tuned on an unseen Robosuite arm (Jaco) alone" in report_md
    assert str(out / "tables" / "robosuite_drq.md") in summary["written"]


def test_robosuite_table_at_the_best_frame(runs, tmp_path):
    out = tmp_path / "out"
    R.run_report(runs, out, use_best=True, reps=50, log=lambda s: None)
    best = pd.read_csv(out / "best" / "tables" / "robosuite_drq.csv", index_col=["method", "variant"])
    # PEAC on Door: the seed-mean training return peaks at 10000 (310.5 > 212.5); zero-shot Jaco is read there
    zs = [best.loc[("peac", "drq/official"), c] for c in ("Door Panda", "Door IIWA", "Door Kinova3",
                                                          "Door Jaco (zero-shot)")]
    assert zs == pytest.approx((300.5, 310.5, 320.5, 330.5))
    lift = [best.loc[("peac", "drq/official"), c] for c in ("Lift Panda", "Lift IIWA", "Lift Kinova3",
                                                            "Lift Jaco (zero-shot)")]
    assert lift == pytest.approx(FINAL[("peac", "Lift")])
    # the runs fine-tuned on Jaco: their best frame is chosen on their own Jaco curve (400.5 at 10000 on Door)
    assert best.loc[("peac", "drq/official"), "Door Jaco (fine-tuned)"] == pytest.approx(400.5)
    assert best.loc[("peac", "drq/official"), "Lift Jaco (fine-tuned)"] == pytest.approx(162.5)
    assert best.loc[("peac", "drq/official"), "Robosuite Train"] == pytest.approx(1269.0 / 6)
    assert best.loc[("peac", "drq/official"), TEST_ZS] == pytest.approx((330.5 + 132.5) / 2)
    assert best.loc[("peac", "drq/official"), TEST_FT] == pytest.approx((400.5 + 162.5) / 2)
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
    assert list(wide.columns[:12]) == [f"{t} {r}" + (" (zero-shot)" if r == "Jaco" else "")
                                       for t in ("Door", "Lift", "PegInHole") for r, _ in ROBOTS]
    assert wide.loc[("icm", "drq/official"), "n_train_cells"] == 9
    assert wide.loc[("icm", "drq/official"), "n_zero_shot_cells"] == 3
    assert wide.loc[("icm", "drq/official"), "n_test_cells"] == 0
    # icm (i=4): every train cell 40 + offset of Panda / IIWA / Kinova3 -> 50; Jaco 70 zero-shot
    assert wide.loc[("icm", "drq/official"), "Robosuite Train"] == pytest.approx(50.0)
    assert wide.loc[("icm", "drq/official"), TEST_ZS] == pytest.approx(70.0)
    assert np.isnan(wide.loc[("icm", "drq/official"), TEST_FT])       # no run fine-tuned on Jaco: empty
    assert any(f"so {TEST_FT}, the paper's Test column, is empty" in w for w in summary["warnings"])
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

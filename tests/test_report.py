"""dreamer-peac report on synthetic run folders with known numbers."""
import json
from pathlib import Path

import numpy as np
import pytest

# the analysis extra (pandas, rliable) is optional on a bare GPU node (setup.sh --offline): skip there
pd = pytest.importorskip("pandas")
import yaml

from dreamer_peac.analysis import report as R
from dreamer_peac.analysis import scores as S

EXPERTS = {"experts": {"walker_mass": {"stand": 1000.0, "walk": {"return": 500.0, "source": "test"}},
                       "quadruped_mass": {"jump": 800.0}}}
SEEDS = (0, 1, 2, 3)
BASE = {("lbs", "stand"): 600.0, ("lbs", "walk"): 200.0, ("peac_lbs", "stand"): 800.0, ("peac_lbs", "walk"): 400.0,
        ("peac_lbs", "jump"): 700.0}


def final_train(method, task, seed):
    """Train embodiments 0 and 1 return base+10s and base+10s+20 at the final frame: mean base+10s+10."""
    return BASE[(method, task)] + 10.0 * seed + 10.0


def final_unseen(method, task, seed):
    return BASE[(method, task)] / 2 + seed


def write_run(root, name, records, config=None, raw_lines=()):
    d = Path(root) / name
    d.mkdir(parents=True)
    if config is not None:
        (d / "config.yaml").write_text(yaml.safe_dump(config))
    with open(d / "eval.jsonl", "w") as f:
        for r in records:
            f.write(json.dumps(r) + "\n")
        for line in raw_lines:
            f.write(line + "\n")
    return d


def rec(frame, eid, split, ret, **ident):
    return dict(frame=frame, embodiment_id=eid, embodiment_name=f"mass{eid}", split=split, return_mean=ret,
                return_std=0.0, episodes=5, returns=[ret] * 5, **ident)


def synthetic_records(method, suite, task, seed, early_boost=0.0):
    ident = dict(method=method, suite=suite, task=task, seed=seed, phase="finetune")
    out = []
    base = BASE[(method, task)]
    # frame 10000: half the final returns (plus early_boost, to exercise --best)
    out += [rec(10000, 0, "train", base / 2 + early_boost, **ident), rec(10000, 1, "train", base / 2 + early_boost, **ident),
            rec(10000, 2, "unseen", base / 4, **ident)]
    out += [rec(20000, 0, "train", base + 10.0 * seed, **ident), rec(20000, 1, "train", base + 10.0 * seed + 20.0, **ident),
            rec(20000, 2, "unseen", final_unseen(method, task, seed), **ident)]
    return out


@pytest.fixture()
def experts_file(tmp_path):
    p = tmp_path / "experts.yaml"
    p.write_text(yaml.safe_dump(EXPERTS))
    return p


@pytest.fixture()
def runs(tmp_path):
    root = tmp_path / "runs"
    for method in ("lbs", "peac_lbs"):
        for task in ("stand", "walk"):
            for seed in SEEDS:
                boost = 1000.0 if (method, task, seed) == ("lbs", "stand", 0) else 0.0
                write_run(root, f"ft-{method}-{task}-s{seed}", synthetic_records(method, "walker_mass", task, seed, boost))
    return root


def hand_iqm(values):
    v = sorted(values)
    cut = len(v) // 4
    mid = v[cut:len(v) - cut]
    return sum(mid) / len(mid)


def test_tables_and_aggregates_equal_hand_computed(runs, experts_file, tmp_path):
    out = tmp_path / "out"
    logs = []
    summary = R.run_report(runs, out, experts_file, reps=200, log=logs.append)
    assert summary["runs_used"] == 16 and summary["skipped"] == [] and summary["skipped_lines"] == []
    expert = {"stand": 1000.0, "walk": 500.0}

    # per-task table: mean over seeds of the final return; normalised average over the two tasks
    wide = pd.read_csv(out / "tables" / "per_task_train.csv", index_col="method")
    for method in ("lbs", "peac_lbs"):
        for task in ("stand", "walk"):
            want = np.mean([final_train(method, task, s) for s in SEEDS])
            assert wide.loc[method, f"walker_mass/{task}"] == pytest.approx(want)
        want_avg = np.mean([np.mean([final_train(method, t, s) / expert[t] for s in SEEDS]) for t in expert])
        assert wide.loc[method, "Normalised average"] == pytest.approx(want_avg)
    unseen = pd.read_csv(out / "tables" / "per_task_unseen.csv", index_col="method")
    assert unseen.loc["peac_lbs", "walker_mass/walk"] == pytest.approx(np.mean([final_unseen("peac_lbs", "walk", s) for s in SEEDS]))
    suite = pd.read_csv(out / "tables" / "per_suite_unseen.csv").set_index("method")
    vals = [final_unseen("lbs", t, s) for t in expert for s in SEEDS]
    assert suite.loc["lbs", "mean"] == pytest.approx(np.mean(vals)) and suite.loc["lbs", "n_runs"] == 8
    assert suite.loc["lbs", "std"] == pytest.approx(np.std(vals))
    md = (out / "tables" / "per_task_train.md").read_text()
    assert "PEAC-LBS" in md and "walker_mass/stand" in md

    # aggregates: rliable numbers equal the hand-computed ones; the CIs contain the point estimates
    agg = pd.read_csv(out / "aggregates.csv")
    assert set(agg["split"]) == {"train", "unseen"} and set(agg["group"]) == {"normalised"}
    for method in ("lbs", "peac_lbs"):
        for split, fn in (("train", final_train), ("unseen", final_unseen)):
            vals = {t: [fn(method, t, s) / expert[t] for s in SEEDS] for t in expert}
            flat = [v for t in expert for v in vals[t]]
            task_means = [np.mean(vals[t]) for t in expert]
            want = {"IQM": hand_iqm(flat), "Mean": np.mean(task_means), "Median": np.median(task_means),
                    "Optimality Gap": np.mean([1 - min(v, 1.0) for v in flat])}
            d = agg[(agg["method"] == method) & (agg["split"] == split)].set_index("metric")
            for metric, w in want.items():
                assert d.loc[metric, "value"] == pytest.approx(w), (method, split, metric)
                assert d.loc[metric, "ci_low"] - 1e-9 <= d.loc[metric, "value"] <= d.loc[metric, "ci_high"] + 1e-9
            assert d.loc["IQM", "n_runs"] == len(SEEDS) and d.loc["IQM", "n_tasks"] == 2

    # figures and the index are written
    for p in ("figures/aggregate_train.png", "figures/aggregate_unseen.png", "curves/walker_mass__stand.png",
              "curves/walker_mass__walk.png", "curves/curves.csv", "report.md", "report.json", "aggregates.md"):
        assert (out / p).is_file() and (out / p).stat().st_size > 0, p
    curves = pd.read_csv(out / "curves" / "curves.csv")
    c = curves[(curves.method == "peac_lbs") & (curves.task == "walk") & (curves.split == "train")]
    assert list(c["frame"]) == [10000, 20000] and list(c["n_seeds"]) == [4, 4]
    assert c["mean"].iloc[1] == pytest.approx(np.mean([final_train("peac_lbs", "walk", s) for s in SEEDS]))


def test_best_frame_option(runs, experts_file, tmp_path):
    """--best is chosen per group of seeds on the seed-mean training curve, not per run (lbs/stand seed 0's
    own training peak at 10000, +1000, is outvoted by the other seeds: the group's seed mean peaks at 20000)."""
    scores_final = R.score_frame(R.load_runs(runs).runs, use_best=False)
    scores_best = R.score_frame(R.load_runs(runs).runs, use_best=True)
    pick = lambda df: df[(df.method == "lbs") & (df.task == "stand") & (df.seed == 0) & (df.split == "train")].iloc[0]
    assert pick(scores_final)["frame"] == 20000 and pick(scores_final)["return"] == pytest.approx(final_train("lbs", "stand", 0))
    # seed mean at 10000: 300 + 1000 / 4 = 550; at 20000: 600 + 10 * 1.5 + 10 = 625
    assert pick(scores_best)["frame"] == 20000 and pick(scores_best)["return"] == pytest.approx(final_train("lbs", "stand", 0))
    assert set(scores_final["score"]) == {"final"} and set(scores_best["score"]) == {"best"}
    np.testing.assert_allclose(scores_final.sort_values(["method", "task", "seed", "split"])["return"],
                               scores_best.sort_values(["method", "task", "seed", "split"])["return"])


# ---- the best policy: chosen on the training embodiments' seed mean, read at that frame on both splits -----
FRAMES = (0, 10000, 20000, 30000)
# training curves of 3 seeds (per-seed peaks at 10000, 20000, 20000; seed mean peaks at 20000) and unseen
# curves that peak at 30000, the final frame: the unseen number must still be read at 20000
TRAIN = {0: (100.0, 500.0, 300.0, 200.0), 1: (100.0, 200.0, 450.0, 200.0), 2: (100.0, 250.0, 400.0, 300.0)}
UNSEEN = {0: (10.0, 20.0, 30.0, 900.0), 1: (11.0, 21.0, 31.0, 901.0), 2: (12.0, 22.0, 32.0, 902.0)}


def curve_run(root, name, method, seed, train, unseen, task="stand", variant="official", backbone=None):
    """A run with two training embodiments (return v - 5 and v + 5: mean v) and one unseen one."""
    ident = dict(method=method, suite="walker_mass", task=task, seed=seed, phase="finetune")
    records = []
    for f, tv, uv in zip(FRAMES, train, unseen):
        records += [rec(f, 0, "train", tv - 5.0, **ident), rec(f, 1, "train", tv + 5.0, **ident),
                    rec(f, 2, "unseen", uv, **ident)]
    cfg = {"phase": "finetune", "seed": seed, "method": {"name": method}, "protocol": {"variant": variant},
           "env": {"suite": "walker_mass", "task": task}}
    if backbone is not None:
        cfg["backbone"] = backbone
    return write_run(root, name, records, config=cfg)


def best_rows(scores, method="peac_lbs", variant="official", task="stand"):
    d = scores[(scores.method == method) & (scores.variant == variant) & (scores.task == task)]
    return {split: d[d.split == split].sort_values("seed") for split in ("train", "unseen")}


def test_best_is_the_seed_mean_training_argmax_and_unseen_is_read_there(tmp_path, experts_file):
    root = tmp_path / "runs"
    for seed in TRAIN:
        curve_run(root, f"s{seed}", "peac_lbs", seed, TRAIN[seed], UNSEEN[seed])
    loaded = R.load_runs(root)
    rows = best_rows(R.score_frame(loaded.runs, use_best=True))
    assert list(rows["train"]["frame"]) == [20000] * 3 and list(rows["unseen"]["frame"]) == [20000] * 3
    np.testing.assert_allclose(rows["train"]["return"], [TRAIN[s][2] for s in TRAIN])      # seed 0: 300, not 500
    np.testing.assert_allclose(rows["unseen"]["return"], [UNSEEN[s][2] for s in UNSEEN])   # 30-32, not 900-902
    best, selection = S.best_scores(loaded.runs)
    assert len(selection) == 1
    sel = selection.iloc[0]
    assert sel["frame"] == 20000 and sel["n_seeds"] == 3 and sel["n_candidate_frames"] == 4
    assert sel["train_seed_mean"] == pytest.approx(np.mean([TRAIN[s][2] for s in TRAIN]))
    # the unseen returns take no part in the choice: any other unseen curves give the same frame
    root2 = tmp_path / "runs2"
    for seed in TRAIN:
        curve_run(root2, f"s{seed}", "peac_lbs", seed, TRAIN[seed], (5000.0, 1.0, 0.0, 2.0))
    best2, selection2 = S.best_scores(R.load_runs(root2).runs)
    assert selection2.iloc[0]["frame"] == 20000
    np.testing.assert_allclose(best_rows(best2)["unseen"]["return"], [0.0] * 3)
    # the last scores stay as they were: the final frame of each run
    final = S.final_scores(loaded.runs)
    rows = best_rows(final)
    assert set(rows["train"]["frame"]) == {30000}
    np.testing.assert_allclose(rows["unseen"]["return"], [UNSEEN[s][3] for s in UNSEEN])


def test_best_groups_by_method_variant_task_and_backbone(tmp_path):
    root = tmp_path / "runs"
    for seed in TRAIN:
        curve_run(root, f"off-{seed}", "peac_lbs", seed, TRAIN[seed], UNSEEN[seed])
        # the symmetric variant of the same method peaks at 10000: its own choice, not pooled
        curve_run(root, f"sym-{seed}", "peac_lbs", seed, (0.0, 800.0 + seed, 100.0, 100.0), UNSEEN[seed],
                  variant="symmetric")
        # another task of the same arm peaks at the final frame
        curve_run(root, f"walk-{seed}", "peac_lbs", seed, (0.0, 1.0, 2.0, 3.0 + seed), UNSEEN[seed], task="walk")
        # the same method name on another backbone (read from config.yaml): its own rows and choice
        curve_run(root, f"ddpg-{seed}", "peac_lbs", seed, (0.0, 0.0, 0.0, 0.0), (9.0, 8.0, 7.0, 6.0),
                  backbone="ddpg")
    loaded = R.load_runs(root)
    assert loaded.skipped == [] and len(loaded.runs) == 12                  # no duplicates across backbones
    best, selection = S.best_scores(loaded.runs)
    frames = {(r.variant, r.task): r.frame for r in selection.itertuples()}
    assert frames == {("official", "stand"): 20000, ("symmetric", "stand"): 10000, ("official", "walk"): 30000,
                      ("ddpg/official", "stand"): 0}                        # a tie: the earliest frame
    np.testing.assert_allclose(best_rows(best, variant="symmetric")["unseen"]["return"],
                               [UNSEEN[s][1] for s in UNSEEN])
    np.testing.assert_allclose(best_rows(best, variant="ddpg/official")["unseen"]["return"], [9.0] * 3)


def test_best_uses_only_frames_every_seed_has(tmp_path):
    root = tmp_path / "runs"
    for seed in TRAIN:
        curve_run(root, f"s{seed}", "peac_lbs", seed, TRAIN[seed], UNSEEN[seed])
    # seed 2 stops before 20000 (its records at 20000 and 30000 removed): the choice is over 0 and 10000
    path = root / "s2" / "eval.jsonl"
    kept = [line for line in path.read_text().splitlines() if json.loads(line)["frame"] < 20000]
    path.write_text("\n".join(kept) + "\n")
    warn = []
    best, selection = S.best_scores(R.load_runs(root).runs, warn)
    assert selection.iloc[0]["frame"] == 10000 and selection.iloc[0]["n_candidate_frames"] == 2
    assert any("not complete for every seed" in w for w in warn)
    np.testing.assert_allclose(best_rows(best)["unseen"]["return"], [UNSEEN[s][1] for s in UNSEEN])


def test_report_best_writes_both_scores_and_states_the_rule(tmp_path, experts_file):
    root = tmp_path / "runs"
    for seed in TRAIN:
        curve_run(root, f"s{seed}", "peac_lbs", seed, TRAIN[seed], UNSEEN[seed])
    out = tmp_path / "out"
    summary = R.run_report(root, out, experts_file, use_best=True, reps=50, log=lambda s: None)
    last_unseen = pd.read_csv(out / "tables" / "per_task_unseen.csv", index_col="method")
    best_unseen = pd.read_csv(out / "best" / "tables" / "per_task_unseen.csv", index_col="method")
    best_train = pd.read_csv(out / "best" / "tables" / "per_task_train.csv", index_col="method")
    assert last_unseen.loc["peac_lbs", "walker_mass/stand"] == pytest.approx(np.mean([UNSEEN[s][3] for s in UNSEEN]))
    assert best_unseen.loc["peac_lbs", "walker_mass/stand"] == pytest.approx(np.mean([UNSEEN[s][2] for s in UNSEEN]))
    assert best_train.loc["peac_lbs", "walker_mass/stand"] == pytest.approx(np.mean([TRAIN[s][2] for s in TRAIN]))
    sel = pd.read_csv(out / "best" / "selection.csv")
    assert list(sel["frame"]) == [20000] and summary["best_selection"][0]["frame"] == 20000
    agg = pd.read_csv(out / "best" / "aggregates.csv")
    mean = agg[(agg.split == "unseen") & (agg.metric == "Mean")].set_index("method")
    assert mean.loc["peac_lbs", "value"] == pytest.approx(np.mean([UNSEEN[s][2] for s in UNSEEN]) / 1000.0)
    assert (out / "best" / "figures" / "aggregate_unseen.png").is_file()
    md = (out / "report.md").read_text()
    assert "seed-mean return on the training embodiments" in md and "Unseen returns never take part" in md
    assert md.index("# Last scores") < md.index("# Best scores")
    assert "## Per-task last return, unseen embodiments" in md and "## Per-task best return, unseen embodiments" in md
    assert "| PEAC-LBS | official | walker_mass/stand | 20000 |" in md
    # without --best: the last scores only, and the header says how to get the best ones
    out2 = tmp_path / "out2"
    R.run_report(root, out2, experts_file, reps=50, log=lambda s: None)
    assert not (out2 / "best").exists() and "--best" in (out2 / "report.md").read_text()


def test_bad_input_is_reported_and_skipped(tmp_path, experts_file):
    root = tmp_path / "runs"
    ident = dict(method="peac_lbs", suite="walker_mass", task="stand", seed=0, phase="finetune")
    # a good run with a malformed line and a truncated last line
    good = synthetic_records("peac_lbs", "walker_mass", "stand", 0)
    write_run(root, "good", good[:3], raw_lines=["this is not json"] + [json.dumps(r) for r in good[3:]] +
              ['{"frame": 30000, "embodiment_id": 0, "spl'])
    # identity only in config.yaml (records lack method / suite / task / seed)
    bare = [{k: v for k, v in r.items() if k not in ("method", "suite", "task", "seed", "phase")}
            for r in synthetic_records("lbs", "walker_mass", "stand", 0)]
    write_run(root, "from_config", bare, config={"phase": "finetune", "seed": 0, "method": {"name": "lbs"},
                                                  "env": {"suite": "walker_mass", "task": "stand"}})
    # one eval.jsonl mixing two suites under one method
    mixed = synthetic_records("peac_lbs", "walker_mass", "walk", 1)
    mixed[-1] = dict(mixed[-1], suite="quadruped_mass")
    write_run(root, "mixed", mixed)
    # a run whose task has no expert: reported raw, never dropped
    write_run(root, "noexpert", [rec(10000, 0, "train", 123.0, method="peac_lbs", suite="robosuite_door",
                                     task="open", seed=0, phase="finetune")])
    # a task only one method has: left out of the aggregate, kept in the table
    write_run(root, "extra", synthetic_records("peac_lbs", "quadruped_mass", "jump", 0))
    # an eval cut short: the final frame lacks embodiment 1, so the score is taken at frame 10000
    cut = synthetic_records("lbs", "walker_mass", "walk", 0)
    write_run(root, "cut", [r for r in cut if not (r["frame"] == 20000 and r["embodiment_id"] == 1)])
    # a pretraining run and a duplicate run
    write_run(root, "pretrain", [dict(r, phase="pretrain") for r in synthetic_records("lbs", "walker_mass", "stand", 5)])
    write_run(root, "zz_duplicate", synthetic_records("peac_lbs", "walker_mass", "stand", 0))
    # an empty eval.jsonl
    (root / "empty_run").mkdir()
    (root / "empty_run" / "eval.jsonl").write_text("")

    logs = []
    summary = R.run_report(root, tmp_path / "out", experts_file, reps=200, log=logs.append)
    reasons = {Path(s["path"]).name: s["reason"] for s in summary["skipped"]}
    assert "mixes suites" in reasons["mixed"]
    assert "phase=pretrain" in reasons["pretrain"]
    assert "duplicate" in reasons["zz_duplicate"]
    assert "no usable records" in reasons["empty_run"]
    bad_lines = [(Path(s["path"]).parent.name, s["line"]) for s in summary["skipped_lines"]]
    assert ("good", 4) in bad_lines and ("good", 8) in bad_lines
    assert summary["runs_used"] == 5
    text = "\n".join(logs)
    assert "no expert return for robosuite_door/open" in text
    assert "skipped run" in text and "mixes suites" in text
    assert "incomplete" in text
    assert "left out of the aggregate" in text

    out = tmp_path / "out"
    wide = pd.read_csv(out / "tables" / "per_task_train.csv", index_col="method")
    assert wide.loc["peac_lbs", "robosuite_door/open"] == pytest.approx(123.0)       # raw, not dropped
    assert wide.loc["peac_lbs", "walker_mass/stand"] == pytest.approx(final_train("peac_lbs", "stand", 0))
    assert wide.loc["lbs", "walker_mass/stand"] == pytest.approx(final_train("lbs", "stand", 0))  # from config.yaml
    assert wide.loc["lbs", "walker_mass/walk"] == pytest.approx(BASE[("lbs", "walk")] / 2)        # cut-short run
    agg = pd.read_csv(out / "aggregates.csv")
    norm = agg[(agg.group == "normalised") & (agg.split == "train")]
    assert set(norm["n_tasks"]) == {1}   # only walker_mass/stand is shared by both methods
    assert "quadruped_mass/jump" in text and "walker_mass/walk" in text  # named as left out
    assert (agg.group == "raw:robosuite_door").any()


def test_empty_folder(tmp_path):
    (tmp_path / "runs").mkdir()
    logs = []
    summary = R.run_report(tmp_path / "runs", tmp_path / "out", reps=50, log=logs.append)
    assert summary["runs_used"] == 0 and summary["runs_found"] == 0
    assert any("no eval.jsonl" in line for line in logs)
    assert (tmp_path / "out" / "report.json").is_file()
    assert R.report_main([str(tmp_path / "runs"), "--out", str(tmp_path / "out2"), "--reps", "50"]) == 1
    assert R.report_main([str(tmp_path / "missing")]) == 2


def test_cli_and_unequal_seeds(runs, experts_file, tmp_path):
    # remove one seed of one task: the aggregate keeps 3 seeds per task for that method, with a warning
    for p in (runs / "ft-lbs-walk-s3").iterdir():
        p.unlink()
    (runs / "ft-lbs-walk-s3").rmdir()
    out = tmp_path / "out"
    assert R.report_main([str(runs), "--out", str(out), "--experts", str(experts_file), "--reps", "100", "--best"]) == 0
    summary = json.loads((out / "report.json").read_text())
    assert summary["use_best"] is True and summary["runs_used"] == 15
    assert any("unequal seed counts" in w for w in summary["warnings"])
    agg = pd.read_csv(out / "aggregates.csv")
    assert set(agg[agg.method == "lbs"]["n_runs"]) == {3} and set(agg[agg.method == "peac_lbs"]["n_runs"]) == {4}


def test_default_experts_file():
    ex = R.load_experts()
    for suite in ("walker_mass", "quadruped_mass", "quadruped_damping"):
        for task in (("stand", "walk", "run", "flip") if suite.startswith("walker") else ("stand", "walk", "run", "jump")):
            e = ex.get(suite, task)
            assert e is not None and e.value is not None and e.value > 0 and e.source, (suite, task)
    assert ex.value("robosuite_door", "anything") is None
    assert ex.get("robosuite_door", "anything").status == "placeholder"
    assert ex.get("walker_mass", "no_such_task") is None


def test_bad_experts_file(tmp_path):
    p = tmp_path / "e.yaml"
    p.write_text("experts: {walker_mass: {stand: -3}}")
    with pytest.raises(R.ReportError, match="positive"):
        R.load_experts(p)
    p.write_text("just a string")
    with pytest.raises(R.ReportError):
        R.load_experts(p)
    with pytest.raises(R.ReportError, match="does not exist"):
        R.load_experts(tmp_path / "nope.yaml")


def test_reads_folders_written_by_the_real_writers(tmp_path, experts_file):
    """config.yaml from dreamer_peac.config.save_config and eval.jsonl from evaluate.append_records."""
    from dreamer_peac.config import load_config, save_config
    from dreamer_peac.evaluate import append_records

    run = tmp_path / "runs" / "ft"
    run.mkdir(parents=True)
    cfg = load_config(["phase=finetune", "snapshot=x.pt", "method=peac_lbs", "env.suite=walker_mass",
                       "env.task=walk", "seed=2"])
    save_config(cfg, run / "config.yaml")
    records = [r for r in synthetic_records("peac_lbs", "walker_mass", "walk", 2)]
    append_records(run, [{k: v for k, v in r.items() if k not in ("method", "task", "seed")} for r in records])
    loaded = R.load_runs(tmp_path / "runs")
    assert loaded.skipped == [] and len(loaded.runs) == 1
    r = loaded.runs[0]
    assert (r.method, r.suite, r.task, r.seed, r.phase) == ("peac_lbs", "walker_mass", "walk", 2, "finetune")
    assert r.variant == "official"            # protocol.variant as save_config writes it (the default)
    s = R.score_frame(loaded.runs)
    assert s[s.split == "train"]["return"].iloc[0] == pytest.approx(final_train("peac_lbs", "walk", 2))


# ----------------------------------------------------------------------------------------------
# The paper's layout (issue 11) and protocol variants (issue 9)
# ----------------------------------------------------------------------------------------------
from dreamer_peac.analysis import layout as L  # noqa: E402


def one_run(root, name, method, value, task="stand", seed=0, variant=None, config=True):
    """A fine-tuning run whose every eval record (train and unseen) returns `value`."""
    ident = dict(method=method, suite="walker_mass", task=task, seed=seed, phase="finetune")
    records = [rec(10000, 0, "train", value, **ident), rec(10000, 1, "unseen", value, **ident)]
    cfg = None
    if config:
        cfg = {"phase": "finetune", "seed": seed, "method": {"name": method},
               "env": {"suite": "walker_mass", "task": task}}
        if variant is not None:
            cfg["protocol"] = {"variant": variant}
    return write_run(root, name, records, config=cfg)


# the image-based DMC tables of the paper (table_dmc_pix, table_dmc_image_rliable): skill methods, a rule,
# exploration methods; the context ablations next to their PEAC method; then the rest
PAPER_ORDER = ["diayn", "aps", "lsd", "cic", "diayn_context", "peac_diayn",
               "icm", "rnd", "plan2explore", "apt", "lbs", "choreo", "lbs_context", "peac_lbs", "peac",
               "dreamer", "zz_mystery"]


def test_rows_follow_the_papers_order_and_groups(tmp_path, experts_file):
    root = tmp_path / "runs"
    # written in a shuffled order so that neither folder order nor name order gives the paper's order
    for i, m in enumerate(sorted(PAPER_ORDER, key=lambda m: (len(m) * 7919) % 31)):
        one_run(root, f"run{i:02d}", m, 100.0 + i, variant="official")
    out = tmp_path / "out"
    summary = R.run_report(root, out, experts_file, reps=50, log=lambda s: None)
    assert summary["runs_used"] == len(PAPER_ORDER)
    wide = pd.read_csv(out / "tables" / "per_task_train.csv")
    assert list(wide["method"]) == PAPER_ORDER                    # unknown method last, not dropped
    agg = pd.read_csv(out / "aggregates.csv")
    iqm = agg[(agg.split == "train") & (agg.metric == "IQM")]
    assert list(iqm["method"]) == PAPER_ORDER
    md = (out / "tables" / "per_task_train.md").read_text().splitlines()
    rows = [line.split(" | ")[0].lstrip("| ") for line in md if line.startswith("| ")][1:]
    want = (["**Skill discovery**", "DIAYN", "APS", "LSD", "CIC", "DIAYN-Context", "PEAC-DIAYN",
             "**Exploration**", "ICM", "RND", "Plan2Explore", "APT", "LBS", "Choreographer", "LBS-Context",
             "PEAC-LBS", "PEAC", "**Other**", "DreamerV2", "zz_mystery"])
    assert rows == want
    agg_md = (out / "aggregates.md").read_text()
    assert agg_md.index("**Skill discovery**") < agg_md.index("PEAC-DIAYN") < agg_md.index("**Exploration**") \
        < agg_md.index("| ICM |") < agg_md.index("PEAC-LBS") < agg_md.index("**Other**") < agg_md.index("zz_mystery")


def test_layout_names_and_class_paper_name(monkeypatch):
    assert L.method_group("peac_diayn") == L.SKILL and L.method_group("choreo") == L.EXPLORATION
    assert L.method_group("nobody") == L.OTHER
    assert L.method_sort_key("nobody") > L.method_sort_key("dreamer") > L.method_sort_key("peac_lbs")
    assert L.display_name("nobody") == "nobody" and L.display_name("plan2explore") == "Plan2Explore"
    # a method class that defines paper_name itself names its row
    from dreamer_peac.backbones.dreamer.method_table import METHODS
    monkeypatch.setattr(METHODS["lbs"], "paper_name", "LBS (class)", raising=False)
    L._class_paper_names.cache_clear()
    try:
        assert L.display_name("lbs") == "LBS (class)"
    finally:
        monkeypatch.undo()
        L._class_paper_names.cache_clear()
    assert L.display_name("lbs") == "LBS"


def test_variants_get_their_own_rows_and_are_never_pooled(tmp_path, experts_file):
    root = tmp_path / "runs"
    for seed in (0, 1):
        one_run(root, f"off-s{seed}", "peac_lbs", 900.0 + seed, seed=seed, variant="official")
        one_run(root, f"sym-s{seed}", "peac_lbs", 500.0 + seed, seed=seed, variant="symmetric")
        one_run(root, f"old-s{seed}", "peac_lbs", 100.0 + seed, seed=seed)             # config.yaml predates the key
    one_run(root, "bare", "lbs", 300.0, config=False)                               # no config.yaml at all
    logs = []
    summary = R.run_report(root, tmp_path / "out", experts_file, reps=50, log=logs.append)
    assert summary["skipped"] == [] and summary["runs_used"] == 7      # same seed, other variant: no duplicate
    assert summary["variants"] == ["official", "symmetric", "unknown"]
    text = "\n".join(logs)
    assert "never pooled" in text and "labelled 'unknown'" in text
    out = tmp_path / "out"
    wide = pd.read_csv(out / "tables" / "per_task_train.csv", index_col=["method", "variant"])
    assert list(wide.index) == [("lbs", "unknown"), ("peac_lbs", "official"), ("peac_lbs", "symmetric"),
                                ("peac_lbs", "unknown")]
    assert wide.loc[("peac_lbs", "official"), "walker_mass/stand"] == pytest.approx(900.5)
    assert wide.loc[("peac_lbs", "symmetric"), "walker_mass/stand"] == pytest.approx(500.5)
    assert wide.loc[("peac_lbs", "unknown"), "walker_mass/stand"] == pytest.approx(100.5)
    agg = pd.read_csv(out / "aggregates.csv")
    mean = agg[(agg.split == "unseen") & (agg.metric == "Mean")].set_index(["method", "variant"])
    assert mean.loc[("peac_lbs", "official"), "value"] == pytest.approx(900.5 / 1000)
    assert mean.loc[("peac_lbs", "symmetric"), "value"] == pytest.approx(500.5 / 1000)
    assert mean.loc[("peac_lbs", "symmetric"), "n_runs"] == 2
    suite = pd.read_csv(out / "tables" / "per_suite_train.csv").set_index(["method", "variant"])
    assert suite.loc[("peac_lbs", "official"), "n_runs"] == 2
    curves = pd.read_csv(out / "curves" / "curves.csv")
    assert set(curves[curves.method == "peac_lbs"]["variant"]) == {"official", "symmetric", "unknown"}
    md = (out / "tables" / "per_task_train.md").read_text()
    assert "| PEAC-LBS | official | **900.5** |" in md and "| PEAC-LBS | symmetric | 500.5 |" in md
    assert "| PEAC-LBS | unknown | 100.5 |" in md and "| LBS | unknown | 300.0 |" in md
    assert "| PEAC-LBS | symmetric | 0.50 [" in (out / "aggregates.md").read_text()

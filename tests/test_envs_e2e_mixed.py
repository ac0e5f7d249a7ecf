"""End to end on a mixed suite (walker_cheetah): pretrain -> finetune on a pair task -> eval -> report.

Tiny settings (small model, 20-step episodes, 160 frames per phase): this checks that the agent side
needs no per-suite code, not learning.
"""
import json
from pathlib import Path

import pytest

from dreamer_peac.cli import main

TINY = ["preset=small", "env.suite=walker_cheetah", "env.episode_frames=40", "train.batch_size=4",
        "train.batch_length=8", "train.seed_frames=80", "train.train_every=40", "train.log_every=160",
        "train.replay_capacity=20000", "model.horizon=5", "logger.progress=false",
        "logger.tensorboard=false"]
PAIR = "walker_flip+cheetah_run"


def _jsonl(path):
    return [json.loads(x) for x in Path(path).read_text().splitlines() if x.strip()]


@pytest.mark.slow
def test_walker_cheetah_pretrain_finetune_pair_eval_report(tmp_path):
    pre, ft = tmp_path / "pre", tmp_path / "runs" / "ft"
    assert main(["pretrain", "method=peac_lbs", *TINY, "train.frames=160",
                 "train.snapshot_frames=[160]", f"run_dir={pre}"]) == 0
    snap = f"snapshot={pre / 'snapshots' / '160'}"
    assert main(["finetune", snap, "task=walker_stand+quadruped_run",
                 f"run_dir={tmp_path / 'bad'}"]) == 2                 # a robot the suite lacks
    assert not (tmp_path / "bad").exists()
    assert main(["finetune", snap, f"task={PAIR}", *TINY[1:], "train.frames=160",
                 "train.eval_every=160", "train.eval_episodes=1", f"run_dir={ft}"]) == 0
    rows = _jsonl(ft / "eval.jsonl")
    assert sorted(r["embodiment_id"] for r in rows) == list(range(6))   # 4 train + 2 unseen
    assert {r["task"] for r in rows} == {PAIR}
    names = {r["embodiment_id"]: r["embodiment_name"] for r in rows}
    assert names[0] == "walker_mass_0.4" and names[5] == "cheetah_mass_1.0"
    assert {r["split"] for r in rows if r["embodiment_id"] >= 4} == {"unseen"}
    ckpt = sorted((ft / "checkpoints").glob("ckpt_*.pt"))[-1]
    assert main(["eval", "--snapshot", str(ckpt), "--embodiments", "2,5", "--episodes", "1",
                 "--out", str(tmp_path / "ev")]) == 0
    ev = _jsonl(tmp_path / "ev" / "eval.jsonl")
    assert sorted(r["embodiment_id"] for r in ev) == [2, 5]
    assert main(["report", str(tmp_path / "runs"), "--out", str(tmp_path / "rep")]) == 0
    table = (tmp_path / "rep" / "tables" / "per_task_train.md").read_text()
    assert f"walker_cheetah/{PAIR}" in table                          # the suite's own pair name

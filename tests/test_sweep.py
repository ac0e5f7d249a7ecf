"""Ray sweeps on this machine: a 2 x 1 x 1 grid ends with its report, a re-run does no work, a fine-tuning
whose worker is SIGKILLed resumes from its checkpoint, and a run that fails for a real reason is marked
failed while its fine-tuning is skipped.

One local Ray session and one sweep folder serve the whole module (Ray's start-up dominates), so the
tests build on each other in file order. Tiny state-vector runs (no rendering), 40-frame episodes.
"""
import csv
import json
import os
import signal
import threading
import time
from pathlib import Path

import pytest

# keep the test's Ray on the loopback address (read when ray is first imported; Ray's own switch for
# single-machine use, ray/_private/services.py get_node_ip_address)
os.environ.setdefault("RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER", "0")
ray = pytest.importorskip("ray")

from dreamer_peac.cli import main  # noqa: E402
from dreamer_peac.sweep import read_attempts  # noqa: E402

TINY = ["preset=small", "model.obs=state", "env.episode_frames=40", "train.batch_size=4", "train.batch_length=8",
        "train.seed_frames=80", "train.train_every=40", "train.log_every=80", "train.replay_capacity=10000",
        "model.horizon=3", "logger.tensorboard=false", "train.snapshot_frames=[]", "train.frames=160"]
FT = ["finetune.train.frames=160", "finetune.train.seed_frames=80", "finetune.train.eval_every=160",
      "finetune.train.eval_episodes=1", "finetune.env.eval_embodiments=0,5"]


@pytest.fixture(scope="module")
def root(tmp_path_factory):
    ray.init(address="local", num_cpus=2, include_dashboard=False, log_to_driver=False,
             object_store_memory=100 * 1024 ** 2)
    assert {n["NodeManagerAddress"] for n in ray.nodes()} == {"127.0.0.1"}
    yield tmp_path_factory.mktemp("sweep")
    ray.shutdown()


def sweep(root, *words):
    return main(["sweep", *words, *TINY, "--root", str(root), "--refresh", "0.2", "--reps", "50"])


def table(root):
    return {r["run"]: r for r in csv.DictReader((root / "sweep.csv").open())}


def files(root):
    return {p: p.stat().st_size for p in root.rglob("*") if p.is_file() and "report" not in p.parts
            and p.name != "sweep.csv"}


def test_grid_runs_to_its_report(root):
    assert sweep(root, "methods=peac,lbs", "suites=walker_mass", "seeds=0", "tasks=stand", *FT) == 0
    rows = table(root)
    assert set(rows) == {f"{m}-walker_mass/s0/{r}" for m in ("peac", "lbs") for r in ("pretrain", "finetune-stand")}
    assert {r["state"] for r in rows.values()} == {"done"}
    for m in ("peac", "lbs"):
        ft = root / f"{m}-walker_mass" / "s0" / "finetune-stand"
        evals = [json.loads(line) for line in (ft / "eval.jsonl").read_text().splitlines()]
        assert sorted(e["embodiment_id"] for e in evals) == [0, 5] and {e["frame"] for e in evals} == {160}
        assert rows[f"{m}-walker_mass/s0/finetune-stand"]["frames"] == "160"
        assert rows[f"{m}-walker_mass/s0/finetune-stand"]["eval_return"] != ""
    assert any((root / "report").rglob("*.md")) and any((root / "report").rglob("*.csv"))


def test_rerun_of_a_finished_sweep_does_no_work(root):
    before = files(root)
    assert sweep(root, "methods=peac,lbs", "suites=walker_mass", "seeds=0", "tasks=stand", *FT) == 0
    assert files(root) == before  # no run folder changed: nothing was submitted
    assert {r["state"] for r in table(root).values()} == {"done"}


def test_a_killed_finetuning_resumes_from_its_checkpoint(root):
    run = root / "peac-walker_mass" / "s0" / "finetune-walk"
    words = ["methods=peac", "suites=walker_mass", "seeds=0", "tasks=walk", *FT, "finetune.train.frames=480",
             "finetune.train.checkpoint_minutes=0"]  # a checkpoint at every episode end
    result = {}
    thread = threading.Thread(target=lambda: result.setdefault("rc", sweep(root, *words)))
    thread.start()
    killed = None
    deadline = time.time() + 240
    while killed is None and time.time() < deadline and thread.is_alive():
        ckpts = list((run / "checkpoints").glob("ckpt_*.pt"))
        starts = [a for a in read_attempts(run) if "pid" in a]
        if starts and ckpts and max(int(p.stem.split("_")[1]) for p in ckpts) >= 160:
            killed = starts[-1]["pid"]
            os.kill(killed, signal.SIGKILL)
        time.sleep(0.05)
    thread.join(300)
    assert killed is not None, "the run ended before the test could kill it"
    assert result.get("rc") == 0
    starts = [a for a in read_attempts(run) if "pid" in a]
    assert len(starts) == 2 and starts[0]["pid"] == killed and starts[1]["pid"] != killed
    assert starts[1]["resumed_from"] >= 160  # the second attempt started from the first one's checkpoint
    assert "resumed from checkpoint" in (run / "run.log").read_text()
    evals = [json.loads(line) for line in (run / "eval.jsonl").read_text().splitlines()]
    # one record per (frame, embodiment): nothing lost or written twice across the kill
    assert sorted((e["frame"], e["embodiment_id"]) for e in evals) == [(f, i) for f in range(160, 481, 160)
                                                                       for i in (0, 5)]
    row = table(root)["peac-walker_mass/s0/finetune-walk"]
    assert row["state"] == "done" and row["attempts"] == "2" and row["frames"] == "480"


def test_a_real_failure_is_marked_and_its_finetunings_skipped(root, capsys):
    # seed 1's pre-training asks for a GPU that this machine does not have: a config error at run time
    rc = sweep(root, "methods=peac", "suites=walker_mass", "seeds=1", "tasks=stand", *FT, "train.device=cuda")
    assert rc == 1
    rows = table(root)
    pre, ft = rows["peac-walker_mass/s1/pretrain"], rows["peac-walker_mass/s1/finetune-stand"]
    assert pre["state"] == "failed" and "cuda" in pre["note"] and pre["attempts"] == "1"  # not retried
    assert ft["state"] == "skipped" and "peac-walker_mass/s1/pretrain failed" in ft["note"]
    assert not (root / "peac-walker_mass" / "s1" / "finetune-stand").exists()
    assert "failed" in capsys.readouterr().err

"""Ray sweeps on this machine: a 2 x 1 x 1 grid ends with its report, a re-run does no work, a fine-tuning
whose worker is SIGKILLed resumes from its checkpoint, a run that fails for a real reason is marked
failed while its fine-tuning is skipped, a zero-GPU run sees no CUDA device, and a GPU run sees only its
GPU, in a worker of its own.

The local Ray declares two GPUs, and starts as it would on a two-GPU machine where every GPU is
visible (CUDA_VISIBLE_DEVICES=0,1 in its environment). On this CPU machine the GPUs do not exist, but
Ray hands them out and sets CUDA_VISIBLE_DEVICES as it does on a GPU machine, which is what the device
tests read (torch then finds no CUDA device and the runs train on the CPU). On a one-GPU machine the
second id names no device, and the runs given it train on the CPU as well.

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
from dreamer_peac.sweep import ATTEMPTS, SweepOptions, read_attempts, task_options  # noqa: E402

TINY = ["preset=small", "model.obs=state", "env.episode_frames=40", "train.batch_size=4", "train.batch_length=8",
        "train.seed_frames=80", "train.train_every=40", "train.log_every=80", "train.replay_capacity=10000",
        "model.horizon=3", "logger.tensorboard=false", "train.snapshot_frames=[]", "train.frames=160"]
FT = ["finetune.train.frames=160", "finetune.train.seed_frames=80", "finetune.train.eval_every=160",
      "finetune.train.eval_episodes=1", "finetune.env.eval_embodiments=0,5"]


@pytest.fixture(scope="module")
def root(tmp_path_factory):
    before = os.environ.get("CUDA_VISIBLE_DEVICES")
    os.environ["CUDA_VISIBLE_DEVICES"] = "0,1"   # Ray's processes inherit it, as on a GPU machine
    try:
        ray.init(address="local", num_cpus=2, num_gpus=2, include_dashboard=False, log_to_driver=False,
                 object_store_memory=100 * 1024 ** 2)
    finally:
        if before is None:
            del os.environ["CUDA_VISIBLE_DEVICES"]
        else:
            os.environ["CUDA_VISIBLE_DEVICES"] = before
    assert {n["NodeManagerAddress"] for n in ray.nodes()} == {"127.0.0.1"}
    yield tmp_path_factory.mktemp("sweep")
    ray.shutdown()


def sweep(root, *words, options=()):
    return main(["sweep", *words, *TINY, "--root", str(root), "--refresh", "0.2", "--reps", "50", *options])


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
    # seed 1's pre-training asks for CUDA in a run given no GPU (--gpus-per-run 0), which sees no CUDA
    # device on any machine: a config error at run time
    rc = sweep(root, "methods=peac", "suites=walker_mass", "seeds=1", "tasks=stand", *FT, "train.device=cuda")
    assert rc == 1
    rows = table(root)
    pre, ft = rows["peac-walker_mass/s1/pretrain"], rows["peac-walker_mass/s1/finetune-stand"]
    assert pre["state"] == "failed" and "cuda" in pre["note"] and pre["attempts"] == "1"  # not retried
    assert ft["state"] == "skipped" and "peac-walker_mass/s1/pretrain failed" in ft["note"]
    assert not (root / "peac-walker_mass" / "s1" / "finetune-stand").exists()
    assert "failed" in capsys.readouterr().err


def test_zero_gpu_runs_see_no_cuda_device(root):
    """Ray 2.60 leaves CUDA_VISIBLE_DEVICES alone for zero-GPU tasks (so they would see every GPU); every
    attempt so far (--gpus-per-run 0) ran with it empty, on a node that has GPUs."""
    attempts = [a for run in root.rglob(ATTEMPTS) for a in read_attempts(run.parent) if "pid" in a]
    assert len(attempts) >= 4
    assert all(a["gpus"] == [] and a["cuda_visible_devices"] == "" for a in attempts), attempts
    def probe_env():   # nested: shipped by value (the workers cannot import this test module)
        return os.environ.get("CUDA_VISIBLE_DEVICES")

    # the premise: a zero-GPU task with Ray's own options sees the GPUs of the node's environment
    assert ray.get(ray.remote(num_cpus=1, num_gpus=0)(probe_env).remote()) == "0,1"
    assert ray.get(ray.remote(**task_options(SweepOptions()))(probe_env).remote()) == ""


def test_gpu_runs_see_only_their_gpu_in_a_fresh_worker(root):
    words = ["methods=peac", "suites=walker_mass", "seeds=2,3", "tasks=stand", *FT]
    assert sweep(root, *words, options=["--gpus-per-run", "1"]) == 0
    runs = [root / "peac-walker_mass" / f"s{seed}" / r for seed in (2, 3) for r in ("pretrain", "finetune-stand")]
    attempts = [a for run in runs for a in read_attempts(run) if "pid" in a]
    assert len(attempts) == 4
    for a in attempts:
        assert len(a["gpus"]) == 1 and a["gpus"][0] in ("0", "1")
        assert a["cuda_visible_devices"] == a["gpus"][0]  # only the GPU Ray gave it
    # one worker process per GPU run: no run inherits another's CUDA context (nor a CPU run's process)
    assert len({a["pid"] for a in attempts}) == 4
    earlier = {a["pid"] for run in root.rglob(ATTEMPTS) if run.parent not in runs for a in read_attempts(run.parent)
               if "pid" in a}
    assert earlier and not earlier & {a["pid"] for a in attempts}
    assert task_options(SweepOptions(gpus_per_run=0.5))["max_calls"] == 1
    assert "max_calls" not in task_options(SweepOptions())

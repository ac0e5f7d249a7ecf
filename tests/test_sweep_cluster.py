"""A sweep on a two-node Ray cluster, simulated on this machine on the loopback address only: the second
node dies in the middle of a run; the run is retried on the head, resumes from its checkpoint, the
table says so, and the report comes out whole. Slow (about 2-4 minutes); bounded by TIMEOUT_S.

Every Ray process here (the nodes, the sweep's driver, the workers) has RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER=0,
Ray's switch that keeps addresses on 127.0.0.1 (ray/_private/services.py get_node_ip_address): without
it Ray 2.60 replaces an explicit 127.0.0.1 by the machine's own address (resolve_ip_for_localhost),
and with it `ray start` refuses to add a second node, so both nodes come from Ray's own multi-node
launcher (ray.cluster_utils.Cluster, what Ray's tests use) in a helper process. The head has one CPU
and the second node one CPU of its own (and a `second_node` resource that nothing asks for), so of the
two pre-trainings, each asking for one CPU, one runs on each node.
"""
import csv
import json
import os
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import pytest

pytest.importorskip("ray")

from dreamer_peac.sweep import read_attempts  # noqa: E402

pytestmark = pytest.mark.slow
TIMEOUT_S = 480
LOOPBACK = "127.0.0.1"

CLUSTER = r"""
import json, sys
import ray
import ray._private.utils
from ray.cluster_utils import Cluster
tmp = sys.argv[1]
# Cluster records its address in /tmp/ray/ray_current_cluster, where a plain ray.init() on this machine would
# then look for it: leave that file alone
ray._private.utils.write_ray_address = lambda *args, **kwargs: None
c = Cluster(initialize_head=True, head_node_args=dict(num_cpus=1, num_gpus=0, node_ip_address="127.0.0.1",
            include_dashboard=False, object_store_memory=100 * 2**20, temp_dir=tmp,
            _system_config={"health_check_period_ms": 1000, "health_check_failure_threshold": 3}))
second = c.add_node(num_cpus=1, num_gpus=0, node_ip_address="127.0.0.1", resources={"second_node": 1},
                    object_store_memory=100 * 2**20)
print(json.dumps(dict(address=c.address, head=c.head_node.node_id, second=second.node_id,
                      ips=[c.head_node.node_ip_address, second.node_ip_address])), flush=True)
for line in sys.stdin:
    if line.strip() == "kill":           # the second node is lost: every process of it, no goodbye
        c.remove_node(second, allow_graceful=False)
        print(json.dumps(dict(killed=second.node_id)), flush=True)
    elif line.strip() == "exit":
        break
c.shutdown()
"""

TINY = ["preset=small", "model.obs=state", "env.episode_frames=40", "train.batch_size=4", "train.batch_length=8",
        "train.seed_frames=80", "train.train_every=40", "train.log_every=80", "train.replay_capacity=10000",
        "model.horizon=3", "logger.tensorboard=false", "train.snapshot_frames=[]", "train.frames=480",
        "train.checkpoint_minutes=0"]  # a checkpoint at every episode end
FT = ["finetune.train.frames=160", "finetune.train.seed_frames=80", "finetune.train.eval_every=160",
      "finetune.train.eval_episodes=1", "finetune.env.eval_embodiments=0,5"]


def frame_of(run: Path) -> int:
    return max((int(p.stem.split("_")[1]) for p in (run / "checkpoints").glob("ckpt_*.pt")), default=0)


def test_a_lost_node_s_run_resumes_on_the_head(tmp_path):
    deadline = time.time() + TIMEOUT_S
    env = dict(os.environ, RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER="0", RAY_USAGE_STATS_ENABLED="0", PYTHONUNBUFFERED="1")
    ray_tmp = tempfile.mkdtemp(prefix="rc", dir="/tmp")   # short: Ray's socket paths must fit 107 bytes
    root = tmp_path / "sweep"
    cluster = subprocess.Popen([sys.executable, "-c", CLUSTER, ray_tmp], stdin=subprocess.PIPE, stdout=subprocess.PIPE,
                               text=True, env=env, start_new_session=True)
    driver = None
    try:
        info = json.loads(cluster.stdout.readline())
        assert info["ips"] == [LOOPBACK, LOOPBACK] and info["address"].startswith(LOOPBACK + ":")
        cmd = [sys.executable, "-m", "dreamer_peac.cli", "sweep", "methods=peac", "suites=walker_mass", "seeds=0,1",
               "tasks=stand", *TINY, *FT, "--root", str(root), "--address", info["address"], "--refresh", "0.5",
               "--reps", "50"]
        driver = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, env=env,
                                  start_new_session=True)
        pre = {s: root / "peac-walker_mass" / f"s{s}" / "pretrain" for s in (0, 1)}
        victim = killed_at = worker = None
        while victim is None and time.time() < deadline and driver.poll() is None:
            for run in pre.values():
                starts = [a for a in read_attempts(run) if "pid" in a]
                if starts and starts[-1]["node"] == info["second"] and 160 <= frame_of(run) < 480:
                    victim, killed_at, worker = run, frame_of(run), starts[-1]["pid"]
                    cluster.stdin.write("kill\n")
                    cluster.stdin.flush()
                    assert json.loads(cluster.stdout.readline())["killed"] == info["second"]
                    break
            time.sleep(0.2)
        assert victim is not None, "no run of the second node reached a checkpoint before the end"
        # remove_node kills the node's own processes; its workers are left to notice their raylet is gone.
        # A lost machine takes them with it: after a few seconds, this one goes the same way
        worker_exit_s = None
        t_kill = time.time()
        while time.time() - t_kill < 10:
            try:
                os.kill(worker, 0)
            except ProcessLookupError:
                worker_exit_s = round(time.time() - t_kill, 1)
                break
            time.sleep(0.2)
        if worker_exit_s is None:
            os.kill(worker, signal.SIGKILL)
        out, _ = driver.communicate(timeout=max(10, deadline - time.time()))
        assert driver.returncode == 0, out[-3000:]
    finally:
        for proc in (driver, cluster):
            if proc is not None and proc.poll() is None:
                os.killpg(proc.pid, signal.SIGKILL)
        if cluster.poll() is None:
            cluster.wait(30)
        subprocess.run(["rm", "-rf", ray_tmp])

    starts = [a for a in read_attempts(victim) if "pid" in a]
    assert [a["node"] for a in starts] == [info["second"], info["head"]], starts
    assert starts[1]["resumed_from"] >= killed_at >= 160      # from the checkpoint, not from frame 0
    assert f"resumed from checkpoint at frame {starts[1]['resumed_from']}" in (victim / "run.log").read_text()
    assert frame_of(victim) == 480
    rows = {r["run"]: r for r in csv.DictReader((root / "sweep.csv").open())}
    assert {r["state"] for r in rows.values()} == {"done"} and len(rows) == 4
    row = rows[str(victim.relative_to(root))]
    assert row["attempts"] == "2" and row["frames"] == "480"
    note = row["note"]
    print(f"table note: {note}; killed at checkpoint frame {killed_at}; the run's worker exited by itself "
          f"{worker_exit_s} s after its node (None: still alive after 10 s, killed)")
    assert "retried" in note and f"node {info['second'][:8]}" in note and f"node {info['head'][:8]}" in note, note
    assert f"resumed at frame {starts[1]['resumed_from']}" in note, note
    other = next(r for r in pre.values() if r != victim)
    assert len([a for a in read_attempts(other) if "pid" in a]) == 1 and rows[str(other.relative_to(root))]["note"] == ""
    # the report: both fine-tunings, each evaluated on both embodiments
    assert "report of 2 fine-tuning runs" in out, out[-3000:]
    for s in (0, 1):
        evals = [json.loads(line) for line in (root / "peac-walker_mass" / f"s{s}" / "finetune-stand" / "eval.jsonl")
                 .read_text().splitlines()]
        assert sorted(e["embodiment_id"] for e in evals) == [0, 5]
    assert any((root / "report").rglob("*.md")) and any((root / "report").rglob("*.csv"))

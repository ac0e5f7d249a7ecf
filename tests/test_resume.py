"""Resume after SIGKILL: run the same command again and it continues from the checkpoint."""
import json
import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import torch

ARGS = ["preset=small", "env.suite=walker_mass", "model.obs=state", "env.episode_frames=60", "train.batch_size=4",
        "train.batch_length=8", "train.seed_frames=120", "train.train_every=30", "train.log_every=60",
        "train.replay_capacity=20000", "model.horizon=4", "logger.tensorboard=false", "logger.progress=false",
        "train.checkpoint_minutes=0", "train.snapshot_frames=[]", "train.frames=1500", "method=peac_lbs"]


def command(run_dir):
    return [sys.executable, "-m", "dreamer_peac.cli", "pretrain", *ARGS, f"run_dir={run_dir}"]


def checkpoints(run_dir):
    return sorted((Path(run_dir) / "checkpoints").glob("ckpt_*.pt"))


def test_resume_after_sigkill(tmp_path):
    run = tmp_path / "run"
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    proc = subprocess.Popen(command(run), stdout=subprocess.PIPE, stderr=subprocess.STDOUT, env=env,
                            start_new_session=True)
    deadline = time.time() + 240
    try:
        # wait for the second checkpoint (well into training), then kill without warning
        while len(checkpoints(run)) < 2 or int(checkpoints(run)[-1].stem.split("_")[1]) < 360:
            assert proc.poll() is None, proc.stdout.read().decode()
            assert time.time() < deadline, "no checkpoint written in time"
            time.sleep(0.2)
    finally:
        os.killpg(proc.pid, signal.SIGKILL)
        proc.wait()
    assert len(checkpoints(run)) <= 2  # the last two are kept
    latest = checkpoints(run)[-1]
    state = torch.load(latest, map_location="cpu", weights_only=True)
    frames = state["counters"]["frames"]
    assert frames < 1500

    out = subprocess.run(command(run), capture_output=True, text=True, env=env, timeout=300)
    assert out.returncode == 0, out.stdout + out.stderr
    text = out.stdout + out.stderr
    m = re.search(r"resumed from checkpoint at frame (\d+) \(\d+ updates, replay (\d+) steps\)", text)
    assert m, text
    resumed_frames, replay_steps = int(m.group(1)), int(m.group(2))
    assert resumed_frames >= frames  # the checkpoint we read, or one written just before the kill
    final = torch.load(checkpoints(run)[-1], map_location="cpu", weights_only=True)
    assert final["counters"]["frames"] >= 1500
    # the replay size after resume is the checkpoint's, not what was on disk at the kill
    if resumed_frames == frames:
        assert replay_steps == sum(e[2] for e in state["replay"]["episodes"])  # [seq, start, length]
    # metrics are not duplicated past the resume point
    steps = [json.loads(l)["step"] for l in (run / "metrics.jsonl").read_text().splitlines()]
    assert steps == sorted(steps) and len(steps) == len(set(steps))

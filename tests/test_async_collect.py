"""Asynchronous collection (train.async_collect): the env workers step while the learner updates.

What must hold: the update/frame ratio is the configured one, every update sees the same replay as in a
synchronous run, the updates really run while a step is in flight, a kill or an error leaves a run
that resumes with consistent counters and replay, and the tiny pretrain -> finetune -> eval pipeline
runs with it on. Tiny state-only runs on 2 embodiments (2 worker processes) keep it fast.
"""
import functools
import json
import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import torch

from dreamer_peac.cli import main

SEED_FRAMES, TRAIN_EVERY = 80, 20
STATE = ["preset=small", "model.obs=state", "env.suite=walker_mass", "env.embodiments=0,1", "env.parallel=true",
         "env.episode_frames=40", "train.batch_size=4", "train.batch_length=8", f"train.seed_frames={SEED_FRAMES}",
         f"train.train_every={TRAIN_EVERY}", "train.log_every=40", "train.replay_capacity=10000", "model.horizon=3",
         "logger.progress=false", "logger.tensorboard=false", "train.snapshot_frames=[]", "method=peac_lbs"]
ASYNC = ["train.async_collect=true"]


def due(frames: int) -> int:
    """Updates the schedule has run once the counters reach `frames` (schedule.Cadence): the last vector step
    (2 slots x action repeat 2 = 4 frames) updated at the frames taken before it."""
    done = frames - 4
    return (done - SEED_FRAMES) // TRAIN_EVERY + 1 if done >= SEED_FRAMES else 0


def read_jsonl(path):
    return [json.loads(line) for line in Path(path).read_text().splitlines() if line.strip()]


def checkpoints(run_dir):
    return sorted((Path(run_dir) / "checkpoints").glob("ckpt_*.pt"))


def load(path):
    return torch.load(path, map_location="cpu", weights_only=False)


def assert_consistent(state):
    """A checkpoint's counters and replay agree with each other and with the schedule."""
    c = state["counters"]
    assert c["updates"] == due(c["frames"]), c
    steps = sum(e[2] for e in state["replay"]["episodes"])  # [seq, start, length]
    # every agent step so far is committed (2 slots, 2 frames per agent step), plus the final obs of each
    # finished episode; at an episode boundary (80 frames) the counters hold only finished episodes
    finished = sum(c["episodes"]) - (0 if c["frames"] % 80 == 0 else 2)
    assert steps == c["frames"] // 2 + finished, (steps, c)


@pytest.fixture
def spy(monkeypatch):
    """Records, at every update, the committed replay size and whether a vector-env step was in flight."""
    from dreamer_peac.backbones.dreamer import agent as agent_mod
    from dreamer_peac import replay as replay_mod
    from envs import vector as vector_mod

    seen = dict(replays=[], vectors=[], updates=[])
    for cls, key in ((replay_mod.Replay, "replays"), (vector_mod.VectorEnv, "vectors")):
        init = cls.__init__

        def wrapped(self, *a, _init=init, _key=key, **k):
            seen[_key].append(self)
            _init(self, *a, **k)
        monkeypatch.setattr(cls, "__init__", wrapped)
    update = agent_mod.Agent.update

    def recording(self, batch):
        seen["updates"].append((len(seen["replays"][-1]), seen["vectors"][-1]._pending))
        return update(self, batch)
    monkeypatch.setattr(agent_mod.Agent, "update", recording)
    return seen


def test_step_async_returns_what_the_single_envs_return():
    from envs import make_env
    from envs.vector import VectorEnv

    fns = [functools.partial(make_env, "walker_mass", "walk", eid, episode_frames=8, pixels=False,
                            obs_state=True) for eid in (0, 1)]
    actions = np.random.default_rng(0).uniform(-1, 1, (4, 2, 6)).astype(np.float32)
    with VectorEnv(fns) as vec:
        vec.reset(seeds=[3, 4])
        got = []
        for a in actions:
            vec.step_async(a)
            with pytest.raises(RuntimeError, match="step_wait"):
                vec.reset_one(0, seed=1)  # nothing else while a step is in flight
            got.append(vec.step_wait())
        vec.step_async(actions[0])        # closing with a step in flight drains it
    assert not any(p.is_alive() for p in vec._procs)
    for k, fn in enumerate(fns):
        env = fn()
        env.reset(seed=[3, 4][k])
        for t, a in enumerate(actions):
            o, r, te, tr, _ = env.step(a[k])
            np.testing.assert_array_equal(got[t][0]["state"][k], o["state"])
            assert got[t][1][k] == r and got[t][3][k] == tr
        env.close()


def test_async_keeps_the_ratio_and_the_replay_each_update_sees(tmp_path, spy):
    runs = {}
    for name, extra in (("sync", []), ("async", ASYNC)):
        spy["updates"].clear()
        run = tmp_path / name
        assert main(["pretrain", *STATE, *extra, "train.frames=400", f"run_dir={run}"]) == 0
        runs[name] = list(spy["updates"])
        state = load(checkpoints(run)[-1])
        assert state["counters"]["frames"] == 400
        assert_consistent(state)
        logged = [(m["step"], m["updates"]) for m in read_jsonl(run / "metrics.jsonl") if "updates" in m]
        # the first episodes commit at frame 84 (2 slots x 20 steps x 2 frames, then the next step)
        assert all(u == due(f) for f, u in logged if f >= 100), logged
    assert len(runs["async"]) == due(400)
    assert [n for n, _ in runs["async"]] == [n for n, _ in runs["sync"]]  # same replay at every update
    assert all(pending for _, pending in runs["async"])      # each update overlapped an env step
    assert not any(pending for _, pending in runs["sync"])


def test_an_error_with_a_step_in_flight_leaves_a_run_that_resumes(tmp_path, spy, monkeypatch):
    from dreamer_peac.backbones.dreamer import agent as agent_mod

    run = tmp_path / "err"
    update = agent_mod.Agent.update  # the spy's

    def failing(self, batch):
        if len(spy["updates"]) >= 12:  # past the first checkpoints (every episode boundary)
            raise agent_mod.NonFiniteLossError("wm_loss is nan (injected)")
        return update(self, batch)
    monkeypatch.setattr(agent_mod.Agent, "update", failing)
    args = ["pretrain", *STATE, *ASYNC, "train.checkpoint_minutes=0", "train.frames=600", f"run_dir={run}"]
    assert main(args) == 2
    vec = spy["vectors"][-1]
    assert vec._closed and not any(p.is_alive() for p in vec._procs)  # no worker left behind
    before = load(checkpoints(run)[-1])
    assert_consistent(before)
    assert before["counters"]["frames"] < 600

    monkeypatch.setattr(agent_mod.Agent, "update", update)
    assert main(args) == 0
    assert "resumed from checkpoint" in (run / "run.log").read_text()
    final = load(checkpoints(run)[-1])
    assert final["counters"]["frames"] == 600
    assert_consistent(final)


def test_async_run_killed_resumes_with_consistent_counters_and_replay(tmp_path):
    run = tmp_path / "kill"
    cmd = [sys.executable, "-m", "dreamer_peac.cli", "pretrain", *STATE, *ASYNC, "train.checkpoint_minutes=0",
           "train.frames=1200", f"run_dir={run}"]
    env = dict(os.environ, PYTHONUNBUFFERED="1", OMP_NUM_THREADS="1")
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, env=env,
                            start_new_session=True)
    deadline = time.time() + 180
    try:
        while not checkpoints(run) or int(checkpoints(run)[-1].stem.split("_")[1]) < 320:
            assert proc.poll() is None, proc.stdout.read().decode()
            assert time.time() < deadline, "no checkpoint written in time"
            time.sleep(0.1)
    finally:
        os.kill(proc.pid, signal.SIGKILL)  # the learner only: its env workers must go by themselves
        proc.wait()
    while True:  # the workers see their pipe close and exit
        try:
            os.killpg(proc.pid, 0)
        except ProcessLookupError:
            break
        assert time.time() < deadline + 20, "env workers outlived the killed learner"
        time.sleep(0.2)
    state = load(checkpoints(run)[-1])
    assert_consistent(state)
    frames = state["counters"]["frames"]
    assert frames < 1200

    out = subprocess.run(cmd, capture_output=True, text=True, env=env, timeout=300)
    assert out.returncode == 0, out.stdout + out.stderr
    m = re.search(r"resumed from checkpoint at frame (\d+) \((\d+) updates, replay (\d+) steps\)",
                  out.stdout + out.stderr)
    assert m, out.stdout + out.stderr
    resumed, updates, steps = map(int, m.groups())
    assert resumed >= frames and updates == due(resumed)
    if resumed == frames:  # the replay is the checkpoint's, not what was on disk at the kill
        assert steps == sum(e[2] for e in state["replay"]["episodes"])
    final = load(checkpoints(run)[-1])
    assert final["counters"]["frames"] == 1200
    assert_consistent(final)
    logged = [json.loads(l)["step"] for l in (run / "metrics.jsonl").read_text().splitlines()]
    assert logged == sorted(logged) and len(logged) == len(set(logged))  # nothing logged twice


def test_pretrain_finetune_eval_with_async_collection(tmp_path):
    tiny = ["preset=small", "env.suite=walker_mass", "env.embodiments=0,1", "env.parallel=true", *ASYNC,
            "env.episode_frames=40", "train.batch_size=4", "train.batch_length=8", "train.train_every=20",
            "train.log_every=80", "train.replay_capacity=20000", "model.horizon=3", "logger.progress=false",
            "logger.tensorboard=false"]
    pre = tmp_path / "pre"
    assert main(["pretrain", "method=peac_lbs", *tiny, "train.frames=240", "train.seed_frames=80",
                 "train.snapshot_frames=[]", f"run_dir={pre}"]) == 0
    assert (pre / "snapshots" / "240.pt").exists()
    ft = tmp_path / "ft"
    assert main(["finetune", f"snapshot={pre / 'snapshots' / '240'}", "task=walk", *tiny, "train.frames=160",
                 "train.seed_frames=80", "train.eval_every=160", "train.eval_episodes=1",
                 "env.eval_embodiments=0,5", f"run_dir={ft}"]) == 0
    rows = read_jsonl(ft / "eval.jsonl")
    assert [(r["frame"], r["embodiment_id"], r["split"]) for r in rows] == [(160, 0, "train"), (160, 5, "unseen")]
    assert all(np.isfinite(r["return_mean"]) for r in rows)
    assert any("episode/return" in m for m in read_jsonl(ft / "metrics.jsonl"))  # rewards reach replay
    assert load(checkpoints(ft)[-1])["counters"]["frames"] == 160


def test_async_without_worker_processes_is_refused_before_compute(tmp_path, capsys):
    assert main(["pretrain", *STATE, *ASYNC, "env.parallel=false", f"run_dir={tmp_path / 'r'}"]) == 2
    assert "env.parallel=true" in capsys.readouterr().err

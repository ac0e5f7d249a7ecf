"""End to end on the CPU: pretrain -> snapshot -> finetune -> eval on train and unseen embodiments.

Tiny settings: the small model, 40-step episodes, a few hundred frames. These check the plumbing and
the files, not learning (the learning checks are in test_learning.py, behind the `slow` marker).
"""
import json
from pathlib import Path

import numpy as np
import pytest

from dreamer_peac.cli import main

TINY = ["preset=small", "env.suite=walker_mass", "env.episode_frames=80", "train.batch_size=4",
        "train.batch_length=8", "train.seed_frames=160", "train.train_every=40", "train.log_every=160",
        "train.replay_capacity=20000", "model.horizon=5", "logger.progress=false", "logger.tensorboard=false"]


def read_jsonl(path):
    return [json.loads(line) for line in Path(path).read_text().splitlines() if line.strip()]


@pytest.mark.parametrize("method", ["peac_lbs", "peac_diayn"])
def test_pretrain_finetune_eval(tmp_path, method):
    pre = tmp_path / "pre"
    assert main(["pretrain", f"method={method}", *TINY, "train.frames=480", "train.snapshot_frames=[240]",
                 f"run_dir={pre}"]) == 0
    assert (pre / "snapshots" / "240.pt").exists() and (pre / "snapshots" / "480.pt").exists()
    assert (pre / "config.yaml").exists()
    metrics = read_jsonl(pre / "metrics.jsonl")
    assert metrics and not (pre / "eval.jsonl").exists()  # no evaluation during pre-training
    assert not any(k.startswith("episode/return") for m in metrics for k in m)  # reward-free

    if method == "peac_lbs":  # bad fine-tuning input fails before any compute
        snap = f"snapshot={pre / 'snapshots' / '480'}"
        assert main(["finetune", snap, "task=backflip", f"run_dir={tmp_path / 'x'}"]) == 2
        assert main(["finetune", snap, "task=walk", "suite=quadruped_mass", f"run_dir={tmp_path / 'y'}"]) == 2
        assert main(["finetune", snap, "task=walk", "method=diayn", f"run_dir={tmp_path / 'z'}"]) == 2

    ft = tmp_path / "ft"
    assert main(["finetune", f"snapshot={pre / 'snapshots' / '480'}", "task=walk", "train.frames=320",
                 "train.seed_frames=160", "train.eval_every=160", "train.eval_episodes=1",
                 "logger.progress=false", f"run_dir={ft}"]) == 0
    log = (ft / "run.log").read_text()
    assert "copied" in log and "wm.encoder" in log
    rows = read_jsonl(ft / "eval.jsonl")
    frames = sorted({r["frame"] for r in rows})
    assert frames == [160, 320]
    for f in frames:
        at = [r for r in rows if r["frame"] == f]
        assert sorted(r["embodiment_id"] for r in at) == list(range(9))  # 5 training + 4 unseen
        assert {r["split"] for r in at if r["embodiment_id"] >= 5} == {"unseen"}
        assert all(np.isfinite(r["return_mean"]) and r["return_mean"] >= 0 for r in at)
        assert all(r["method"] == method and r["task"] == "walk" for r in at)
    csv_lines = (ft / "eval.csv").read_text().splitlines()
    assert len(csv_lines) == 1 + len(rows)

    # eval of the fine-tuned checkpoint on unseen embodiments only
    ckpt = sorted((ft / "checkpoints").glob("ckpt_*.pt"))[-1]
    out = tmp_path / "ev"
    assert main(["eval", "--snapshot", str(ckpt), "--embodiments", "unseen", "--episodes", "1",
                 "--out", str(out)]) == 0
    ev = read_jsonl(out / "eval.jsonl")
    assert sorted(r["embodiment_id"] for r in ev) == [5, 6, 7, 8]

    if method == "peac_lbs":
        # t-SNE of latent states on the unseen embodiments, from the pre-training snapshot
        ts = tmp_path / "tsne"
        assert main(["tsne", f"snapshot={pre / 'snapshots' / '480.pt'}", "embodiments=unseen", "episodes=1",
                     f"out={ts}"]) == 0
        import csv
        rows = list(csv.DictReader((ts / "tsne.csv").open()))
        assert len(rows) == 4 * 40  # 4 unseen embodiments x 40 agent steps
        assert sorted({int(r["embodiment_id"]) for r in rows}) == [5, 6, 7, 8]
        assert (ts / "tsne.png").stat().st_size > 0
        # the report over the fine-tuning run
        rep = tmp_path / "report"
        assert main(["report", str(tmp_path), "--out", str(rep), "--reps", "100"]) == 0
        assert any(rep.glob("*.md")) and any(rep.glob("*.csv"))


def test_pretraining_never_reads_the_env_reward(tmp_path, monkeypatch):
    """Every env reward is NaN: if pre-training fed it anywhere, the loss would be NaN and the run
    would stop with NonFiniteLossError."""
    import envs

    real = envs.make_env

    class NaNReward:
        def __init__(self, env):
            self.env = env

        def __getattr__(self, name):
            return getattr(self.env, name)

        def step(self, action):
            obs, _, term, trunc, info = self.env.step(action)
            return obs, float("nan"), term, trunc, info

    monkeypatch.setattr(envs, "make_env", lambda *a, **k: NaNReward(real(*a, **k)))
    run = tmp_path / "nan"
    assert main(["pretrain", "method=peac_lbs", *TINY, "train.frames=400", "train.snapshot_frames=[]",
                 f"run_dir={run}"]) == 0
    metrics = read_jsonl(run / "metrics.jsonl")
    losses = [v for m in metrics for k, v in m.items() if "loss" in k and isinstance(v, float)]
    assert losses and all(np.isfinite(losses))


def test_pretraining_replay_has_no_reward_key():
    from types import SimpleNamespace

    from dreamer_peac.config import load_config
    from dreamer_peac.trainer import replay_spec

    agent = SimpleNamespace(replay_spec={})
    obs = {"image": ((3, 64, 64), np.dtype(np.uint8))}
    assert "reward" not in replay_spec(load_config(["phase=pretrain"]), obs, 6, agent)
    assert "reward" in replay_spec(load_config(["phase=train"]), obs, 6, agent)


def test_bad_input_errors_before_compute(tmp_path, capsys):
    pre = tmp_path / "pre"
    assert main(["pretrain", "method=nope", f"run_dir={pre}"]) == 2
    assert "nope" in capsys.readouterr().err
    assert main(["pretrain", "method=peac", "suite=cheetah_mass", f"run_dir={pre}"]) == 2
    assert "cheetah_mass" in capsys.readouterr().err
    assert main(["finetune", f"snapshot={tmp_path / 'missing'}", "task=walk"]) == 2
    assert "missing" in capsys.readouterr().err
    bad = tmp_path / "bad.pt"
    bad.write_bytes(b"not a checkpoint")
    assert main(["finetune", f"snapshot={bad}", "task=walk"]) == 2
    assert "bad.pt" in capsys.readouterr().err


def test_robosuite_lift_pretrain_finetune_eval_covers_jaco(tmp_path):
    pytest.importorskip("robosuite")
    rs = ["preset=small", "env.suite=robosuite_lift", "env.episode_frames=40", "train.batch_size=4",
          "train.batch_length=8", "train.train_every=40", "train.log_every=80", "train.replay_capacity=20000",
          "model.horizon=4", "logger.progress=false", "logger.tensorboard=false"]
    pre = tmp_path / "pre"
    assert main(["pretrain", "method=peac", *rs, "train.frames=160", "train.seed_frames=80",
                 "train.snapshot_frames=[]", f"run_dir={pre}"]) == 0
    ft = tmp_path / "ft"
    assert main(["finetune", f"snapshot={pre / 'snapshots' / '160'}", "task=lift", "train.frames=80",
                 "train.seed_frames=40", "train.eval_every=80", "train.eval_episodes=1", "logger.progress=false",
                 f"run_dir={ft}"]) == 0
    rows = read_jsonl(ft / "eval.jsonl")
    assert [(r["embodiment_name"], r["split"]) for r in rows] == [
        ("Panda", "train"), ("IIWA", "train"), ("Kinova3", "train"), ("Jaco", "unseen")]
    assert all(np.isfinite(r["return_mean"]) for r in rows)

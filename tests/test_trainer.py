"""The training loop's promises: resume rules, a non-finite loss stops the run cleanly, the protocol grid."""
import json
from pathlib import Path

import pytest

from dreamer_peac.cli import main
from dreamer_peac.config import ConfigError
from dreamer_peac.rundir import prepare_run

STATE = ["preset=small", "model.obs=state", "env.suite=walker_mass", "env.episode_frames=40",
         "train.batch_size=4", "train.batch_length=8", "train.seed_frames=80", "train.train_every=40",
         "train.log_every=80", "train.replay_capacity=10000", "model.horizon=3", "logger.progress=false",
         "logger.tensorboard=false", "train.snapshot_frames=[]"]


def fake_checkpoint(run_dir: Path):
    (run_dir / "checkpoints").mkdir(parents=True)
    (run_dir / "checkpoints" / "ckpt_000000000100.pt").write_bytes(b"x")


def test_resume_refuses_shape_changes_and_notes_safe_ones(tmp_path):
    run = tmp_path / "r"
    cfg, run_dir, resumed = prepare_run(["preset=small", "method=peac", f"run_dir={run}"], ["phase=pretrain"])
    assert not resumed and (run / "config.yaml").exists()
    fake_checkpoint(run)
    with pytest.raises(ConfigError, match=r"model\.rssm\.deter"):
        prepare_run(["preset=small", "method=peac", f"run_dir={run}", "model.rssm.deter=32"], ["phase=pretrain"])
    notes = []
    cfg, _, resumed = prepare_run(["preset=small", "method=peac", f"run_dir={run}", "train.frames=1234"], ["phase=pretrain"],
                                  log=notes.append)
    assert resumed and cfg.train.frames == 1234
    assert any("train.frames" in n and "1234" in n for n in notes)
    # --resume with no overrides keeps the saved config as it is
    cfg, _, resumed = prepare_run([], resume_dir=str(run), log=notes.append)
    assert resumed and cfg.train.frames == 1234 and cfg.preset == "small"


def test_resume_of_a_folder_without_checkpoint_is_an_error(tmp_path):
    with pytest.raises(ConfigError, match="no config.yaml"):
        prepare_run([], resume_dir=str(tmp_path / "nothing"))
    cfg, run_dir, _ = prepare_run(["preset=small", "method=peac", f"run_dir={tmp_path / 'r'}"], ["phase=pretrain"])
    with pytest.raises(ConfigError, match="no checkpoint"):
        prepare_run([], resume_dir=str(run_dir))


def test_non_finite_loss_stops_and_keeps_the_last_checkpoint(tmp_path, monkeypatch, capsys):
    from dreamer_peac.backbones.dreamer import agent as agent_mod

    run = tmp_path / "nan"
    assert main(["pretrain", "method=peac", *STATE, "train.frames=240", f"run_dir={run}"]) == 0
    ckpts = sorted((run / "checkpoints").glob("ckpt_*.pt"))
    before = {p.name: p.read_bytes() for p in ckpts}

    def poisoned(self, batch):
        raise agent_mod.NonFiniteLossError("wm_loss is nan")

    monkeypatch.setattr(agent_mod.Agent, "update", poisoned)
    assert main(["pretrain", "method=peac", *STATE, "train.frames=480", f"run_dir={run}"]) == 2
    err = capsys.readouterr().err
    assert "nan" in err and "checkpoint" in err
    after = {p.name: p.read_bytes() for p in sorted((run / "checkpoints").glob("ckpt_*.pt"))}
    assert after == before


def test_protocol_runs_the_grid(tmp_path):
    root = tmp_path / "grid"
    ft = ["finetune.train.frames=80", "finetune.train.seed_frames=40", "finetune.train.eval_every=80",
          "finetune.train.eval_episodes=1", "finetune.env.eval_embodiments=0,5"]
    assert main(["protocol", "method=peac", *STATE, "train.frames=160", "seeds=0,1", "tasks=stand,walk", *ft,
                 "--root", str(root)]) == 0
    grid = root / "peac-walker_mass"
    for seed in (0, 1):
        assert (grid / f"s{seed}" / "pretrain" / "snapshots" / "160.pt").exists()
        for task in ("stand", "walk"):
            rows = [json.loads(l) for l in (grid / f"s{seed}" / f"finetune-{task}" / "eval.jsonl").read_text().splitlines()]
            assert [(r["embodiment_id"], r["split"], r["task"], r["seed"]) for r in rows] == [
                (0, "train", task, seed), (5, "unseen", task, seed)]
    # running the same grid again finds every run complete and adds nothing
    sizes = {p: p.stat().st_size for p in grid.rglob("eval.jsonl")}
    assert main(["protocol", "method=peac", *STATE, "train.frames=160", "seeds=0,1", "tasks=stand,walk", *ft,
                 "--root", str(root)]) == 0
    assert {p: p.stat().st_size for p in grid.rglob("eval.jsonl")} == sizes
    # a task the suite does not have fails before any compute
    assert main(["protocol", "method=peac", "seeds=0", "tasks=backflip", "--root", str(root)]) == 2

"""backbone=ppo through the house: the registry row, the CLI (pretrain -> finetune -> eval), exact resume,
the errors before any run folder, the fine-tuning hand-over, the methods on PPO."""
from __future__ import annotations

import json

import pytest
import torch

from dreamer_peac.cli import main
from envs.a1 import assets_available

# the runs step real A1 envs: the robot's URDF and meshes come with the a1 extra (pybullet_data)
needs_a1 = pytest.mark.skipif(not assets_available(), reason="A1 assets missing: pip install 'pybullet==3.2.7'")

TINY = ["preset=tiny", "ppo.terrain_levels=2", "ppo.terrain_tracks=2", "ppo.nthread=1",
        "logger.progress=false", "logger.tensorboard=false", "train.log_every=192"]


def _records(path):
    return [json.loads(line) for line in path.read_text().splitlines() if line.strip()]


@pytest.fixture(scope="module")
def pretrained(tmp_path_factory):
    run = tmp_path_factory.mktemp("ppo") / "pre"
    assert main(["pretrain", "backbone=ppo", "method=peac", "env.suite=a1_disabled", "train.frames=384",
                 f"run_dir={run}", *TINY]) == 0
    return run


def test_registry_row_and_methods():
    from dreamer_peac.backbones import registry

    row = registry.get("ppo")
    assert row.obs == ("state",) and row.config_dir == "ppo" and row.vector_env is not None
    assert set(registry.methods_of("ppo")) == {"ppo", "peac", "icm", "rnd", "lbs"}
    assert "ppo" in registry.backbones_of("peac")


@needs_a1
def test_pretrain_finetune_eval_through_the_cli(pretrained, tmp_path):
    metrics = _records(pretrained / "metrics.jsonl")
    assert any("method/context_ce" in m and "ppo/surrogate_loss" in m for m in metrics)
    assert all(m.get("extrinsic_reward", 0) == 0 for m in metrics)          # reward-free
    snap = pretrained / "snapshots" / "384.pt"
    assert snap.is_file()
    ft = tmp_path / "ft"
    assert main(["finetune", f"snapshot={snap}", "env.task=climb", "train.frames=192", "train.eval_every=192",
                 "train.eval_episodes=1", "ppo.eval_steps=20", f"run_dir={ft}", *TINY]) == 0
    log = (ft / "run.log").read_text()
    assert "copied actor_critic" in log
    rows = _records(ft / "eval.jsonl")
    assert {r["backbone"] for r in rows} == {"ppo"} and len({r["embodiment_id"] for r in rows}) == 12
    assert all(r["task"] == "climb" and r["episodes"] == 1 for r in rows)
    from dreamer_peac.analysis.report import run_report

    run_report(tmp_path, tmp_path / "report", reps=10, log=lambda *_: None)
    table = (tmp_path / "report" / "tables" / "a1_disabled_ppo.md").read_text()
    assert "not comparable with the paper's Isaac Gym" in table and "| PEAC |" in table
    assert table.index("| run |") < table.index("| climb |") if "| run |" in table else "run | climb | leap" in table
    ev = tmp_path / "ev"
    assert main(["finetune", f"snapshot={snap}", "env.task=run", "env.embodiments=3", "train.frames=192",
                 "train.eval_every=0", f"run_dir={ev}", *TINY]) == 0
    assert "embodiments [3]" in (ev / "run.log").read_text()          # per-embodiment fine-tuning


@needs_a1
def test_handover_copies_actor_critic_only(pretrained):
    from dreamer_peac.backbones.registry import get, make_agent
    from dreamer_peac.checkpoint import load_snapshot
    from dreamer_peac.config import load_config

    snap = load_snapshot(pretrained / "snapshots" / "384.pt")
    cfg = load_config(["backbone=ppo", "method=peac", "phase=finetune", f"snapshot={pretrained}/snapshots/384.pt",
                       *TINY])
    spec, act = get("ppo").env_spec(cfg)
    agent = make_agent(cfg, spec, act, 12, torch.device("cpu"))
    before = {k: v.clone() for k, v in agent.nets.state_dict().items()}
    assert agent.load_pretrained(snap["agent"]) == ["actor_critic"]
    theirs = snap["agent"]["nets"]
    for k, v in agent.nets.state_dict().items():
        if k.startswith("actor_critic."):
            assert torch.equal(v, theirs[k]), k
        else:   # the discriminator starts fresh
            assert torch.equal(v, before[k]) and not torch.equal(v, theirs[k]), k
    assert not agent.ppo.optimizer.state                 # a fresh optimiser


@needs_a1
def test_resume_is_exact(tmp_path):
    words = ["pretrain", "backbone=ppo", "method=peac", "env.suite=a1_disabled", *TINY]
    straight, split = tmp_path / "straight", tmp_path / "split"
    assert main([*words, "train.frames=384", f"run_dir={straight}"]) == 0
    # stopped mid-rollout (frame 288 = 1.5 rollouts of 8 envs x 24 steps), then resumed to the same end
    assert main([*words, "train.frames=288", f"run_dir={split}"]) == 0
    assert main([*words, "train.frames=384", f"run_dir={split}"]) == 0
    assert "resumed from checkpoint at frame 288" in (split / "run.log").read_text()
    a = torch.load(sorted((straight / "checkpoints").glob("ckpt_*.pt"))[-1], weights_only=True)
    b = torch.load(sorted((split / "checkpoints").glob("ckpt_*.pt"))[-1], weights_only=True)
    for k, v in a["agent"]["nets"].items():
        assert torch.equal(v, b["agent"]["nets"][k]), k
    assert torch.equal(a["env"]["state"], b["env"]["state"]) and torch.equal(a["env"]["levels"], b["env"]["levels"])
    assert torch.equal(a["obs"], b["obs"])
    # the second update's numbers: logged at 384 by both runs (the resumed one logs from frame 288 on)
    ma, mb = (_records(run / "metrics.jsonl")[-1] for run in (straight, split))
    assert ma["step"] == mb["step"] == 384
    assert ma["ppo/surrogate_loss"] == mb["ppo/surrogate_loss"] and ma["method/context_ce"] == mb["method/context_ce"]


@pytest.mark.parametrize("words, message", [
    (["method=diayn"], "method 'diayn' is not implemented on backbone=ppo"),
    (["env.suite=robosuite_lift"], "robosuite_lift"),
    (["env.suite=walker_mass"], "runs the A1 suites only"),
    (["ppo.mini_batches=5"], "do not divide into ppo.mini_batches=5"),
])
def test_bad_inputs_fail_before_any_run_folder(tmp_path, capsys, words, message):
    run = tmp_path / "bad"
    base = ["pretrain", "backbone=ppo", "method=peac", "env.suite=a1_disabled", *TINY, f"run_dir={run}"]
    assert main(base + words) == 2
    assert not run.exists()
    err = capsys.readouterr().err.strip().splitlines()
    assert err and message in err[-1]


@pytest.mark.parametrize("method", ["icm", "rnd", "lbs", "peac"])
def test_methods_give_a_reward_and_train(method):
    """Each method's reward on a rollout is finite and (T, N); one iteration steps its nets."""
    from dreamer_peac.backbones.registry import get, make_agent
    from dreamer_peac.config import load_config

    cfg = load_config(["backbone=ppo", f"method={method}", "phase=pretrain", *TINY])
    spec, act = get("ppo").env_spec(cfg)
    agent = make_agent(cfg, spec, act, 12, torch.device("cpu"))
    T, N, S = cfg.ppo.steps_per_env, cfg.ppo.num_envs, spec["state"][0][0]
    g = torch.Generator().manual_seed(0)
    obs = torch.randn(N, S, generator=g)
    for t in range(T):
        out, _ = agent.policy({"state": obs}, None, "explore")
        nxt = torch.randn(N, S, generator=g)
        done = torch.zeros(N, dtype=torch.bool)
        agent.record(obs, out, torch.zeros(N), done, done, nxt, nxt, torch.arange(N) % 12)
        obs = nxt
    assert agent.ready(None)
    view = agent.ppo.rollout_view(agent.method.history, build_history=False)
    r = agent.method.reward(view)
    assert r.shape == (T, N) and torch.isfinite(r).all()
    before = {k: v.clone() for k, v in agent.nets["method"].state_dict().items()}
    metrics = agent.update(next(agent.batches(None, 0, 0)))
    assert torch.isfinite(metrics["intrinsic_reward"]) and "ppo/value_loss" in metrics
    moved = [k for k, v in agent.nets["method"].state_dict().items() if not torch.equal(v, before[k])]
    assert moved, f"{method}: no parameter of the method moved"

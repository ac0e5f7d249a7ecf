"""The state-based DDPG backbone: networks, n-step sampler, shards, PEAC's R_CE on histories, the
hand-over, the config layering, and a tiny pretrain -> finetune -> eval -> report on the CPU."""
import json
import math
from pathlib import Path

import numpy as np
import pytest
import torch
import torch.nn.functional as F

from dreamer_peac.backbones.registry import backbones_of, check_method, make_agent
from dreamer_peac.config import ConfigError, load_config
from dreamer_peac.backbones.ddpg.agent import DDPGAgent
from dreamer_peac.backbones.ddpg.nets import Actor, Critic, noisy_action
from dreamer_peac.methods.peac import ContextGRU, r_ce
from dreamer_peac.replay import Replay, ReplayError

OBS = {"state": ((5,), np.float32)}


def tiny_cfg(*extra, method="peac", phase="pretrain"):
    words = ["backbone=ddpg", f"method={method}", f"phase={phase}", "ddpg.hidden=16", "train.batch_size=8",
             "ddpg.history=3"]
    if phase == "finetune":
        words.append("snapshot=x")
    return load_config(words + list(extra))


# ---- config and registry ------------------------------------------------------------------------
def test_backbone_layering_and_errors():
    cfg = load_config(["backbone=ddpg"])
    assert (cfg.method.name, cfg.model.obs, cfg.env.action_repeat) == ("ddpg", "state", 1)
    assert (cfg.train.train_every, cfg.train.batch_size, cfg.train.seed_frames) == (2, 1024, 4000)
    assert (cfg.ddpg.hidden, cfg.ddpg.nstep, cfg.ddpg.shards, cfg.ddpg.critic_tau) == (1024, 3, 4, 0.01)
    cpu = load_config(["backbone=ddpg", "preset=cpu", "method=peac"])
    assert (cpu.ddpg.hidden, cpu.train.batch_size, cpu.method.name) == (256, 256, "peac")
    assert load_config([]).backbone == "dreamer" and load_config([]).train.batch_size == 50
    with pytest.raises(ConfigError, match="backbone"):
        load_config(["backbone=sac"])
    with pytest.raises(ConfigError, match="model.obs"):
        load_config(["backbone=ddpg", "model.obs=pixels"])
    with pytest.raises(ConfigError, match="preset"):
        load_config(["backbone=ddpg", "preset=small"])   # the Dreamer's sizes are not DDPG presets
    with pytest.raises(ConfigError):
        load_config(["backbone=ddpg", "ddpg.widht=3"])   # unknown keys stay errors


def test_method_backbone_pairs():
    assert backbones_of("peac") == ["dreamer", "ddpg", "drq", "ppo"]
    assert backbones_of("peac_lbs") == ["dreamer"]
    check_method("ddpg", "peac")
    with pytest.raises(ValueError, match="backbone=dreamer"):
        check_method("ddpg", "peac_lbs")
    with pytest.raises(ValueError, match="unknown method"):
        check_method("ddpg", "nope")


def test_unsupported_pair_fails_before_a_run_folder(tmp_path):
    from dreamer_peac.cli import main

    run = tmp_path / "x"
    assert main(["pretrain", "backbone=ddpg", "method=peac_lbs", f"run_dir={run}"]) == 2
    assert main(["pretrain", "backbone=ddpg", f"run_dir={run}"]) == 2   # plain DDPG cannot pre-train
    assert not run.exists()


# ---- networks ---------------------------------------------------------------------------------------
def test_nets_shapes_init_and_noise():
    actor, critic = Actor(5, 2, 16), Critic(5, 2, 16)
    w = actor.trunk[0].weight
    assert torch.allclose(w.T @ w, torch.eye(5), atol=1e-5) and (actor.trunk[0].bias == 0).all()  # orthogonal
    assert isinstance(actor.trunk[1], torch.nn.LayerNorm) and isinstance(critic.trunk[2], torch.nn.Tanh)
    obs = torch.randn(4, 5)
    mu = actor(obs)
    assert mu.shape == (4, 2) and mu.abs().max() < 1
    q1, q2 = critic(obs, mu)
    assert q1.shape == q2.shape == (4, 1) and not torch.equal(q1, q2)
    eps = torch.full((4, 2), 10.0)
    x = noisy_action(torch.zeros(4, 2, requires_grad=True), 0.2, 0.3, eps)
    assert torch.allclose(x, torch.full((4, 2), 0.3))               # 0.2 * 10 clipped at 0.3
    x = noisy_action(torch.full((4, 2), 0.9), 0.2, None, eps)        # no clip: 2.9, then bounded
    assert torch.allclose(x, torch.full((4, 2), 1 - 1e-6))
    mu = torch.zeros(4, 2, requires_grad=True)
    noisy_action(mu, 0.2, None, eps).sum().backward()               # straight-through gradient
    assert torch.equal(mu.grad, torch.ones(4, 2))


# ---- the n-step sampler -----------------------------------------------------------------------------
SPEC = {"state": ((2,), np.float32), "action": ((1,), np.float32), "reward": ((), np.float32),
        "is_terminal": ((), bool), "embodiment_id": ((), np.int64)}


def add_episode(replay, ep, length, terminal=False):
    """Step t of episode ep: state (ep, t), the action that led to it t - 0.5 (0 at the reset), reward t."""
    for t in range(length):
        replay.add({"state": np.array([ep, t], np.float32), "action": np.array([t - 0.5 if t else 0], np.float32),
                    "reward": np.float32(t), "is_terminal": terminal and t == length - 1,
                    "embodiment_id": np.int64(ep % 5), "is_first": t == 0})
    replay.flush()


def test_nstep_sampler_matches_a_hand_built_episode(tmp_path):
    replay = Replay(tmp_path, SPEC, capacity=1000, seed=0)
    add_episode(replay, 7, 21)    # 21 entries: the reset + 20 steps
    b = replay.sample_nstep(2000, nstep=3, discount=0.5, history=4)
    t = b["obs"][:, 1].astype(int)
    assert (b["obs"][:, 0] == 7).all()
    assert t.min() == 4 and t.max() == 20 - 3            # obs indices H .. len-1-n, every one drawn
    assert set(t) == set(range(4, 18))
    np.testing.assert_array_equal(b["next_obs"][:, 1], t + 3)
    np.testing.assert_array_equal(b["action"][:, 0], t + 0.5)      # a_t, taken at o_t
    np.testing.assert_allclose(b["reward"], (t + 1) + 0.5 * (t + 2) + 0.25 * (t + 3))
    np.testing.assert_allclose(b["discount"], 0.125)
    np.testing.assert_array_equal(b["embodiment_id"], 7 % 5)
    # history: the H (obs, action) pairs before o_t, (o_j, a_j) for j = t-H .. t-1
    np.testing.assert_array_equal(b["his_obs"][:, :, 1], t[:, None] - 4 + np.arange(4))
    np.testing.assert_array_equal(b["his_action"][:, :, 0], t[:, None] - 4 + np.arange(4) + 0.5)


def test_nstep_terminal_cuts_reward_and_bootstrap(tmp_path):
    replay = Replay(tmp_path, SPEC, capacity=1000, seed=0)
    add_episode(replay, 0, 6, terminal=True)    # steps 0..5, terminal at 5
    b = replay.sample_nstep(500, nstep=3, discount=0.5)
    t = b["obs"][:, 1].astype(int)
    assert set(t) == {0, 1, 2}
    last = t == 2                                 # its 3 rewarded steps end at the terminal step 5
    np.testing.assert_allclose(b["discount"][last], 0.0)
    np.testing.assert_allclose(b["discount"][~last], 0.125)
    np.testing.assert_allclose(b["reward"][last], 3 + 0.5 * 4 + 0.25 * 5)


def test_shards_hold_one_episode_residue_each(tmp_path):
    replay = Replay(tmp_path, SPEC, capacity=10_000, seed=0)
    assert not replay.nstep_ready(3, 0, 4)
    for ep in range(7):
        add_episode(replay, ep, 12)
        assert replay.nstep_ready(3, 0, 4) == (ep >= 3)
    for k in range(4):
        b = replay.sample_nstep(64, 3, 0.99, shards=4, shard=k)
        assert set(b["obs"][:, 0].astype(int) % 4) == {k}
    ds = replay.nstep_dataset(16, 3, 0.99, shards=4, start=6)   # update 6 samples shard 2, then 3, 0, ...
    got = [set(next(ds)["obs"][:, 0].int().numpy() % 4) for _ in range(4)]
    assert got == [{2}, {3}, {0}, {1}]
    mixed = replay.sample_nstep(256, 3, 0.99, shards=1)
    assert len(set(mixed["obs"][:, 0].astype(int))) == 7
    with pytest.raises(ReplayError, match="history"):
        replay.sample_nstep(4, 3, 0.99, history=20)
    replay.close()


# ---- PEAC on states -------------------------------------------------------------------------------
def test_context_gru_runs_over_the_history_from_zero():
    torch.manual_seed(0)
    m = ContextGRU(3, 2, 8, 4)
    his_o, his_a = torch.randn(5, 6, 3), torch.randn(5, 6, 2)
    h = torch.zeros(5, 8)
    for t in range(6):
        h = m.gru(torch.cat([his_o[:, t], his_a[:, t]], -1), h)
    torch.testing.assert_close(m(his_o, his_a), m.head(torch.relu(h)))
    assert torch.allclose(m.head.weight @ m.head.weight.T, torch.eye(4), atol=1e-5)


@pytest.mark.parametrize("batch,width,steps", [(7, 13, 3), (64, 64, 10), (9, 7, 4), (5, 16, 1)])
def test_context_gru_first_step_is_torchs_cell_bit_for_bit(batch, width, steps):
    """The first step skips W_hh @ 0: the logits and every gradient must equal nn.GRUCell's from a zero
    state exactly (widths that are not a multiple of the vector length included: same layout, same
    rounding), and with one step W_hh still gets torch's exact-zero gradient (the cell runs as it is)."""
    torch.manual_seed(batch + width)
    m = ContextGRU(5, 3, width, 4)
    his_o, his_a, e = torch.randn(batch, steps, 5), torch.randn(batch, steps, 3), torch.randint(0, 4, (batch,))

    def run(forward):
        m.zero_grad(set_to_none=True)
        logits = forward()
        F.cross_entropy(logits, e).backward()
        return [logits.detach()] + [p.grad for p in m.parameters()]

    def torchs():
        h = torch.zeros(batch, width)
        for t in range(steps):
            h = m.gru(torch.cat([his_o[:, t], his_a[:, t]], -1), h)
        return m.head(torch.relu(h))

    ref, ours = run(torchs), run(lambda: m(his_o, his_a))
    assert m.skips_zero_state(steps) == (steps > 1)
    assert all(torch.equal(a, b) for a, b in zip(ref, ours))
    with torch.no_grad():
        m.gru.weight_hh[0, 0] = float("inf")   # 0 * inf is nan in torch's cell: the skip must not hide it
    assert not m.skips_zero_state(steps)


def test_r_ce_on_a_hand_built_history():
    cfg = tiny_cfg()
    agent = DDPGAgent(cfg, OBS, 2, 4, "cpu")
    ctx = agent.method.context
    with torch.no_grad():   # a head that ignores the history: logits = bias
        ctx.head.weight.zero_()
        ctx.head.bias.copy_(torch.tensor([math.log(4.0), 0.0, 0.0, math.log(2.0)]))
    batch = dict(his_obs=torch.randn(4, 3, 5), his_action=torch.randn(4, 3, 2),
                 embodiment_id=torch.tensor([0, 1, 2, 3]))
    losses, metrics, reward = agent.method.losses(batch)
    # q = softmax(bias) = (4, 1, 1, 2) / 8; R_CE = -log q(e)
    torch.testing.assert_close(reward, -torch.log(torch.tensor([0.5, 0.125, 0.125, 0.25])))
    torch.testing.assert_close(losses["context"], reward.mean())
    cfg.method.r_ce_constant = True    # the paper's form adds log p(e) = -log N
    _, _, paper = agent.method.losses(batch)
    torch.testing.assert_close(paper, reward - math.log(4))


def random_batch(n=64, d=5, a=2, h=3, ne=4, reward=False, seed=0):
    g = torch.Generator().manual_seed(seed)
    b = dict(obs=torch.randn(n, d, generator=g), next_obs=torch.randn(n, d, generator=g),
             action=torch.rand(n, a, generator=g) * 2 - 1, discount=torch.full((n,), 0.99 ** 3),
             embodiment_id=torch.arange(n) % ne, his_action=torch.randn(n, h, a, generator=g))
    b["his_obs"] = torch.randn(n, h, d, generator=g) + b["embodiment_id"][:, None, None].float()
    if reward:
        b["reward"] = torch.randn(n, generator=g)
    return b


def test_peac_context_loss_falls_and_reward_is_taken_before_its_step():
    torch.manual_seed(0)
    agent = DDPGAgent(tiny_cfg("ddpg.lr=1e-3"), OBS, 2, 4, "cpu")
    batch = random_batch()
    with torch.no_grad():
        before = r_ce(agent.method.context(batch["his_obs"], batch["his_action"]), batch["embodiment_id"])
    first = agent.update(batch)
    torch.testing.assert_close(first["r_ce"], before.mean())    # the reward of the pre-step parameters
    torch.testing.assert_close(first["batch_reward"], before.mean())
    for _ in range(150):
        last = agent.update(batch)
    assert last["context_ce"] < 0.5 * first["context_ce"]
    assert last["context_acc"] > 0.9


def test_update_targets_and_steps_match_the_formulas():
    """Critic target, critic and actor losses recomputed by hand from the pre-update weights."""
    torch.manual_seed(0)
    cfg = tiny_cfg(method="ddpg", phase="finetune")
    agent = DDPGAgent(cfg, OBS, 2, 4, "cpu")
    import copy
    actor0, critic0, target0 = (copy.deepcopy(m) for m in (agent.actor, agent.critic, agent.critic_target))
    batch = random_batch(reward=True)
    eps_c, eps_a = torch.randn(64, 2), torch.randn(64, 2)
    m = agent.update(batch, noise=(eps_c, eps_a))
    with torch.no_grad():
        a2 = (actor0(batch["next_obs"]) + (0.2 * eps_c).clamp(-0.3, 0.3)).clamp(-1 + 1e-6, 1 - 1e-6)
        y = batch["reward"][:, None] + batch["discount"][:, None] * torch.min(*target0(batch["next_obs"], a2))
        q1, q2 = critic0(batch["obs"], batch["action"])
        loss = F.mse_loss(q1, y) + F.mse_loss(q2, y)
    torch.testing.assert_close(m["critic_loss"], loss)
    # the target moved by tau towards the stepped critic
    for p_t, p_0, p in zip(agent.critic_target.parameters(), target0.parameters(), agent.critic.parameters()):
        torch.testing.assert_close(p_t, 0.99 * p_0 + 0.01 * p)
    assert agent.updates == 1


def test_pretrain_batches_refuse_a_reward():
    agent = DDPGAgent(tiny_cfg(), OBS, 2, 4, "cpu")
    with pytest.raises(ValueError, match="reward"):
        agent.update(random_batch(reward=True))


def test_handover_copies_actor_and_critic_trunk_only():
    torch.manual_seed(0)
    pre = DDPGAgent(tiny_cfg(), OBS, 2, 4, "cpu")
    for _ in range(3):
        pre.update(random_batch())
    torch.manual_seed(1)
    ft = DDPGAgent(tiny_cfg(phase="finetune"), OBS, 2, 4, "cpu")
    fresh = {k: v.clone() for k, v in ft.nets.state_dict().items()}
    copied = ft.load_pretrained(dict(agent=pre.state_dict()))
    assert copied == ["actor", "critic.trunk"]
    src, now = pre.nets.state_dict(), ft.nets.state_dict()
    for k, v in now.items():
        if k.startswith("actor.") or k.startswith("critic.trunk."):
            assert torch.equal(v, src[k]), k
        else:   # Q heads, the target (not re-synced) and the context model stay fresh
            assert torch.equal(v, fresh[k]), k
    assert any(not torch.equal(now[k], src[k]) for k in now if k.startswith("critic_target."))
    ft_noinit = DDPGAgent(tiny_cfg("ddpg.init_critic=false", phase="finetune"), OBS, 2, 4, "cpu")
    assert ft_noinit.load_pretrained(pre.state_dict()) == ["actor"]


def test_policy_modes():
    agent = make_agent(tiny_cfg(method="ddpg", phase="finetune"), OBS, 2, 4, "cpu")
    obs = {"state": torch.randn(3, 5), "is_first": torch.ones(3, dtype=torch.bool)}
    ev1, _ = agent.policy(obs, None, "eval")
    ev2, _ = agent.policy(obs, None, "eval")
    assert torch.equal(ev1["action"], ev2["action"])      # the mean action
    ex, _ = agent.policy(obs, None, "explore")
    assert not torch.equal(ex["action"], ev1["action"]) and ex["action"].abs().max() <= 1
    with pytest.raises(ValueError):
        agent.policy(obs, None, "greedy")


# ---- the training loop on states ------------------------------------------------------------------
TINY = ["backbone=ddpg", "env.suite=walker_mass", "env.episode_frames=60", "ddpg.hidden=16",
        "train.batch_size=16", "train.seed_frames=240", "ddpg.history=3", "train.log_every=120",
        "logger.progress=false", "logger.tensorboard=false"]


def read_jsonl(path):
    return [json.loads(line) for line in Path(path).read_text().splitlines() if line.strip()]


def test_state_pretrain_finetune_eval_report(tmp_path):
    from dreamer_peac.cli import main

    pre = tmp_path / "pre"
    assert main(["pretrain", "method=peac", *TINY, "train.frames=480", f"run_dir={pre}"]) == 0
    metrics = read_jsonl(pre / "metrics.jsonl")
    assert any("r_ce" in m and "critic_loss" in m for m in metrics)
    assert not (pre / "eval.jsonl").exists()
    snap = pre / "snapshots" / "480.pt"
    assert snap.exists()

    ft = tmp_path / "ft"
    assert main(["finetune", f"snapshot={snap}", "task=walk", "train.frames=480", "train.eval_every=240",
                 "train.eval_episodes=1", f"run_dir={ft}"]) == 0
    assert "copied actor, critic.trunk" in (ft / "run.log").read_text()
    rows = read_jsonl(ft / "eval.jsonl")
    assert sorted({r["frame"] for r in rows}) == [0, 240, 480]   # from frame 0, as the official
    assert {r["backbone"] for r in rows} == {"ddpg"}
    assert sorted({r["embodiment_id"] for r in rows}) == list(range(9))

    scratch = tmp_path / "scratch"
    assert main(["train", *TINY, "task=walk", "train.frames=480", "train.eval_every=240",
                 "train.eval_episodes=1", f"run_dir={scratch}"]) == 0
    assert (scratch / "eval.jsonl").exists()

    ckpt = sorted((ft / "checkpoints").glob("ckpt_*.pt"))[-1]
    out = tmp_path / "ev"
    assert main(["eval", "--snapshot", str(ckpt), "--embodiments", "unseen", "--episodes", "1",
                 "--out", str(out)]) == 0
    assert sorted(r["embodiment_id"] for r in read_jsonl(out / "eval.jsonl")) == [5, 6, 7, 8]

    rep = tmp_path / "report"
    assert main(["report", str(tmp_path), "--out", str(rep), "--reps", "50"]) == 0
    assert any(rep.glob("*.md"))


def test_state_resume_after_a_kill_continues_the_same_run(tmp_path, monkeypatch):
    """A run stopped mid-way and resumed by the same command ends where an uninterrupted one ends."""
    from dreamer_peac import trainer
    from dreamer_peac.cli import main

    words = ["train", *TINY, "task=stand", "train.frames=600", "train.eval_every=0",
             "train.checkpoint_minutes=0"]
    whole = tmp_path / "whole"
    assert main(words + [f"run_dir={whole}"]) == 0

    cut = tmp_path / "cut"
    real = DDPGAgent.update
    calls = {"n": 0}

    def dying(self, batch, noise=None):
        calls["n"] += 1
        if calls["n"] == 100:
            raise KeyboardInterrupt   # a kill in the middle of the run
        return real(self, batch, noise)

    monkeypatch.setattr(DDPGAgent, "update", dying)
    with pytest.raises(KeyboardInterrupt):
        main(words + [f"run_dir={cut}"])
    monkeypatch.setattr(DDPGAgent, "update", real)
    assert any((cut / "checkpoints").glob("ckpt_*.pt"))
    assert main(words + [f"run_dir={cut}"]) == 0
    from dreamer_peac.checkpoint import Checkpointer

    log = (cut / "run.log").read_text()
    resumed_at = int(__import__("re").search(r"resumed from checkpoint at frame (\d+)", log).group(1))
    assert 0 < resumed_at < 600
    sa, sb = Checkpointer(whole).load_latest(), Checkpointer(cut).load_latest()
    assert sa["counters"]["frames"] == sb["counters"]["frames"] == 600
    assert sa["counters"]["updates"] == sb["counters"]["updates"] == sb["agent"]["updates"]


def test_report_layout_of_state_runs():
    """State arms follow the paper's state tables after the Dreamer's rows; the ablations are a group apart."""
    from dreamer_peac.analysis.layout import arm_group, display_name, sort_arms

    arms = [("peac", "ddpg/official"), ("ddpg", "ddpg/official"), ("lbs_context", "ddpg/official"),
            ("becl", "ddpg/official"), ("icm", "ddpg/official"), ("peac_lbs", "official"), ("peac", "official")]
    assert sort_arms(arms) == [("peac_lbs", "official"), ("peac", "official"), ("icm", "ddpg/official"),
                               ("becl", "ddpg/official"), ("peac", "ddpg/official"),
                               ("lbs_context", "ddpg/official"), ("ddpg", "ddpg/official")]
    assert arm_group(("becl", "ddpg/official")) == "DDPG: State-based DMC"
    assert arm_group(("lbs_context", "ddpg/official")) == "DDPG: Context ablation"
    assert arm_group(("lbs_context", "official")) != arm_group(("lbs_context", "ddpg/official"))
    assert display_name("proto") == "ProtoRL" and display_name("becl") == "BeCL"


def test_sweep_plans_every_backbone_and_refuses_unsupported_pairs(tmp_path):
    from dreamer_peac.sweep import SweepOptions, plan_sweep

    opts = SweepOptions(root=str(tmp_path))
    stages = plan_sweep(["peac"], ["walker_mass"], [0], ["stand"], [], [], opts, backbones=["dreamer", "ddpg"])
    names = [s.name for s in stages]
    assert names == ["peac-walker_mass/s0/pretrain", "peac-walker_mass/s0/finetune-stand",
                     "ddpg-peac-walker_mass/s0/pretrain", "ddpg-peac-walker_mass/s0/finetune-stand"]
    assert "backbone=ddpg" in stages[2].words
    with pytest.raises(ConfigError, match="backbone=dreamer"):
        plan_sweep(["peac_lbs"], ["walker_mass"], [0], ["stand"], [], [], opts, backbones=["ddpg"])
    with pytest.raises(ConfigError, match="drop"):
        plan_sweep(["peac"], ["walker_mass"], [0], None, ["backbone=ddpg"], [], opts, backbones=["ddpg"])

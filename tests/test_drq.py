"""backbone=drq (dreamer_peac/backbones/drq/): the random shift, frame stacking (acting and replay), the history
encoder, the update's targets, the hand-over, the method registry, and a tiny Robosuite pretrain ->
finetune -> eval for PEAC and ICM."""
import json

import numpy as np
import pytest
import torch
from torch.distributions import Normal, TanhTransform, TransformedDistribution

from dreamer_peac.backbones.registry import backbones_of, check_method, make_agent, methods_of
from dreamer_peac.config import ConfigError, load_config
from dreamer_peac.backbones.drq.agent import sample_with_logp
from dreamer_peac.backbones.drq.nets import Encoder, conv_out, random_shift
from dreamer_peac.replay import Replay

S, A, N = 32, 7, 3


def agent_for(method="drq", phase="train", **over):
    words = ["backbone=drq", "preset=tiny", f"method={method}", f"phase={phase}"]
    words += [f"{k}={v}" for k, v in over.items()]
    if phase == "finetune":
        words.append("snapshot=unused")
    torch.manual_seed(0)
    return make_agent(load_config(words), {"image": ((3, S, S), np.uint8)}, A, N, "cpu")


def fake_batch(agent, b=6, reward=True, seed=0):
    g = torch.Generator().manual_seed(seed)
    c = 3 * agent.stack
    out = {"obs": torch.randint(0, 256, (b, c, S, S), generator=g, dtype=torch.uint8),
           "next_obs": torch.randint(0, 256, (b, c, S, S), generator=g, dtype=torch.uint8),
           "action": torch.rand(b, A, generator=g) * 2 - 1, "discount": torch.full((b,), 0.99),
           "embodiment_id": torch.randint(0, N, (b,), generator=g)}
    if reward:
        out["reward"] = torch.rand(b, generator=g)
    h = agent.method.history
    if h:
        out["his_obs"] = torch.randint(0, 256, (b, h, c, S, S), generator=g, dtype=torch.uint8)
        out["his_action"] = torch.rand(b, h, A, generator=g) * 2 - 1
    return out


# ---- augmentation ---------------------------------------------------------------------------------
def test_random_shift_is_a_crop_of_the_replicate_padded_frame():
    x = torch.arange(2 * 3 * 6 * 6, dtype=torch.float32).view(2, 3, 6, 6)
    shifts = torch.tensor([[0, 0], [3, 1]])                     # (dx, dy) per sample
    out = random_shift(x, 2, shifts)
    padded = torch.nn.functional.pad(x, (2, 2, 2, 2), mode="replicate")
    assert torch.equal(out[0], padded[0, :, 0:6, 0:6])
    assert torch.equal(out[1], padded[1, :, 1:7, 3:9])           # rows move by dy, columns by dx
    assert torch.equal(out[0, :, 0, 0], x[0, :, 0, 0])          # the corner replicates
    assert torch.equal(random_shift(x, 2, torch.tensor([[2, 2], [2, 2]])), x)   # centre = identity
    assert torch.equal(random_shift(x, 0), x)
    drawn = random_shift(x.repeat(64, 1, 1, 1), 2)               # every channel of a sample moves together
    d = drawn - drawn[:, :1]
    assert torch.equal(d, (x.repeat(64, 1, 1, 1) - x.repeat(64, 1, 1, 1)[:, :1]))
    with pytest.raises(ValueError, match="square"):
        random_shift(torch.zeros(1, 3, 4, 6), 2)


def test_encoder_size_and_scaling():
    assert conv_out(84) == 35 and Encoder(9, 84).repr_dim == 32 * 35 * 35    # RL-ViGen's hard-coded size
    enc = Encoder(9, S, 8)
    assert enc.repr_dim == 8 * conv_out(S) ** 2
    x = torch.randint(0, 256, (2, 9, S, S), dtype=torch.uint8)
    assert torch.equal(enc(x), enc(x.float()))                   # uint8 and float frames read the same
    with pytest.raises(ValueError, match="too small"):
        conv_out(12)


def test_squashed_sample_log_prob_matches_torch():
    mu, std = torch.randn(5, A), torch.rand(5, A) + 0.1
    eps = torch.randn(5, A)
    dist = TransformedDistribution(Normal(mu, std), [TanhTransform(cache_size=1)])
    a, logp = sample_with_logp(dist, eps)
    assert torch.allclose(a, torch.tanh(mu + std * eps))
    ref = dist.log_prob(a).sum(-1, keepdim=True)                 # same sample through the cached inverse
    assert torch.allclose(logp, ref, atol=1e-5)


# ---- frame stacking --------------------------------------------------------------------------------
def test_acting_stacks_frames_and_restarts_at_is_first():
    ag = agent_for()
    f = [torch.full((2, 3, S, S), v, dtype=torch.uint8) for v in (1, 2, 3, 4)]
    st = None
    firsts = [[True, True], [False, False], [False, True], [False, False]]
    for frame, first in zip(f, firsts):
        out, st = ag.policy({"image": frame, "is_first": torch.tensor(first),
                             "embodiment_id": torch.zeros(2, dtype=torch.long)}, st, "explore")
        assert out["action"].shape == (2, A) and out["action"].abs().max() <= 1
    blocks = st["frames"].view(2, 3, 3, S, S)[:, :, 0, 0, 0]      # (B, k) oldest first
    assert blocks[0].tolist() == [2, 3, 4]                       # rolled
    assert blocks[1].tolist() == [3, 3, 4]                       # restarted at step 3: frame 3 repeated
    ev1, _ = ag.policy({"image": f[0], "is_first": torch.tensor([True, True]),
                        "embodiment_id": torch.zeros(2, dtype=torch.long)}, None, "eval")
    ev2, _ = ag.policy({"image": f[0], "is_first": torch.tensor([True, True]),
                        "embodiment_id": torch.zeros(2, dtype=torch.long)}, None, "eval")
    assert torch.equal(ev1["action"], ev2["action"])             # eval = tanh(mu), deterministic


def test_replay_stacks_single_frames_clamped_to_the_episode_start(tmp_path):
    spec = {"image": ((1, 2, 2), np.uint8), "action": ((1,), np.float32), "is_first": ((), bool),
            "is_terminal": ((), bool), "embodiment_id": ((), np.int64)}
    rp = Replay(tmp_path, spec, capacity=1000, seed=0)
    for ep in range(2):
        for t in range(8):
            rp.add({"image": np.full((1, 2, 2), 10 * ep + t, np.uint8), "action": np.array([t], np.float32),
                    "is_first": t == 0, "is_terminal": False, "embodiment_id": np.int64(ep)})
    b = rp.sample_nstep(200, nstep=1, discount=0.99, history=2, obs_key="image", frame_stack=3)
    obs, nxt, his = b["obs"][:, :, 0, 0], b["next_obs"][:, :, 0, 0], b["his_obs"][..., 0, 0]
    assert obs.shape == (200, 3) and his.shape == (200, 2, 3)
    t = obs[:, 2].astype(int) % 10
    base = obs[:, 2].astype(int) - t
    want = base[:, None] + np.maximum(t[:, None] + np.array([-2, -1, 0]), 0)
    np.testing.assert_array_equal(obs, want)                      # frames t-2, t-1, t, clamped at 0
    np.testing.assert_array_equal(nxt[:, 2], obs[:, 2] + 1)
    np.testing.assert_array_equal(his[:, 1, 2], obs[:, 2] - 1)    # history ends at o_{t-1}
    np.testing.assert_array_equal(his[:, 0], base[:, None] + np.maximum(t[:, None] - 2 + np.array([-2, -1, 0]), 0))
    assert (t >= 2).all()                                         # obs indices start at H = 2
    clamped = t == 2                                              # then the first history stack is o_0's:
    assert clamped.any() and (his[clamped, 0] == base[clamped, None]).all()   # the reset frame 3 times
    with pytest.raises(ValueError, match="frame_stack"):
        rp.sample_nstep(2, 1, 0.99, obs_key="image", frame_stack=0)


# ---- history encoder and update --------------------------------------------------------------------
def test_peac_history_is_encoded_stack_by_stack_and_feeds_the_gru():
    ag = agent_for("peac", "pretrain")
    assert ag.method.history == 10 and ag.method.obs_dim == ag.encoder.repr_dim
    b = fake_batch(ag, b=3, reward=False)
    feats = ag._encode_history(b["his_obs"])
    assert feats.shape == (3, 10, ag.encoder.repr_dim) and not feats.requires_grad
    for j in (0, 9):
        assert torch.allclose(feats[:, j], ag.encoder(b["his_obs"][:, j]), atol=1e-6)
    seen = {}
    orig = ag.method.context.forward
    ag.method.context.forward = lambda o, a: seen.setdefault("x", (o, a)) and orig(o, a)
    m = ag.update(b)
    o, a = seen["x"]
    assert torch.allclose(o, feats, atol=1e-6) and torch.equal(a, b["his_action"])
    assert torch.isfinite(m["intrinsic_reward"]) and "context_loss" in m


def test_critic_target_is_the_mean_of_the_two_views():
    ag = agent_for()
    b = fake_batch(ag)
    noise = ag.draw_noise(6)
    with torch.no_grad():
        nxt = b["next_obs"].float()
        ys = []
        for x, eps in ((nxt, noise["eps_next"]), (random_shift(nxt, 4, noise["shift_next"]), noise["eps_next_aug"])):
            f = ag.encoder(x)
            a, logp = sample_with_logp(ag.actor(f), eps)
            q1, q2 = ag.critic_target(f, a)
            ys.append(b["reward"][:, None] + 0.99 * (torch.min(q1, q2) - 0.1 * logp))
        want = ((ys[0] + ys[1]) / 2).mean()
    enc0 = [p.clone() for p in ag.encoder.parameters()]
    target0 = [p.clone() for p in ag.critic_target.parameters()]
    m = ag.update(b, noise)
    assert torch.allclose(m["critic_target_q"], want, atol=1e-5)
    assert any(not torch.equal(p, q) for p, q in zip(enc0, ag.encoder.parameters()))          # critic steps it
    for p0, p, c in zip(target0, ag.critic_target.parameters(), ag.critic.parameters()):      # Polyak 0.01
        assert torch.allclose(p, 0.99 * p0 + 0.01 * c, atol=1e-6)
    assert float(m["alpha"]) == pytest.approx(0.1) and float(ag.alpha().detach()) != pytest.approx(0.1, abs=1e-9)


def test_actor_loss_never_reaches_the_encoder():
    """The encoder's grads at the actor's Adam step are still those the critic's backward left: the actor
    reads detached features (drq.py:362). A leak would add to them."""
    ag = agent_for()
    seen = {}

    def spy(name, opt):
        step = opt.step

        def wrapped():
            seen[name] = [p.grad.clone() for p in ag.encoder.parameters()]
            step()
        opt.step = wrapped
    spy("critic", ag.optims["critic"])
    spy("actor", ag.optims["actor"])
    ag.update(fake_batch(ag))
    assert all(g.abs().sum() > 0 for g in seen["critic"])
    for a, c in zip(seen["actor"], seen["critic"]):
        assert torch.equal(a, c)


def test_icm_trains_the_encoder_and_rnd_does_not():
    for method, moves in (("icm", True), ("rnd", False)):
        ag = agent_for(method, "pretrain")
        b = fake_batch(ag, reward=False)
        called = []
        step = ag.optims["encoder"].step
        ag.optims["encoder"].step = lambda: (called.append(1), step())
        ag.update(b)
        assert len(called) == (2 if moves else 1), method       # method step + critic step, or critic only


def test_handover_copies_encoder_actor_and_critic_trunk(tmp_path):
    pre = agent_for("peac", "pretrain")
    for p in pre.nets.parameters():
        p.data.add_(0.5)
    ft = agent_for("peac", "finetune")
    copied = ft.load_pretrained({"agent": pre.state_dict()})
    assert copied == ["encoder", "actor", "critic.trunk"]
    for name in copied:
        for (k, p), q in zip(ft.nets.get_submodule(name).named_parameters(),
                             pre.nets.get_submodule(name).parameters()):
            assert torch.equal(p, q), (name, k)
    for name in ("critic.q1", "critic_target", "alpha", "method"):
        a = list(ft.nets.get_submodule(name).parameters())
        b = list(pre.nets.get_submodule(name).parameters())
        assert not all(torch.equal(x, y) for x, y in zip(a, b)), name
    sd = ft.state_dict()
    again = agent_for("peac", "finetune")
    again.load_state_dict(sd)
    for (k, p), q in zip(again.nets.state_dict().items(), ft.nets.state_dict().values()):
        assert torch.equal(p, q), k


# ---- registry and config ---------------------------------------------------------------------------
def test_methods_on_drq_and_refusals():
    assert sorted(methods_of("drq")) == ["drq", "icm", "lbs", "peac", "rnd"]
    assert "drq" in backbones_of("peac") and "drq" not in backbones_of("lbs_context")
    with pytest.raises(ValueError, match=r"runs on backbone=dreamer\|ddpg"):
        check_method("drq", "diayn")
    with pytest.raises(ConfigError, match="pixels"):
        load_config(["backbone=drq", "model.obs=state"])
    with pytest.raises(ConfigError, match="frame_stack"):
        load_config(["backbone=drq", "drq.frame_stack=0"])
    with pytest.raises(ConfigError, match="log_std_min"):
        load_config(["backbone=drq", "drq.log_std_min=3"])
    with pytest.raises(ConfigError, match="Key 'nope'"):
        load_config(["backbone=drq", "drq.nope=1"])
    with pytest.raises(ConfigError, match="fp32"):
        load_config(["backbone=drq", "train.precision=bf16"])
    with pytest.raises(ConfigError, match="train.compile"):
        load_config(["backbone=ddpg", "train.compile=true"])
    cfg = load_config(["backbone=drq"])
    assert (cfg.env.image_size, cfg.env.action_repeat, cfg.ddpg.nstep, cfg.train.batch_size,
            cfg.train.train_every, cfg.train.random_frames, cfg.train.seed_frames) == (84, 1, 1, 256, 2, 2000, 4000)
    with pytest.raises(ValueError, match="image"):
        make_agent(cfg, {"state": ((5,), np.float32)}, A, N, "cpu")


# ---- a tiny Robosuite run --------------------------------------------------------------------------
@pytest.mark.parametrize("method", ["peac", "icm"])
def test_robosuite_pretrain_finetune_eval(tmp_path, method):
    pytest.importorskip("robosuite")
    from dreamer_peac.cli import main

    common = ["backbone=drq", "preset=tiny", "env.suite=robosuite_lift", "env.episode_frames=20",
              "logger.progress=false", "logger.tensorboard=false", "train.log_every=80", "train.eval_episodes=1"]
    pre = tmp_path / "pre"
    assert main(["pretrain", *common, f"method={method}", "train.frames=200", "train.seed_frames=100",
                 "train.random_frames=40", "train.eval_every=0", "train.snapshot_frames=[200]",
                 f"run_dir={pre}"]) == 0
    metrics = [json.loads(x) for x in (pre / "metrics.jsonl").read_text().splitlines()]
    assert any("intrinsic_reward" in m for m in metrics)
    ft = tmp_path / "ft"
    assert main(["finetune", f"snapshot={pre / 'snapshots' / '200.pt'}", "train.frames=80", "train.seed_frames=40",
                 "train.random_frames=0", "train.eval_every=80", "train.eval_episodes=1", "logger.progress=false",
                 "logger.tensorboard=false", f"run_dir={ft}"]) == 0
    log = (ft / "run.log").read_text()
    assert "copied encoder, actor, critic.trunk" in log
    rows = [json.loads(x) for x in (ft / "eval.jsonl").read_text().splitlines()]
    last = [r for r in rows if r["frame"] == 80]
    assert [(r["embodiment_name"], r["split"]) for r in last] == [
        ("Panda", "train"), ("IIWA", "train"), ("Kinova3", "train"), ("Jaco", "unseen")]
    assert all(r["backbone"] == "drq" and np.isfinite(r["return_mean"]) for r in rows)


def test_robosuite_protocol_fine_tunes_on_jaco_and_the_report_keeps_both_columns(tmp_path):
    """A tiny Robosuite protocol: pre-training (snapshots at the 200-frame budget and the final 210), the
    fine-tuning on the three arms (evaluated on them and zero-shot on Jaco) and the one on Jaco alone, both
    from the budget snapshot with the same budget; PEAC's discriminator keeps its 3 arms and trains past
    Jaco's rows. The report has the fine-tuned and the zero-shot Jaco columns, named apart."""
    pytest.importorskip("robosuite")
    import pandas as pd

    from dreamer_peac.analysis.report import run_report
    from dreamer_peac.protocol import run_protocol

    pre_words = ["backbone=drq", "preset=tiny", "method=peac", "env.suite=robosuite_lift", "env.episode_frames=20",
                 "logger.progress=false", "logger.tensorboard=false", "train.log_every=80", "train.frames=210",
                 "train.seed_frames=100", "train.random_frames=40", "train.snapshot_frames=[200]"]
    # method.finetune_disc=train (the official): the fresh discriminator trains while fine-tuning, so that its
    # loss on Jaco's rows is checked (the default, frozen, does not train it)
    ft = ["train.frames=120", "train.seed_frames=40", "train.random_frames=0", "train.eval_every=120",
          "train.eval_episodes=1", "method.finetune_disc=train"]
    dirs = run_protocol(pre_words, seeds=[0], root=str(tmp_path), finetune_overrides=ft)
    grid = tmp_path / "drq-peac-robosuite_lift" / "s0"
    assert [d.name for d in dirs] == ["finetune-lift", "finetune-lift-on-jaco"]
    assert sorted(p.name for p in (grid / "pretrain" / "snapshots").glob("*.pt")) == ["200.pt", "210.pt"]
    for d in dirs:
        log = (d / "run.log").read_text()
        assert f"fine-tuning from {grid / 'pretrain' / 'snapshots' / '200.pt'} (frame 200)" in log
        assert "done: 120 frames" in log and "done: 120 frames, 0 updates" not in log
    rows = {d.name: [json.loads(x) for x in (d / "eval.jsonl").read_text().splitlines()] for d in dirs}
    assert [(r["embodiment_name"], r["split"]) for r in rows["finetune-lift"] if r["frame"] == 120] == [
        ("Panda", "train"), ("IIWA", "train"), ("Kinova3", "train"), ("Jaco", "unseen")]
    # evaluated at frame 0 (train.eval_at_start on DrQ) and at the end, on Jaco only
    assert [(r["embodiment_name"], r["frame"]) for r in rows["finetune-lift-on-jaco"]] == [("Jaco", 0), ("Jaco", 120)]
    rows = {k: [r for r in v if r["frame"] == 120] for k, v in rows.items()}
    metrics = [json.loads(x) for x in (dirs[1] / "metrics.jsonl").read_text().splitlines()]
    assert any("context_ce" in m for m in metrics)      # the discriminator's loss ran on Jaco's rows alone

    out = tmp_path / "report"
    summary = run_report(tmp_path, out, reps=20, log=lambda s: None)
    assert summary["runs_used"] == 1 and summary["transfer_runs_used"] == 1
    wide = pd.read_csv(out / "tables" / "robosuite_drq.csv", index_col=["method", "variant"]).loc[("peac", "drq/official")]
    jaco = {r["embodiment_name"]: r["return_mean"] for r in rows["finetune-lift"]}["Jaco"]
    assert wide["Lift Jaco (zero-shot)"] == pytest.approx(jaco)
    assert wide["Robosuite Test (Jaco, zero-shot)"] == pytest.approx(jaco)
    assert wide["Lift Jaco (fine-tuned)"] == pytest.approx(rows["finetune-lift-on-jaco"][0]["return_mean"])
    assert wide["Robosuite Test (Jaco, fine-tuned)"] == pytest.approx(wide["Lift Jaco (fine-tuned)"])
    md = (out / "tables" / "robosuite_drq.md").read_text()
    assert "Robosuite Test (Jaco, fine-tuned) | Robosuite Test (Jaco, zero-shot)" in md
    assert "the paper's rule" in md and "not the paper's Test column" in md


def test_robosuite_world_frame_and_opposed_layout_as_rlvigen():
    """configs/drq/backbone.yaml builds the envs as RL-ViGen's robosuite 1.4 does: OSC deltas in the world
    frame, TwoArmPegInHole's arms facing each other; the defaults stay robosuite 1.5's."""
    pytest.importorskip("robosuite")
    from dreamer_peac.trainer import env_factory

    cfg = load_config(["backbone=drq", "env.suite=robosuite_peg_in_hole"])
    assert (cfg.env.osc_frame, cfg.env.two_arm_layout, cfg.env.image_size) == ("world", "opposed", 84)
    env = env_factory(cfg, reward_free=False)(0)
    try:
        rs = env.unwrapped_robosuite
        parts = [c for r in rs.robots for c in r.composite_controller.part_controllers.values()
                 if hasattr(c, "input_ref_frame")]
        assert [c.input_ref_frame for c in parts] == ["world", "world"]
        assert not np.allclose(rs.robots[0].base_ori, np.eye(3))          # a rotated base: opposed
        assert env.reset(seed=0)[0]["image"].shape == (3, 84, 84)
    finally:
        env.close()
    with pytest.raises(ConfigError, match="osc_frame"):
        load_config(["env.osc_frame=tool"])
    assert load_config([]).env.osc_frame == "base"


def test_tsne_features_stack_each_step_from_the_sequence():
    ag = agent_for()
    x = torch.randint(0, 256, (2, 4, 3, S, S), dtype=torch.uint8)
    f = ag.features({"image": x})
    assert f.shape == (2, 4, ag.cfg.drq.feature_dim)
    with torch.no_grad():
        first = ag.critic.trunk(ag.encoder(x[:, 0].repeat(1, 3, 1, 1)))            # t=0: frame 0 three times
        third = ag.critic.trunk(ag.encoder(torch.cat([x[:, 1], x[:, 2], x[:, 3]], 1)))
    assert torch.allclose(f[:, 0], first, atol=1e-6) and torch.allclose(f[:, 3], third, atol=1e-6)

"""Regression tests for issue 9: the official code's behaviour is the default (one test per item; each
fails on the code before the fix). Official references: CEURL DMC_image/ (thu-ml/CEURL) and
mastering-urlb (mazpie/mastering-urlb); file:line in each test's docstring."""
import math

import numpy as np
import pytest
import torch

from dreamer_peac.backbones.dreamer.agent import Agent
from dreamer_peac.backbones.dreamer.behavior import ActorCritic
from dreamer_peac.config import load_config
from dreamer_peac.backbones.dreamer.method_table import make_method
from dreamer_peac.methods.meta import MetaSkillBehavior
from dreamer_peac.backbones.dreamer.nets import ClampedNormal, TruncNormal
from dreamer_peac.backbones.dreamer.nets.heads import Actor
from dreamer_peac.trainer import seed_action_mode

N_EMB, ACT, OBS, F_DIM = 3, 2, 6, 16


def cfg(method, phase="pretrain", *extra):
    more = ["snapshot=unused"] if phase == "finetune" else []
    return load_config(["preset=small", f"method={method}", f"phase={phase}", "model.obs=state",
                        "model.horizon=4", "train.precision=fp32", *more, *extra])


def agent(method, phase="pretrain", *extra):
    torch.manual_seed(0)
    return Agent(cfg(method, phase, *extra), {"state": ((OBS,), np.float32)}, ACT, N_EMB, torch.device("cpu"))


def batch(phase, B=2, T=6, K=50, seed=0):
    g = torch.Generator().manual_seed(seed)
    b = dict(state=torch.randn(B, T, OBS, generator=g), action=torch.rand(B, T, ACT, generator=g) * 2 - 1,
             is_first=torch.zeros(B, T, dtype=torch.bool), embodiment_id=torch.randint(N_EMB, (B, T), generator=g),
             skill=torch.nn.functional.one_hot(torch.randint(K, (B, T), generator=g), K).float())
    b["is_first"][:, 0] = True
    b["action"][:, 0] = 0
    if phase != "pretrain":
        b["reward"] = torch.rand(B, T, generator=g)
    return b


# ---- the bug: LBS reward gradient --------------------------------------------------------------------
@pytest.mark.parametrize("name", ["lbs", "peac_lbs", "lbs_context"])
def test_lbs_reward_has_gradient_wrt_imagined_features(name):
    """Official agent/lbs.py and peac_lbs.py:67-69: the LBS prediction on imagined features is not
    detached, so dynamics backprop reaches the actor through it."""
    m = make_method(cfg(name), F_DIM, ACT, N_EMB)
    feat = torch.randn(5, 4, F_DIM, requires_grad=True)
    traj = dict(feat=feat, embodiment_id=torch.arange(4) % N_EMB)
    traj["extras"] = m.start_inputs(dict(feat=feat[0].detach(), embodiment_id=traj["embodiment_id"]))
    m.lbs_reward(traj).sum().backward()
    assert feat.grad is not None and feat.grad.abs().sum() > 0


def test_lbs_head_regression_does_not_shape_features():
    m = make_method(cfg("peac_lbs"), F_DIM, ACT, N_EMB)
    post = dict(feat=torch.randn(2, 3, F_DIM, requires_grad=True), kl=torch.rand(2, 3))
    losses, _ = m.aux_losses(post, {})
    losses["lbs"].backward()
    assert post["feat"].grad is None


# ---- 10. the context inside PEAC-LBS's LBS term ------------------------------------------------------
def test_peac_lbs_recomputes_context_at_every_imagined_step():
    """Official peac_lbs.py:67: context = softmax(task_model(seq['feat'])) at every step of the LBS term."""
    m = make_method(cfg("peac_lbs", "pretrain", "method.reward_norm=false"), F_DIM, ACT, N_EMB)
    feat = torch.randn(5, 4, F_DIM)
    traj = dict(feat=feat, embodiment_id=torch.arange(4) % N_EMB)
    traj["extras"] = m.start_inputs(dict(feat=feat[0], embodiment_id=traj["embodiment_id"]))
    per_step = m.lbs(torch.cat([feat, m.disc(feat).softmax(-1)], -1))
    start_ctx = m.lbs(torch.cat([feat, traj["extras"]["context"].expand(5, 4, N_EMB)], -1))
    got = m.lbs_reward(traj)
    assert torch.allclose(got, per_step, atol=1e-6)
    assert not torch.allclose(got[1:], start_ctx[1:], atol=1e-4)


# ---- 1. fine-tuning seed phase -------------------------------------------------------------------
def test_finetune_seed_phase_acts_with_the_pretrained_policy():
    """Official dreamer_finetune.py:384-391: agent.act during the seed frames; only updates wait."""
    assert seed_action_mode(cfg("peac_lbs", "finetune")) == "explore"
    assert seed_action_mode(cfg("peac_lbs", "pretrain")) == "random"
    assert seed_action_mode(cfg("peac_lbs", "finetune", "train.seed_actions=random")) == "random"


def test_train_from_scratch_acts_with_the_fresh_actor_in_the_seed_frames():
    """Issue 18: official dreamer_finetune.py without a snapshot (snapshot_ts=0, :126-129) is the from-scratch
    run, and it acts with agent.act from step 0 (:384-391): the freshly initialised actor, not uniform noise."""
    assert seed_action_mode(cfg("dreamer", "train")) == "explore"
    assert seed_action_mode(cfg("dreamer", "train", "train.seed_actions=random")) == "random"
    assert seed_action_mode(cfg("lbs", "pretrain", "train.seed_actions=policy")) == "explore"


# ---- 2. actor distribution -------------------------------------------------------------------------
def test_actor_default_is_the_official_clamped_normal():
    """mastering-urlb utils.py:128-149: Normal, sample clamped with a straight-through gradient, the plain
    Normal's log-prob and entropy."""
    actor = Actor(4, ACT, 1, 8)
    dist = actor(torch.randn(7, 4))
    assert isinstance(dist, ClampedNormal)
    assert isinstance(Actor(4, ACT, 1, 8, dist="trunc_normal")(torch.randn(7, 4)), TruncNormal)
    loc = torch.tensor([[0.9, -0.2]], requires_grad=True)
    scale = torch.tensor([[3.0, 0.5]], requires_grad=True)
    d = ClampedNormal(loc, scale)
    torch.manual_seed(0)
    a = d.rsample()
    assert (a.abs() < 1).all()
    a.sum().backward()
    assert torch.allclose(loc.grad, torch.ones_like(loc))          # straight through the clamp
    normal = torch.distributions.Normal(loc.detach(), scale.detach())
    x = torch.tensor([[0.3, 0.7]])
    assert torch.allclose(d.log_prob(x), normal.log_prob(x).sum(-1))
    assert torch.allclose(d.entropy(), normal.entropy().sum(-1))
    assert torch.equal(d.mode(), loc)


def test_entropy_bonus_pulls_on_a_wide_sigma():
    """The reason for item 2: the truncated normal's entropy is nearly flat in sigma once sigma is wide,
    so a 1e-4 bonus cannot hold sigma up; the official Normal entropy has d H / d log sigma = 1."""
    log_s = torch.tensor([math.log(3.0)], requires_grad=True)
    ClampedNormal(torch.zeros(1), log_s.exp()).entropy().backward()
    official = log_s.grad.item()
    log_s.grad = None
    TruncNormal(torch.zeros(1), log_s.exp()).entropy().backward()
    assert official == pytest.approx(1.0)
    assert abs(log_s.grad.item()) < 0.1


@pytest.mark.parametrize("name,pre,ft", [("lbs", 0.0, 1e-4), ("peac_lbs", 1e-4, 1e-4), ("diayn", 0.1, 1e-4),
                                         ("peac_diayn", 0.1, 0.0), ("diayn_context", 0.1, 0.0)])
def test_actor_entropy_pretrain_from_the_agent_yaml_finetune_official(name, pre, ft):
    """Official lbs_dreamer.yaml:9 (0), peac_lbs.yaml:15 (context_actor_ent 1e-4), diayn_dreamer.yaml:15;
    fine-tuning: 1e-4 (dreamer_finetune.yaml:60, diayn.py:64), except the meta-controller's skill executor,
    whose loss has no entropy term (peac_diayn.py:619-646)."""
    assert make_method(cfg(name), F_DIM, ACT, N_EMB).actor_entropy == pytest.approx(pre)
    assert make_method(cfg(name, "finetune"), F_DIM, ACT, N_EMB).actor_entropy == pytest.approx(ft)


# ---- 3, 4. plain DIAYN pre-training ----------------------------------------------------------------
@pytest.mark.parametrize("name", ["diayn", "diayn_context", "peac_diayn"])
def test_skill_methods_pretrain_with_entropy_0_1(name):
    """Official configs/agent/diayn_dreamer.yaml:15 and peac_diayn.yaml:16: skill actor entropy 0.1."""
    assert make_method(cfg(name), F_DIM, ACT, N_EMB).actor_entropy == pytest.approx(0.1)


def test_plain_diayn_discriminator_width_is_the_feature_size():
    """Official agent/diayn.py:46: hidden_dim = wm.inp_size (1224 at paper size)."""
    m = make_method(cfg("diayn"), F_DIM, ACT, N_EMB)
    assert m.skill_net.trunk[0].out_features == F_DIM
    assert make_method(cfg("peac_diayn"), F_DIM, ACT, N_EMB).skill_net.trunk[0].out_features == 32


# ---- 5. plain DIAYN fine-tuning: one skill by regression ----------------------------------------
def test_plain_diayn_finetunes_with_one_regressed_skill():
    """Official agent/diayn.py:113-151 regress_meta: z* = argmax_k mean(return x log pi(a | feat, z_k))."""
    ag = agent("diayn", "finetune")
    assert isinstance(ag.behavior, ActorCritic) and ag.method.regress
    assert isinstance(agent("diayn", "finetune", "protocol.variant=symmetric").behavior, MetaSkillBehavior)
    assert isinstance(agent("diayn", "finetune", "method.diayn_finetune=meta").behavior, MetaSkillBehavior)
    assert isinstance(agent("peac_diayn", "finetune").behavior, MetaSkillBehavior)
    K = ag.method.num_skills
    target = 7
    real = ag.behavior.actor

    class Biased(torch.nn.Module):   # log pi is highest for skill `target`
        def forward(self, x):
            dist = real(x)
            k = x[..., -K:].argmax(-1).float()
            dist.log_prob = lambda a, k=k: -(k - target).abs()          # (B,T)
            return dist
    b = batch("finetune")
    ag.behavior.actor = Biased()
    ag.method.prepare_update(b, ag)
    ag.behavior.actor = real
    assert bool(ag.method.solved) and int(ag.method.solved_skill.argmax()) == target
    start = dict(feat=torch.randn(4, ag.wm.feat_dim), embodiment_id=torch.zeros(4, dtype=torch.long))
    assert torch.equal(ag.method.start_inputs(start)["skill"][:, target], torch.ones(4))
    o = dict(state=torch.randn(3, OBS), is_first=torch.ones(3, dtype=torch.bool),
             embodiment_id=torch.zeros(3, dtype=torch.long))
    out, _ = ag.policy(o)
    assert (out["skill"].argmax(-1) == target).all()
    ag.update(b)                       # an update runs with the fixed skill, and keeps it
    assert int(ag.method.solved_skill.argmax()) == target


def test_regressed_skill_survives_a_checkpoint():
    ag = agent("diayn", "finetune")
    ag.update(batch("finetune"))
    sd = ag.state_dict()
    fresh = agent("diayn", "finetune")
    fresh.load_state_dict(sd)
    assert bool(fresh.method.solved)
    assert torch.equal(fresh.method.solved_skill, ag.method.solved_skill)


# ---- 6. which heads shape the world model in fine-tuning ---------------------------------------------
@pytest.mark.parametrize("name,heads", [("peac_lbs", ["decoder"]), ("peac_diayn", ["decoder"]),
                                        ("diayn", ["decoder"]), ("lbs", ["decoder", "reward"]),
                                        ("dreamer", ["decoder", "reward"])])
def test_finetune_grad_heads_follow_the_official_agent_yaml(name, heads):
    """Official dreamer_finetune.py:107-123 + configs/agent/*.yaml:7 and dreamer_finetune.yaml:58."""
    assert make_method(cfg(name, "finetune"), F_DIM, ACT, N_EMB).grad_heads() == heads
    sym = make_method(cfg(name, "finetune", "protocol.variant=symmetric"), F_DIM, ACT, N_EMB)
    assert sym.grad_heads() == ["decoder", "reward"]


def test_peac_lbs_reward_loss_does_not_reach_the_encoder_in_official_finetune():
    for variant, reaches in (("official", False), ("symmetric", True)):
        ag = agent("peac_lbs", "finetune", f"protocol.variant={variant}")
        b = batch("finetune")
        loss, post, metrics = ag.wm.loss(b, ag.method.grad_heads())
        enc = list(ag.wm.encoder.parameters())
        g = torch.autograd.grad(metrics_reward(ag, b, post), enc, allow_unused=True)
        assert any(x is not None and x.abs().sum() > 0 for x in g) == reaches, variant


def metrics_reward(ag, b, post):
    heads = ag.method.grad_heads()
    feat = post["feat"] if "reward" in heads else post["feat"].detach()
    return (ag.wm.predict_reward(feat) - b["reward"]).square().mean()


# ---- 7. reward normalisation in fine-tuning --------------------------------------------------------
class FakeWM:
    def predict_reward(self, feat):
        return torch.full(feat.shape[:-1], 4.0)


@pytest.mark.parametrize("name,normed", [("peac_lbs", True), ("lbs_context", True), ("peac", True),
                                         ("lbs", False), ("dreamer", False)])
def test_finetune_extrinsic_reward_normalisation(name, normed):
    """Official agent/peac.py:540 (context_reward_norm, momentum 0.95) stays on when fine-tuning PEAC;
    plain DreamerAgent fine-tuning uses reward_norm momentum 1.0, i.e. off (dreamer_finetune.yaml:59)."""
    m = make_method(cfg(name, "finetune"), F_DIM, ACT, N_EMB)
    r, _ = m.reward(dict(feat=torch.randn(3, 2, F_DIM)), FakeWM())
    want = 4.0 / (0.95 + 0.05 * 4.0 + 1e-8) if normed else 4.0
    assert torch.allclose(r, torch.full_like(r, want))
    m = make_method(cfg(name, "finetune", "protocol.variant=symmetric"), F_DIM, ACT, N_EMB)
    r, _ = m.reward(dict(feat=torch.randn(3, 2, F_DIM)), FakeWM())
    assert torch.allclose(r, torch.full_like(r, 4.0))


# ---- 8. decoupled weight decay -----------------------------------------------------------------------
def test_weight_decay_is_decoupled_and_multiplicative():
    """Official dreamer_utils.py:674-690: p <- (1 - wd) p on every parameter before the step. With all
    learning rates 0 the Adam step is a no-op, so every parameter must shrink by exactly (1 - wd)."""
    ag = agent("peac_lbs", "pretrain", "model.weight_decay=0.1", "model.wm_lr=0", "model.actor_lr=0",
               "model.critic_lr=0")
    before = {k: v.detach().clone() for k, v in ag.nets.named_parameters() if v.requires_grad}
    ag.update(batch("pretrain"))
    for k, v in ag.nets.named_parameters():
        if k in before:
            assert torch.allclose(v, 0.9 * before[k], atol=1e-7), k


# ---- 9. R_CE's constant ------------------------------------------------------------------------------
def test_r_ce_drops_log_p_e_by_default():
    """Official peac_lbs.py:71-84: R_CE = -log q(e | feat); method.r_ce_constant=true adds log(1/N)."""
    m = make_method(cfg("peac"), F_DIM, ACT, N_EMB)
    p = make_method(cfg("peac", "pretrain", "method.r_ce_constant=true"), F_DIM, ACT, N_EMB)
    p.load_state_dict(m.state_dict())
    feat = torch.randn(5, 4, F_DIM)
    traj = dict(feat=feat, embodiment_id=torch.arange(4) % N_EMB)
    d = m.cross_embodiment_reward(traj) - p.cross_embodiment_reward(traj)
    assert torch.allclose(d, torch.full_like(d, math.log(N_EMB)), atol=1e-6)
    assert (m.cross_embodiment_reward(traj) > 0).all()


def test_variant_and_new_keys_are_validated():
    from dreamer_peac.config import ConfigError
    for bad in ("protocol.variant=fair", "model.actor_dist=beta", "train.seed_actions=zero",
                "method.diayn_finetune=none"):
        with pytest.raises(ConfigError, match=bad.split("=")[0]):
            cfg("peac_lbs", "pretrain", bad)


# ---- found by the parity harness ------------------------------------------------------------------------
def test_gru_linear_has_a_bias():
    """Official GRUCell (dreamer_utils.py:541): Linear(..., bias=norm is not None) before the LayerNorm."""
    ag = agent("dreamer", "train")
    assert ag.wm.rssm.gru.linear.bias is not None


@pytest.mark.parametrize("on", [True, False])
def test_critic_target_carries_the_entropy_bonus_as_the_official_side_effect(on, monkeypatch):
    """Official dreamer.py:466: `objective = target[1:]; objective += ent_scale * ent` edits the returns in
    place, so the critic regresses on R_t + eta * H_t for t >= 1 (model.critic_target_entropy=true)."""
    import dreamer_peac.backbones.dreamer.behavior as beh
    ag = agent("diayn", "pretrain", f"model.critic_target_entropy={str(on).lower()}")
    seen = {}
    real = beh.unit_normal_nll

    def spy(mean, target, dims):
        seen["target"] = target
        return real(mean, target, dims)
    monkeypatch.setattr(beh, "unit_normal_nll", spy)
    real_lr = beh.lambda_return
    monkeypatch.setattr(beh, "lambda_return", lambda *a: seen.setdefault("ret", real_lr(*a)))
    start = {k: torch.randn(4, *s) for k, s in (("deter", (ag.wm.rssm.deter_dim,)),)}
    start["stoch"] = torch.nn.functional.one_hot(torch.randint(ag.wm.rssm.classes, (4, ag.wm.rssm.stoch)),
                                                 ag.wm.rssm.classes).float()
    start["feat"] = ag.wm.rssm.feat(start["stoch"], start["deter"])
    start["embodiment_id"] = torch.zeros(4, dtype=torch.long)
    losses, metrics = ag.behavior.losses(ag.wm, ag.method, start)
    diff = seen["target"] - seen["ret"].detach()
    assert torch.equal(diff[0], torch.zeros_like(diff[0]))
    eta = ag.behavior.actor_entropy
    assert eta == pytest.approx(0.1)
    if on:
        assert (diff[1:].abs() > 0).all() and torch.allclose(diff[1:].mean(), eta * metrics["actor_entropy"], rtol=0.2)
    else:
        assert torch.equal(diff, torch.zeros_like(diff))


# ---- issue 18, section 3: the last official details of the Dreamer path --------------------------------
def image_wm(*extra):
    from dreamer_peac.backbones.dreamer.world_model import WorldModel
    torch.manual_seed(0)
    c = load_config(["preset=small", "phase=train", "train.precision=fp32", *extra])
    return WorldModel(c, {"image": ((3, 64, 64), np.uint8)}, ACT)


def test_decoder_output_elu_is_the_official_default():
    """CEURL agent/dreamer_utils.py:451-456: the Decoder appends its activation after every transposed conv,
    the last one included, so the pixel mean is ELU(.) >= -1. model.decoder.out_act=linear: DreamerV2's."""
    off, lin = image_wm(), image_wm("model.decoder.out_act=linear")
    assert isinstance(off.decoder.net[-1], torch.nn.ELU)
    assert isinstance(lin.decoder.net[-1], torch.nn.ConvTranspose2d)
    lin.decoder.load_state_dict(off.decoder.state_dict())            # same weights, only the last act differs
    with torch.no_grad():
        for wm in (off, lin):
            wm.decoder.net[-2 if wm is off else -1].bias.fill_(-3.0)  # push the raw output below -1
        feat = torch.randn(4, off.feat_dim)
        a, b = off.decode(feat), lin.decode(feat)
    assert a.min() >= -1.0 and b.min() < -1.0
    assert torch.allclose(a, torch.nn.functional.elu(b), atol=1e-6)
    with pytest.raises(Exception, match="out_act"):
        image_wm("model.decoder.out_act=relu")


@pytest.mark.parametrize("name", ["lbs", "peac_lbs", "lbs_context"])
def test_lbs_head_trains_only_when_reward_free(name):
    """Official agent/lbs.py:47-55 (and peac_lbs.py:54-60): the LBS regressor is updated only under
    `reward_free`, which fine-tuning turns off; so in fine-tuning it has no loss and no optimiser."""
    pre = agent(name, "pretrain")
    assert "aux/lbs" in pre.optims
    losses, _ = pre._losses(batch("pretrain"))
    assert "aux/lbs" in losses
    ft = agent(name, "finetune")
    assert "aux/lbs" not in ft.optims
    before = {k: v.clone() for k, v in ft.method.lbs.state_dict().items()}
    losses, _ = ft._losses(batch("finetune"))
    assert not any(k.startswith("aux/lbs") for k in losses)
    ft.update(batch("finetune"))
    assert all(torch.equal(v, before[k]) for k, v in ft.method.lbs.state_dict().items())


def test_peac_diayn_skill_executor_has_no_entropy_term_in_finetune(monkeypatch):
    """Official agent/peac_diayn.py:619-646: the executor's loss is -(weight * target[1:]).mean(), no entropy
    (finetune_mode sets skill_actor_ent, which that loss never reads). method.finetune_actor_ent=1e-4: ours
    before, DreamerV2's 1e-4 like every other fine-tuned actor; protocol.variant=symmetric does the same."""
    import dreamer_peac.backbones.dreamer.nets.dists as dists
    losses = {}
    for extra in ([], ["method.finetune_actor_ent=1e-4"], ["protocol.variant=symmetric"]):
        ag = agent("peac_diayn", "finetune", *extra)
        assert isinstance(ag.behavior, MetaSkillBehavior)
        start = start_states(ag)
        for huge in (False, True):      # a huge executor entropy moves the actor loss only if it is used
            if huge:
                monkeypatch.setattr(dists.ClampedNormal, "entropy", lambda self: torch.full(self.loc.shape[:-1], 1e6))
            torch.manual_seed(1)
            out, _ = ag.behavior.losses(ag.wm, ag.method, start)
            losses[(tuple(extra), huge)] = out["actor"].item()
            monkeypatch.undo()
    official = ()
    assert losses[(official, False)] == losses[(official, True)]
    for extra in (("method.finetune_actor_ent=1e-4",), ("protocol.variant=symmetric",)):
        assert losses[(extra, True)] < losses[(extra, False)] - 1.0


def start_states(ag, n=4):
    rssm = ag.wm.rssm
    start = dict(deter=torch.randn(n, rssm.deter_dim),
                 stoch=torch.nn.functional.one_hot(torch.randint(rssm.classes, (n, rssm.stoch)), rssm.classes).float())
    start["feat"] = rssm.feat(start["stoch"], start["deter"])
    start["embodiment_id"] = torch.zeros(n, dtype=torch.long)
    return start


# ---- the image baselines: official forms by default, corrected under protocol.variant=corrected ------
PIX = {"image": ((3, 64, 64), np.uint8)}


def bcfg(name, phase="pretrain", *extra):
    more = ["snapshot=unused"] if phase == "finetune" else []
    return load_config(["preset=small", f"method={name}", f"phase={phase}", "model.horizon=4", "model.head_units=32",
                        "train.precision=fp32", "method.baseline_units=32", "method.rnd_rep_dim=16", *more, *extra])


def bagent(name, phase="pretrain", *extra):
    torch.manual_seed(0)
    return Agent(bcfg(name, phase, *extra), PIX, ACT, N_EMB, torch.device("cpu"))


def pix_batch(B=2, T=5, K=0, reward=False, seed=0):
    g = torch.Generator().manual_seed(seed)
    b = dict(image=torch.randint(0, 256, (B, T, 3, 64, 64), dtype=torch.uint8, generator=g),
             action=torch.rand(B, T, ACT, generator=g) * 2 - 1, is_first=torch.zeros(B, T, dtype=torch.bool),
             embodiment_id=torch.zeros(B, T, dtype=torch.long))
    b["is_first"][:, 0] = True
    b["action"][:, 0] = 0
    if K:
        b["skill"] = torch.nn.functional.one_hot(torch.randint(K, (B, T), generator=g), K).float()
    if reward:
        b["reward"] = torch.rand(B, T, generator=g)
    return b


def test_corrected_variant_is_validated_and_keeps_the_official_protocol():
    m = make_method(bcfg("cic", "finetune", "protocol.variant=corrected"), F_DIM, ACT, N_EMB)
    assert m.official and not m.official_forms and m.regress and m.grad_heads() == ["decoder"]
    o = make_method(bcfg("cic", "finetune"), F_DIM, ACT, N_EMB)
    assert o.official and o.official_forms
    s = make_method(bcfg("cic", "finetune", "protocol.variant=symmetric"), F_DIM, ACT, N_EMB)
    assert not s.official and not s.official_forms


def test_lsd_official_reward_is_along_the_batch_axis():
    """Official lsd.py:172-187: d_pred_next[:, :-1] = d_pred[:, 1:] on the time-major (H+1, N) sequence, so
    r[t, b] = (phi(s[t, b+1]) - phi(s[t, b])) . m(z_b), 0 for the last rollout; corrected: along time."""
    torch.manual_seed(0)
    feat = torch.randn(4, 3, F_DIM)
    z = torch.nn.functional.one_hot(torch.tensor([0, 3, 7]), 50).float()
    out = {}
    for variant in ("official", "corrected"):
        torch.manual_seed(1)
        m = make_method(bcfg("lsd", "pretrain", "method.reward_norm=false", f"protocol.variant={variant}"),
                        F_DIM, ACT, N_EMB)
        m.skill_net.eval()
        out[variant], _ = m.intrinsic_reward(dict(feat=feat, extras={"skill": z}), None)
        phi = m.skill_net(feat)
    mask = (z - z.mean(-1, keepdim=True)) * 50 / 49
    batch_axis = torch.cat([((phi[:, 1:] - phi[:, :-1]) * mask[None, :-1]).sum(-1), torch.zeros(4, 1)], 1)
    time_axis = torch.cat([torch.zeros(1, 3), ((phi[1:] - phi[:-1]) * mask[None]).sum(-1)], 0)
    assert torch.allclose(out["official"], batch_axis, atol=1e-5)
    assert torch.allclose(out["corrected"], time_axis, atol=1e-5)


def test_lsd_official_loss_labels_each_transition_with_the_skill_of_its_first_obs():
    """Official lsd.py:189-208: transition t -> t+1 is masked with the replay skill stored at t (the skill that
    produced obs t, one step late at a switch), the mean runs over all B*T rows (the last one zero)."""
    K = 50
    skill = torch.nn.functional.one_hot(torch.tensor([[1, 1, 2]]), K).float()   # ours: skill active at obs t
    feat = torch.zeros(1, 3, K)
    feat[0, 1, 1] = 1.0                        # obs 0 -> 1 moves along skill 1 (chosen by skill[0] = 1)
    feat[0, 2, 2] = 1.0                        # obs 1 -> 2 moves along skill 2 (chosen by skill[1] = 1)
    batch = dict(skill=skill, is_first=torch.tensor([[True, False, False]]))
    got = {}
    for variant in ("official", "corrected"):
        m = make_method(bcfg("lsd", "pretrain", f"protocol.variant={variant}"), K, ACT, N_EMB)
        m.skill_net = torch.nn.Identity()
        got[variant] = m.aux_losses(dict(feat=feat), batch)[0]["skill"].item()
    on, off = 1.0, -1 / 49                     # mask entry on the active skill / elsewhere
    d01 = on                                   # (e1 - 0) . m(1)
    d12 = -on + off                            # (e2 - e1) . m(1): labelled skill 1 both ways here
    assert got["corrected"] == pytest.approx(-(d01 + d12) / 2)
    # official labels: t=0 -> skill[0] (episode start), t=1 -> skill[0]; so the same masks, over B*T = 3
    assert got["official"] == pytest.approx(-(d01 + d12) / 3)
    skill2 = torch.nn.functional.one_hot(torch.tensor([[1, 2, 2]]), K).float()   # switch: skill 2 chose a_2
    batch2 = dict(skill=skill2, is_first=batch["is_first"])
    m = make_method(bcfg("lsd", "pretrain"), K, ACT, N_EMB)
    m.skill_net = torch.nn.Identity()
    c = make_method(bcfg("lsd", "pretrain", "protocol.variant=corrected"), K, ACT, N_EMB)
    c.skill_net = torch.nn.Identity()
    assert m.aux_losses(dict(feat=feat), batch2)[0]["skill"].item() == pytest.approx(-(d01 + d12) / 3)
    assert c.aux_losses(dict(feat=feat), batch2)[0]["skill"].item() == pytest.approx(-(d01 + (off * -1 + on)) / 2)


def test_cic_official_loss_subtracts_e_to_the_one_over_tau_and_keeps_step_0():
    """Official cic.py:203-216,234-244: s = feat_{t-1} (zeros at t = 0), every B*T row, and the negatives
    sum_j exp(q_i.k_j / tau) - e^{1/tau} (clamped at 1e-6) + 1e-6."""
    from dreamer_peac.methods.cic import cic_loss, cic_loss_official
    torch.manual_seed(0)
    q, k = torch.randn(6, 5), torch.randn(6, 5)
    qn, kn = torch.nn.functional.normalize(q, dim=-1), torch.nn.functional.normalize(k, dim=-1)
    sim = torch.exp(qn @ kn.T / 0.5)
    neg = (sim.sum(-1) - math.e ** 2).clamp(min=1e-6)
    want = -torch.log(torch.exp((qn * kn).sum(-1) / 0.5) / (neg + 1e-6))
    assert torch.allclose(cic_loss_official(q, k, 0.5), want, atol=1e-5)
    assert not torch.allclose(cic_loss(q, k, 0.5), want, atol=1e-3)
    m = make_method(bcfg("cic"), F_DIM, ACT, N_EMB)
    b = pix_batch(B=2, T=4, K=5)
    feat = torch.randn(2, 4, F_DIM)
    labels = torch.cat([b["skill"][:, :1], b["skill"][:, :-1]], 1)
    prev = torch.cat([torch.zeros(2, 1, F_DIM), feat[:, :-1]], 1)
    with torch.no_grad():
        want = cic_loss_official(m.skill_net.query(labels.flatten(0, 1)),
                                 m.skill_net.key(prev.flatten(0, 1), feat.flatten(0, 1)), 0.5).mean()
        got = m.aux_losses(dict(feat=feat), b)[0]["skill"]
    assert got.item() == pytest.approx(want.item(), rel=1e-5)


def test_cic_official_knn_source_is_shifted_along_the_batch_axis():
    """Official cic.py:278-288: obs[:, 1:] = next_obs[:, :-1] on the time-major sequence, PBE(source=obs,
    target=next_obs); corrected: source = target."""
    from dreamer_peac.methods.urlb import knn_entropy
    torch.manual_seed(0)
    feat = torch.randn(3, 5, F_DIM)
    got = {}
    for variant in ("official", "corrected"):
        torch.manual_seed(1)
        m = make_method(bcfg("cic", "pretrain", "method.knn_rms=false", "method.knn_k=3",
                             f"protocol.variant={variant}"), F_DIM, ACT, N_EMB)
        got[variant], _ = m.intrinsic_reward(dict(feat=feat, extras={"skill": torch.zeros(5, 5)}), None)
        rep = m.skill_net.state_net(feat).detach()
    mc = m.cfg.method
    src = torch.cat([torch.zeros(3, 1, rep.shape[-1]), rep[:, :-1]], 1)
    off = knn_entropy(src.flatten(0, 1), 3, mc.knn_avg, mc.knn_clip, mc.knn_log, None, target=rep.flatten(0, 1))
    cor = knn_entropy(rep.flatten(0, 1), 3, mc.knn_avg, mc.knn_clip, mc.knn_log, None)
    assert torch.allclose(got["official"], off.view(3, 5), atol=1e-6)
    assert torch.allclose(got["corrected"], cor.view(3, 5), atol=1e-6)


def test_aps_official_finetune_regresses_a_random_phi_on_4096_rows():
    """Official dreamer.py:93-112 never copies the APS net (its regression, aps.py:132, runs on a fresh phi),
    and aps.py:116-130 gathers >= lstsq_batch_size (4096) rows first, training only the world model until
    then (aps.py:202-203); corrected: phi copied."""
    off = bagent("aps", "finetune")
    assert "method.skill_net" not in off.method.transfer_modules()
    assert "method.skill_net" in bagent("aps", "finetune", "protocol.variant=corrected").method.transfer_modules()
    assert off.cfg.method.aps_lstsq_rows == 4096
    ag = bagent("aps", "finetune", "method.aps_lstsq_rows=25")     # 10 rows a batch: solved on the 3rd
    for i in range(3):
        metrics = ag.update(pix_batch(K=5, reward=True, seed=i))
        assert bool(ag.method.solved) == (i == 2) and ("actor_loss" in metrics) == (i == 2)
    one = bagent("aps", "finetune", "method.aps_lstsq_rows=0")
    assert "actor_loss" in one.update(pix_batch(K=5, reward=True)) and bool(one.method.solved)


def test_aps_lstsq_uses_every_gathered_row():
    from dreamer_peac.methods.aps import lstsq_skill
    ag = bagent("aps", "finetune", "method.aps_lstsq_rows=15")
    batches = [pix_batch(K=5, reward=True, seed=i) for i in range(2)]
    phis, rs = [], []
    for i, b in enumerate(batches):
        torch.manual_seed(10 + i)           # the posterior samples its latents: the same draws both times
        with torch.no_grad():
            phis.append(ag.method.skill_net(ag.observe(b)["feat"].flatten(0, 1)))
        rs.append(b["reward"].flatten())
        torch.manual_seed(10 + i)
        ag.update(b)
    assert torch.allclose(ag.method.solved_skill, lstsq_skill(torch.cat(phis), torch.cat(rs)), atol=1e-5)


@pytest.mark.parametrize("name", ["diayn", "cic", "lsd"])
def test_skill_regression_score_broadcasts_as_released(name):
    """Official diayn.py:126,137-139, cic.py:176,187-189, lsd.py:131,142-144: the return (B,1) times log pi (B,)
    is a B x B product, so score_k = mean(R) * mean(log pi_k); corrected: mean_b(R_b * log pi_bk)."""
    from dreamer_peac.methods.diayn import regress_skill
    K = bcfg(name).method.num_skills
    # window returns +10 and -1; log pi (summed over T) of skill 0: [-1, -1], skill 1: [0, -4], others -100
    table = torch.full((K, 2), -100.0)
    table[0], table[1] = torch.tensor([-1.0, -1.0]), torch.tensor([0.0, -4.0])
    ag = bagent(name, "finetune")
    real = ag.behavior.actor
    T = 4

    class Scripted(torch.nn.Module):
        def forward(self, x):
            dist = real(x)
            k = int(x[0, 0, -K:].argmax())                                # the one skill z_k of this call
            dist.log_prob = lambda a, k=k: table[k][:, None].expand(2, T) / T   # (B,T), sums to table[k]
            return dist
    b = pix_batch(B=2, T=T, K=K, reward=True)
    b["reward"] = torch.tensor([[10.0, 0, 0, 0], [-1.0, 0, 0, 0]])
    ag.behavior.actor = Scripted()
    picked = {bc: int(regress_skill(ag, b, K, broadcast=bc).argmax()) for bc in (True, False)}
    ag.behavior.actor = real
    assert picked == {True: 0, False: 1}
    off, cor = bagent(name, "finetune"), bagent(name, "finetune", "protocol.variant=corrected")
    seen = {}
    import dreamer_peac.methods.diayn as dm
    orig = dm.regress_skill
    for tag, a in (("official", off), ("corrected", cor)):
        dm.regress_skill = lambda *args, **kw: seen.setdefault(tag, kw.get("broadcast")) or orig(*args, **kw)
        try:
            a.method.prepare_update(pix_batch(K=K, reward=True), a)
        finally:
            dm.regress_skill = orig
    assert seen == {"official": True, "corrected": False}


@pytest.mark.parametrize("name,official", [("aps", 0.0), ("cic", 0.0), ("choreo", 0.0), ("lsd", 1e-4)])
def test_baseline_finetune_actor_entropy_official_and_corrected(name, official):
    """Official: APS / CIC finetune_mode set keys their skill actor never reads (aps.py:62-67, cic.py:97-103),
    so it stays at the YAML's 0; Choreographer's executor loss has no entropy term (skill_utils.py:268,294);
    LSD sets the right key (lsd.py:64-70). Corrected: model.actor_ent (1e-4)."""
    assert make_method(bcfg(name, "finetune"), F_DIM, ACT, N_EMB).actor_entropy == pytest.approx(official)
    cor = make_method(bcfg(name, "finetune", "protocol.variant=corrected"), F_DIM, ACT, N_EMB)
    assert cor.actor_entropy == pytest.approx(1e-4)
    assert bagent(name, "finetune").behavior.actor_entropy == pytest.approx(official)


def test_choreo_official_finetune_waits_behind_the_reward_smoothing_gate():
    """Official choreo.py:342,379-411,492-499: until a replay batch holds a reward > 1e-4 no behaviour trains
    and the skill actor follows a random skill held for update_skill_every_step (125) steps; then the
    meta-controller acts. Corrected: the meta-controller acts and learns from the start."""
    ag = bagent("choreo", "finetune")
    assert ag.cfg.method.skill_every == 125
    zero = pix_batch(reward=True)
    zero["reward"].zero_()
    metrics = ag.update(zero)
    assert "actor_loss" not in metrics and "meta_loss" not in metrics and bool(ag.method.smoothing)
    obs = dict(image=torch.zeros(3, 3, 64, 64, dtype=torch.uint8), is_first=torch.ones(3, dtype=torch.bool),
               embodiment_id=torch.zeros(3, dtype=torch.long))
    out, state = ag.policy(obs)
    skills = [out["skill"]]
    for _ in range(5):
        out, state = ag.policy(dict(obs, is_first=torch.zeros(3, dtype=torch.bool)), state)
        skills.append(out["skill"])
    assert all(torch.equal(s, skills[0]) for s in skills)            # held, not re-chosen at every step
    metrics = ag.update(pix_batch(reward=True, seed=1))             # rewards in (0, 1): the gate opens
    assert torch.isfinite(metrics["meta_loss"]) and not bool(ag.method.smoothing)
    out, state = ag.policy(obs, None, "eval")
    with torch.no_grad():
        feat = state["latent"]
        feat = ag.wm.rssm.feat(feat["stoch"], feat["deter"])
        want = ag.behavior.choose_skill(feat, {}, "eval")
    assert torch.equal(out["skill"], want)                           # the meta-controller's choice now
    cor = bagent("choreo", "finetune", "protocol.variant=corrected")
    assert "meta_loss" in cor.update(zero)
    sd = ag.state_dict()                                             # the gate is saved with the agent
    fresh = bagent("choreo", "finetune")
    fresh.load_state_dict(sd)
    assert not bool(fresh.method.smoothing)


def test_rnd_official_target_decays_and_the_reward_image_is_normalised_twice():
    """Official rnd.py:87 + dreamer_utils.py:684-690: weight decay runs over the frozen target too; rnd.py:55,
    122-125: the reward pass normalises the already normalised image. Corrected: neither."""
    from dreamer_peac.methods.rnd import batch_normalise, normalise_pixels, rnd_error
    from dreamer_peac.methods.urlb import RunningMoments
    b = pix_batch()
    for variant in ("official", "corrected"):
        ag = bagent("rnd", "pretrain", "model.weight_decay=0.01", f"protocol.variant={variant}")
        m = ag.method
        before = [p.clone() for p in m.target.parameters()]
        x = normalise_pixels(b["image"].flatten(0, 1))
        with torch.no_grad():
            err = rnd_error(m.predictor, m.target, batch_normalise(x) if variant == "official" else x)
        _, var = RunningMoments().update(err)
        metrics = ag.update(b)
        assert metrics["r_rnd_replay"].item() == pytest.approx((err / (var.sqrt() + 1e-8)).mean().item(), rel=1e-5)
        for p, q in zip(m.target.parameters(), before):
            assert torch.equal(p, q * 0.99 if variant == "official" else q)


def test_icm_official_regresses_a_reward_of_1_at_step_0():
    """Official icm.py:102-103: data['reward'][:, 0] = 1, and the reward head regresses every step."""
    seen = {}
    for variant in ("official", "corrected"):
        torch.manual_seed(1)
        m = make_method(bcfg("icm", "pretrain", f"protocol.variant={variant}"), F_DIM, ACT, N_EMB)
        orig = m.intr_head_loss
        m.intr_head_loss = lambda post, target, valid, v=variant: seen.setdefault(v, (post["feat"].shape, target)) and orig(post, target, valid)
        E = m.embed_dim
        torch.manual_seed(2)
        post = dict(feat=torch.randn(2, 5, F_DIM), embed=torch.randn(2, 5, E))
        m.aux_losses(post, pix_batch())
    assert seen["official"][0][1] == 5 and torch.equal(seen["official"][1][:, 0], torch.ones(2))
    assert seen["corrected"][0][1] == 4 and torch.allclose(seen["official"][1][:, 1:], seen["corrected"][1])


def test_skill_discriminators_official_pairs_keep_step_0():
    """Official diayn.py:153-165 (and peac_diayn, aps.py:160-163): the discriminator trains on all B*T steps
    with the replay's stored skill, obs 0 of a window included; corrected: t >= 1 only."""
    torch.manual_seed(0)
    b = batch("pretrain", K=50)
    feat = torch.randn(2, 6, F_DIM)
    for variant in ("official", "corrected"):
        m = make_method(cfg("diayn", "pretrain", f"protocol.variant={variant}"), F_DIM, ACT, N_EMB)
        got = m.aux_losses(dict(feat=feat), b)[0]["skill"]
        logits, _ = m.skill_net(feat)
        if variant == "official":
            labels = torch.cat([b["skill"][:, :1], b["skill"][:, :-1]], 1).argmax(-1)
            want = torch.nn.functional.cross_entropy(logits.flatten(0, 1), labels.flatten())
        else:
            want = torch.nn.functional.cross_entropy(logits[:, 1:].flatten(0, 1), b["skill"][:, :-1].argmax(-1).flatten())
        assert got.item() == pytest.approx(want.item(), rel=1e-5)


# ---- bf16 autocast: value / reward outputs and lambda-returns stay fp32 ----------------------------
def test_value_and_reward_head_outputs_are_fp32_under_bf16_autocast():
    """A bf16 Linear rounds 75.3 to 75.5 (8 significant bits); the output layers of the reward, critic and
    successor-feature heads run in fp32, so only their hidden layers follow autocast."""
    from dreamer_peac.methods.urlb import SFCritic
    from dreamer_peac.backbones.dreamer.nets import ScalarHead
    torch.manual_seed(0)
    for head in (ScalarHead(6, 2, 8), SFCritic(6, 3, 2, 8)):
        last = head.net[-1]
        with torch.no_grad():
            last.weight.mul_(0.01)
            last.bias.fill_(75.3)
        hidden = {}
        head.net[-2].register_forward_hook(lambda mod, inp, out: hidden.setdefault("h", out))
        x = torch.randn(5, 6)
        x[:, -3:] = torch.tensor([1.0, 0.0, 0.0])
        with torch.autocast("cpu", dtype=torch.bfloat16):
            out = head(x)
        assert out.dtype == torch.float32
        want = torch.nn.functional.linear(hidden["h"].float(), last.weight, last.bias)
        want = want.squeeze(-1) if isinstance(head, ScalarHead) else want[:, 0]
        assert torch.allclose(out, want, rtol=0, atol=1e-5)
        assert not torch.allclose(out, out.bfloat16().float(), rtol=0, atol=1e-3)   # not bf16-rounded


def test_lambda_return_is_computed_in_fp32():
    """bf16 inputs (a bf16 critic under autocast): the recursion runs in fp32, so the returns carry no
    rounding beyond the inputs' own (bf16 arithmetic would round returns of 60-90 to 0.25-0.5)."""
    from dreamer_peac.backbones.dreamer.behavior import lambda_return
    g = torch.Generator().manual_seed(0)
    H, N, lam = 15, 7, 0.95
    reward, value = torch.rand(H, N, generator=g), 60 + 30 * torch.rand(H, N, generator=g)
    disc, boot = torch.full((H, N), 0.99), 60 + 30 * torch.rand(N, generator=g)
    ins = [x.bfloat16() for x in (reward, value, disc, boot)]
    got = lambda_return(*ins, lam)
    r, v, d, b = (x.double() for x in ins)                  # float64 reference on the same (rounded) inputs
    nxt, last, ref = torch.cat([v[1:], b[None]], 0), b, []
    for t in reversed(range(H)):
        last = r[t] + d[t] * ((1 - lam) * nxt[t] + lam * last)
        ref.append(last)
    ref = torch.stack(ref[::-1])
    assert got.dtype == torch.float32
    assert torch.allclose(got.double(), ref, rtol=1e-6, atol=0)

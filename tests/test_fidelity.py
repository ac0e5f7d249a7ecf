"""Regression tests for issue 9: the official code's behaviour is the default (one test per item; each
fails on the code before the fix). Official references: CEURL DMC_image/ (thu-ml/CEURL) and
mastering-urlb (mazpie/mastering-urlb); file:line in each test's docstring."""
import math

import numpy as np
import pytest
import torch

from dreamer_peac.agent import Agent
from dreamer_peac.behavior import ActorCritic
from dreamer_peac.config import load_config
from dreamer_peac.methods import make_method
from dreamer_peac.methods.meta import MetaSkillBehavior
from dreamer_peac.nets import ClampedNormal, TruncNormal
from dreamer_peac.nets.heads import Actor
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
    import dreamer_peac.behavior as beh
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
    from dreamer_peac.world_model import WorldModel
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
    import dreamer_peac.nets.dists as dists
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

"""Skill methods (DIAYN, PEAC-DIAYN, DIAYN-Context): rewards, the skill schedule, the discriminator data,
and agent updates in pre-training. Fine-tuning (meta-controller, snapshot hand-over): test_methods_skill_meta.py."""
import math

import numpy as np
import pytest
import torch
import torch.nn.functional as F

from dreamer_peac.backbones.dreamer.agent import Agent
from dreamer_peac.config import load_config
from dreamer_peac.backbones.dreamer.method_table import METHODS, make_method
from dreamer_peac.methods import diayn as diayn_mod
from dreamer_peac.methods.diayn import DIAYN, diayn_reward, resample_skills
from dreamer_peac.methods.peac_diayn import DIAYNContext, PEACDIAYN

SKILL_METHODS = ["diayn", "peac_diayn", "diayn_context"]
N_EMB, ACT, OBS = 3, 2, 6
K = 50


def cfg_for(method, phase="pretrain", *extra):
    more = ["snapshot=unused"] if phase == "finetune" else []
    return load_config(["preset=small", f"method={method}", f"phase={phase}", "model.obs=state",
                        "model.horizon=4", *more, *extra])


def make_agent(method, phase="pretrain", *extra):
    torch.manual_seed(0)
    return Agent(cfg_for(method, phase, *extra), {"state": ((OBS,), np.float32)}, ACT, N_EMB, torch.device("cpu"))


def make_batch(phase, B=2, T=6, seed=0):
    g = torch.Generator().manual_seed(seed)
    b = dict(state=torch.randn(B, T, OBS, generator=g), action=torch.rand(B, T, ACT, generator=g) * 2 - 1,
             is_first=torch.zeros(B, T, dtype=torch.bool), embodiment_id=torch.randint(N_EMB, (B, T), generator=g),
             skill=F.one_hot(torch.randint(K, (B, T), generator=g), K).float())
    b["is_first"][:, 0] = True
    b["action"][:, 0] = 0
    if phase != "pretrain":
        b["reward"] = torch.randn(B, T, generator=g)
    return b


class FixedNet(torch.nn.Module):
    """Stands in for SkillNet: returns given logits whatever the feature (broadcast over leading dims)."""

    def __init__(self, skill_logits, emb_logits=None):
        super().__init__()
        self.s, self.e = skill_logits, emb_logits

    def forward(self, feat):
        return self.s, self.e


def traj_for(H1, N, skill_idx, emb_id, F_=8):
    return dict(feat=torch.zeros(H1, N, F_), extras={"skill": F.one_hot(skill_idx, K).float()},
                embodiment_id=emb_id)


# ---- rewards for known logits ---------------------------------------------------------------------
def test_diayn_reward_function_known_values():
    logits = torch.zeros(4, K)
    skill = F.one_hot(torch.tensor([0, 1, 2, 3]), K).float()
    assert torch.allclose(diayn_reward(logits, skill), torch.zeros(4), atol=1e-6)   # uniform q: log(1/K)-log(1/K)
    logits[0, 0] = math.log(49.0)        # row 0: q(z=0) = 49 / (49 + 49) = 0.5
    logits[1, 0] = math.log(49.0)        # row 1: q(z=1) = 1 / 98
    r = diayn_reward(logits, skill)
    assert r[0].item() == pytest.approx(math.log(0.5) + math.log(K), abs=1e-5)
    assert r[1].item() == pytest.approx(math.log(1 / 98) + math.log(K), abs=1e-5)
    assert r[2].item() == pytest.approx(0.0, abs=1e-5)


def test_diayn_intrinsic_reward_equals_formula():
    cfg = cfg_for("diayn", "pretrain", "method.reward_norm=false", "method.diayn_scale=0.5")
    m = make_method(cfg, 8, ACT, N_EMB)
    H1, N = 3, 5
    g = torch.Generator().manual_seed(1)
    logits = torch.randn(H1, N, K, generator=g) * 3
    z = torch.randint(K, (N,), generator=g)
    m.skill_net = FixedNet(logits)
    r, metrics = m.intrinsic_reward(traj_for(H1, N, z, torch.zeros(N, dtype=torch.long)), wm=None)
    logq = logits.log_softmax(-1)[torch.arange(H1)[:, None], torch.arange(N)[None], z[None]]
    expected = logq - math.log(1 / K)
    assert r.shape == (H1, N)
    assert torch.allclose(r, 0.5 * expected, atol=1e-5)
    assert metrics["r_diayn"].item() == pytest.approx(expected.mean().item(), abs=1e-5)


@pytest.mark.parametrize("method", ["peac_diayn", "diayn_context"])
def test_peac_diayn_reward_is_rce_plus_rdiayn(method):
    cfg = cfg_for(method, "pretrain", "method.reward_norm=false", "method.ce_scale=2.0", "method.diayn_scale=0.5")
    m = make_method(cfg, 8, ACT, N_EMB)
    H1, N = 3, 4
    g = torch.Generator().manual_seed(2)
    s_logits = torch.randn(H1, N, K, generator=g) * 2
    e_logits = torch.randn(H1, N, N_EMB, generator=g) * 2
    z = torch.randint(K, (N,), generator=g)
    e = torch.tensor([0, 2, 1, 2])
    m.skill_net = FixedNet(s_logits, e_logits)
    r, metrics = m.intrinsic_reward(traj_for(H1, N, z, e), wm=None)
    idx_t, idx_n = torch.arange(H1)[:, None], torch.arange(N)[None]
    r_diayn = s_logits.log_softmax(-1)[idx_t, idx_n, z[None]] + math.log(K)
    r_ce = -e_logits.log_softmax(-1)[idx_t, idx_n, e[None]]      # official: no log p(e) constant
    expected = 2.0 * r_ce + 0.5 * r_diayn if method == "peac_diayn" else 0.5 * r_diayn
    assert torch.allclose(r, expected, atol=1e-5)
    assert metrics["r_ce"].item() == pytest.approx(r_ce.mean().item(), abs=1e-5)   # logged by both
    assert metrics["r_diayn"].item() == pytest.approx(r_diayn.mean().item(), abs=1e-5)


def test_reward_normalised_by_running_mean_abs_in_pretrain():
    m = make_method(cfg_for("peac_diayn"), 8, ACT, N_EMB)
    H1, N = 2, 3
    s_logits, e_logits = torch.randn(H1, N, K), torch.randn(H1, N, N_EMB)
    m.skill_net = FixedNet(s_logits, e_logits)
    traj = traj_for(H1, N, torch.tensor([1, 2, 3]), torch.tensor([0, 1, 2]))
    m.reward_norm.enabled = False
    raw, _ = m.intrinsic_reward(traj, None)
    m.reward_norm.enabled = True
    normed, _ = m.intrinsic_reward(traj, None)
    mag = 0.95 * 1.0 + 0.05 * raw.abs().mean()
    assert torch.allclose(normed, raw / (mag + 1e-8), atol=1e-5)


# ---- interface -------------------------------------------------------------------------------------
def test_registry_inputs_and_replay_spec():
    assert {"diayn", "peac_diayn", "diayn_context"} <= set(METHODS)
    assert METHODS["peac_diayn"] is PEACDIAYN and METHODS["diayn_context"] is DIAYNContext
    d = make_method(cfg_for("diayn"), 8, ACT, N_EMB)
    p = make_method(cfg_for("peac_diayn"), 8, ACT, N_EMB)
    assert list(d.extra_inputs().items()) == [("skill", K)]
    assert list(p.extra_inputs().items()) == [("context", N_EMB), ("skill", K)]   # actor: cat(feat, c, z)
    assert d.replay_spec == {"skill": ((K,), np.dtype(np.float32))}
    # official pre-training entropy 0.1 for both (CEURL diayn_dreamer.yaml:15, peac_diayn.yaml:16)
    assert p.actor_entropy == pytest.approx(0.1) and d.actor_entropy == pytest.approx(0.1)
    # fine-tuning: the meta-controller's skill executor has no entropy term (peac_diayn.py:619-646)
    assert make_method(cfg_for("peac_diayn", "finetune"), 8, ACT, N_EMB).actor_entropy == 0.0
    assert d.skill_net.emb_head is None and p.skill_net.emb_head.out_features == N_EMB
    assert p.skill_net.trunk[0].out_features == 32   # small preset skill_units


def test_skill_resampled_at_is_first_and_every_k_steps(monkeypatch):
    # every draw returns a NEW skill (index = draw counter), so each redraw is visible as a change
    calls = [0]

    def distinct(n, k, device):
        calls[0] += 1
        return F.one_hot(torch.full((n,), calls[0] % k), k).float()

    monkeypatch.setattr(diayn_mod, "random_skills", distinct)
    # 200 skills so that the counter never repeats within the 125 steps
    m = make_method(cfg_for("peac_diayn", "pretrain", "method.num_skills=200"), 8, ACT, N_EMB)
    every, k = m.skill_every, m.num_skills
    assert every == 50 and k == 200
    B, steps = 3, 125
    state = m.init_policy_state(B, torch.device("cpu"))
    resets = {0: {0, 1, 2}, 20: {1}, 60: {2}}     # step -> envs whose episode starts there
    prev, changed = None, {b: [] for b in range(B)}
    for t in range(steps):
        is_first = torch.tensor([b in resets.get(t, ()) for b in range(B)])
        obs = dict(state=torch.zeros(B, OBS), is_first=is_first, embodiment_id=torch.zeros(B, dtype=torch.long))
        extras, out, state = m.policy_inputs(torch.randn(B, 8), obs, state, "explore")
        skill = out["skill"]
        assert skill.shape == (B, k) and torch.equal(skill.sum(-1), torch.ones(B))
        assert torch.equal(extras["skill"], skill) and extras["context"].shape == (B, N_EMB)
        for b in range(B):
            if prev is None or not torch.equal(prev[b], skill[b]):
                changed[b].append(t)
        prev = skill.clone()
    assert changed[0] == [0, 50, 100]
    assert changed[1] == [0, 20, 70, 120]
    assert changed[2] == [0, 50, 60, 110]


def test_resample_skills_function():
    skill = F.one_hot(torch.tensor([3, 4]), K).float()
    count = torch.tensor([5, 50])
    new, c = resample_skills(skill, count, torch.tensor([False, False]), 50)
    assert torch.equal(new[0], skill[0]) and c.tolist() == [6, 1]
    new, c = resample_skills(skill, torch.tensor([5, 7]), torch.tensor([True, False]), 50)
    assert torch.equal(new[1], skill[1]) and c.tolist() == [1, 8]


def test_imagination_start_states_get_fresh_uniform_skills():
    m = make_method(cfg_for("peac_diayn"), 8, ACT, N_EMB)
    start = dict(feat=torch.randn(400, 8), embodiment_id=torch.zeros(400, dtype=torch.long))
    a, b = m.start_inputs(start), m.start_inputs(start)
    assert a["skill"].shape == (400, K) and torch.equal(a["skill"].sum(-1), torch.ones(400))
    assert not torch.equal(a["skill"], b["skill"])                      # fresh at every call
    assert a["skill"].argmax(-1).unique().numel() > 30                  # spread over the skills
    assert torch.allclose(a["context"].sum(-1), torch.ones(400), atol=1e-5)


def test_discriminator_pairs_feature_with_previous_skill_and_masks_episode_starts():
    """feat[t] is labelled with skill[t-1] (the skill whose action led to it); steps with is_first are skipped
    (protocol.variant=corrected; the official form labels every step, see tests/test_fidelity.py)."""
    m = make_method(cfg_for("diayn", "pretrain", "protocol.variant=corrected"), K, ACT, N_EMB)

    class Echo(torch.nn.Module):        # predicts exactly the skill encoded in the feature
        def forward(self, feat):
            return feat * 20.0, None

    m.skill_net = Echo()
    B, T = 2, 8
    skills = torch.randint(1, K, (B, T), generator=torch.Generator().manual_seed(3))
    skill = F.one_hot(skills, K).float()
    feat = torch.zeros(B, T, K)
    feat[:, 1:] = skill[:, :-1]                         # feature t encodes skill t-1
    is_first = torch.zeros(B, T, dtype=torch.bool)
    is_first[:, 0] = True
    is_first[1, 4] = True
    feat[1, 4] = F.one_hot(torch.tensor((int(skills[1, 3]) + 1) % K), K).float()  # new episode: mismatch
    batch = dict(skill=skill, is_first=is_first, embodiment_id=torch.zeros(B, T, dtype=torch.long))
    losses, metrics = m.aux_losses(dict(feat=feat), batch)
    assert metrics["skill_acc"].item() == 1.0
    assert losses["skill"].item() < 1e-3
    feat[0, 3] = 0.0                                    # an unmasked miss is counted
    _, metrics = m.aux_losses(dict(feat=feat), batch)
    assert metrics["skill_acc"].item() == pytest.approx(12 / 13)


# ---- agent updates (pre-training) ------------------------------------------------------------------
@pytest.mark.parametrize("method", SKILL_METHODS)
def test_agent_pretrain_update_and_policy(method):
    agent = make_agent(method)
    assert agent.replay_spec["skill"] == ((K,), np.dtype(np.float32))
    assert "aux/skill" in agent.optims
    before = [p.detach().clone() for p in agent.method.skill_net.parameters()]
    m1 = agent.update(make_batch("pretrain"))
    m2 = agent.update(make_batch("pretrain", seed=1))
    for k in ("skill_acc", "skill_ce", "r_diayn"):
        assert torch.isfinite(m2[k])
    if method != "diayn":
        for k in ("emb_acc", "emb_ce", "r_ce"):
            assert torch.isfinite(m2[k])
    assert all(torch.isfinite(v).all() for v in m1.values())
    assert any(not torch.equal(a, b) for a, b in zip(before, agent.method.skill_net.parameters()))
    obs = dict(state=torch.randn(4, OBS), is_first=torch.ones(4, dtype=torch.bool),
               embodiment_id=torch.zeros(4, dtype=torch.long))
    for mode in ("explore", "eval", "random"):
        out, state = agent.policy(obs, None, mode)
        assert out["skill"].shape == (4, K) and torch.equal(out["skill"].sum(-1), torch.ones(4))
        assert out["action"].shape == (4, ACT)
        obs2 = {**obs, "is_first": torch.zeros(4, dtype=torch.bool)}
        out2, _ = agent.policy(obs2, state, mode)
        assert torch.equal(out2["skill"], out["skill"])    # kept between draws

"""The skill baselines on the state-based DDPG backbone (DIAYN, SMM, APS, CIC, BeCL, DIAYN-Context): hand-computed
intrinsic rewards, their losses falling on a toy batch, the hand-over, the skill schedules, the batches per
update, a tiny pretrain -> finetune -> eval per method, and (with CEURL_DMC_STATE) parity with the official."""
import json
import math
import os
from pathlib import Path

import numpy as np
import pytest
import torch
import torch.nn.functional as F

from dreamer_peac.backbones.registry import backbones_of, methods_of
from dreamer_peac.config import load_config
from dreamer_peac.backbones.ddpg.agent import DDPGAgent
from dreamer_peac.methods.aps import SFCriticState
from dreamer_peac.methods.becl import becl_info_nce
from dreamer_peac.replay import Replay

SKILLS = ["diayn", "smm", "aps", "cic", "becl", "diayn_context"]
D, A, N = 4, 2, 4


def cfg_of(method, *extra, phase="pretrain"):
    words = ["backbone=ddpg", f"method={method}", f"phase={phase}", "ddpg.hidden=16", "train.batch_size=8",
             "ddpg.history=3"]
    if phase != "pretrain":
        words.append("snapshot=x")
    return load_config(words + list(extra))


def agent_of(method, *extra, phase="pretrain", obs_dim=D):
    return DDPGAgent(cfg_of(method, *extra, phase=phase), {"state": ((obs_dim,), np.float32)}, A, N, "cpu")


def toy_batch(agent, n=32, seed=0, reward=False, obs_dim=D):
    """Skills one-hot (APS: unit vectors, CIC: U(0,1)); next_obs depends on the skill, so it is learnable."""
    g = torch.Generator().manual_seed(seed)
    k = agent.method.meta_dim
    idx = torch.arange(n) % k
    name = agent.method.name
    if name == "aps":
        skill = F.normalize(torch.randn(n, k, generator=g), dim=1)
    elif name == "cic":
        skill = torch.rand(n, k, generator=g)
    else:
        skill = F.one_hot(idx, k).float()
    b = dict(obs=torch.randn(n, obs_dim, generator=g), action=torch.rand(n, A, generator=g) * 2 - 1,
             discount=torch.full((n,), 0.99 ** 3), embodiment_id=torch.arange(n) % N, skill=skill)
    b["next_obs"] = b["obs"] + 0.1 * torch.randn(n, obs_dim, generator=g)
    b["next_obs"][:, 0] += idx.float()
    b["his_obs"] = torch.randn(n, 3, obs_dim, generator=g) + b["embodiment_id"][:, None, None].float()
    b["his_action"] = torch.rand(n, 3, A, generator=g)
    if reward:
        b["reward"] = torch.rand(n, generator=g)
    return b


def with_before(batch, parts):
    return {**batch, **{f"before/{k}": torch.stack([p[k] for p in parts]) for k in parts[0]}}


# ---- registry ----------------------------------------------------------------------------------------
def test_registered_on_the_backbones_they_run_on():
    for m in ("diayn", "aps", "cic", "diayn_context"):
        assert backbones_of(m) == ["dreamer", "ddpg"], m
    for m in ("smm", "becl"):
        assert backbones_of(m) == ["ddpg"], m
    groups = {m: methods_of("ddpg")[m].group for m in SKILLS}
    assert groups == {"diayn": "skill", "smm": "skill", "aps": "skill", "cic": "skill", "becl": "skill",
                      "diayn_context": "ablation"}
    for m in SKILLS:
        cls = methods_of("ddpg")[m]
        assert cls.paper_name and cls.summary and cls.reference
    cfg = load_config(["backbone=ddpg", "method=aps"])
    assert (cfg.method.num_skills, cfg.method.skill_every, cfg.method.knn_k, cfg.method.knn_clip) == (10, 5, 12, 1e-4)
    cfg = load_config(["backbone=ddpg", "method=cic"])
    assert (cfg.method.num_skills, cfg.method.knn_k, cfg.method.cic_knn_norm) == (64, 16, "var")
    assert load_config(["backbone=ddpg", "method=smm"]).method.num_skills == 4
    assert load_config(["backbone=ddpg", "method=diayn_context"]).ddpg.history == 10


# ---- hand-computed intrinsic rewards ----------------------------------------------------------------
def constant_logits(seq, bias):
    """Zero every Linear of `seq` and give the last one `bias`: the logits no longer depend on the input."""
    lins = [m for m in seq.modules() if isinstance(m, torch.nn.Linear)]
    with torch.no_grad():
        for lin in lins:
            lin.weight.zero_()
            lin.bias.zero_()
        lins[-1].bias.copy_(bias)


def identity_mlp(seq):
    """A ReLU MLP in -> W -> W -> in made the identity on non-negative inputs."""
    lins = [m for m in seq.modules() if isinstance(m, torch.nn.Linear)]
    with torch.no_grad():
        for lin in lins:
            lin.weight.zero_()
            lin.bias.zero_()
            n = min(lin.weight.shape)
            lin.weight[:n, :n] = torch.eye(n)


def test_diayn_reward_by_hand():
    agent = agent_of("diayn", "method.num_skills=2")
    constant_logits(agent.method.disc, torch.tensor([math.log(3.0), 0.0]))    # q(z | s') = (0.75, 0.25)
    b = dict(next_obs=torch.randn(2, D), skill=torch.eye(2))
    r, _ = agent.method.intrinsic_reward(b)
    torch.testing.assert_close(r, torch.tensor([math.log(0.75 * 2), math.log(0.25 * 2)]))
    agent.cfg.method.diayn_scale = 2.0
    torch.testing.assert_close(agent.method.intrinsic_reward(b)[0], 2 * r)


def test_diayn_context_reward_by_hand_on_o_t():
    agent = agent_of("diayn_context", "method.num_skills=2")
    head = agent.method.task_model.skill_head
    constant_logits(head, torch.tensor([0.0, math.log(4.0)]))                 # q = (0.2, 0.8)
    with torch.no_grad():
        head[0].weight[0, N] = 1.0       # hidden unit 0 reads obs[0] (after the N context logits)
        head[2].weight[0, 0] = 1.0       # and adds it to skill 0's logit
    b = dict(obs=torch.tensor([[0.0, 0, 0, 0], [math.log(4.0), 0, 0, 0]]), next_obs=torch.full((2, D), 9.0),
             his_obs=torch.randn(2, 3, D), his_action=torch.randn(2, 3, A), skill=torch.eye(2)[[1, 0]])
    r, _ = agent.method.intrinsic_reward(b)
    # row 0: logits (0, log 4), z = 1 -> log 0.8 + log 2; row 1: logits (log 4, log 4), z = 0 -> log 0.5 + log 2
    torch.testing.assert_close(r, torch.tensor([math.log(1.6), 0.0]))


POINTS = torch.tensor([[1.0, 0.0], [4.0, 0.0], [1.0, 4.0]])   # pairwise distances 3, 4, 5


def test_aps_reward_by_hand():
    agent = agent_of("aps", "method.num_skills=2", "method.knn_k=2", "method.knn_clip=0.0", obs_dim=2)
    identity_mlp(agent.method.phi.net)
    w = torch.tensor([[1.0, 0.0]] * 3)
    r, m = agent.method.intrinsic_reward(dict(next_obs=POINTS, skill=w))
    # k = 2 nearest with the self-distance 0: (0, 3), (0, 3), (0, 4); running mean from M = 0, n = 1e-4
    mean = (10 / 6) * 6 / (6 + 1e-4)
    ent = torch.log1p(torch.tensor([3.0, 3.0, 4.0]) / mean / 2)
    sf = torch.tensor([1.0, 1.0, 1 / math.sqrt(17)])
    torch.testing.assert_close(r, ent + sf)
    torch.testing.assert_close(m["r_aps_sf"], sf.mean())


def test_cic_reward_by_hand_divides_by_the_running_variance():
    extra = ["method.num_skills=2", "method.knn_k=2", "method.knn_clip=0.0"]
    d = torch.tensor([0.0, 3, 0, 3, 0, 4])
    n, b = 1e-4, 6.0
    delta = d.mean()
    var = (1.0 * n + d.var() * b + delta ** 2 * n * b / (n + b)) / (n + b)     # CEURL RMS from M = 0, S = 1
    mean = delta * b / (n + b)
    for norm, scale in (("var", var), ("mean", mean)):
        agent = agent_of("cic", *extra, f"method.cic_knn_norm={norm}", obs_dim=2)
        identity_mlp(agent.method.net.state_net)
        r, _ = agent.method.intrinsic_reward(dict(next_obs=POINTS, obs=POINTS, skill=torch.rand(3, 2)))
        torch.testing.assert_close(r, torch.log1p(torch.tensor([3.0, 3.0, 4.0]) / scale / 2))
        agent.update(toy_batch(agent, obs_dim=2))   # the moments are committed only after an update
        assert float(agent.method.moments.count) > 1


def test_smm_reward_by_hand_and_its_sign_option():
    for coef in (1.0, -1.0):
        agent = agent_of("smm", f"method.smm_latent_cond_ent={coef}")
        vae = agent.method.vae
        constant_logits(vae, torch.full((D + 4,), 0.5))      # recon = 0.5 everywhere, mu = logvar = 0 (KL 0)
        constant_logits(agent.method.z_pred, torch.zeros(4))  # q(z | s) uniform: CE = log 4
        obs = torch.randn(3, D)
        z = torch.eye(4)[:3]
        losses, metrics, r = agent.method.losses(dict(obs=obs, skill=z))
        h = ((torch.cat([obs, z], 1) - 0.5) ** 2).sum(1)
        torch.testing.assert_close(r, h + math.log(4) + coef * math.log(4))
        torch.testing.assert_close(losses["pred"], torch.tensor(math.log(4)))
        torch.testing.assert_close(losses["vae"], ((torch.cat([obs, z], 1) - 0.5) ** 2).mean())


def test_becl_info_nce_by_hand():
    f = torch.tensor([[1.0, 0.0], [2.0, 0.0], [0.0, 1.0]])
    z = F.one_hot(torch.tensor([0, 0, 1]), 3).float()
    loss = becl_info_nce(f, z, 0.5)
    e2 = math.exp(-2.0)
    # row 0: others (1, 2): cos 1, 0 -> /0.5 -> minus max -> exp: 1, e^-2; its positive is row 1
    # row 2: others (0, 1): cos 0, 0 -> 1, 1; no same skill: the first other row stands as positive
    want = torch.tensor([-math.log(1 / (1 + e2 + 1e-6) + 1e-6), -math.log(1 / (1 + e2 + 1e-6) + 1e-6),
                         -math.log(1 / (2 + 1e-6) + 1e-6)])
    torch.testing.assert_close(loss, want)
    agent = agent_of("becl", "method.num_skills=3", obs_dim=2)
    agent.method.net = torch.nn.Identity()
    r, _ = agent.method.intrinsic_reward(dict(next_obs=f, skill=z))
    torch.testing.assert_close(r, torch.exp(-want))


# ---- the losses fall on a toy batch -----------------------------------------------------------------
@pytest.mark.parametrize("method", SKILLS)
def test_method_losses_fall_on_a_toy_batch(method):
    torch.manual_seed(0)
    lr = {"smm": ["method.smm_vae_lr=1e-3"], "becl": []}.get(method, [])
    agent = agent_of(method, "ddpg.lr=1e-3", *lr)
    batch = toy_batch(agent)
    if method == "becl":
        batch = with_before(batch, [toy_batch(agent, seed=s) for s in (1, 2)])
    keys = [k for k in ("diayn_loss", "vae_loss", "pred_loss", "aps_loss", "cic_loss", "becl_loss", "task_loss")]
    first = agent.update(batch)
    mine = [k for k in keys if k in first]
    assert mine, first.keys()
    for _ in range(40):
        last = agent.update(batch)
    for k in mine:
        assert float(last[k]) < float(first[k]) - 0.05 * abs(float(first[k])), (k, float(first[k]), float(last[k]))
    assert torch.isfinite(last["intrinsic_reward"])


def test_becl_steps_three_times_and_rewards_the_last_batch():
    torch.manual_seed(0)
    agent = agent_of("becl")
    assert agent.method.batch_plan(0) == (2, 0)
    steps = []
    opt = agent.optims["method/becl"]
    opt.register_step_post_hook(lambda *a: steps.append(1))
    main, parts = toy_batch(agent, seed=0), [toy_batch(agent, seed=s) for s in (1, 2)]
    import copy
    net = copy.deepcopy(agent.method.net)
    m = agent.update(with_before(main, parts))
    assert len(steps) == 3
    with torch.no_grad():       # the reward after the 3 steps, on the update's own batch
        r = torch.exp(-becl_info_nce(agent.method.net(main["next_obs"]), main["skill"], 0.5))
    torch.testing.assert_close(m["intrinsic_reward"], r.mean())
    # the three rounds saw three different batches: replaying them by hand gives the same network
    o = torch.optim.Adam(net.parameters(), lr=agent.cfg.ddpg.lr)
    for b in parts + [main]:
        o.zero_grad()
        becl_info_nce(net(b["next_obs"]), b["skill"], 0.5).mean().backward()
        o.step()
    for p, q in zip(net.parameters(), agent.method.net.parameters()):
        torch.testing.assert_close(p, q)
    ft = agent_of("becl", phase="finetune")
    assert ft.method.batch_plan(0) == (0, 0)


# ---- the hand-over ----------------------------------------------------------------------------------
@pytest.mark.parametrize("method", SKILLS)
def test_handover_copies_actor_and_critic_trunk_only(method):
    torch.manual_seed(0)
    pre = agent_of(method)
    torch.manual_seed(1)
    ft = agent_of(method, phase="finetune")
    fresh = {k: v.clone() for k, v in ft.nets.state_dict().items()}
    assert ft.load_pretrained(dict(agent=pre.state_dict())) == ["actor", "critic.trunk"]
    src, now = pre.nets.state_dict(), ft.nets.state_dict()
    for k, v in now.items():
        if k.startswith(("actor.", "critic.trunk.")):
            assert torch.equal(v, src[k]), k
        else:
            assert torch.equal(v, fresh[k]), k
    assert any(not torch.equal(now[k], src[k]) for k in now if k.startswith("method.") and now[k].is_floating_point())


def test_aps_handover_leaves_phi_and_sf_heads_fresh_unless_asked():
    torch.manual_seed(0)
    pre = agent_of("aps")
    assert isinstance(pre.critic, SFCriticState) and isinstance(pre.critic_target, SFCriticState)
    assert pre.critic.q1[-1].out_features == 10
    ft = agent_of("aps", phase="finetune")
    phi0 = {k: v.clone() for k, v in ft.method.phi.state_dict().items()}
    ft.load_pretrained(pre.state_dict())
    assert isinstance(ft.critic, SFCriticState)
    for k, v in ft.method.phi.state_dict().items():
        assert torch.equal(v, phi0[k])
        assert k.endswith("bias") or not torch.equal(v, pre.method.phi.state_dict()[k])
    assert not torch.equal(ft.critic.q1[0].weight, pre.critic.q1[0].weight)
    fixed = agent_of("aps", "method.aps_copy_phi=true", phase="finetune")
    assert fixed.load_pretrained(pre.state_dict()) == ["actor", "critic.trunk", "method.phi"]
    assert torch.equal(fixed.method.phi.net[0].weight, pre.method.phi.net[0].weight)


def test_sf_critic_is_w_dot_psi():
    torch.manual_seed(0)
    c = SFCriticState(D + 3, A, 8, 3)
    x, a = torch.randn(5, D + 3), torch.randn(5, A)
    h = c.trunk(torch.cat([x, a], 1))
    q1, q2 = c(x, a)
    torch.testing.assert_close(q1[:, 0], (c.q1(h) * x[:, -3:]).sum(1))
    torch.testing.assert_close(q2[:, 0], (c.q2(h) * x[:, -3:]).sum(1))


# ---- skill schedules ----------------------------------------------------------------------------------
class Counter:
    """draw_meta stand-in: draw i is one-hot of i mod K, so every draw is visible."""

    def __init__(self, k):
        self.k, self.i = k, 0

    def __call__(self, n, device):
        out = F.one_hot((torch.arange(n) + self.i) % self.k, self.k).float()
        self.i += n
        return out


def roll(agent, firsts, mode="explore"):
    state, acted, stored = None, [], []
    for f in firsts:
        obs = {"state": torch.zeros(1, D), "is_first": torch.tensor([f])}
        out, state = agent.policy(obs, state, mode)
        acted.append(int(state["method"]["meta"].argmax()))
        stored.append(int(out["skill"].argmax()))
    return acted, stored


def test_diayn_skill_every_50_steps_and_at_resets_with_the_official_record():
    agent = agent_of("diayn", "method.num_skills=64")
    agent.method.draw_meta = Counter(64)
    firsts = [t % 60 == 0 for t in range(120)]      # two 60-step episodes
    acted, stored = roll(agent, firsts)
    # episode 1: reset draw 0 (stored, never acted), redraw 1 at step 0, 2 at step 50; episode 2: 3, 4, 5 at 110
    assert acted == [1] * 50 + [2] * 10 + [4] * 50 + [5] * 10
    assert stored[0] == 0 and stored[50] == 1 and stored[60] == 3 and stored[110] == 4
    assert [s for i, s in enumerate(stored) if i not in (0, 50, 60, 110)] == \
        [a for i, a in enumerate(acted) if i not in (0, 50, 60, 110)]
    fixed = agent_of("diayn", "method.num_skills=64", "ddpg.skill_record=acted")
    fixed.method.draw_meta = Counter(64)
    acted2, stored2 = roll(fixed, firsts)
    assert stored2 == acted2 == acted


def test_smm_keeps_one_z_per_episode_in_both_phases():
    for phase in ("pretrain", "finetune"):
        agent = agent_of("smm", phase=phase)
        agent.method.draw_meta = Counter(4)
        acted, stored = roll(agent, [t % 70 == 0 for t in range(140)])
        assert acted == stored == [0] * 70 + [1] * 70


def test_finetune_skills_cic_half_becl_fixed_diayn_random():
    cic = agent_of("cic", phase="finetune")
    assert torch.equal(cic.method.draw_meta(3, "cpu"), torch.full((3, 64), 0.5))
    pre = agent_of("cic").method.draw_meta(500, "cpu")
    assert pre.min() >= 0 and pre.max() <= 1 and 0.45 < float(pre.mean()) < 0.55
    becl = agent_of("becl", "method.becl_skill=3", phase="finetune")
    assert (becl.method.draw_meta(5, "cpu").argmax(1) == 3).all()
    torch.manual_seed(4)
    drawn = {int(agent_of("becl", phase="finetune").method.finetune_skill) for _ in range(8)}
    assert len(drawn) > 1      # drawn once per agent (per seed), kept in its state
    b2 = agent_of("becl", phase="finetune")
    assert "method.finetune_skill" in b2.state_dict()["nets"]
    diayn = agent_of("diayn", phase="finetune")
    assert len(set(diayn.method.draw_meta(200, "cpu").argmax(1).tolist())) > 8


def test_eval_uses_one_meta_per_evaluation_call():
    agent = agent_of("diayn", "method.num_skills=64")
    agent.method.draw_meta = Counter(64)
    first_ep, _ = roll(agent, [True] + [False] * 60, mode="eval")
    second_ep, _ = roll(agent, [True] + [False] * 60, mode="eval")
    assert set(first_ep) == set(second_ep) == {0}             # no redraw every 50 steps, none per episode
    agent.update(toy_batch(agent))                             # training between two evaluation calls
    third, _ = roll(agent, [True] + [False] * 3, mode="eval")
    assert set(third) == {1}


def test_aps_regression_schedule_and_solved_task():
    agent = agent_of("aps", "train.seed_frames=4000", "train.train_every=2", "method.aps_lstsq_rows=20",
                     phase="finetune")
    m = agent.method
    # official regressions at steps r > 4096, r % 5 == 0 (4100, 4105, ...); update u is at step 4000 + 2u and
    # runs the regression of r in (4000 + 2u, 4002 + 2u]
    assert [u for u in range(60) if m.regression_due(u)] == [49, 52, 54, 57, 59]
    assert m.batch_plan(49) == (0, 3) and m.batch_plan(50) == (0, 0)   # ceil(20 / 8) batches after its own
    assert not agent_of("aps").method.regression_due(49)
    w = m.draw_meta(4, "cpu")
    torch.testing.assert_close(w.norm(dim=1), torch.ones(4))
    assert not torch.allclose(w[0], w[1])                                 # random until solved
    g = torch.Generator().manual_seed(0)
    obs = torch.rand(3, 8, D, generator=g)
    with torch.no_grad():
        phi = m.phi(obs.flatten(0, 1))
    true_w = F.normalize(torch.tensor([1.0, -2.0] + [0.0] * 8), dim=0)
    batch = toy_batch(agent, n=8, reward=True)
    batch.update({"after/obs": obs, "after/reward": (phi @ true_w).view(3, 8)})
    agent.update(batch)
    torch.testing.assert_close(m.solved_task, true_w, atol=1e-4, rtol=1e-4)
    assert torch.equal(m.draw_meta(2, "cpu"), m.solved_task.expand(2, 10))   # redraws and evaluation take w*


# ---- batches per update on the sharded replay ----------------------------------------------------------
def sharded_replay(tmp_path, skill_dim):
    spec = {"state": ((D,), np.float32), "action": ((A,), np.float32), "reward": ((), np.float32),
            "embodiment_id": ((), np.int64), "skill": ((skill_dim,), np.float32)}
    replay = Replay(tmp_path, spec, capacity=10_000, seed=0)
    for ep in range(8):
        for t in range(20):
            replay.add({"state": np.full(D, ep, np.float32), "action": np.zeros(A, np.float32),
                        "reward": np.float32(1), "embodiment_id": np.int64(ep % 4),
                        "skill": np.eye(skill_dim, dtype=np.float32)[t % skill_dim], "is_first": t == 0})
        replay.flush()
    return replay


def test_batches_follow_the_methods_plan_over_the_shards(tmp_path):
    becl = agent_of("becl")
    replay = sharded_replay(tmp_path / "a", 16)
    ds = becl.batches(replay, start=0)
    for u in range(3):
        item = next(ds)
        shards = [int(s) for s in item["before/embodiment_id"][:, 0]] + [int(item["embodiment_id"][0])]
        assert shards == [(3 * u + j) % 4 for j in range(3)]
        assert item["before/next_obs"].shape == (2, 8, D) and item["obs"].shape == (8, D)
    resumed = becl.batches(replay, start=5)            # a resumed run continues with update 5's shards
    item = next(resumed)
    assert [int(s) for s in item["before/embodiment_id"][:, 0]] + [int(item["embodiment_id"][0])] == [3, 0, 1]
    ds.close(), resumed.close()
    aps = agent_of("aps", "train.seed_frames=4000", "train.train_every=2", "method.aps_lstsq_rows=16",
                   phase="finetune")
    items = aps.batches(replay, start=48)
    got = [next(items) for _ in range(3)]              # updates 48, 49 (a regression: 2 extra batches), 50
    assert "after/obs" not in got[0] and got[1]["after/obs"].shape == (2, 8, D) and "after/obs" not in got[2]
    assert [int(got[0]["embodiment_id"][0]), int(got[1]["embodiment_id"][0])] == [0, 1]
    assert [int(s) for s in got[1]["after/embodiment_id"][:, 0]] == [2, 3]
    assert int(got[2]["embodiment_id"][0]) == 0
    items.close()
    replay.close()


# ---- a tiny pretrain -> finetune -> eval per method ------------------------------------------------------
TINY = ["backbone=ddpg", "env.suite=walker_mass", "env.episode_frames=60", "ddpg.hidden=16",
        "train.batch_size=16", "train.seed_frames=240", "ddpg.history=3", "train.log_every=120",
        "logger.progress=false", "logger.tensorboard=false", "method.skill_every=5"]
EXTRA = {"aps": ["method.aps_init_steps=250", "method.aps_lstsq_rows=32"], "cic": ["method.num_skills=8"]}
REWARD_KEY = {"diayn": "r_diayn", "smm": "r_smm", "aps": "r_aps_sf", "cic": "r_cic_entropy", "becl": "r_becl",
              "diayn_context": "r_diayn"}


def read_jsonl(path):
    return [json.loads(line) for line in Path(path).read_text().splitlines() if line.strip()]


@pytest.mark.parametrize("method", SKILLS)
def test_tiny_pretrain_finetune_eval(tmp_path, method):
    from dreamer_peac.checkpoint import Checkpointer
    from dreamer_peac.cli import main

    pre = tmp_path / "pre"
    extra = EXTRA.get(method, [])
    assert main(["pretrain", f"method={method}", *TINY, *extra, "train.frames=300", f"run_dir={pre}"]) == 0
    metrics = read_jsonl(pre / "metrics.jsonl")
    assert any(REWARD_KEY[method] in m and "critic_loss" in m for m in metrics)
    snap = pre / "snapshots" / "300.pt"
    ft = tmp_path / "ft"
    assert main(["finetune", f"snapshot={snap}", "task=walk", "train.frames=300", "train.eval_every=300",
                 "train.eval_episodes=1", "env.eval_embodiments=0,5", *extra, f"run_dir={ft}"]) == 0
    assert "copied actor, critic.trunk" in (ft / "run.log").read_text()
    rows = read_jsonl(ft / "eval.jsonl")
    assert sorted({r["frame"] for r in rows}) == [0, 300] and {r["backbone"] for r in rows} == {"ddpg"}
    assert sorted({r["embodiment_id"] for r in rows}) == [0, 5]
    assert not any(REWARD_KEY[method] in m for m in read_jsonl(ft / "metrics.jsonl"))
    state = Checkpointer(ft).load_latest()
    if method == "aps":     # the least-squares task was solved during fine-tuning
        assert bool(state["agent"]["nets"]["method.solved"])
    out = tmp_path / "ev"
    ckpt = sorted((ft / "checkpoints").glob("ckpt_*.pt"))[-1]
    assert main(["eval", "--snapshot", str(ckpt), "--embodiments", "6", "--episodes", "1",
                 "--out", str(out)]) == 0
    assert [r["embodiment_id"] for r in read_jsonl(out / "eval.jsonl")] == [6]


# ---- parity with the official agents (needs a CEURL DMC_state/ export) ------------------------------------
@pytest.mark.skipif(not os.environ.get("CEURL_DMC_STATE"), reason="CEURL_DMC_STATE (a DMC_state/ folder) not set")
def test_parity_with_the_official_skill_agents_and_the_harness_can_fail():
    import sys
    sys.path.insert(0, str(Path(__file__).resolve().parent.parent / "benchmarks"))
    import parity_ddpg_skill as S

    cases = ["diayn", "smm", "aps", "aps_finetune", "cic", "becl", "becl_finetune"]
    old = os.environ.get("CEURL_DMC_STATE_73A970F")
    if old:
        cases += ["diayn_context"]
    rows = S.run(os.environ["CEURL_DMC_STATE"], cases, S.P.SMALL, official_73a970f=old)
    assert rows and max(r.err for r in rows) <= 1e-5, [(r.method, r.quantity, r.err) for r in rows if not r.ok]
    for case, change in (("smm", "method.smm_latent_cond_ent=-1.0"), ("cic", "method.cic_knn_norm=mean"),
                         ("becl", "method.becl_temp=0.4"), ("diayn", "method.diayn_scale=2.0")):
        bad = S.run(os.environ["CEURL_DMC_STATE"], [case], S.P.SMALL, our_extra=[change])
        assert any(not r.ok for r in bad if r.quantity.startswith("reward/")), case

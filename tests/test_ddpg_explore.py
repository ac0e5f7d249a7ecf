"""The exploration baselines on the state-based DDPG backbone (ICM, RND, Disagreement, ProtoRL, LBS, LBS-Context):
registry, a hand-computed intrinsic reward per method (taken after the module's step), each extra loss
falling on a toy batch, the hand-over, the options, and one tiny CPU pretrain -> finetune -> eval each."""
import copy
import json
import math
from pathlib import Path

import numpy as np
import pytest
import torch
import torch.nn.functional as F

from dreamer_peac.backbones.registry import backbones_of, check_method
from dreamer_peac.config import load_config
from dreamer_peac.backbones.ddpg.agent import DDPGAgent
from dreamer_peac.methods import describe
from dreamer_peac.methods.lbs import surprise_nll
from dreamer_peac.methods.proto import sinkhorn_knopp

D, A, N, H = 5, 2, 4, 3
OBS = {"state": ((D,), np.float32)}
METHODS = ("icm", "rnd", "disagreement", "proto", "lbs", "lbs_context")
SMALL = ["method.proto_num=8", "method.proto_queue=16", "method.proto_pred_dim=4", "method.proto_proj_dim=16",
         "method.rnd_rep_dim=8"]


@pytest.fixture(autouse=True, scope="module")
def one_thread():
    """Tiny networks: one torch thread (several threads on a shared CPU make each update 30x slower)."""
    prev = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(prev)


def tiny_cfg(method, *extra, phase="pretrain"):
    words = ["backbone=ddpg", f"method={method}", f"phase={phase}", "ddpg.hidden=16", "train.batch_size=8",
             f"ddpg.history={H}", *SMALL]
    if phase == "finetune":
        words.append("snapshot=x")
    return load_config(words + list(extra))


def agent_for(method, *extra, phase="pretrain", seed=0):
    torch.manual_seed(seed)
    return DDPGAgent(tiny_cfg(method, *extra, phase=phase), OBS, A, N, "cpu")


def random_batch(B=32, reward=False, seed=0):
    g = torch.Generator().manual_seed(seed)
    b = dict(obs=torch.randn(B, D, generator=g), action=torch.rand(B, A, generator=g) * 2 - 1,
             next_obs=torch.randn(B, D, generator=g), discount=torch.full((B,), 0.99 ** 3),
             embodiment_id=torch.randint(0, N, (B,), generator=g),
             his_obs=torch.randn(B, H, D, generator=g), his_action=torch.rand(B, H, A, generator=g) * 2 - 1)
    if reward:
        b["reward"] = torch.rand(B, generator=g)
    return b


def recorded_update(agent, batch):
    """One update -> (metrics, the per-sample intrinsic reward the agent trained on)."""
    m, seen = agent.method, []
    orig = m.intrinsic_reward

    def wrapped(b):
        r, met = orig(b)
        seen.append(r.detach().clone())
        return r, met
    m.intrinsic_reward = wrapped
    try:
        metrics = agent.update(batch)
    finally:
        del m.intrinsic_reward
    assert len(seen) == 1
    return metrics, seen[0]


def linear(x, layer):
    return x @ layer.weight.T + (layer.bias if layer.bias is not None else 0)


def relu_net(x, seq):
    """Linear, ReLU, Linear, ... by hand from a Sequential's Linear layers."""
    layers = [m for m in seq if isinstance(m, torch.nn.Linear)]
    for lin in layers[:-1]:
        x = torch.relu(linear(x, lin))
    return linear(x, layers[-1])


# ---- registry -------------------------------------------------------------------------------------
def test_registered_with_descriptions():
    for name in METHODS:
        assert "ddpg" in backbones_of(name), name
        check_method("ddpg", name)
    assert backbones_of("disagreement") == ["ddpg"] and backbones_of("proto") == ["ddpg"]
    with pytest.raises(ValueError, match="backbone=ddpg"):
        check_method("dreamer", "proto")
    from dreamer_peac.backbones.registry import methods_of
    cls = methods_of("ddpg")
    papers = {n: describe(cls[n])["paper_name"] for n in METHODS}
    assert papers == {"icm": "ICM", "rnd": "RND", "disagreement": "Disagreement", "proto": "ProtoRL",
                      "lbs": "LBS", "lbs_context": "LBS-Context"}
    groups = {n: cls[n].group for n in METHODS}
    assert groups == {**{n: "exploration" for n in METHODS[:-1]}, "lbs_context": "ablation"}
    assert all(cls[n].summary and cls[n].reference for n in METHODS)
    assert agent_for("lbs_context").method.history == H and agent_for("lbs").method.history == 0


# ---- hand-computed intrinsic rewards, after the module's step --------------------------------------
def _reward_before_and_after(method, hand, *extra):
    """The hand formula on the pre-step and on the post-step modules; the agent's reward must be the latter."""
    agent = agent_for(method, "ddpg.lr=1e-2", *extra)
    batch = random_batch()
    before = hand(copy.deepcopy(agent.method), batch)
    _, r = recorded_update(agent, batch)
    after = hand(agent.method, batch)
    torch.testing.assert_close(r, after, rtol=1e-5, atol=1e-6)
    assert not torch.allclose(r, before, rtol=1e-4, atol=1e-5), "the reward must come after the module's step"
    return agent, batch, r


def test_icm_reward_by_hand():
    def hand(m, b):
        with torch.no_grad():
            pred = relu_net(torch.cat([b["obs"], b["action"]], -1), m.icm.net)
            return torch.log(1 + 0.5 * ((b["next_obs"] - pred) ** 2).sum(-1).sqrt())
    _reward_before_and_after("icm", hand, "method.icm_scale=0.5")


def test_rnd_reward_by_hand():
    def hand(m, b):
        with torch.no_grad():
            x = b["obs"]
            x = ((x - x.mean(0)) / (x.var(0, unbiased=False) + 1e-5).sqrt()).clamp(-5, 5)
            err = ((relu_net(x, m.predictor) - relu_net(x, m.target)) ** 2).mean(-1)
            # the running moments from M = 0, S = 1, n = 1e-4, updated with this batch
            n, B = 1e-4, err.numel()
            delta = err.mean()
            S = (1.0 * n + err.var() * B + delta ** 2 * n * B / (n + B)) / (n + B)
            return 2.0 * err / (S.sqrt() + 1e-8)
    agent, batch, r = _reward_before_and_after("rnd", hand, "method.rnd_scale=2.0")
    target0 = copy.deepcopy(agent.method.target.state_dict())
    agent.update(batch)
    assert all(torch.equal(v, agent.method.target.state_dict()[k]) for k, v in target0.items())   # frozen
    assert float(agent.method.err_moments.count) == pytest.approx(1e-4 + 64)                     # 2 batches


def test_disagreement_reward_by_hand():
    """Five models that output the constants 0..4: the unbiased variance over models is 2.5 everywhere."""
    agent = agent_for("disagreement")
    with torch.no_grad():
        for k, model in enumerate(agent.method.ensemble.models):
            for p in model.parameters():
                p.zero_()
            model[-1].bias.fill_(float(k))
    r, _ = agent.method.intrinsic_reward(random_batch())
    torch.testing.assert_close(r, torch.full((32,), 2.5))

    def hand(m, b):
        with torch.no_grad():
            preds = torch.stack([relu_net(torch.cat([b["obs"], b["action"]], -1), mod) for mod in m.ensemble.models])
            return ((preds - preds.mean(0)) ** 2).sum(0).div(len(m.ensemble.models) - 1).mean(-1)
    _reward_before_and_after("disagreement", hand)


def test_proto_reward_by_hand():
    """Unit predictions at known angles, a pinned candidate draw and a hand-filled queue: r = the distance
    to the 3rd nearest queue row, with this update's candidates enqueued first."""
    agent = agent_for("proto", "method.proto_pred_dim=2", "method.proto_num=2", "method.proto_queue=6")
    m = agent.method
    with torch.no_grad():
        m.predictor.weight.zero_()
        m.predictor.weight[0, 0] = m.predictor.weight[1, 1] = 1.0
        m.predictor.bias.zero_()
        m.queue.copy_(torch.tensor([[1.0, 0], [0, 1], [-1, 0], [0, -1], [0.6, 0.8], [0.8, 0.6]]))
        m.queue_ptr.fill_(4)
    angles = torch.tensor([0.0, 0.5, 2.0, 3.0])
    nxt = torch.zeros(4, D)
    nxt[:, 0], nxt[:, 1] = torch.cos(angles) * 3, torch.sin(angles) * 3       # normalised to the unit circle
    m.draw_candidates = lambda prob: torch.tensor([2, 3])
    r, _ = m.intrinsic_reward(dict(next_obs=nxt))
    z = np.stack([np.cos(angles.numpy()), np.sin(angles.numpy())], 1)
    queue = np.array([[1.0, 0], [0, 1], [-1, 0], [0, -1], z[2], z[3]])        # rows 4, 5 replaced, then wrap
    want = np.sort(np.linalg.norm(z[:, None] - queue[None], axis=2), 1)[:, 2]
    np.testing.assert_allclose(r.numpy(), want, rtol=1e-5, atol=1e-6)
    assert int(m.queue_ptr) == 0
    # the prototypes are unit rows after the reward, and the candidate probabilities are over the batch
    torch.testing.assert_close(m.protos.weight.norm(dim=1), torch.ones(2))


def test_proto_reward_follows_the_step_and_moves_the_target():
    agent = agent_for("proto", "ddpg.lr=1e-2")
    m = agent.method
    tgt0 = m.predictor_target.weight.detach().clone()
    batch = random_batch()
    draws = []
    m.draw_candidates = lambda prob: draws.append(prob) or torch.arange(prob.shape[0]) % prob.shape[1]
    _, r = recorded_update(agent, batch)
    with torch.no_grad():
        z = F.normalize(linear(batch["next_obs"], m.predictor), dim=1)          # the stepped predictor
        prob = F.softmax((z @ F.normalize(m.protos.weight, dim=1).T).T, dim=1)
        torch.testing.assert_close(draws[0], prob)
        d = torch.cdist(z, m.queue).sort(1).values[:, 2]
    torch.testing.assert_close(r, d)
    torch.testing.assert_close(m.predictor_target.weight, 0.95 * tgt0 + 0.05 * m.predictor.weight)


def test_sinkhorn_balances_assignments():
    scores = torch.randn(64, 8) * 3
    q = sinkhorn_knopp(scores)
    torch.testing.assert_close(q.sum(1), torch.ones(64))                       # each sample: a distribution
    assert float((q.sum(0) / 64 - 1 / 8).abs().max()) < 0.02                    # prototypes used evenly


def test_lbs_reward_by_hand_and_the_pairwise_regression():
    def hand(m, b):
        with torch.no_grad():
            return 3.0 * relu_net(torch.cat([b["obs"], b["action"]], -1), m.lbs_pred).squeeze(-1)
    agent, batch, _ = _reward_before_and_after("lbs", hand, "method.lbs_scale=3.0")
    pred, kl = torch.tensor([0.0, 1.0, 3.0]), torch.tensor([1.0, 2.0, 4.0])
    c = 0.5 * math.log(2 * math.pi)
    pairwise = torch.tensor([sum(0.5 * (k - p) ** 2 + c for k in kl.tolist()) for p in pred.tolist()])
    torch.testing.assert_close(surprise_nll(pred, kl, pairwise=True), pairwise)
    torch.testing.assert_close(surprise_nll(pred, kl), 0.5 * (kl - pred) ** 2 + c)
    # the option: the loss of the update is the per-sample regression
    for flag in (True, False):
        a = agent_for("lbs", f"method.lbs_pred_pairwise={str(flag).lower()}")
        b = random_batch()
        with torch.no_grad():
            kl_b, _ = a.method.lbs(b["obs"], b["action"], b["next_obs"])
            p = a.method.lbs_pred(torch.cat([b["obs"], b["action"]], -1)).squeeze(-1)
        met = a.update(b)
        torch.testing.assert_close(met["lbs_pred_loss"], surprise_nll(p, kl_b, flag).mean())


def test_lbs_kl_is_the_unit_gaussian_kl():
    agent = agent_for("lbs")
    b = random_batch()
    m = agent.method.lbs
    with torch.no_grad():
        kl, nll = m(b["obs"], b["action"], b["next_obs"])
        mu_p = relu_net(torch.cat([b["obs"], b["action"]], -1), m.prior)
        mu_q = relu_net(torch.cat([b["obs"], b["action"], b["next_obs"]], -1), m.posterior)
        want = torch.distributions.kl_divergence(torch.distributions.Normal(mu_q, 1.0),
                                                 torch.distributions.Normal(mu_p, 1.0)).sum(-1)
        rec = -torch.distributions.Normal(relu_net(mu_q, m.decoder), 1.0).log_prob(b["next_obs"]).sum(-1)
    torch.testing.assert_close(kl, want, rtol=1e-4, atol=1e-4)
    torch.testing.assert_close(nll, rec)


def test_lbs_context_uses_the_stepped_discriminator():
    agent = agent_for("lbs_context", "ddpg.lr=1e-2")
    m = agent.method
    batch = random_batch()
    gru0 = copy.deepcopy(m.context)
    _, r = recorded_update(agent, batch)

    def hand(ctx_model):
        with torch.no_grad():
            c = ctx_model(batch["his_obs"], batch["his_action"]).softmax(-1)
            return relu_net(torch.cat([c, batch["obs"], batch["action"]], -1), m.lbs_pred).squeeze(-1)
    torch.testing.assert_close(r, hand(m.context))
    assert not torch.allclose(r, hand(gru0), rtol=1e-4, atol=1e-5)
    assert not torch.equal(gru0.head.weight, m.context.head.weight)           # the discriminator stepped


# ---- each extra loss falls on a toy batch -----------------------------------------------------------
@pytest.mark.parametrize("method,keys", [
    ("icm", ["icm_loss"]), ("rnd", ["rnd_loss"]), ("disagreement", ["disagreement_loss"]),
    ("proto", ["proto_loss"]), ("lbs", ["lbs_loss", "lbs_pred_loss"]),
    ("lbs_context", ["lbs_loss", "lbs_pred_loss", "context_loss"])])
def test_losses_fall_on_a_toy_batch(method, keys):
    agent = agent_for(method, "ddpg.lr=3e-3", "method.lbs_pred_pairwise=false")
    batch = random_batch(B=64, seed=1)
    w = torch.randn(D + A, D, generator=torch.Generator().manual_seed(2)) * 0.5
    batch["next_obs"] = torch.cat([batch["obs"], batch["action"]], -1) @ w     # learnable dynamics
    batch["embodiment_id"] = (batch["his_obs"][:, -1, 0] > 0).long() + 2 * (batch["his_action"][:, -1, 0] > 0).long()
    first = agent.update(batch)
    for _ in range(100):
        last = agent.update(batch)
    for k in keys:
        assert float(last[k]) < 0.6 * float(first[k]), (k, float(first[k]), float(last[k]))


# ---- the hand-over ------------------------------------------------------------------------------------
@pytest.mark.parametrize("method", METHODS)
def test_handover_copies_what_the_official_copies(method):
    pre = agent_for(method)
    for s in range(3):
        pre.update(random_batch(seed=s))
    ft = agent_for(method, phase="finetune", seed=1)
    fresh = {k: v.clone() for k, v in ft.nets.state_dict().items()}
    copied = ft.load_pretrained(dict(agent=pre.state_dict()))
    if method == "proto":    # proto.py:83-91: actor, predictor, projector, prototypes and the WHOLE critic
        assert copied == ["actor", "method.predictor", "method.projector", "method.protos", "critic"]
        prefixes = ("actor.", "critic.", "method.predictor.", "method.projector.", "method.protos.")
    else:                    # ddpg.py:199-204: the actor and the critic trunk
        assert copied == ["actor", "critic.trunk"]
        prefixes = ("actor.", "critic.trunk.")
    src, now = pre.nets.state_dict(), ft.nets.state_dict()
    for k, v in now.items():
        if k.startswith(prefixes):
            assert torch.equal(v, src[k]), k
        else:    # the critic target, the rest of the method (ProtoRL's target predictor and queue) stay fresh
            assert torch.equal(v, fresh[k]), k
    if method == "proto":    # the critic target is not re-synced with the copied critic
        assert not torch.equal(now["critic_target.q1.0.weight"], now["critic.q1.0.weight"])
        noinit = agent_for(method, "ddpg.init_critic=false", phase="finetune")
        assert noinit.load_pretrained(pre.state_dict()) == ["actor", "method.predictor", "method.projector",
                                                            "method.protos"]


@pytest.mark.parametrize("method", METHODS)
def test_finetune_trains_no_method_module_and_uses_the_extrinsic_reward(method):
    agent = agent_for(method, phase="finetune")
    before = {k: v.clone() for k, v in agent.method.state_dict().items()}
    batch = random_batch(reward=True)
    m = agent.update(batch)
    assert not any(k.endswith("_loss") and k not in ("critic_loss", "actor_loss") for k in m), sorted(m)
    torch.testing.assert_close(m["batch_reward"], batch["reward"].mean())
    for k, v in agent.method.state_dict().items():
        if not k.startswith("predictor_target."):     # ProtoRL's target keeps its Polyak step (proto.py:202)
            assert torch.equal(v, before[k]), k


def test_options_are_checked():
    with pytest.raises(ValueError, match="multiple"):
        agent_for("proto", "method.proto_queue=12")
    with pytest.raises(ValueError, match="p2e_models"):
        agent_for("disagreement", "method.p2e_models=1")


# ---- one tiny CPU pretrain -> finetune -> eval per method -----------------------------------------------
TINY = ["backbone=ddpg", "env.suite=walker_mass", "env.episode_frames=60", "ddpg.hidden=16", "train.batch_size=16",
        "train.seed_frames=60", f"ddpg.history={H}", "ddpg.shards=1", "train.log_every=60", "logger.progress=false",
        "logger.tensorboard=false", "train.threads=1", *SMALL]


def read_jsonl(path):
    return [json.loads(line) for line in Path(path).read_text().splitlines() if line.strip()]


@pytest.mark.parametrize("method", METHODS)
def test_tiny_pretrain_finetune_eval(tmp_path, method):
    from dreamer_peac.cli import main

    pre = tmp_path / "pre"
    assert main(["pretrain", f"method={method}", *TINY, "train.frames=180", "train.snapshot_frames=[180]",
                 f"run_dir={pre}"]) == 0
    rows = [r for r in read_jsonl(pre / "metrics.jsonl") if "intrinsic_reward" in r]
    assert rows and all(math.isfinite(r["intrinsic_reward"]) for r in rows)
    ft = tmp_path / "ft"
    assert main(["finetune", f"snapshot={pre / 'snapshots' / '180.pt'}", "task=walk", "train.frames=120",
                 "train.eval_every=120", "train.eval_episodes=1", "env.eval_embodiments=0,5", f"run_dir={ft}"]) == 0
    copied = "copied actor, method.predictor, method.projector, method.protos, critic" if method == "proto" \
        else "copied actor, critic.trunk"
    assert copied in (ft / "run.log").read_text()
    evals = read_jsonl(ft / "eval.jsonl")
    assert sorted({r["frame"] for r in evals}) == [0, 120] and {r["embodiment_id"] for r in evals} == {0, 5}
    ckpt = sorted((ft / "checkpoints").glob("ckpt_*.pt"))[-1]
    out = tmp_path / "ev"
    assert main(["eval", "--snapshot", str(ckpt), "--embodiments", "6", "--episodes", "1", "--out", str(out)]) == 0
    assert [r["embodiment_id"] for r in read_jsonl(out / "eval.jsonl")] == [6]


# ---- parity with the official agents (benchmarks/parity_ddpg_explore.py), where a checkout is at hand ----
def _official(var):
    import os
    path = os.environ.get(var, "")
    return path if path and (Path(path) / "agent" / "ddpg.py").exists() else ""


OFFICIAL = _official("CEURL_DMC_STATE")          # thu-ml/CEURL DMC_state/ (HEAD)
ABLATIONS = _official("CEURL_DMC_STATE_73A970F")  # the same folder at commit 73a970f (agent/lbs_context.py)
needs_official = pytest.mark.skipif(not OFFICIAL, reason="set CEURL_DMC_STATE (and CEURL_DMC_STATE_73A970F for "
                                                         "lbs_context) to CEURL DMC_state/ folders")


def _parity(methods, extra=()):
    import sys
    bench = str(Path(__file__).resolve().parent.parent / "benchmarks")
    if bench not in sys.path:
        sys.path.insert(0, bench)
    import parity_ddpg as P
    import parity_ddpg_explore as X
    return X.run(OFFICIAL, methods, ABLATIONS or None, P.SMALL, our_extra=extra)


@needs_official
def test_parity_with_the_official_agents():
    methods = [m for m in METHODS if m != "lbs_context" or ABLATIONS]
    rows = _parity(methods + [f"{m}_finetune" for m in methods])
    counted = [r for r in rows if not r.quantity.startswith("info/")]
    for m in methods:
        got = {r.quantity for r in counted if r.method == m}
        assert {"reward/intrinsic[per sample][u1]", "reward/intrinsic[per sample][u2]", "loss/critic[u2]",
                "steps/method parameters moved"} <= got, (m, sorted(got))
    bad = {(r.method, r.quantity): r.err for r in counted if not r.err <= 1e-5}
    assert not bad, bad


@needs_official
@pytest.mark.parametrize("method,extra,row", [
    ("icm", ["method.icm_scale=1.01"], "reward/intrinsic[per sample][u1]"),
    ("lbs", ["method.lbs_pred_pairwise=false"], "loss/lbs_pred_loss[u1]"),
    ("proto", ["method.proto_tau=0.11"], "loss/proto_loss[u1]"),
    ("rnd", ["method.rnd_scale=1.01"], "reward/intrinsic[per sample][u1]"),
])
def test_parity_catches_a_deviation(method, extra, row):
    rows = {r.quantity: r.err for r in _parity([method], extra)}
    assert rows[row] > 1e-4, (extra, rows[row])

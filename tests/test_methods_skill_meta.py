"""Fine-tuning the skill methods: the meta-controller (methods/meta.py), the frozen skill/embodiment net,
and the pre-training snapshot -> fine-tuning hand-over."""
import numpy as np
import pytest
import torch

from dreamer_peac.methods.meta import MetaController, MetaSkillBehavior

from test_methods_skill import ACT, K, N_EMB, OBS, SKILL_METHODS, make_agent, make_batch

# the meta-controller fine-tuning of every skill method (plain DIAYN's official default is `regress`,
# tested in tests/test_fidelity.py)
META = "method.diayn_finetune=meta"
TRANSFER = {"wm.encoder", "wm.rssm", "wm.decoder", "method.skill_net", "behavior.actor"}


def tensors(module):
    return {k: v.detach().clone() for k, v in module.state_dict().items()}


def same(a, b):
    return a.keys() == b.keys() and all(torch.equal(a[k], b[k]) for k in a)


@pytest.fixture(scope="module")
def snapshots():
    """One pre-training update per method; the snapshot is the agent's state_dict."""
    out = {}
    for method in SKILL_METHODS:
        agent = make_agent(method, "pretrain")
        agent.update(make_batch("pretrain"))
        out[method] = (agent, agent.state_dict())
    return out


def finetune_agent(method, snapshots):
    agent = make_agent(method, "finetune", META)
    agent.load_pretrained(snapshots[method][1])
    return agent


@pytest.mark.parametrize("method", SKILL_METHODS)
def test_load_pretrained_copies_named_modules_bit_identically(method, snapshots):
    pre, snap = snapshots[method]
    agent = make_agent(method, "finetune", META)
    assert isinstance(agent.behavior, MetaSkillBehavior)
    fresh = {n: tensors(agent.nets.get_submodule(n)) for n in ("behavior.meta", "behavior.critic", "wm.reward")}
    copied = agent.load_pretrained(snap)
    assert set(copied) == TRANSFER
    for name in TRANSFER:
        assert same(tensors(agent.nets.get_submodule(name)), tensors(pre.nets.get_submodule(name))), name
    # fresh modules: untouched by the load (the snapshot has no meta-controller / reward head, and its
    # critic takes the skill as input, so it is not the meta critic)
    for name, before in fresh.items():
        assert same(tensors(agent.nets.get_submodule(name)), before), name
    assert not any(k.startswith(("behavior.meta.", "wm.reward.")) for k in snap["nets"])
    assert same(tensors(agent.behavior.slow_critic), tensors(agent.behavior.critic))
    assert "aux/skill" not in agent.optims and "meta" in agent.optims
    assert not any(p.requires_grad for p in agent.method.skill_net.parameters())


@pytest.mark.parametrize("method", SKILL_METHODS)
def test_finetune_update_freezes_skill_net_and_trains_actor_and_meta(method, snapshots):
    agent = finetune_agent(method, snapshots)
    net0 = tensors(agent.method.skill_net)
    actor0, meta0 = tensors(agent.behavior.actor), tensors(agent.behavior.meta)
    for seed in range(2):
        metrics = agent.update(make_batch("finetune", seed=seed))
    assert all(torch.isfinite(v).all() for v in metrics.values())
    assert {"meta_loss", "meta_entropy", "actor_loss", "reward_nll"} <= set(metrics)
    assert same(tensors(agent.method.skill_net), net0)           # frozen
    assert not same(tensors(agent.behavior.actor), actor0)      # skill actor fine-tuned
    assert not same(tensors(agent.behavior.meta), meta0)
    obs = dict(state=torch.randn(5, OBS), is_first=torch.ones(5, dtype=torch.bool),
               embodiment_id=torch.zeros(5, dtype=torch.long))
    for mode in ("explore", "eval"):
        out, _ = agent.policy(obs, None, mode)
        assert out["skill"].shape == (5, K) and torch.equal(out["skill"].sum(-1), torch.ones(5))
        assert set(out["skill"].unique().tolist()) <= {0.0, 1.0}
    assert agent.replay_spec["skill"] == ((K,), np.dtype(np.float32))


@pytest.mark.parametrize("method", ["peac_diayn", "diayn"])
def test_meta_controller_skill_space_and_eval_mode(method, snapshots):
    agent = finetune_agent(method, snapshots)
    beh = agent.behavior
    ctx = N_EMB if method == "peac_diayn" else 0      # plain DIAYN: no context for the meta-controller
    assert beh.meta.net[0].in_features == agent.wm.feat_dim + ctx
    assert beh.meta.net[-1].out_features == K
    assert len([l for l in beh.meta.net if isinstance(l, torch.nn.Linear)]) == agent.cfg.model.head_layers + 1
    feat = torch.randn(64, agent.wm.feat_dim)
    extras = agent.method.context_inputs(feat)
    logits = beh.meta(torch.cat([feat, *extras.values()], -1))
    z_eval = beh.choose_skill(feat, extras, "eval")
    assert torch.equal(z_eval.argmax(-1), logits.argmax(-1))
    z = beh.choose_skill(feat, extras, "explore")
    assert z.shape == (64, K) and torch.equal(z.sum(-1), torch.ones(64))
    # sampling follows pi: a sharply peaked meta-controller picks its peak
    peaked = torch.full((1000, K), -30.0)
    peaked[:, 7] = 30.0
    assert (MetaController.sample(peaked).argmax(-1) == 7).all()
    assert MetaController.entropy(torch.zeros(3, K)).allclose(torch.full((3,), float(np.log(K))))


@pytest.mark.parametrize("method", ["peac_diayn", "diayn"])
def test_reinforce_loss_reaches_the_meta_controller_only(method, snapshots):
    agent = finetune_agent(method, snapshots)
    losses, _ = agent._losses({k: v for k, v in make_batch("finetune").items()})
    groups = {
        "meta": list(agent.behavior.meta.parameters()),
        "actor": list(agent.behavior.actor.parameters()),
        "critic": list(agent.behavior.critic.parameters()),
        "wm": list(agent.wm.parameters()),
    }

    def grads(loss, params):
        gs = torch.autograd.grad(loss, params, retain_graph=True, allow_unused=True)
        return [g for g in gs if g is not None and g.abs().sum() > 0]

    assert len(grads(losses["meta"], groups["meta"])) > 0
    for other in ("actor", "critic", "wm"):
        assert grads(losses["meta"], groups[other]) == [], other
    # and the skill actor's dynamics-backprop loss never reaches the meta-controller
    assert grads(losses["actor"], groups["meta"]) == []
    assert len(grads(losses["actor"], groups["actor"])) > 0


def test_finetune_state_dict_round_trip(snapshots):
    agent = finetune_agent("peac_diayn", snapshots)
    agent.update(make_batch("finetune"))
    sd = agent.state_dict()
    assert {"actor", "critic", "meta", "wm"} == set(sd["optims"])
    other = make_agent("peac_diayn", "finetune")
    other.load_state_dict(sd)
    for name in ("behavior.meta", "behavior.critic", "behavior.slow_critic", "behavior.actor", "method.skill_net"):
        assert same(tensors(other.nets.get_submodule(name)), tensors(agent.nets.get_submodule(name))), name
    assert other.updates == agent.updates == 1

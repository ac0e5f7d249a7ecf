"""Agent-level behaviour: updates for every method and phase, policy, NaN guard, checkpoints, fine-tuning."""
import copy

import numpy as np
import pytest
import torch

from dreamer_peac.backbones.dreamer.agent import Agent, NonFiniteLossError
from dreamer_peac.config import load_config
from dreamer_peac.backbones.dreamer.method_table import METHODS, make_method

A, N = 3, 3
OBS = {"image": ((3, 64, 64), np.uint8)}


def make_cfg(method, phase, *extra):
    over = ["preset=small", f"method={method}", f"phase={phase}", "model.horizon=4",
            "model.head_units=32", "train.precision=fp32"]
    if phase == "finetune":
        over.append("snapshot=unused.pt")
    return load_config(over + list(extra))


def make_agent(method, phase, *extra, seed=0):
    torch.manual_seed(seed)
    return Agent(make_cfg(method, phase, *extra), OBS, A, N, torch.device("cpu"))


def make_batch(B=3, T=6, reward=True, seed=1):
    g = torch.Generator().manual_seed(seed)
    b = dict(image=torch.randint(0, 256, (B, T, 3, 64, 64), dtype=torch.uint8, generator=g),
             action=torch.rand(B, T, A, generator=g) * 2 - 1, is_first=torch.zeros(B, T, dtype=torch.bool),
             embodiment_id=torch.arange(B)[:, None].expand(B, T) % N)
    b["is_first"][:, 0] = True
    b["is_first"][0, 3] = True
    if reward:
        b["reward"] = torch.rand(B, T, generator=g)
    return b


def obs(B=2, first=True):
    return dict(image=torch.randint(0, 256, (B, 3, 64, 64), dtype=torch.uint8),
                is_first=torch.full((B,), first), embodiment_id=torch.zeros(B, dtype=torch.long))


MINE = ["dreamer", "peac", "lbs", "peac_lbs", "lbs_context"]
CASES = [(m, p) for m in MINE for p in ("pretrain", "finetune", "train") if not (m == "dreamer" and p == "pretrain")]


@pytest.mark.parametrize("method,phase", CASES)
def test_update_and_policy(method, phase):
    agent = make_agent(method, phase)
    before = {k: v.clone() for k, v in agent.nets.state_dict().items()}
    metrics = agent.update(make_batch(reward=phase != "pretrain"))
    assert all(isinstance(v, torch.Tensor) for v in metrics.values())
    assert torch.isfinite(metrics["wm_loss"]) and torch.isfinite(metrics["actor_loss"])
    changed = [k for k, v in agent.nets.state_dict().items() if not torch.equal(v, before[k])]
    assert any(k.startswith("wm.encoder") for k in changed)
    assert any(k.startswith("behavior.actor") for k in changed)
    assert any(k.startswith("behavior.critic") for k in changed)
    if "disc_acc" in metrics:
        assert metrics["disc_confusion"].shape == (N, N)
    state = None
    for mode in ("explore", "eval", "random"):
        out, state = agent.policy(obs(first=state is None), state, mode)
        assert out["action"].shape == (2, A)
        assert out["action"].min() >= -1 and out["action"].max() <= 1
        assert set(out) >= {"action"} | set(agent.replay_spec)


def test_pretrain_has_no_reward_head_and_rejects_rewards():
    agent = make_agent("peac_lbs", "pretrain")
    assert agent.wm.reward is None
    assert not any("reward" in k for k in agent.nets.state_dict() if k.startswith("wm."))
    with pytest.raises(ValueError):
        agent.update(make_batch(reward=True))
    with pytest.raises(ValueError):
        make_agent("dreamer", "pretrain")


def test_registry_unknown_method():
    cfg = make_cfg("dreamer", "train")
    cfg.method.name = "nope"
    with pytest.raises(ValueError, match="choices"):
        make_method(cfg, 10, A, N)
    assert {"dreamer", "peac", "lbs", "peac_lbs", "lbs_context"} <= set(METHODS)


def test_actor_gradient_never_reaches_world_model():
    """The actor's dynamics-backprop loss only steps the actor: with the WM lr at 0, the WM is unchanged."""
    agent = make_agent("lbs", "pretrain", "model.wm_lr=0.0", "model.weight_decay=0.0")
    wm_before = copy.deepcopy(agent.wm.state_dict())
    agent.update(make_batch(reward=False))
    assert all(torch.equal(v, wm_before[k]) for k, v in agent.wm.state_dict().items())


@pytest.mark.parametrize("method", ["peac_lbs", "lbs"])
def test_nan_loss_raises_and_leaves_parameters(method):
    agent = make_agent(method, "finetune")
    agent.update(make_batch())
    before = copy.deepcopy(agent.state_dict())
    bad = make_batch()
    bad["reward"][0, 2] = float("nan")
    with pytest.raises(NonFiniteLossError):
        agent.update(bad)
    after = agent.state_dict()
    assert after["updates"] == before["updates"]
    for k, v in after["nets"].items():
        assert torch.equal(v, before["nets"][k]), k
    for g in after["optims"]:
        for pid, st in after["optims"][g]["state"].items():
            assert torch.equal(st["exp_avg"], before["optims"][g]["state"][pid]["exp_avg"])


@pytest.mark.parametrize("method,phase", [("peac_lbs", "pretrain"), ("dreamer", "train")])
def test_checkpoint_round_trip_gives_identical_next_update(method, phase):
    reward = phase != "pretrain"
    a = make_agent(method, phase, "model.slow_critic_every=2")
    a.update(make_batch(reward=reward, seed=1))
    a.update(make_batch(reward=reward, seed=2))
    sd = copy.deepcopy(a.state_dict())
    b = make_agent(method, phase, "model.slow_critic_every=2", seed=123)
    b.load_state_dict(sd)
    torch.manual_seed(7)
    ma = a.update(make_batch(reward=reward, seed=3))
    torch.manual_seed(7)
    mb = b.update(make_batch(reward=reward, seed=3))
    for k in ma:
        assert torch.equal(ma[k], mb[k]), k
    for k, v in a.nets.state_dict().items():
        assert torch.equal(v, b.nets.state_dict()[k]), k


@pytest.mark.parametrize("method", ["peac_lbs", "peac", "lbs", "lbs_context", "dreamer"])
def test_snapshot_to_finetune(method):
    pre_phase = "train" if method == "dreamer" else "pretrain"
    pre = make_agent(method, pre_phase)
    pre.update(make_batch(reward=pre_phase != "pretrain"))
    snapshot = {"agent": copy.deepcopy(pre.state_dict()), "config": {}}
    fine = make_agent(method, "finetune", seed=5)
    copied = fine.load_pretrained(snapshot)
    expected = {"wm.encoder", "wm.rssm", "wm.decoder", "behavior.actor"}
    if method in ("peac", "peac_lbs", "lbs_context"):
        expected.add("method.disc")
    assert set(copied) == expected
    snap = snapshot["agent"]["nets"]
    for k, v in fine.nets.state_dict().items():
        if any(k.startswith(n + ".") for n in copied):
            assert torch.equal(v, snap[k]), k
    for fresh in ("behavior.critic.", "wm.reward."):
        keys = [k for k in fine.nets.state_dict() if k.startswith(fresh)]
        assert keys
        assert any(k not in snap or not torch.equal(fine.nets.state_dict()[k], snap[k]) for k in keys)
    # the slow critic follows the fresh critic, and fine-tuning runs
    assert torch.equal(fine.behavior.slow_critic.net[0].weight, fine.behavior.critic.net[0].weight)
    m = fine.update(make_batch(reward=True))
    assert torch.isfinite(m["reward_nll"])


def test_state_obs_agent():
    cfg = load_config(["preset=small", "model.obs=state", "phase=train", "model.horizon=3"])
    agent = Agent(cfg, {"state": ((7,), np.float32)}, A, N, torch.device("cpu"))
    b = make_batch()
    b.pop("image")
    b["state"] = torch.randn(3, 6, 7)
    agent.update(b)
    out, _ = agent.policy(dict(state=torch.randn(2, 7), is_first=torch.ones(2, dtype=torch.bool)), None)
    assert out["action"].shape == (2, A)


def test_bf16_update_runs():
    agent = make_agent("peac_lbs", "pretrain", "train.precision=bf16")
    assert agent.precision == "bf16" and agent.channels_last
    m = agent.update(make_batch(reward=False))
    assert torch.isfinite(m["wm_loss"])
    out, _ = agent.policy(obs(), None)
    assert out["action"].dtype == torch.float32


def test_observe_features():
    agent = make_agent("peac", "pretrain")
    f = agent.observe(make_batch(reward=False))
    assert f["feat"].shape == (3, 6, agent.wm.feat_dim) and f["deter"].shape[-1] == 64


def test_precision_resolution():
    from dreamer_peac.precision import cpu_has_native_bf16, resolve_precision
    cpu = torch.device("cpu")
    assert resolve_precision("auto", cpu) == ("bf16" if cpu_has_native_bf16() else "fp32")
    assert resolve_precision("fp32", cpu) == "fp32"
    with pytest.raises(ValueError):
        resolve_precision("fp16", cpu)


def test_fp32_channels_last_batches_same_function():
    """CPU fp32: training batches (>= CHANNELS_LAST_MIN_FRAMES frames) go channels_last, acting batches stay
    NCHW, and both layouts compute the same encoder/decoder outputs and gradients."""
    from dreamer_peac.precision import CHANNELS_LAST_MIN_FRAMES

    agent = make_agent("dreamer", "train", "train.precision=fp32")
    wm = agent.wm
    assert wm.channels_last and not agent.channels_last       # batches channels_last, weights NCHW
    seen = []
    hook = wm.encoder.net[0].register_forward_pre_hook(
        lambda mod, inp: seen.append(inp[0].is_contiguous(memory_format=torch.channels_last)))
    g = torch.Generator().manual_seed(0)
    x = torch.rand(CHANNELS_LAST_MIN_FRAMES, 3, 64, 64, generator=g) - 0.5
    feat = torch.randn(CHANNELS_LAST_MIN_FRAMES, wm.feat_dim, generator=g)
    outs = {}
    for flag in (True, False):
        wm.channels_last = flag
        wm.zero_grad()
        e = wm.encode(x)
        r = wm.decode(feat)
        (e.square().mean() + r.square().mean()).backward()
        outs[flag] = (e.detach(), wm.encoder.net[0].weight.grad.clone(), r.detach(),
                      wm.decoder.net[6].weight.grad.clone())              # the last transposed conv
    hook.remove()
    assert seen == [True, False]
    torch.testing.assert_close(outs[True][0], outs[False][0], rtol=1e-4, atol=1e-5)
    torch.testing.assert_close(outs[True][1], outs[False][1], rtol=1e-3, atol=1e-6)
    torch.testing.assert_close(outs[True][2], outs[False][2], rtol=1e-4, atol=1e-5)
    torch.testing.assert_close(outs[True][3], outs[False][3], rtol=1e-3, atol=1e-6)
    seen.clear()
    wm.channels_last = True
    hook = wm.encoder.net[0].register_forward_pre_hook(
        lambda mod, inp: seen.append(inp[0].is_contiguous(memory_format=torch.channels_last)))
    wm.encode(x[:2])
    hook.remove()
    assert seen == [False]                                   # acting-size input stays NCHW

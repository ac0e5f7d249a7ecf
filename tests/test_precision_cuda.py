"""The CUDA precision path, checked on a CPU where a CPU can show it: `auto` picks bf16 only on devices
with bf16 units, a skipped fp16 step skips its weight decay too, and an fp16 resume of a checkpoint
written without a scaler starts one. The tests marked with a CUDA skip reason run the real thing on a
GPU (benchmarks/gpu_check.py selects them)."""
import types

import numpy as np
import pytest
import torch

from dreamer_peac import precision
from dreamer_peac.backbones.dreamer.agent import Agent
from dreamer_peac.config import load_config

CUDA = torch.cuda.is_available()
OBS = {"state": ((5,), np.float32)}


def make_agent(*extra, device="cpu"):
    torch.manual_seed(0)
    cfg = load_config(["preset=small", "method=dreamer", "phase=train", "model.obs=state", "model.horizon=3",
                       "train.precision=fp32", *extra])
    return Agent(cfg, OBS, 2, 1, torch.device(device))


def batch(B=2, T=5, device="cpu"):
    g = torch.Generator().manual_seed(1)
    b = dict(state=torch.randn(B, T, 5, generator=g), action=torch.rand(B, T, 2, generator=g) * 2 - 1,
             is_first=torch.zeros(B, T, dtype=torch.bool), embodiment_id=torch.zeros(B, T, dtype=torch.long),
             reward=torch.rand(B, T, generator=g), is_terminal=torch.zeros(B, T, dtype=torch.bool))
    b["is_first"][:, 0] = True
    return {k: v.to(device) for k, v in b.items()}


@pytest.mark.parametrize("major,expected", [(7, "fp16"), (8, "bf16"), (9, "bf16")])
def test_auto_counts_native_bf16_only(monkeypatch, major, expected):
    """A V100 / T4 (compute capability 7.x) creates bf16 tensors (emulation) but has no bf16 units."""
    monkeypatch.setattr(torch.version, "hip", None)
    monkeypatch.setattr(torch.cuda, "is_available", lambda: True)
    monkeypatch.setattr(torch.cuda, "current_device", lambda: 0)
    monkeypatch.setattr(torch.cuda, "_check_bf16_tensor_supported", lambda device: True)  # emulation works
    monkeypatch.setattr(torch.cuda, "get_device_properties", lambda i: types.SimpleNamespace(major=major, minor=0))
    assert precision.resolve_precision("auto", torch.device("cuda")) == expected
    assert precision.resolve_precision("auto", torch.device("cuda", 1)) == expected


def test_weight_decay_is_skipped_with_a_skipped_fp16_step():
    """GradScaler skips the step of an optimiser whose gradients hold inf; the decay must skip with it.
    (torch's GradScaler runs on the CPU too, so the real scaler logic is exercised here.)"""
    agent = make_agent("model.weight_decay=0.1")
    agent.scaler = torch.amp.GradScaler("cpu", enabled=True)
    params = agent.groups["wm"][0]
    before = [p.detach().clone() for p in params]
    loss = sum(p.sum() for p in params) * float("inf")          # every gradient is inf
    agent._step({"wm": loss})
    assert agent.scaler.get_scale() == 65536.0 * 0.5              # the scaler saw the inf and backed off
    for b, p in zip(before, params):
        torch.testing.assert_close(p.detach(), b, rtol=0, atol=0)  # neither Adam nor the decay moved them

    loss = sum((p ** 2).sum() for p in params)                  # finite: Adam steps and the decay applies
    before = [p.detach().clone() for p in params]
    agent._step({"wm": loss})
    assert any(not torch.equal(p.detach(), b) for b, p in zip(before, params))


def test_decay_factor_is_plain_without_a_scaler():
    agent = make_agent("model.weight_decay=0.1")
    assert not agent.scaler.is_enabled()
    assert agent._decay_factor(agent.optims["wm"], 0.1) == pytest.approx(0.9)


def test_fp16_resume_of_a_checkpoint_without_scaler_starts_one():
    saved = make_agent().state_dict()               # fp32: the scaler was disabled, its state is {}
    assert saved["scaler"] == {}
    agent = make_agent()
    agent.scaler = torch.amp.GradScaler("cpu", enabled=True)   # what precision=fp16 builds (on CUDA)
    with pytest.warns(UserWarning, match="fresh one at scale 65536"):
        agent.load_state_dict(saved)
    assert agent.scaler.get_scale() == 65536.0
    # a checkpoint that has a scaler state restores it
    sd = agent.state_dict()
    sd["scaler"]["scale"] = 1024.0
    other = make_agent()
    other.scaler = torch.amp.GradScaler("cpu", enabled=True)
    other.load_state_dict(sd)
    assert other.scaler.get_scale() == 1024.0


@pytest.mark.skipif(not CUDA, reason="needs CUDA: fp16 autocast with a real GradScaler, and the device's "
                                     "own bf16 support, exist only on a CUDA GPU")
def test_cuda_fp16_update_checkpoint_and_resume():
    dev = "cuda"
    major = torch.cuda.get_device_properties(0).major
    assert precision.resolve_precision("auto", torch.device(dev)) == ("bf16" if major >= 8 else "fp16")
    agent = make_agent("train.precision=fp16", "train.device=cuda", device=dev)
    assert agent.scaler.is_enabled()
    for _ in range(3):
        metrics = agent.update(batch(device=dev))
    assert torch.isfinite(metrics["wm_loss"])
    sd = agent.state_dict()
    assert sd["scaler"]["scale"] > 0
    other = make_agent("train.precision=fp16", "train.device=cuda", device=dev)
    other.load_state_dict(sd)
    assert other.scaler.get_scale() == agent.scaler.get_scale()
    # a bf16 checkpoint (no scaler state) resumed in fp16 starts a scaler and trains
    bf = make_agent("train.precision=bf16", "train.device=cuda", device=dev)
    bf.update(batch(device=dev))
    fp = make_agent("train.precision=fp16", "train.device=cuda", device=dev)
    with pytest.warns(UserWarning, match="fresh one"):
        fp.load_state_dict(bf.state_dict())
    assert torch.isfinite(fp.update(batch(device=dev))["wm_loss"])

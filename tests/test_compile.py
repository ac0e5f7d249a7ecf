"""train.compile: the update's loops (RSSM observe, imagination) as compiled graphs, the op counter of
benchmarks/update_throughput.py, and the fallback where no C++ compiler exists.

The slow test compiles a tiny agent and checks that the compiled update gives the eager losses and
gradients: about 10 minutes of inductor compile on a 2-core CPU shared with other jobs (load average 8),
about 30 s once inductor's on-disk cache holds its graphs."""
from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest
import torch

from dreamer_peac.backbones.dreamer import world_model
from dreamer_peac.backbones.dreamer.agent import Agent
from dreamer_peac.config import load_config

REPO = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(REPO / "benchmarks"))
import update_throughput as U  # noqa: E402

A, N = 3, 2
OBS = {"image": ((3, 64, 64), np.uint8)}
TINY = ["preset=small", "method=dreamer", "phase=train", "train.precision=fp32", "train.device=cpu",
        "model.rssm.deter=16", "model.rssm.hidden=16", "model.rssm.stoch=4", "model.rssm.classes=4",
        "model.encoder.cnn_depth=4", "model.decoder.cnn_depth=4", "model.head_units=16", "model.horizon=3"]


def tiny_agent(*extra, seed=0) -> Agent:
    torch.manual_seed(seed)
    return Agent(load_config(TINY + list(extra)), OBS, A, N, torch.device("cpu"))


def tiny_batch(B=2, T=4):
    return U.make_batch(B, T, A, N, "pixels", 0, torch.device("cpu"))


def test_count_ops_eager_counts_every_top_level_op():
    agent = tiny_agent()
    batch = tiny_batch()
    c = U.count_ops(agent, batch)
    assert c["regions"] == 0                                      # nothing compiled by default
    assert agent.wm.rssm.compiled_observe is None and agent.wm.compiled_imagine is None
    assert c["outside"] == sum(c["by_op"].values())
    # aten::linear counts once (its addmm / t are nested inside it); backward mm's are top-level
    assert c["by_op"]["aten::linear"] > 0 and "aten::addmm" not in c["by_op"]
    # the loops dominate: ~40 ops per RSSM step, so 4 more steps add well over 100 ops
    longer = tiny_batch(T=8)
    agent.update(longer)
    assert U.count_ops(agent, longer)["outside"] > c["outside"] + 4 * 25


def test_missing_cxx_compiler_is_a_clear_error(monkeypatch):
    import torch._inductor.config as ic
    world_model.compiler_problem.cache_clear()
    monkeypatch.setattr(ic.cpp, "cxx", ("no-such-c++-compiler",))
    try:
        problem = world_model.compiler_problem("cpu")
        assert "C++ compiler" in problem and "train.compile=false" in problem
        with pytest.raises(RuntimeError, match="train.compile=true: .*C\\+\\+ compiler"):
            tiny_agent("train.compile=true")
    finally:
        world_model.compiler_problem.cache_clear()


def test_compile_options_static_and_cuda_graphs_on_cuda_only():
    assert world_model.compile_options("cpu") == dict(dynamic=False)
    assert world_model.compile_options(torch.device("cuda")) == dict(mode="reduce-overhead", dynamic=False)


def _losses_and_grads(agent: Agent, batch, seed: int):
    """The update's losses and each group's gradients (as `Agent.update` computes them, no step)."""
    torch.manual_seed(seed)
    agent.behavior.before_update(agent.updates)
    agent.method.prepare_update(batch, agent)
    losses, _ = agent._losses({k: v.clone() for k, v in batch.items()})
    grads = {}
    for name, loss in losses.items():
        params = agent.groups[name][0]
        gs = torch.autograd.grad(loss, params, retain_graph=True, allow_unused=True)
        grads[name] = [torch.zeros_like(p) if g is None else g for p, g in zip(params, gs)]
    return {k: v.detach() for k, v in losses.items()}, grads


def _rel(a, b) -> float:
    return float((a - b).abs().max() / b.abs().max().clamp(min=1e-12))


@pytest.mark.slow
@pytest.mark.timeout(3600)            # inductor's first compile: minutes on a busy 2-core CPU
def test_compiled_update_matches_eager():
    """Same weights, same batch, same random draws (inductor's fallback_random: its rand / randn call
    torch's generator in program order, as eager does): the compiled losses and gradients equal the eager
    ones up to fp32 rounding. Inductor fuses and reorders the pointwise and reduction arithmetic (LayerNorm,
    softmax, sums), which moves each value by a few ulps (fp32 eps 1.2e-7); through 4 recurrent steps,
    3 imagined steps and the backward pass the gradients differ by at most 2.2e-6 of each tensor's scale
    here (the losses agree exactly), so 1e-4 (the parity harness's bound against the official code) leaves
    room for other CPUs' kernels and still catches any real difference (a wrong or missing step, a lost
    reset, a term dropped: errors of order 1e-2 to 1)."""
    import torch._dynamo
    import torch._inductor.config as ic
    from torch._dynamo.utils import counters
    if world_model.compiler_problem("cpu"):
        pytest.skip(world_model.compiler_problem("cpu"))
    torch._dynamo.reset()
    eager, compiled = tiny_agent(), tiny_agent("train.compile=true")
    compiled.nets.load_state_dict(eager.nets.state_dict())
    batch = tiny_batch()
    batch["is_first"][1, 2] = True                               # a reset inside the window
    with ic.patch(fallback_random=True):
        for seed in (1, 2):
            l_e, g_e = _losses_and_grads(eager, batch, seed)
            l_c, g_c = _losses_and_grads(compiled, batch, seed)
            assert set(l_e) == set(l_c) == {"actor", "critic", "wm"}
            for k in l_e:
                assert _rel(l_c[k], l_e[k]) < 1e-4, (k, float(l_c[k]), float(l_e[k]))
                for p, a, b in zip(compiled.groups[k][0], g_c[k], g_e[k]):
                    assert _rel(a, b) < 1e-4, (k, p.shape, _rel(a, b))
        # the compiled regions ran: fewer top-level ops, and full updates add no graph (static shapes)
        compiled.update(batch)
        graphs = counters["stats"]["unique_graphs"]
        for _ in range(2):
            compiled.update(batch)
        assert counters["stats"]["unique_graphs"] == graphs
        c, e = U.count_ops(compiled, batch), U.count_ops(eager, batch)
        assert c["regions"] >= 8                                 # 4 regions, forward and backward
        assert c["outside"] < e["outside"] / 2
    torch._dynamo.reset()


@pytest.fixture
def graph_backend(monkeypatch):
    """train.compile with dynamo's aot_eager backend: the same regions and graph breaks as inductor (dynamo
    and AOTAutograd trace them alike), but the graphs run as aten ops, so nothing is code-generated and a
    tiny agent compiles in seconds. The regions' numbers are then the eager ones."""
    import torch._dynamo
    from dreamer_peac.backbones.dreamer import agent as agent_module
    monkeypatch.setattr(world_model, "compile_options", lambda device: dict(dynamic=False, backend="aot_eager"))
    monkeypatch.setattr(agent_module, "compiler_problem", lambda device_type: "")    # no C++ compile here
    torch._dynamo.reset()
    yield
    torch._dynamo.reset()


PEAC_LBS = ["method=peac_lbs", "phase=pretrain"]


def test_method_and_behaviour_losses_are_compiled_regions(graph_backend):
    """train.compile also compiles the method's world-model and auxiliary losses and the behaviour's score
    (the imagined reward, lambda-returns, actor and critic losses): PEAC-LBS's discriminator CE, LBS head,
    R_CE and the returns run inside compiled regions, with the eager losses and gradients."""
    eager = tiny_agent(*PEAC_LBS)
    compiled = tiny_agent(*PEAC_LBS, "train.compile=true")
    compiled.nets.load_state_dict(eager.nets.state_dict())
    assert set(compiled.nets.state_dict()) == set(eager.nets.state_dict())      # no compiled submodule
    batch = tiny_batch()
    del batch["reward"]
    for seed in (1, 2):
        l_e, g_e = _losses_and_grads(eager, batch, seed)
        l_c, g_c = _losses_and_grads(compiled, batch, seed)
        assert set(l_e) == set(l_c) and {"actor", "critic", "wm", "aux/lbs"} <= set(l_e)
        for k in l_e:
            assert _rel(l_c[k], l_e[k]) < 1e-5, (k, float(l_c[k]), float(l_e[k]))
            for a, b in zip(g_c[k], g_e[k]):
                assert _rel(a, b) < 1e-5, k
    # full updates (backward, Adam, the running normalisers the regions set and the agent commits) stay
    # the eager ones: the regions run the same aten ops under this backend
    from dreamer_peac.backbones.dreamer.nets import StreamNorm
    for seed in (3, 4):
        for agent in (eager, compiled):
            torch.manual_seed(seed)
            agent.update({k: v.clone() for k, v in batch.items()})
    mags = [[float(m.mag) for m in a.nets.modules() if isinstance(m, StreamNorm)] for a in (eager, compiled)]
    assert mags[0] == mags[1] and any(m != 1.0 for m in mags[0]), mags
    for a, b in zip(compiled.nets.parameters(), eager.nets.parameters()):
        assert _rel(a.detach(), b.detach()) < 1e-5
    c, e = U.count_ops(compiled, batch), U.count_ops(eager, batch)
    # 7 regions (encoder, decoder, observe, imagine, wm_losses, aux_losses, score), forward and backward
    assert c["regions"] >= 14, c["regions"]
    # the method's ops are inside: the discriminator's CE no longer dispatches op by op
    op = "aten::cross_entropy_loss"                                # the discriminator's CE
    assert c["by_op"].get(op, 0) == 0 and e["by_op"].get(op, 0) > 0
    assert c["outside"] < e["outside"] / 3, (c["outside"], e["outside"])


def test_acting_and_analysis_passes_compile_nothing(graph_backend):
    """The compiled regions run only inside the update (gradients on): acting at batch sizes 1, 3 and 5,
    evaluation and the feature passes of t-SNE run eager, so no new batch size is a new compile."""
    from torch._dynamo.utils import counters
    agent = tiny_agent("train.compile=true")
    batch = tiny_batch()
    agent.update(batch)
    agent.update(batch)
    graphs = counters["stats"]["unique_graphs"]
    assert graphs > 0
    for B in (1, 3, 5):
        obs = dict(image=torch.randint(0, 256, (B, 3, 64, 64), dtype=torch.uint8),
                   is_first=torch.ones(B, dtype=torch.bool), embodiment_id=torch.zeros(B, dtype=torch.long))
        out, state = agent.policy(obs, mode="explore")
        agent.policy(dict(obs, is_first=torch.zeros(B, dtype=torch.bool)), state, mode="eval")
        assert out["action"].shape == (B, A)
    with torch.no_grad():
        agent.features(tiny_batch(B=3, T=5))
    agent.update(batch)
    assert counters["stats"]["unique_graphs"] == graphs

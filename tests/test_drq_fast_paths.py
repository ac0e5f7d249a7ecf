"""The DrQ update's fast paths give the numbers of the plain ones, bit for bit on the CPU: the random shift as
one gather on the uint8 frames (against the float pad and two gathers it replaced, kept here as
`_reference_shift`)."""
import numpy as np
import pytest
import torch
import torch.nn.functional as F

import dreamer_peac.backbones.drq.agent as drq_agent
from dreamer_peac.backbones.drq.nets import draw_shifts, random_shift
from dreamer_peac.backbones.registry import make_agent
from dreamer_peac.config import load_config

A, N = 7, 3


def _reference_shift(x, pad, shifts):
    """The former path: the float frame replicate-padded, then a row gather and a column gather."""
    x = x.float()
    n, c, h, w = x.shape
    padded = F.pad(x, (pad, pad, pad, pad), mode="replicate")
    ar = torch.arange(h)
    rows = (ar[None, :] + shifts[:, 1:2]).view(n, 1, h, 1).expand(n, c, h, w + 2 * pad)
    out = padded.gather(2, rows)
    cols = (ar[None, :] + shifts[:, 0:1]).view(n, 1, 1, w).expand(n, c, h, w)
    return out.gather(3, cols)


@pytest.mark.parametrize("size,pad", [(84, 4), (32, 4), (17, 2), (9, 5)])
def test_shift_equals_pad_and_crop_on_every_element(size, pad):
    g = torch.Generator().manual_seed(size)
    x = torch.randint(0, 256, (16, 9, size, size), generator=g, dtype=torch.uint8)
    shifts = torch.randint(0, 2 * pad + 1, (16, 2), generator=g)
    shifts[0] = torch.tensor([0, 0])
    shifts[1] = torch.tensor([2 * pad, 2 * pad])                 # both extreme corners
    new = random_shift(x, pad, shifts)
    assert new.dtype == torch.uint8
    assert torch.equal(new.float(), _reference_shift(x, pad, shifts))
    assert torch.equal(random_shift(x.float(), pad, shifts), _reference_shift(x, pad, shifts))   # float in too


def agent(words, size):
    torch.manual_seed(0)
    return make_agent(load_config(["backbone=drq"] + words), {"image": ((3, size, size), np.uint8)}, A, N, "cpu")


def batch_for(ag, b, seed=0):
    g = torch.Generator().manual_seed(seed)
    c, s = 3 * ag.stack, ag.size
    out = {"obs": torch.randint(0, 256, (b, c, s, s), generator=g, dtype=torch.uint8),
           "next_obs": torch.randint(0, 256, (b, c, s, s), generator=g, dtype=torch.uint8),
           "action": torch.rand(b, A, generator=g) * 2 - 1, "discount": torch.full((b,), 0.99),
           "embodiment_id": torch.randint(0, N, (b,), generator=g)}
    if ag.cfg.phase != "pretrain":
        out["reward"] = torch.rand(b, generator=g)
    h = ag.method.history
    if h:
        out["his_obs"] = torch.randint(0, 256, (b, h, c, s, s), generator=g, dtype=torch.uint8)
        out["his_action"] = torch.rand(b, h, A, generator=g) * 2 - 1
    return out


def run_updates(words, size, b, old, monkeypatch, updates=2):
    """Two updates (the same seed, batches and noise) on the new path or the former one -> the agent."""
    with monkeypatch.context() as mp:
        if old:
            mp.setattr(drq_agent, "random_shift", _reference_shift)
        ag = agent(words, size)
        for u in range(updates):
            torch.manual_seed(100 + u)
            noise = ag.draw_noise(b)
            ag.update(batch_for(ag, b, seed=u), noise)
    return ag


CASES = {"tiny drq": (["preset=tiny", "method=drq", "phase=train"], 32, 6),
         "tiny peac pretrain": (["preset=tiny", "method=peac", "phase=pretrain", "ddpg.history=3"], 32, 6),
         "cpu width drq": (["preset=tiny", "method=drq", "phase=train", "ddpg.hidden=256", "drq.feature_dim=50"],
                           84, 16)}


@pytest.mark.parametrize("case", list(CASES))
def test_full_update_bit_equal_to_the_former_path(case, monkeypatch):
    torch.set_num_threads(1)
    words, size, b = CASES[case]
    new, old = (run_updates(words, size, b, flag, monkeypatch) for flag in (False, True))
    for (name, p), (_, q) in zip(new.nets.named_parameters(), old.nets.named_parameters()):
        assert torch.equal(p, q), name
    for k in new.optims:
        for sa, sb in zip(new.optims[k].state.values(), old.optims[k].state.values()):
            assert all(torch.equal(sa[x], sb[x]) for x in sa), k


def test_the_comparison_can_fail(monkeypatch):
    """A one-pixel change of the shift moves the parameters: the equality above is not vacuous."""
    words, size, b = CASES["tiny drq"]
    new = run_updates(words, size, b, False, monkeypatch, updates=1)
    with monkeypatch.context() as mp:
        mp.setattr(drq_agent, "random_shift", lambda x, pad, s: _reference_shift(x, pad, (s + 1).clamp(max=2 * pad)))
        off = run_updates(words, size, b, False, monkeypatch, updates=1)
    assert any(not torch.equal(p, q) for p, q in zip(new.nets.parameters(), off.nets.parameters()))


"""method.finetune_disc: PEAC's fresh q(e | h) is not trained when fine-tuning on DDPG / DrQ unless asked
(the official trains it, unused); the batches keep their history windows and the policy learns the same."""
import numpy as np
import pytest
import torch

from dreamer_peac.backbones.registry import make_agent
from dreamer_peac.config import ConfigError, load_config

A, N, H = 4, 3, 3


def agent(backbone, disc=None):
    words = [f"backbone={backbone}", "method=peac", "phase=finetune", "snapshot=unused", f"ddpg.history={H}",
             "train.batch_size=6"]
    words += ["preset=tiny"] if backbone == "drq" else ["ddpg.hidden=16"]
    if disc:
        words.append(f"method.finetune_disc={disc}")
    torch.manual_seed(0)
    spec = {"image": ((3, 32, 32), np.uint8)} if backbone == "drq" else {"state": ((5,), np.float32)}
    return make_agent(load_config(words), spec, A, N, "cpu")


def batch(ag, b=6):
    g = torch.Generator().manual_seed(1)
    if ag.backbone == "drq":
        shape, obs = (3 * ag.stack, 32, 32), lambda *s: torch.randint(0, 256, s, generator=g, dtype=torch.uint8)
    else:
        shape, obs = (5,), lambda *s: torch.randn(*s, generator=g)
    return {"obs": obs(b, *shape), "next_obs": obs(b, *shape), "action": torch.rand(b, A, generator=g) * 2 - 1,
            "reward": torch.rand(b, generator=g), "discount": torch.full((b,), 0.99),
            "embodiment_id": torch.randint(0, N, (b,), generator=g), "his_obs": obs(b, H, *shape),
            "his_action": torch.rand(b, H, A, generator=g) * 2 - 1}


def updated(ag):
    before = [p.clone() for p in ag.method.context.parameters()]
    torch.manual_seed(5)
    noise = ag.draw_noise(6) if ag.backbone == "drq" else None
    m = ag.update(batch(ag), noise) if noise is not None else ag.update(batch(ag))
    moved = any(not torch.equal(p, q) for p, q in zip(before, ag.method.context.parameters()))
    return moved, m


@pytest.mark.parametrize("backbone", ["ddpg", "drq"])
def test_off_by_default_train_as_the_official(backbone):
    off, on = agent(backbone), agent(backbone, "train")
    assert off.cfg.method.finetune_disc == "frozen"
    assert off._sample_args()["history"] == on._sample_args()["history"] == H   # the batches are unchanged
    moved_off, m_off = updated(off)
    moved_on, m_on = updated(on)
    assert not moved_off and "context_loss" not in m_off
    assert moved_on and "context_loss" in m_on
    for name in ("actor", "critic"):                  # the policy's update does not depend on it
        for p, q in zip(off.nets[name].parameters(), on.nets[name].parameters()):
            assert torch.equal(p, q), name


def test_pretraining_trains_it_and_bad_values_fail():
    words = ["backbone=ddpg", "method=peac", "phase=pretrain", "ddpg.hidden=16", f"ddpg.history={H}"]
    torch.manual_seed(0)
    ag = make_agent(load_config(words), {"state": ((5,), np.float32)}, A, N, "cpu")
    assert ag.method.trains_now
    words = ["backbone=ddpg", "method=peac", "phase=finetune", "snapshot=x"]
    assert load_config(words + ["method.finetune_disc=frozen"]).method.finetune_disc == "frozen"   # a word, as typed
    with pytest.raises(ConfigError, match="finetune_disc"):
        load_config(["backbone=ddpg", "method=peac", "method.finetune_disc=maybe"])

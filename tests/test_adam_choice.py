"""train.adam: the Adam kernel of every backbone's optimisers (default: the backbone's own; fused: torch's
fused Adam), kept across a checkpoint load, and unknown choices refused."""
import copy

import numpy as np
import pytest
import torch

from dreamer_peac.backbones.contract import load_optimisers
from dreamer_peac.backbones.registry import make_agent
from dreamer_peac.config import ConfigError, load_config
from dreamer_peac.precision import ADAM_CHOICES, adam_choice

STATE = {"state": ((5,), np.float32)}


def _agent(*words):
    cfg = load_config(["backbone=ddpg", "method=peac", "phase=pretrain", "ddpg.hidden=16", "train.batch_size=8",
                       "ddpg.history=3", *words])
    return make_agent(cfg, STATE, 2, 4, "cpu")


def _batch(b=8, h=3):
    g = torch.Generator().manual_seed(0)
    return dict(obs=torch.randn(b, 5, generator=g), action=torch.rand(b, 2, generator=g) * 2 - 1,
                next_obs=torch.randn(b, 5, generator=g), discount=torch.full((b,), 0.99),
                embodiment_id=torch.randint(0, 4, (b,), generator=g),
                his_obs=torch.randn(b, h, 5, generator=g), his_action=torch.rand(b, h, 2, generator=g) * 2 - 1)


def test_choices_and_errors():
    assert ADAM_CHOICES == ("default", "fused")
    assert adam_choice("default", {"foreach": True}) == {"foreach": True}
    assert adam_choice("fused", {"foreach": True}) == {"fused": True}
    with pytest.raises(ValueError, match="train.adam"):
        adam_choice("lamb", {})
    with pytest.raises(ConfigError, match="train.adam"):
        load_config(["train.adam=lamb"])


def test_fused_reaches_every_optimiser_and_updates_close_to_the_default():
    default, fused = _agent(), _agent("train.adam=fused")
    fused.load_state_dict(default.state_dict())
    assert all(not g.get("fused") for o in default.optims.values() for g in o.param_groups)
    assert set(default.optims) == set(fused.optims) and len(fused.optims) >= 3     # actor, critic, method
    assert all(g["fused"] for o in fused.optims.values() for g in o.param_groups)
    for _ in range(3):
        torch.manual_seed(1)
        default.update(_batch())
        torch.manual_seed(1)
        fused.update(_batch())
    a, b = default.nets.state_dict(), fused.nets.state_dict()
    assert all(torch.allclose(a[k], b[k], rtol=1e-5, atol=1e-6) for k in a)   # the same rule, last bits apart
    assert any(not torch.equal(a[k], b[k]) for k in a if k.startswith("actor"))


def test_the_kernel_stays_this_runs_across_a_checkpoint_load():
    saved = _agent()
    saved.update(_batch())
    states = {k: copy.deepcopy(o.state_dict()) for k, o in saved.optims.items()}
    resumed = _agent("train.adam=fused")
    load_optimisers(resumed.optims, states)          # a default-kernel checkpoint
    assert all(g["fused"] for o in resumed.optims.values() for g in o.param_groups)
    assert all(torch.equal(resumed.optims[k].state_dict()["state"][0]["exp_avg"], states[k]["state"][0]["exp_avg"])
               for k in states)


@pytest.mark.parametrize("backbone", ["dreamer", "ppo"])
def test_the_other_backbones_take_it_too(backbone):
    words = {"dreamer": ["preset=small", "method=dreamer"], "ppo": ["method=ppo"]}[backbone]
    try:
        cfg = load_config([f"backbone={backbone}", *words, "train.adam=fused"])
    except ConfigError as e:
        pytest.fail(f"config: {e}")
    obs = {"image": ((3, 64, 64), np.uint8)} if backbone == "dreamer" else {"state": ((5,), np.float32)}
    agent = make_agent(cfg, obs, 2, 4, "cpu")
    optims = list(agent.optims.values()) + ([agent.ppo.optimizer] if backbone == "ppo" else [])
    assert optims and all(g["fused"] for o in optims for g in o.param_groups)

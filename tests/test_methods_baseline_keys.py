"""The URL baselines' checkpoint names stay fixed (older snapshots must load; issue: the urlb.py clean-up).

For each baseline and phase: the method's top-level state_dict entries (what a snapshot stores under
`method.`) and its aux optimiser groups (what the agent stores under `optims/aux/<group>`), as they were
before the shared frame moved into methods/urlb.py. A rename or a lost module fails here."""
import pytest
import torch

from dreamer_peac.config import load_config
from dreamer_peac.backbones.dreamer.method_table import make_method

SF_SKILL = ["knn_moments", "reward_norm", "skill_net", "solved", "solved_skill"]       # APS, CIC
EXPECTED = {
    # name: {phase: (top-level state_dict names, {aux group: submodules})}
    "icm": {"pretrain": (["icm", "intr_head", "reward_norm"], {"icm": ["icm"], "intr_head": ["intr_head"]}),
            "finetune": ([], {})},
    "rnd": {"pretrain": (["err_moments", "intr_head", "predictor", "reward_norm", "target"],
                         {"rnd": ["predictor"], "intr_head": ["intr_head"]}),
            "finetune": ([], {})},
    "plan2explore": {"pretrain": (["ensemble", "reward_norm"], {"ensemble": ["ensemble"]}),
                     "finetune": ([], {})},
    "apt": {"pretrain": (["reward_norm"], {}), "finetune": ([], {})},
    "aps": {p: (SF_SKILL, {"skill": ["skill_net"]} if p == "pretrain" else {})
            for p in ("pretrain", "finetune")},
    "cic": {p: (SF_SKILL, {"skill": ["skill_net"]} if p == "pretrain" else {})
            for p in ("pretrain", "finetune")},
    "lsd": {p: (["reward_norm", "skill_net", "solved", "solved_skill"],
                {"skill": ["skill_net"]} if p == "pretrain" else {}) for p in ("pretrain", "finetune")},
}
CASES = [(n, p) for n in EXPECTED for p in ("pretrain", "finetune")]


def build(name, phase):
    over = ["preset=small", f"method={name}", f"phase={phase}", "train.precision=fp32",
            "method.baseline_units=8", "method.rnd_rep_dim=4", "model.head_units=8"]
    if phase == "finetune":
        over.append("snapshot=unused.pt")
    torch.manual_seed(0)
    return make_method(load_config(over), 16, 3, 3)


@pytest.mark.parametrize("name,phase", CASES)
def test_state_dict_and_optimiser_names(name, phase):
    m = build(name, phase)
    names, groups = EXPECTED[name][phase]
    assert sorted({k.split(".")[0] for k in m.state_dict()}) == names
    assert {g: mods for g, (mods, _) in m.aux_groups().items()} == groups


def test_skill_net_layers_keep_their_names():
    """The networks' inner names (snapshot keys method.skill_net.*) are the nets' own, not the frame's."""
    keys = {n: sorted(k for k in build(n, "pretrain").state_dict() if k.startswith("skill_net."))
            for n in ("aps", "cic", "lsd")}
    assert keys["aps"] == [f"skill_net.net.{i}.{w}" for i in (0, 2, 4) for w in ("bias", "weight")]
    assert keys["cic"][0] == "skill_net.pred_net.0.bias" and len(keys["cic"]) == 18
    assert "skill_net.net.0.parametrizations.weight.original" in keys["lsd"]

"""PEAC / LBS / PEAC-LBS pieces: R_CE, the combined reward, the discriminator, the LBS target."""
import math

import numpy as np
import pytest
import torch

from dreamer_peac.config import load_config
from dreamer_peac.backbones.dreamer.method_table import make_method
from dreamer_peac.methods.peac import confusion, r_ce

F_DIM, A, N = 16, 2, 3


def method(name, *extra, phase="pretrain"):
    cfg = load_config(["preset=small", f"method={name}", f"phase={phase}", "model.head_units=32"] + list(extra))
    torch.manual_seed(0)
    return make_method(cfg, F_DIM, A, N)


def test_r_ce_known_logits():
    logits = torch.tensor([[2.0, 0.0, -1.0], [0.0, 0.0, 0.0]])
    e = torch.tensor([0, 2])
    lse = math.log(math.exp(2) + 1 + math.exp(-1))
    # official (default): -log q(e | .)
    got = r_ce(logits, e)
    want = torch.tensor([-(2 - lse), -math.log(1 / 3)])
    assert torch.allclose(got, want, atol=1e-6)
    # the paper's form: log p(e) - log q(e | .)
    got = r_ce(logits, e, constant=True)
    want = torch.tensor([math.log(1 / 3) - (2 - lse), math.log(1 / 3) - math.log(1 / 3)])
    assert torch.allclose(got, want, atol=1e-6)
    assert got[1].item() == pytest.approx(0.0, abs=1e-6)      # uniform q = prior: no reward


def _traj(m, H=4, Nst=5):
    feat = torch.randn(H + 1, Nst, F_DIM)
    traj = dict(feat=feat, embodiment_id=torch.arange(Nst) % N)
    traj["extras"] = m.start_inputs(dict(feat=feat[0], embodiment_id=traj["embodiment_id"]))
    return traj


@pytest.mark.parametrize("beta", [1.0, 0.3])
def test_peac_lbs_combines_with_beta(beta):
    m = method("peac_lbs", f"method.beta={beta}", "method.reward_norm=false")
    traj = _traj(m)
    assert traj["extras"]["context"].shape == (5, N)
    # the context is fixed at the start state: softmax of the discriminator there
    assert torch.allclose(traj["extras"]["context"], m.disc(traj["feat"][0]).softmax(-1))
    reward, metrics = m.intrinsic_reward(traj, wm=None)
    want = m.lbs_reward(traj) + beta * m.cross_embodiment_reward(traj)
    assert torch.allclose(reward, want, atol=1e-6)
    assert reward.shape == (5, 5)
    assert torch.allclose(m.cross_embodiment_reward(traj),
                          r_ce(m.disc(traj["feat"]), traj["embodiment_id"][None]))


def test_reward_norm_divides_by_running_mean_abs():
    m = method("peac_lbs")
    traj = _traj(m)
    raw = m.combine(m.lbs_reward(traj), m.cross_embodiment_reward(traj))
    reward, _ = m.intrinsic_reward(traj, None)
    mag = 0.95 * 1.0 + 0.05 * raw.abs().mean()
    assert torch.allclose(reward, raw / (mag + 1e-8), atol=1e-6)
    m.reward_norm.commit()
    assert m.reward_norm.mag.item() == pytest.approx(mag.item(), rel=1e-6)


def test_lbs_context_has_no_r_ce_and_lbs_alone_no_context():
    m = method("lbs_context", "method.reward_norm=false")
    traj = _traj(m)
    reward, metrics = m.intrinsic_reward(traj, None)
    assert "r_ce" not in metrics and torch.allclose(reward, m.lbs_reward(traj))
    assert m.extra_inputs() == {"context": N}
    assert method("lbs").extra_inputs() == {}
    assert method("peac").extra_inputs() == {"context": N}


def test_discriminator_learns_separable_features():
    """Embodiment e shifts the features along its own direction; the CE (the PEAC WM loss) learns it."""
    m = method("peac")
    opt = torch.optim.Adam(m.disc.parameters(), lr=3e-3)
    g = torch.Generator().manual_seed(0)
    centers = 2.0 * torch.randn(N, F_DIM, generator=g)

    def data(B=16, T=8):
        e = torch.randint(0, N, (B, T), generator=g)
        feat = centers[e] + torch.randn(B, T, F_DIM, generator=g)
        return dict(feat=feat), dict(embodiment_id=e)

    post, batch = data()
    _, m0 = m.wm_losses(post, batch)
    for _ in range(150):
        post, batch = data()
        losses, _ = m.wm_losses(post, batch)
        opt.zero_grad()
        losses["disc"].backward()
        opt.step()
    post, batch = data(64, 8)
    _, m1 = m.wm_losses(post, batch)
    assert m1["disc_acc"] > 0.9 > 1 / N + 0.3
    assert m1["disc_acc"] > m0["disc_acc"] + 0.2
    conf = m1["disc_confusion"]
    assert conf.shape == (N, N) and torch.allclose(conf.sum(1), torch.ones(N))
    assert torch.all(conf.diagonal() > 0.8)


def test_confusion_matrix_counts():
    logits = torch.tensor([[5.0, 0, 0], [0, 5.0, 0], [0, 5.0, 0], [0, 0, 5.0]])
    labels = torch.tensor([0, 1, 0, 2])
    c = confusion(logits, labels, 3)
    assert torch.allclose(c, torch.tensor([[0.5, 0.5, 0], [0, 1.0, 0], [0, 0, 1.0]]))


def test_lbs_head_regresses_detached_kl():
    m = method("lbs")
    feat = torch.randn(4, 5, F_DIM, requires_grad=True)
    kl = (feat ** 2).sum(-1)                                   # a target with a graph to feat
    losses, metrics = m.aux_losses(dict(feat=feat, kl=kl), {})
    losses["lbs"].backward()
    assert feat.grad is None                                   # inputs and targets detached
    assert m.lbs.net[0].weight.grad is not None
    assert m.aux_groups() == {"lbs": (["lbs"], m.cfg.model.wm_lr)}


def test_peac_lbs_context_in_lbs_head_and_wm_group():
    m = method("peac_lbs")
    assert m.lbs.net[0].in_features == F_DIM + N
    assert m.wm_modules() == ["disc"]
    assert "method.disc" in m.transfer_modules()


def test_policy_context_recomputed_every_step():
    m = method("peac")
    f1, f2 = torch.randn(2, F_DIM), torch.randn(2, F_DIM)
    e1, _, _ = m.policy_inputs(f1, {}, None, "explore")
    e2, _, _ = m.policy_inputs(f2, {}, None, "explore")
    assert torch.allclose(e1["context"], m.disc(f1).softmax(-1))
    assert not torch.allclose(e1["context"], e2["context"])


def test_unseen_ids_take_no_part_in_the_discriminator_loss():
    """Fine-tuning on an embodiment unseen in pre-training (id >= N, e.g. Robosuite's Jaco alone): the
    discriminator keeps its N classes and those rows have no target; the other rows give the plain CE."""
    from dreamer_peac.methods.peac import trains_on_unseen

    base = ["preset=small", "method=peac", "phase=finetune", "snapshot=x"]
    assert [trains_on_unseen(load_config(base + [f"env.embodiments={s}"]), N) for s in
            ("train", "0,2", "unseen", "all", "1,3")] == [False, False, True, True, True]
    m = method("peac", "env.embodiments=unseen", "snapshot=x", phase="finetune")
    g = torch.Generator().manual_seed(0)
    feat = torch.randn(2, 4, F_DIM, generator=g)
    mixed = torch.tensor([[0, 1, N, N], [2, N, 0, N]])                 # N: an unseen arm
    losses, metrics = m.wm_losses(dict(feat=feat), dict(embodiment_id=mixed))
    seen = mixed < N
    logits = m.disc(feat).float()
    assert losses["disc"].item() == pytest.approx(torch.nn.functional.cross_entropy(logits[seen], mixed[seen]).item())
    assert metrics["disc_confusion"].sum().item() == pytest.approx(3.0)   # three classes, each row sums to 1
    jaco = torch.full((2, 4), N)
    losses, _ = m.wm_losses(dict(feat=feat), dict(embodiment_id=jaco))   # Jaco alone: nothing to learn
    losses["disc"].backward()
    assert losses["disc"].item() == 0.0 and all(p.grad.abs().sum() == 0 for p in m.disc.parameters())
    traj = dict(feat=torch.randn(3, 2, F_DIM), embodiment_id=torch.tensor([1, N]))
    rce = m.cross_embodiment_reward(traj)
    assert rce.shape == (3, 2) and torch.all(rce[:, 1] == 0) and torch.all(rce[:, 0] > 0)

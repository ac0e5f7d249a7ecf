"""The URL baselines (issue 11): ICM, RND, Plan2Explore, APT, APS, CIC, LSD.

For each: the intrinsic reward on hand-computed inputs, each extra loss falls on a fixed toy batch, the
snapshot -> fine-tune hand-over (what is copied, what is frozen), and a tiny pretrain -> finetune -> eval
round trip through the Agent. Tiny sizes throughout (small preset, 32-unit baseline networks)."""
import math

import numpy as np
import pytest
import torch
import torch.nn.functional as F

from dreamer_peac.backbones.dreamer.agent import Agent
from dreamer_peac.config import load_config
from dreamer_peac.backbones.dreamer.method_table import METHODS, make_method
from dreamer_peac.backbones.registry import describe_methods
from dreamer_peac.methods.aps import lstsq_skill
from dreamer_peac.methods.choreo import ChoreoBehavior, VQCodebookEMA
from dreamer_peac.methods.cic import cic_loss
from dreamer_peac.methods.lsd import skill_mask
from dreamer_peac.methods.meta import MetaSkillBehavior
from dreamer_peac.methods.plan2explore import disagreement
from dreamer_peac.methods.rnd import normalise_pixels, rnd_error
from dreamer_peac.methods.urlb import (RunningMoments, SFCritic, embed_dim, knn_distances, knn_entropy,
                                       unit_skills)

A, N_EMB = 3, 3
OBS = {"image": ((3, 64, 64), np.uint8)}
EXPLORATION = ["icm", "rnd", "plan2explore", "apt"]
SKILLS = ["aps", "cic", "lsd"]
BASELINES = EXPLORATION + SKILLS + ["choreo"]
BASE_TRANSFER = ["wm.encoder", "wm.rssm", "wm.decoder", "behavior.actor"]


def make_cfg(method, phase="pretrain", *extra):
    over = ["preset=small", f"method={method}", f"phase={phase}", "model.horizon=4", "model.head_units=32",
            "train.precision=fp32", "method.baseline_units=32", "method.rnd_rep_dim=16"]
    if phase == "finetune":
        over.append("snapshot=unused.pt")
    return load_config(over + list(extra))


def make_agent(method, phase="pretrain", *extra, seed=0):
    torch.manual_seed(seed)
    return Agent(make_cfg(method, phase, *extra), OBS, A, N_EMB, torch.device("cpu"))


def make_batch(B=3, T=6, reward=False, seed=1, skill_dim=0):
    g = torch.Generator().manual_seed(seed)
    b = dict(image=torch.randint(0, 256, (B, T, 3, 64, 64), dtype=torch.uint8, generator=g),
             action=torch.rand(B, T, A, generator=g) * 2 - 1, is_first=torch.zeros(B, T, dtype=torch.bool),
             embodiment_id=torch.arange(B)[:, None].expand(B, T) % N_EMB)
    b["is_first"][:, 0] = True
    b["action"][:, 0] = 0
    if reward:
        b["reward"] = torch.rand(B, T, generator=g)
    if skill_dim:
        b["skill"] = F.one_hot(torch.randint(skill_dim, (B, T), generator=g), skill_dim).float()
    return b


def method_for(name, phase="pretrain", *extra, feat_dim=16):
    torch.manual_seed(0)
    return make_method(make_cfg(name, phase, *extra), feat_dim, A, N_EMB)


# ---- shared pieces ---------------------------------------------------------------------------------
def test_knn_entropy_hand_placed_points():
    pts = torch.tensor([[0.0], [1.0], [3.0]])
    # k = 2 nearest (self included): 0 -> {0, 1}, 1 -> {0, 1}, 3 -> {0, 2}
    assert torch.allclose(knn_distances(pts, 2), torch.tensor([[0.0, 1.0], [0.0, 1.0], [0.0, 2.0]]))
    r = knn_entropy(pts, k=2, avg=True, clip=0.0, log=True)
    assert torch.allclose(r, torch.tensor([math.log(1.5), math.log(1.5), math.log(2.0)]), atol=1e-6)
    # k-th neighbour only, clip 0.5, no log: max(d_k - 0.5, 0)
    r = knn_entropy(pts, k=2, avg=False, clip=0.5, log=False)
    assert torch.allclose(r, torch.tensor([0.5, 0.5, 1.5]), atol=1e-6)
    # running-mean division: mean of the six distances is 4/6
    r = knn_entropy(pts, k=2, avg=True, clip=0.0, log=False, moments=RunningMoments())
    assert torch.allclose(r, torch.tensor([0.5, 0.5, 1.0]) / (4 / 6), atol=1e-4)
    # above 25 rows torch.cdist's default takes the matrix-multiply form, whose self-distance is not 0
    # in fp32; the exact difference form gives exactly 0 and the same rows for every chunk size
    g = torch.Generator().manual_seed(0)
    x = torch.randn(300, 8, generator=g) * 2
    full = knn_distances(x, 5, chunk=1000)
    assert torch.equal(full[:, 0], torch.zeros(300))                      # self-distance, exactly 0
    for chunk in (1, 7, 64, 299):
        assert torch.equal(knn_distances(x, 5, chunk=chunk), full)
    # the official difference form, torch.norm(a[:, None] - b[None]) (CEURL utils.py:321-324), up to
    # the fp32 summation order of 8 squares (a few ulps of a distance of ~8)
    ref = torch.norm(x[:, None, :] - x[None, :, :], dim=-1, p=2).topk(5, dim=1, largest=False).values
    assert (full - ref).abs().max().item() <= 8 * torch.finfo(torch.float32).eps * ref.max().item()
    # a target set: distances from 40 sources to 300 targets, its own first row at exactly 0
    d = knn_distances(x[:40], 3, target=x, chunk=9)
    assert torch.equal(d[:, 0], torch.zeros(40)) and torch.equal(d, knn_distances(x[:40], 3, target=x))
    with pytest.raises(ValueError, match="knn_k"):
        knn_distances(pts, 4)


def test_running_moments_official_formula():
    rm = RunningMoments()
    m, v = rm.update(torch.tensor([0.0, 2.0]))
    assert m.item() == pytest.approx(1.0, abs=1e-3) and v.item() == pytest.approx(2.0, abs=1e-3)
    assert rm.mean.item() == 0.0                           # pending until commit
    rm.commit()
    m, v = rm.update(torch.tensor([3.0, 5.0]))
    # d = 3; M = 1 + 3 * 2/4 = 2.5; S = (2*2 + 2*2 + 9*2*2/4) / 4 = 4.25
    assert m.item() == pytest.approx(2.5, abs=1e-3) and v.item() == pytest.approx(4.25, abs=1e-3)


def test_embed_dim_matches_world_model():
    agent = make_agent("icm")
    assert embed_dim(agent.cfg) == agent.wm.encoder.out_dim


# ---- ICM -------------------------------------------------------------------------------------------
@pytest.mark.parametrize("variant", ["official", "corrected"])
def test_icm_reward_hand_computed(variant):
    """Official icm.py:102-103 writes reward[:, 0] = 1 and the head regresses all B*T steps; corrected masks
    step 0 (protocol.variant=corrected)."""
    m = method_for("icm", "pretrain", "method.icm_scale=2.0", f"protocol.variant={variant}")
    for p in m.icm.parameters():
        torch.nn.init.zeros_(p)                            # f(.) = 0, so the error is ||e_{t+1}||
    E = m.embed_dim
    embed = torch.zeros(1, 3, E)
    embed[0, 1, :2] = torch.tensor([3.0, 4.0])             # ||e_1|| = 5
    embed[0, 2, 0] = 1.0                                   # ||e_2|| = 1
    batch = dict(action=torch.zeros(1, 3, A), is_first=torch.tensor([[True, False, False]]))
    post = dict(feat=torch.zeros(1, 3, 16), embed=embed)
    losses, metrics = m.aux_losses(post, batch)
    assert losses["icm"].item() == pytest.approx(3.0)      # mean(5, 1)
    expected = (math.log(1 + 2 * 5) + math.log(1 + 2 * 1)) / 2
    assert metrics["r_icm_replay"].item() == pytest.approx(expected, rel=1e-5)
    # the head regresses exactly these targets: with a zero head its NLL is 0.5 * mean(target^2) + const
    for p in m.intr_head.parameters():
        torch.nn.init.zeros_(p)
    losses, _ = m.aux_losses(post, batch)
    if variant == "official":
        half_sq = 0.5 * (1.0 + math.log(11) ** 2 + math.log(3) ** 2) / 3
    else:
        half_sq = 0.5 * (math.log(11) ** 2 + math.log(3) ** 2) / 2
    assert losses["intr_head"].item() == pytest.approx(half_sq + 0.5 * math.log(2 * math.pi), rel=1e-5)
    # a reset at t=2 masks the transition 1 -> 2
    batch["is_first"][0, 2] = True
    losses, _ = m.aux_losses(post, batch)
    assert losses["icm"].item() == pytest.approx(5.0)


# ---- RND -------------------------------------------------------------------------------------------
def test_rnd_pixels_normalised_per_channel():
    g = torch.Generator().manual_seed(0)
    img = torch.randint(0, 256, (6, 3, 8, 8), dtype=torch.uint8, generator=g)
    x = normalise_pixels(img)
    assert torch.allclose(x.mean((0, 2, 3)), torch.zeros(3), atol=1e-5)
    assert torch.allclose(x.std((0, 2, 3), unbiased=False), torch.ones(3), atol=1e-3)
    spike = torch.zeros(100, 3, 2, 2, dtype=torch.uint8)
    spike[0, 0, 0, 0] = 255
    assert normalise_pixels(spike).max().item() == pytest.approx(5.0)   # clamped at 5


def test_rnd_error_and_reward_hand_set_weights():
    m = method_for("rnd")
    for p in m.predictor.head[-1].parameters():
        torch.nn.init.zeros_(p)                            # g(x) = 0
    torch.nn.init.zeros_(m.target.head[-1].weight)
    m.target.head[-1].bias.data = torch.arange(16.0) / 4   # g*(x) = c
    x = normalise_pixels(torch.randint(0, 256, (4, 3, 64, 64), dtype=torch.uint8))
    c2 = ((torch.arange(16.0) / 4) ** 2).mean().item()
    assert torch.allclose(rnd_error(m.predictor, m.target, x), torch.full((4,), c2))
    # reward = scale * err / (sqrt(running var) + 1e-8), the running variance from RunningMoments
    m.err_moments.var.fill_(4.0)
    m.err_moments.count.fill_(1e9)                         # the batch barely moves the statistics
    batch = make_batch(B=2, T=3)
    losses, metrics = m.aux_losses(dict(feat=torch.zeros(2, 3, 16)), batch)
    assert losses["rnd"].item() == pytest.approx(c2, rel=1e-5)
    assert metrics["r_rnd_replay"].item() == pytest.approx(c2 / 2.0, rel=1e-4)


def test_rnd_needs_pixels():
    with pytest.raises(ValueError, match="model.obs=pixels"):
        method_for("rnd", "pretrain", "model.obs=state")


# ---- Plan2Explore ----------------------------------------------------------------------------------
def test_disagreement_hand_computed():
    preds = torch.tensor([[[0.0, 0.0]], [[2.0, 4.0]]])      # (M=2, 1, E=2)
    # unbiased variance per dim: 2 and 8 -> mean 5
    assert torch.allclose(disagreement(preds), torch.tensor([5.0]))


class SumEnsemble(torch.nn.Module):
    """Two 'models': 0 and sum(feat) + sum(action). Disagreement = s^2 / 2."""

    def forward(self, feat, action):
        s = (feat.sum(-1) + action.sum(-1))[..., None]
        return torch.stack([torch.zeros_like(s), s], 0)


def test_plan2explore_reward_alignment():
    m = method_for("plan2explore", "pretrain", "method.reward_norm=false")
    m.ensemble = SumEnsemble()
    H1, N = 3, 2
    feat = torch.arange(H1, dtype=torch.float32)[:, None, None].expand(H1, N, 16) / 16   # sum = t
    action = torch.full((H1, N, A), 1.0)
    action[0] = 0                                          # action[t] led to feat[t]
    r, _ = m.intrinsic_reward(dict(feat=feat, action=action), None)
    # r_0 = 0; r_t = disagreement(feat[t-1], action[t]) = (t - 1 + A)^2 / 2
    expected = torch.tensor([0.0, A ** 2 / 2, (1 + A) ** 2 / 2])[:, None].expand(H1, N)
    assert torch.allclose(r, expected)


def test_plan2explore_reward_gradient_reaches_feat_not_action():
    m = method_for("plan2explore")
    feat = torch.randn(3, 4, 16, requires_grad=True)
    action = torch.randn(3, 4, A, requires_grad=True)
    r, _ = m.intrinsic_reward(dict(feat=feat, action=action), None)
    r.sum().backward()
    assert feat.grad.abs().sum() > 0 and action.grad is None


# ---- APT -------------------------------------------------------------------------------------------
def test_apt_reward_hand_placed_deter():
    m = method_for("apt", "pretrain", "method.reward_norm=false", "method.knn_k=2")
    deter = torch.tensor([[0.0], [1.0], [3.0]]).view(1, 3, 1)            # (H+1=1, N=3, D=1)
    r, _ = m.intrinsic_reward(dict(deter=deter, feat=torch.zeros(1, 3, 16)), None)
    assert torch.allclose(r, torch.tensor([[math.log(1.5), math.log(1.5), math.log(2.0)]]), atol=1e-6)


# ---- APS -------------------------------------------------------------------------------------------
class Identity(torch.nn.Module):
    """Stands in for phi / state_net: the feature itself (APSNet's signature: forward(x, norm=True))."""

    def forward(self, x, norm=True):
        return F.normalize(x, dim=-1) if norm else x


def test_unit_skills_on_the_sphere():
    w = unit_skills(100, 5, "cpu")
    assert torch.allclose(w.norm(dim=-1), torch.ones(100), atol=1e-5)
    assert w.min() < 0 < w.max()                           # directions, not one-hots


def test_aps_reward_hand_computed():
    m = method_for("aps", "pretrain", "method.knn_k=2", "method.knn_rms=false", "method.knn_clip=0.0")
    m.skill_net = Identity()
    K = 5
    feat = torch.zeros(1, 3, K)
    feat[0, 0, 0], feat[0, 1, 0], feat[0, 2, 1] = 1.0, 2.0, 4.0          # raw phi = feat
    w = torch.zeros(3, K)
    w[:, 0] = 1.0
    r, metrics = m.intrinsic_reward(dict(feat=feat, extras={"skill": w}), None)
    # 2-NN (self included) distances: (1,2): 1, (2,1): 1, (0,4) -> (1,0): sqrt(17)
    ent = torch.tensor([math.log(1.5), math.log(1.5), math.log(1 + math.sqrt(17) / 2)])
    sf = torch.tensor([1.0, 1.0, 0.0])                     # w . phi / ||phi||
    assert torch.allclose(r[0], ent + sf, atol=1e-5)


@pytest.mark.parametrize("variant,want", [("official", -0.6), ("corrected", -0.9)])
def test_aps_loss_hand_computed(variant, want):
    """Official aps.py:160-163 on all B*T steps with the official replay labels (obs 0: the stored skill,
    feat 0 = 0 here), corrected on t >= 1 only."""
    m = method_for("aps", "pretrain", f"protocol.variant={variant}")
    m.skill_net = Identity()
    feat = torch.zeros(1, 3, 5)
    feat[0, 1, 0] = 2.0                                   # phi = e_0
    feat[0, 2, 1] = 3.0                                   # phi = e_1
    skill = torch.zeros(1, 3, 5)
    skill[0, 0, 0] = 1.0                                  # chose the action into obs 1: w . phi = 1
    skill[0, 1] = torch.tensor([0.6, 0.8, 0, 0, 0])       # into obs 2: w . phi = 0.8
    batch = dict(skill=skill, is_first=torch.tensor([[True, False, False]]))
    losses, _ = m.aux_losses(dict(feat=feat), batch)
    assert losses["skill"].item() == pytest.approx(want)


def test_aps_lstsq_recovers_the_direction():
    g = torch.Generator().manual_seed(0)
    phi = torch.randn(200, 5, generator=g)
    w = torch.tensor([1.0, -2.0, 0.5, 0.0, 3.0])
    got = lstsq_skill(phi, phi @ w)
    assert torch.allclose(got, w / w.norm(), atol=1e-5)


# ---- CIC -------------------------------------------------------------------------------------------
def test_cic_loss_hand_computed():
    q = torch.tensor([[1.0, 0.0], [0.0, 1.0], [1.0, 0.0]])
    k = torch.tensor([[2.0, 0.0], [0.0, 1.0], [0.0, 5.0]])
    # tau = 0.5; logits = 2 q.k (normalised): [[2, 0, 0], [0, 2, 2], [2, 0, 0]]
    loss = cic_loss(q, k, 0.5)
    expected = torch.tensor([math.log(2) - 2, math.log(math.exp(0) + math.exp(2)) - 2, math.log(math.exp(2) + 1)])
    assert torch.allclose(loss, expected, atol=1e-5)
    # an invalid pair is neither a row nor a negative
    loss = cic_loss(q, k, 0.5, torch.tensor([True, True, False]))
    assert torch.allclose(loss, torch.tensor([-2.0, -2.0, 0.0]), atol=1e-5)


def test_cic_reward_is_knn_entropy_of_state_net():
    m = method_for("cic", "pretrain", "method.knn_k=2", "method.knn_rms=false", "method.knn_clip=0.0",
                   "protocol.variant=corrected")
    m.skill_net.state_net = torch.nn.Identity()
    feat = torch.tensor([[0.0], [1.0], [3.0]]).view(1, 3, 1)
    r, _ = m.intrinsic_reward(dict(feat=feat, extras={"skill": torch.zeros(3, 5)}), None)
    assert torch.allclose(r, torch.tensor([[math.log(1.5), math.log(1.5), math.log(2.0)]]), atol=1e-6)


def test_cic_official_reward_shifts_the_source_along_the_rollout_axis():
    """Official cic.py:278-288: the k-NN source row (t, b) is state_net of rollout b-1 (zeros for b = 0) in
    the time-major imagined sequence; the targets are all imagined states."""
    m = method_for("cic", "pretrain", "method.knn_k=2", "method.knn_rms=false", "method.knn_clip=0.0")
    m.skill_net.state_net = torch.nn.Identity()
    feat = torch.tensor([[0.0], [1.0], [3.0]]).view(1, 3, 1)            # (H+1=1, N=3, 1)
    r, _ = m.intrinsic_reward(dict(feat=feat, extras={"skill": torch.zeros(3, 5)}), None)
    # sources 0 (zeros), 0, 1 against targets {0, 1, 3}: 2-NN distances {0, 1}, {0, 1}, {0, 1}
    assert torch.allclose(r, torch.full((1, 3), math.log(1.5)), atol=1e-6)
    feat = torch.tensor([[5.0], [1.0], [3.0]]).view(1, 3, 1)
    r, _ = m.intrinsic_reward(dict(feat=feat, extras={"skill": torch.zeros(3, 5)}), None)
    # sources 0, 5, 1 against {5, 1, 3}: {1, 3} -> 2, {0, 2} -> 1, {0, 2} -> 1
    assert torch.allclose(r, torch.log1p(torch.tensor([[2.0, 1.0, 1.0]])), atol=1e-6)


# ---- LSD -------------------------------------------------------------------------------------------
def test_lsd_mask():
    z = F.one_hot(torch.tensor([0]), 4).float()
    assert torch.allclose(skill_mask(z), torch.tensor([[1.0, -1 / 3, -1 / 3, -1 / 3]]))


def test_lsd_official_reward_along_the_rollout_axis():
    """Official lsd.py:172-187: the next state is the NEXT ROLLOUT's at the same time (the batch axis of the
    time-major sequence), the last rollout's difference is 0, and the mask is the rollout's own skill."""
    m = method_for("lsd", "pretrain", "method.reward_norm=false", "method.lsd_scale=2.0")
    m.skill_net = torch.nn.Identity()
    K = 50
    feat = torch.zeros(2, 3, K)                           # (H+1=2, N=3, K)
    feat[0, 1, 0] = 1.0                                   # rollout 1 is 1 along skill 0 at t=0
    feat[1, 2, 1] = 4.0                                   # rollout 2 is 4 along skill 1 at t=1
    feat = feat.clone().requires_grad_(True)
    z = F.one_hot(torch.tensor([0, 1, 0]), K).float()
    r, _ = m.intrinsic_reward(dict(feat=feat, extras={"skill": z}), None)
    m0, m1 = 1.0, -1 / 49                                 # mask entry of the active / another skill
    expected = 2.0 * torch.tensor([[1.0 * m0, -1.0 * m1, 0.0], [0.0, 4.0 * m0, 0.0]])
    assert torch.allclose(r, expected, atol=1e-6)
    r.sum().backward()
    assert feat.grad.abs().sum() > 0


def test_lsd_reward_along_time_with_gradient():
    m = method_for("lsd", "pretrain", "method.reward_norm=false", "method.lsd_scale=2.0", "protocol.variant=corrected")
    m.skill_net = torch.nn.Identity()
    K, H1, N = 50, 3, 2
    feat = torch.zeros(H1, N, K)
    feat[1, :, 0] = 1.0                                   # moves along skill 0 from t=0 to 1
    feat[2, :, 0], feat[2, :, 1] = 1.0, 3.0               # then along skill 1 by 3
    feat = feat.clone().requires_grad_(True)
    z = F.one_hot(torch.tensor([0, 1]), K).float()        # rollout 0: skill 0; rollout 1: skill 1
    r, _ = m.intrinsic_reward(dict(feat=feat, extras={"skill": z}), None)
    mask0, mask1 = 1.0, -1 / 49
    expected = 2.0 * torch.tensor([[0.0, 0.0], [mask0, mask1], [3 * mask1, 3 * mask0]])
    assert torch.allclose(r, expected, atol=1e-6)
    r.sum().backward()
    assert feat.grad.abs().sum() > 0                      # undetached, as the official


def test_lsd_phi_is_one_lipschitz():
    m = method_for("lsd")
    x = torch.randn(64, 16)
    for _ in range(30):                                   # power iterations run in training-mode forwards
        m.skill_net(x)
    for lin in (l for l in m.skill_net.net if isinstance(l, torch.nn.Linear)):
        assert torch.linalg.matrix_norm(lin.weight.detach(), 2).item() == pytest.approx(1.0, abs=0.02)
    y = x + 0.1 * torch.randn(64, 16)
    m.skill_net.eval()
    ratio = (m.skill_net(x) - m.skill_net(y)).norm(dim=-1) / (x - y).norm(dim=-1)
    assert ratio.max().item() <= 1.0 + 1e-3


# ---- losses fall on a fixed toy batch --------------------------------------------------------------
def toy_post(m, B=4, T=8, seed=0):
    g = torch.Generator().manual_seed(seed)
    E = getattr(m, "embed_dim", 8)
    return dict(feat=torch.randn(B, T, 16, generator=g), embed=torch.randn(B, T, E, generator=g))


@pytest.mark.parametrize("name,groups", [("icm", ["icm", "intr_head"]), ("rnd", ["rnd", "intr_head"]),
                                          ("plan2explore", ["ensemble"]), ("aps", ["skill"]), ("cic", ["skill"]),
                                          ("lsd", ["skill"])])
def test_extra_losses_fall(name, groups):
    m = method_for(name)
    B, T = (2, 4) if name == "rnd" else (4, 8)            # RND runs two conv nets per step: fewer frames
    post, batch = toy_post(m, B, T), make_batch(B=B, T=T, seed=3, skill_dim=skill_dim(name))
    if name in ("aps", "cic"):                            # continuous skills, as their policy draws them
        batch["skill"] = unit_skills(B * T, 5, "cpu").view(B, T, 5)
    assert set(m.aux_groups()) == set(groups)
    params = {g: [p for n in m.aux_groups()[g][0] for p in m.get_submodule(n).parameters()] for g in groups}
    opts = {g: torch.optim.Adam(params[g], lr=1e-3) for g in groups}
    first = None
    for step in range(150 if name == "rnd" else 300):
        losses, _ = m.aux_losses(post, batch)
        if first is None:
            first = {g: losses[g].item() for g in groups}
        for g in groups:
            opts[g].zero_grad()
            losses[g].backward(inputs=params[g], retain_graph=True)
            opts[g].step()
    last = {g: losses[g].item() for g in groups}
    for g in groups:
        if name in SKILLS:                                # no zero floor: these objectives can go negative
            assert last[g] < first[g] - 0.5, (g, first[g], last[g])
            continue
        floor = 0.5 * math.log(2 * math.pi) if g == "intr_head" else 0.0   # NLL's constant
        assert last[g] - floor < 0.5 * (first[g] - floor), (g, first[g], last[g])


# ---- hand-over and agent round trip ---------------------------------------------------------------
def skill_dim(name):
    return make_cfg(name).method.num_skills if name in SKILLS else 0


def eval_obs(first=True):
    return dict(image=torch.zeros(2, 3, 64, 64, dtype=torch.uint8), is_first=torch.full((2,), first),
                embodiment_id=torch.zeros(2, dtype=torch.long))


def pretrained(name):
    """A pre-training agent after two updates, and its snapshot."""
    pre = make_agent(name)
    assert pre.wm.reward is None                           # pre-training has no reward head at all
    with pytest.raises(ValueError, match="env reward"):
        pre.update(make_batch(reward=True, skill_dim=skill_dim(name)))
    frozen_before = {k: v.clone() for k, v in pre.nets.state_dict().items() if k.startswith("method.target.")}
    for seed in range(2):
        metrics = pre.update(make_batch(seed=seed, skill_dim=skill_dim(name)))
    assert all(torch.isfinite(v).all() for v in metrics.values())
    assert any(k.startswith("r_") for k in metrics)
    for k, v in frozen_before.items():   # RND's target: no gradient step; the official weight decay only
        want = v.clone()
        if pre.method.official_forms:     # rnd.py:87 + dreamer_utils.py:684-690, once per update
            for _ in range(2):
                want.mul_(1.0 - pre.cfg.model.weight_decay)
        assert torch.equal(pre.nets.state_dict()[k], want), k
    if name == "rnd":
        assert frozen_before and not any(p.requires_grad for p in pre.method.target.parameters())
        assert all(p is not q for g in pre.groups.values() for p in g[0] for q in pre.method.target.parameters())
    return pre, {"agent": pre.state_dict()}


def check_copied(pre, ft, copied):
    sd_pre, sd_ft = pre.nets.state_dict(), ft.nets.state_dict()
    for k, v in sd_ft.items():
        if any(k.startswith(c + ".") for c in copied):
            assert torch.equal(v, sd_pre[k]), k


@pytest.mark.parametrize("name", EXPLORATION)
def test_exploration_round_trip(name):
    """pretrain updates -> snapshot -> fine-tune agent (copies, frozen modules) -> updates -> eval policy."""
    pre, snapshot = pretrained(name)
    ft = make_agent(name, "finetune", seed=1)
    copied = ft.load_pretrained(snapshot)
    assert copied == ft.method.transfer_modules() == BASE_TRANSFER   # the official plain-Dreamer hand-over
    check_copied(pre, ft, copied)
    assert not any(k.startswith("method.") for k in ft.nets.state_dict())  # exploration modules are dropped
    assert all(p.requires_grad for n, p in ft.nets.named_parameters() if "slow_critic" not in n)
    assert ft.method.actor_entropy == ft.cfg.model.actor_ent
    assert ft.method.official_finetune_heads == ("decoder", "reward")
    assert ft.method.grad_heads() == ["decoder", "reward"]
    metrics = ft.update(make_batch(reward=True))
    assert torch.isfinite(metrics["reward_nll"])
    out, state = ft.policy(eval_obs(), None, "eval")
    out2, _ = ft.policy(eval_obs(first=False), state, "eval")
    assert out2["action"].shape == (2, A) and out2["action"].abs().max() <= 1


@pytest.mark.parametrize("name", SKILLS)
def test_skill_round_trip_official(name):
    """Skill baselines: phi/skill networks copied and frozen; one skill fixed on the first fine-tuning update."""
    pre, snapshot = pretrained(name)
    K = skill_dim(name)
    # APS: the official regression waits for method.aps_lstsq_rows rows (18 per batch here: two batches)
    ft = make_agent(name, "finetune", *(["method.aps_lstsq_rows=30"] if name == "aps" else []), seed=1)
    copied = ft.load_pretrained(snapshot)
    # the official APS hand-over does not copy phi (dreamer.py:93-112): its regression runs on a random phi
    assert copied == BASE_TRANSFER + ([] if name == "aps" else ["method.skill_net"])
    check_copied(pre, ft, copied)
    assert not any(p.requires_grad for p in ft.method.skill_net.parameters())
    frozen = {id(p) for p in ft.method.skill_net.parameters()}
    assert not any(id(p) in frozen for g in ft.groups.values() for p in g[0])
    # official entropy: APS / CIC stay at their YAML's 0 (aps.py:62-67, cic.py:97-103), LSD 1e-4
    assert ft.method.grad_heads() == ["decoder"]
    assert ft.method.actor_entropy == (0.0 if name in ("aps", "cic") else ft.cfg.model.actor_ent)
    sf = name in ("aps", "cic")
    assert isinstance(ft.behavior.critic, SFCritic) == sf and isinstance(pre.behavior.critic, SFCritic) == sf
    before = {k: v.clone() for k, v in ft.nets.state_dict().items() if k.startswith("method.skill_net.")}
    assert not bool(ft.method.solved)
    if name == "aps":
        actor_before = [p.clone() for p in ft.behavior.actor.parameters()]
        metrics = ft.update(make_batch(reward=True, skill_dim=K))
        assert not bool(ft.method.solved) and "actor_loss" not in metrics      # the behaviour waits
        assert all(torch.equal(a, b) for a, b in zip(actor_before, ft.behavior.actor.parameters()))
    metrics = ft.update(make_batch(reward=True, skill_dim=K, seed=2))
    assert torch.isfinite(metrics["actor_loss"]) and bool(ft.method.solved)
    z = ft.method.solved_skill
    assert z.norm().item() == pytest.approx(1.0, abs=1e-5)
    if name != "aps":
        assert sorted(z.tolist()) == [0.0] * (K - 1) + [1.0]          # one of the one-hot directions
    for k, v in before.items():
        assert torch.equal(ft.nets.state_dict()[k], v), k
    out, state = ft.policy(eval_obs(), None, "eval")
    assert torch.allclose(out["skill"], z.expand(2, K))


@pytest.mark.parametrize("name", SKILLS)
def test_skill_round_trip_symmetric(name):
    _, snapshot = pretrained(name)
    ft = make_agent(name, "finetune", "protocol.variant=symmetric", seed=1)
    ft.load_pretrained(snapshot)
    assert isinstance(ft.behavior, MetaSkillBehavior)
    metrics = ft.update(make_batch(reward=True, skill_dim=skill_dim(name)))
    assert torch.isfinite(metrics["meta_loss"])


# ---- Choreographer ---------------------------------------------------------------------------------
def test_vq_codebook_ema_hand_computed():
    vq = VQCodebookEMA(2, 1, decay=0.5, eps=0.0)
    vq.codes.copy_(torch.tensor([[0.0], [10.0]]))
    vq.code_sum.copy_(vq.codes)
    x = torch.tensor([[1.0], [2.0], [9.0]])
    idx, code = vq.quantize(x)
    assert idx.tolist() == [0, 0, 1] and code.flatten().tolist() == [0.0, 0.0, 10.0]
    vq.stage(x, idx)
    assert vq.codes.flatten().tolist() == [0.0, 10.0]     # pending until commit
    vq.commit()
    # n = 0.5 * [2, 1] = [1, .5]; s = 0.5 * [0, 10] + 0.5 * [3, 9] = [1.5, 9.5]; c = s / n
    assert torch.allclose(vq.cluster_size, torch.tensor([1.0, 0.5]))
    assert torch.allclose(vq.codes.flatten(), torch.tensor([1.5, 19.0]))
    assert vq.usage.tolist() == [2.0, 1.0]


def test_vq_resample_unused_code_from_the_farthest_rows():
    vq = VQCodebookEMA(2, 1)
    vq.codes.copy_(torch.tensor([[0.0], [10.0]]))
    vq.usage.copy_(torch.tensor([0.0, 3.0]))               # code 0 unused since the last check
    x = torch.tensor([[10.0], [10.0], [4.0]])              # only row 2 is away from every code
    assert vq.resample(x) == 1
    assert vq.codes.flatten().tolist() == [4.0, 10.0] and vq.usage.tolist() == [0.0, 0.0]


def test_choreo_skill_reward_hand_computed():
    m = method_for("choreo", "pretrain", "method.knn_k=2", "method.knn_clip=0.0", "model.rssm.deter=2",
                   "method.choreo_code_dim=2", "method.num_skills=2")
    m.skill_module.decoder = torch.nn.Identity()            # dec(c) = c
    m.skill_module.codebook.codes.copy_(torch.tensor([[0.0, 0.0], [3.0, 4.0]]))
    deter = torch.tensor([[[0.0, 0.0], [0.0, 0.0], [0.0, 2.0]]]).requires_grad_(True)   # (1, 3, 2)
    skill = F.one_hot(torch.tensor([0, 1, 0]), 2).float()
    r, _ = m.skill_reward(dict(deter=deter, extras={"skill": skill}), None)
    code = torch.tensor([0.0, -5.0, -2.0])                 # -||c_z - h||
    pbe = torch.tensor([0.0, 0.0, 1.0])                    # 2-NN mean distance, no log (knn_log false)
    assert torch.allclose(r[0], code + pbe, atol=1e-5)
    r.sum().backward()
    assert deter.grad.abs().sum() > 0                      # the code term keeps its gradient


def test_choreo_losses_fall():
    m = method_for("choreo")
    g = torch.Generator().manual_seed(0)
    post = dict(feat=torch.randn(4, 8, 16, generator=g), deter=torch.randn(4, 8, 64, generator=g),
                kl=torch.rand(4, 8, generator=g) * 3)
    params = {gr: [p for n in names for p in m.get_submodule(n).parameters()]
              for gr, (names, _) in m.aux_groups().items()}
    assert set(params) == {"lbs", "skill_module"}
    opts = {gr: torch.optim.Adam(ps, lr=1e-3) for gr, ps in params.items()}
    first = None
    for step in range(300):
        losses, _ = m.aux_losses(post, {})
        first = first or {gr: losses[gr].item() for gr in params}
        for gr in params:
            opts[gr].zero_grad()
            losses[gr].backward(inputs=params[gr], retain_graph=True)
            opts[gr].step()
        m.after_update(step + 1)
    floor = 0.5 * math.log(2 * math.pi)
    assert losses["lbs"].item() - floor < 0.5 * (first["lbs"] - floor)
    assert losses["skill_module"].item() < 0.5 * first["skill_module"]


def test_choreo_round_trip():
    pre, snapshot = pretrained("choreo")
    assert isinstance(pre.behavior, ChoreoBehavior)
    assert {"explorer_actor", "explorer_critic", "actor", "critic", "aux/lbs", "aux/skill_module"} <= set(pre.optims)
    out, state = pre.policy(eval_obs(), None, "eval")      # the explorer acts; skills are not recorded
    assert "skill" not in out and "skill" not in pre.replay_spec
    feat = torch.randn(2, pre.wm.feat_dim)
    a1, _, _ = pre.behavior.act(feat, {}, None, "eval")
    assert torch.equal(a1, pre.behavior.explorer.actor(feat).mode())
    ft = make_agent("choreo", "finetune", seed=1)
    copied = ft.load_pretrained(snapshot)
    assert copied == BASE_TRANSFER + ["method.skill_module"]
    check_copied(pre, ft, copied)
    assert torch.equal(ft.method.skill_module.codebook.codes, pre.method.skill_module.codebook.codes)
    assert not any(p.requires_grad for p in ft.method.skill_module.parameters())
    assert not any(k.startswith(("method.lbs", "behavior.explorer")) for k in ft.nets.state_dict())
    assert isinstance(ft.behavior, MetaSkillBehavior) and ft.method.grad_heads() == ["decoder"]
    metrics = ft.update(make_batch(reward=True, skill_dim=64))
    assert torch.isfinite(metrics["meta_loss"])
    out, _ = ft.policy(eval_obs(), None, "eval")
    assert out["skill"].shape == (2, 64)


# ---- registry ----------------------------------------------------------------------------------------
def test_registry_and_describe():
    lines = describe_methods()
    for name in BASELINES:
        cls = METHODS[name]
        assert cls.paper_name and cls.reference and cls.group in ("exploration", "skill")
        assert any(line.split()[0] == name and cls.paper_name in line for line in lines)


# ---- through the command line (slow: rendering; `pytest -m slow`) ------------------------------------
TINY_CLI = ["preset=small", "env.suite=walker_mass", "env.episode_frames=80", "train.batch_size=4",
            "train.batch_length=8", "train.seed_frames=160", "train.train_every=40", "train.log_every=160",
            "train.replay_capacity=20000", "model.horizon=5", "logger.progress=false",
            "logger.tensorboard=false", "method.baseline_units=32"]


@pytest.mark.slow
@pytest.mark.parametrize("name", BASELINES)
def test_cli_pretrain_finetune_eval(tmp_path, name):
    from dreamer_peac.cli import main

    pre, ft = tmp_path / "pre", tmp_path / "ft"
    assert main(["pretrain", f"method={name}", *TINY_CLI, "train.frames=320", "train.snapshot_frames=[320]",
                 f"run_dir={pre}"]) == 0
    assert main(["finetune", f"snapshot={pre / 'snapshots' / '320'}", "task=walk", "train.frames=320",
                 "train.seed_frames=160", "train.eval_every=320", "train.eval_episodes=1",
                 "logger.progress=false", "logger.tensorboard=false", f"run_dir={ft}"]) == 0
    assert (ft / "eval.jsonl").read_text().strip()
    log = (ft / "run.log").read_text()
    # the official APS hand-over leaves phi behind (dreamer.py:93-112); CIC and LSD copy theirs (unused)
    assert "copied" in log and ("method.skill_net" in log) == (name in ("cic", "lsd"))


# ---- parity with the official modules (needs a CEURL checkout: CEURL_DMC_IMAGE=/path/to/DMC_image) ---
@pytest.mark.skipif(not __import__("os").environ.get("CEURL_DMC_IMAGE"), reason="CEURL_DMC_IMAGE not set")
def test_parity_with_official_modules():
    import os
    import subprocess
    import sys
    from pathlib import Path

    script = Path(__file__).resolve().parent.parent / "benchmarks" / "parity_baselines.py"
    out = subprocess.run([sys.executable, str(script), "--official", os.environ["CEURL_DMC_IMAGE"]],
                         capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stdout + out.stderr
    worst = float(out.stdout.strip().splitlines()[-1].split("=")[1])
    assert worst <= 1e-4

"""Parity of the URL baselines' building blocks against the official CEURL modules (issue 11).

    python benchmarks/parity_baselines.py --official /path/to/CEURL/DMC_image

The official code is imported from the given path (benchmarks/harness/ceurl_image.py `load_official`;
nothing of it is copied here). Module by module, at small sizes, fp32 on CPU, with the official weights
copied into ours, each quantity is compared as rel_err = max|ours - official| / max(max|official|, 1e-12):

    PBE       utils.PBE (+ utils.RMS) vs urlb.knn_entropy (+ RunningMoments) with each method's settings,
              two consecutive calls (the running mean carries over)
    RMS       utils.RMS vs urlb.RunningMoments over three batches (mean, variance)
    ICM       icm.ICM forward error and log(1 + err) reward vs icm.icm_error
    RND       the pixel normalisation (BatchNorm2d(affine=False) in training mode, clamp 5) vs rnd.normalise_pixels;
              rnd.RND with our weights: the loss and the replay reward (the official reward pass normalises the
              image twice) vs our RND method, and the frozen target after one optimiser call of the
              official Optimizer (its weight decay, at wd 0.01 so the change is visible) vs our after_update
    P2E       plan2explore.Disagreement: training error and disagreement vs plan2explore.Ensemble
    APS       aps.APS phi (normalised and raw) and the APS loss vs aps.APSNet; the replay loss of our APS
              method vs aps.APSDreamerAgent.compute_aps_loss on the official replay layout (every step)
    CIC       cic.CIC query / key vs cic.CICNet; the contrastive loss (official e^{1/tau} form); the replay
              loss of our CIC method vs cic.CICAgent.update_cic (s = feat_{t-1}, zeros at t = 0); the imagined
              reward vs cic.CICAgent.compute_apt_reward (k-NN source shifted along the batch axis)
    LSD       lsd.LSD phi after the power iterations have converged (eval mode) vs lsd.LSDNet; the imagined
              reward (along the batch axis, as released) and the replay loss (labels of the official replay,
              mean over B*T) vs lsd.LSDDreamerAgent
    VQ-EMA    choreo.NearestEmbedEMA: nearest codes and three EMA steps vs choreo.VQCodebookEMA

The defaults are the official forms (protocol.variant=official). Rows marked CORRECTED show what
protocol.variant=corrected computes instead, against the official where a comparison means something
(the LSD reward along time against the official formula applied along time, one index later, as our r_t
rewards the step that arrives at t) or as the size of the difference (not counted). Rows marked DEVIATES
(none at present) would be differences no option removes. Neither counts towards the last line
`parity_max_rel_err=X` (goal <= 1e-4).
"""
from __future__ import annotations

import argparse
import contextlib
import io
import sys
import types
import warnings
from typing import List, Tuple

import torch
import torch.nn.functional as F

import harness  # noqa: F401  (the repository on sys.path)
from harness.ceurl_image import load_official
from dreamer_peac.config import load_config  # noqa: E402
from dreamer_peac.methods import aps, choreo, cic, icm, lsd, plan2explore, rnd, urlb  # noqa: E402
from dreamer_peac.backbones.dreamer.method_table import make_method  # noqa: E402

# the baselines' official modules, imported beside the agents load_official always imports
BASELINE_MODULES = (("icm", "agent.icm"), ("plan2explore", "agent.plan2explore"), ("aps", "agent.aps"),
                    ("cic", "agent.cic"), ("lsd", "agent.lsd"), ("choreo", "agent.choreo"), ("rnd", "agent.rnd"))
TOL = 1e-4
Row = Tuple[str, float, str]          # (quantity, rel_err, "" | "CORRECTED: why" | "DEVIATES: why")
CORR = "CORRECTED: "


def our_method(name: str, feat_dim: int, units: int, *extra):
    """Our method `name` (pre-training, fp32) at small sizes with `units`-wide baseline networks."""
    cfg = load_config(["preset=small", f"method={name}", "phase=pretrain", "train.precision=fp32",
                       f"method.baseline_units={units}", *extra])
    return make_method(cfg, feat_dim, 3, 2)


def official_labels(skill: torch.Tensor) -> torch.Tensor:
    """Our replay skills (skill[t] active at obs t) in the official layout (the skill that led to obs t;
    at t = 0, the one stored there): what harness.ceurl_image.official_batch does."""
    return torch.cat([skill[:, :1], skill[:, :-1]], 1)


def window_batch(B: int, T: int, K: int, unit: bool, seed: int):
    g = torch.Generator().manual_seed(seed)
    if unit:
        skill = F.normalize(torch.randn(B, T, K, generator=g), dim=-1)
    else:
        skill = F.one_hot(torch.randint(0, K, (B, T), generator=g), K).float()
    is_first = torch.zeros(B, T, dtype=torch.bool)
    is_first[:, 0] = True
    return dict(skill=skill, is_first=is_first)


def rel_err(a, b) -> float:
    a, b = torch.as_tensor(a).double(), torch.as_tensor(b).double()
    if a.shape != b.shape:
        raise ValueError(f"shape mismatch {tuple(a.shape)} vs {tuple(b.shape)}")
    return float((a - b).abs().max() / max(float(b.abs().max()), 1e-12))


def copy_linears(src: torch.nn.Module, dst: torch.nn.Module) -> None:
    """Copy the Linear layers of `src` into those of `dst`, in order (same shapes)."""
    a = [m for m in src.modules() if isinstance(m, torch.nn.Linear)]
    b = [m for m in dst.modules() if isinstance(m, torch.nn.Linear)]
    assert len(a) == len(b), (len(a), len(b))
    for x, y in zip(a, b):
        y.weight.data.copy_(x.weight.data)
        y.bias.data.copy_(x.bias.data)


def pbe_rows(off) -> List[Row]:
    rows = []
    g = torch.Generator().manual_seed(0)
    settings = {"apt": (12, True, False, 0.0, True), "aps": (12, True, True, 1e-4, True),
                "cic": (16, True, True, 5e-4, True), "choreo": (30, True, False, 1e-4, False)}
    for name, (k, avg, rms, clip, log) in settings.items():
        pbe = off.utils.PBE(off.utils.RMS("cpu"), clip, k, avg, rms, "cpu")
        moments = urlb.RunningMoments() if rms else None
        for call in range(2):
            rep = torch.randn(300, 8, generator=g) * (1 + call)
            theirs = pbe(rep, cdist=True, apply_log=log).squeeze(-1)
            ours = urlb.knn_entropy(rep, k, avg, clip, log, moments)
            if moments is not None:
                moments.commit()
            rows.append((f"PBE/{name} call {call}", rel_err(ours, theirs), ""))
    return rows


def rms_rows(off) -> List[Row]:
    g = torch.Generator().manual_seed(1)
    theirs, ours, rows = off.utils.RMS("cpu"), urlb.RunningMoments(), []
    for i in range(3):
        x = torch.randn(64, 1, generator=g) * 3 + i
        m_off, s_off = theirs(x)
        m, s = ours.update(x)
        ours.commit()
        rows.append((f"RMS/mean batch {i}", rel_err(m, m_off.squeeze()), ""))
        rows.append((f"RMS/var batch {i}", rel_err(s, s_off.squeeze()), ""))
    return rows


def icm_rows(off) -> List[Row]:
    E, A, U = 32, 4, 48
    torch.manual_seed(2)
    theirs = off.icm.ICM(E, A, U)
    ours = icm.ForwardModel(E, A, U)
    copy_linears(theirs.forward_net, ours)
    embed, action = torch.randn(3, 6, E), torch.rand(3, 6, A) * 2 - 1
    fwd, _ = theirs(embed[:, :-1].reshape(-1, E), action[:, 1:].reshape(-1, A), embed[:, 1:].reshape(-1, E))
    err = icm.icm_error(ours, embed, action).reshape(-1)
    return [("ICM/forward error", rel_err(err, fwd.squeeze(-1)), ""),
            ("ICM/reward log(1+err)", rel_err(torch.log1p(err), torch.log(fwd.squeeze(-1) + 1.0)), "")]


def rnd_rows(off) -> List[Row]:
    img = torch.randint(0, 256, (16, 3, 64, 64), dtype=torch.uint8, generator=torch.Generator().manual_seed(3))
    bn = torch.nn.BatchNorm2d(3, affine=False).train()       # the official RND input normalisation
    theirs = torch.clamp(bn(img.float() / 255.0 - 0.5), -5.0, 5.0)
    rows = [("RND/pixel normalisation", rel_err(rnd.normalise_pixels(img), theirs), "")]
    # the module and the agent's reward pass, our RND method with the official weights
    depth, units, rep, wd = 4, 48, 16, 0.01
    torch.manual_seed(9)
    ours = {v: our_method("rnd", 16, units, "model.obs=pixels", f"model.encoder.cnn_depth={depth}",
                          f"method.rnd_rep_dim={rep}", f"model.weight_decay={wd}", f"protocol.variant={v}")
            for v in ("official", "corrected")}
    m = ours["official"]
    with contextlib.redirect_stdout(io.StringIO()):       # the official Encoder prints its inputs
        enc = off.common.Encoder({"observation": (3, 64, 64)}, cnn_keys="observation", mlp_keys="$^", cnn_depth=depth)
    theirs_rnd = off.rnd.RND(m.predictor.encoder.out_dim, units, rep, enc, torch.nn.Identity(), (3, 64, 64), "pixels")
    for src, dst in ((theirs_rnd.predictor, m.predictor), (theirs_rnd.target, m.target)):
        convs = [x for x in src.modules() if isinstance(x, torch.nn.Conv2d)]
        for a, b in zip(convs, [x for x in dst.encoder.modules() if isinstance(x, torch.nn.Conv2d)]):
            b.weight.data.copy_(a.weight.data), b.bias.data.copy_(a.bias.data)
        copy_linears(src, dst.head)
    ours["corrected"].load_state_dict(m.state_dict())
    B, T = 2, 8
    images = torch.randint(0, 256, (B, T, 3, 64, 64), dtype=torch.uint8, generator=torch.Generator().manual_seed(4))
    got = {}
    for v, mm in ours.items():
        seen = {}
        mm.intr_head_loss = lambda post, target, valid, seen=seen: seen.setdefault("r", target) * 0
        losses, _ = mm.pretrain_losses({"feat": torch.zeros(B, T, 16)}, {"image": images})
        got[v] = (losses["rnd"], seen["r"].reshape(-1))
    data = {"observation": images.reshape(B * T, 3, 64, 64).float() / 255.0 - 0.5}
    agent = types.SimpleNamespace(rnd=theirs_rnd, intrinsic_reward_rms=off.utils.RMS("cpu"), rnd_scale=1.0)
    loss_off = theirs_rnd(data).mean()                     # the update pass: writes the normalised image back
    r_off = off.rnd.RNDDreamerAgent.compute_intr_reward(agent, data).reshape(-1)    # normalises it again
    rows += [("RND/loss", rel_err(got["official"][0], loss_off), ""),
             ("RND/replay reward (image normalised twice)", rel_err(got["official"][1], r_off), ""),
             ("RND/replay reward[corrected: normalised once]", rel_err(got["corrected"][1], r_off),
              CORR + "the reward on the once-normalised image (methods/rnd.py)")]
    # the frozen target under the official Optimizer's weight decay (rnd.py:87, dreamer_utils.py:684-690)
    before = [p.detach().clone() for p in m.target.parameters()]
    with warnings.catch_warnings():                       # its torch.cuda.amp.GradScaler is deprecated
        warnings.simplefilter("ignore")
        opt = off.common.Optimizer("rnd", theirs_rnd.parameters(), lr=0.0, eps=1e-5, clip=100, wd=wd)
    with contextlib.redirect_stdout(io.StringIO()), torch.enable_grad():
        opt(theirs_rnd(data).mean(), theirs_rnd.parameters())
    m.after_update(1)
    rows.append(("RND/frozen target after one update (wd 0.01)",
                 max(rel_err(a.detach(), b.detach()) for a, b in zip(m.target.parameters(), theirs_rnd.target.parameters())), ""))
    ours["corrected"].after_update(1)
    rows.append(("RND/frozen target after one update[corrected: no decay]",
                 max(rel_err(a.detach(), b) for a, b in zip(ours["corrected"].target.parameters(), before)),
                 CORR + "the target keeps its initial weights (0 = unchanged)"))
    return rows


def p2e_rows(off) -> List[Row]:
    Fd, A, E, U = 24, 4, 32, 40
    torch.manual_seed(4)
    theirs = off.plan2explore.Disagreement(Fd, A, U, n_models=5, pred_dim=E)
    ours = plan2explore.Ensemble(Fd, A, E, U, 5)
    for a, b in zip(theirs.ensemble, ours.models):
        copy_linears(a, b)
    feat, action, nxt = torch.randn(50, Fd), torch.randn(50, A), torch.randn(50, E)
    err_off = theirs(feat, action, nxt)                                # (50, M)
    err = (nxt[None] - ours(feat, action)).norm(dim=-1).T              # (50, M)
    dis = plan2explore.disagreement(ours(feat, action))
    return [("P2E/training error", rel_err(err, err_off), ""),
            ("P2E/disagreement", rel_err(dis, theirs.get_disagreement(feat, action)), "")]


def aps_rows(off) -> List[Row]:
    Fd, K, U = 24, 5, 40
    torch.manual_seed(5)
    theirs = off.aps.APS(Fd, K, U)
    ours = aps.APSNet(Fd, K, U)
    copy_linears(theirs, ours)
    feat = torch.randn(60, Fd)
    skill = urlb.unit_skills(60, K, "cpu")
    loss_off = -torch.einsum("bi,bi->b", skill, theirs(feat)).mean()
    loss = -(skill * ours(feat)).sum(-1).mean()
    rows = [("APS/phi", rel_err(ours(feat), theirs(feat)), ""),
            ("APS/phi raw", rel_err(ours(feat, norm=False), theirs(feat, norm=False)), ""),
            ("APS/loss", rel_err(loss, loss_off), "")]
    # our method's replay loss against the official update's (all B*T steps, official replay labels)
    m = our_method("aps", Fd, U, f"method.num_skills={K}")
    m.skill_net = ours
    B, T = 3, 7
    b = window_batch(B, T, K, True, 15)
    feat = torch.randn(B, T, Fd)
    got = m.pretrain_losses({"feat": feat}, b)[0]["skill"]
    agent = types.SimpleNamespace(aps=theirs)
    want = off.aps.APSDreamerAgent.compute_aps_loss(agent, feat.reshape(B * T, Fd),
                                                    official_labels(b["skill"]).reshape(B * T, K))
    rows.append(("APS/replay loss (official replay layout)", rel_err(got, want), ""))
    return rows


def cic_rows(off) -> List[Row]:
    Fd, K, U = 24, 5, 40
    torch.manual_seed(6)
    theirs = off.cic.CIC(Fd, K, U, True)
    ours = cic.CICNet(Fd, K, U)
    copy_linears(theirs.state_net, ours.state_net)
    copy_linears(theirs.pred_net, ours.pred_net)
    copy_linears(theirs.skill_net, ours.skill_proj)
    s, s2, w = torch.randn(80, Fd), torch.randn(80, Fd), urlb.unit_skills(80, K, "cpu")
    q_off, k_off = theirs(s, s2, w)
    q, k = ours.query(w), ours.key(s, s2)
    agent = types.SimpleNamespace(temp=0.5, cic=theirs, device="cpu")
    loss_off, _ = off.cic.CICAgent.compute_cpc_loss(agent, s, s2, w)
    why = CORR + "exact negatives sum_{j!=i}; the official subtracts e^{1/tau} from the full sum (methods/cic.py)"
    rows = [("CIC/query", rel_err(q, q_off), ""), ("CIC/key", rel_err(k, k_off), ""),
            ("CIC/contrastive loss", rel_err(cic.cic_loss_official(q, k, 0.5), loss_off), ""),
            ("CIC/contrastive loss[corrected: exact negatives]", rel_err(cic.cic_loss(q, k, 0.5).mean(), loss_off.mean()), why)]
    # our method's replay loss against the official update_cic (obs = feat_{t-1}, zeros at t = 0)
    m = our_method("cic", Fd, U, f"method.num_skills={K}")
    m.skill_net = ours
    B, T = 3, 7
    b = window_batch(B, T, K, True, 16)
    feat = torch.randn(B, T, Fd)
    got = m.pretrain_losses({"feat": feat}, b)[0]["skill"]
    store = {}

    def record(loss, params):              # stands in for the official optimiser: keeps the loss, steps nothing
        store["loss"] = loss
        return {}
    agent.cic_optimizer = record
    agent.compute_cpc_loss = lambda *a: off.cic.CICAgent.compute_cpc_loss(agent, *a)
    off.cic.CICAgent.update_cic(agent, official_labels(b["skill"]), feat, 0)
    rows.append(("CIC/replay loss (s = feat_{t-1}, zeros at t = 0)", rel_err(got, store["loss"]), ""))
    # the imagined reward: the official k-NN source is shifted along the batch axis of the time-major seq
    H1, N = 4, 30
    mc = m.cfg.method
    seq = {"feat": torch.randn(H1, N, Fd)}
    agent.pbe = off.utils.PBE(off.utils.RMS("cpu"), mc.knn_clip, mc.knn_k, mc.knn_avg, mc.knn_rms, "cpu")
    want = off.cic.CICAgent.compute_apt_reward(agent, seq).squeeze(-1)
    r, _ = m.intrinsic_reward({"feat": seq["feat"], "extras": {"skill": torch.zeros(N, K)}}, None)
    rows.append(("CIC/imagined reward (k-NN source along the batch axis)", rel_err(r, want), ""))
    c = our_method("cic", Fd, U, f"method.num_skills={K}", "protocol.variant=corrected")
    c.skill_net = ours
    r_c, _ = c.intrinsic_reward({"feat": seq["feat"], "extras": {"skill": torch.zeros(N, K)}}, None)
    rows.append(("CIC/imagined reward[corrected: source = target]", rel_err(r_c, want),
                 CORR + "the k-NN source is the imagined states themselves, as in APT / APS"))
    return rows


def lsd_rows(off) -> List[Row]:
    Fd, K, U = 24, 6, 40
    torch.manual_seed(7)
    theirs = off.lsd.LSD(Fd, K, U)
    ours = lsd.LSDNet(Fd, K, U)
    a = [m for m in theirs.modules() if isinstance(m, torch.nn.Linear)]
    b = [m for m in ours.modules() if isinstance(m, torch.nn.Linear)]
    for x, y in zip(a, b):
        y.parametrizations.weight.original.data.copy_(x.weight_orig.data)
        y.bias.data.copy_(x.bias.data)
    x = torch.randn(40, Fd)
    for _ in range(300):                       # converge both power iterations (their update orders differ)
        theirs(x), ours(x)
    theirs.eval(), ours.eval()
    rows = [("LSD/phi (converged spectral norm)", rel_err(ours(x), theirs(x)), "")]
    # imagined reward: seq (T, B) time-major, one-hot skills per rollout
    T, B = 5, 4
    feat = torch.randn(T, B, Fd)
    skill = F.one_hot(torch.arange(B) % K, K).float()
    agent = types.SimpleNamespace(lsd=theirs, skill_dim=K, lsd_scale=1.0)
    seq = {"feat": feat, "skill": skill[None].expand(T, B, K)}
    r_off = off.lsd.LSDDreamerAgent.compute_intr_reward(agent, seq, 0).squeeze(-1)        # (T, B)
    methods = {v: our_method("lsd", Fd, U, f"method.num_skills={K}", "method.reward_norm=false",
                             f"protocol.variant={v}") for v in ("official", "corrected")}
    for mm in methods.values():
        mm.skill_net = ours
    r, _ = methods["official"].intrinsic_reward(dict(feat=feat, extras={"skill": skill}), None)    # (T, B)
    rows.append(("LSD/imagined reward (along the batch axis, as released)", rel_err(r, r_off), ""))
    r_c, _ = methods["corrected"].intrinsic_reward(dict(feat=feat, extras={"skill": skill}), None)
    seq_bm = {"feat": feat.transpose(0, 1), "skill": skill[:, None].expand(B, T, K)}         # batch-major
    r_bm = off.lsd.LSDDreamerAgent.compute_intr_reward(agent, seq_bm, 0).squeeze(-1).T      # (T, B)
    rows.append(("LSD/imagined reward[corrected: along time, one step later]",
                 rel_err(r_c[1:], r_bm[:-1]), CORR + "the difference along time (methods/lsd.py)"))
    # the replay loss: official labels (the skill stored with obs t), mean over B*T
    Bb, Tb = 3, 7
    b = window_batch(Bb, Tb, K, False, 17)
    feat_r = torch.randn(Bb, Tb, Fd)
    got = methods["official"].pretrain_losses({"feat": feat_r}, b)[0]["skill"]
    want = off.lsd.LSDDreamerAgent.compute_lsd_loss(agent, feat_r, official_labels(b["skill"]))
    rows.append(("LSD/replay loss (official labels, mean over B*T)", rel_err(got, want), ""))
    return rows


def vq_rows(off) -> List[Row]:
    K, C = 8, 3
    torch.manual_seed(8)
    theirs = off.choreo.NearestEmbedEMA(K, C)
    ours = choreo.VQCodebookEMA(K, C)
    ours.codes.copy_(theirs.weight.T)
    ours.code_sum.copy_(theirs.embed_avg.T)
    rows = []
    for step in range(3):
        x = torch.rand(100, C) * 1.5
        idx, code = ours.quantize(x)
        res, argmin = theirs(x, training=True)
        ours.stage(x, idx)
        ours.commit()
        rows.append((f"VQ/nearest code step {step}", float((idx != argmin).float().mean()), ""))
        rows.append((f"VQ/quantised step {step}", rel_err(x + (code - x).detach(), res), ""))
        rows.append((f"VQ/codes after EMA step {step}", rel_err(ours.codes, theirs.weight.T), ""))
        rows.append((f"VQ/cluster size step {step}", rel_err(ours.cluster_size, theirs.cluster_size), ""))
    return rows


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--official", required=True, help="the DMC_image/ folder of a CEURL checkout")
    args = p.parse_args(argv)
    off = load_official(args.official, BASELINE_MODULES)
    rows = []
    for fn in (pbe_rows, rms_rows, icm_rows, rnd_rows, p2e_rows, aps_rows, cic_rows, lsd_rows, vq_rows):
        with torch.no_grad():
            rows += fn(off)
    width = max(len(q) for q, _, _ in rows)
    worst = 0.0
    for q, err, why in rows:
        if why:
            print(f"{q:<{width}}  {err:.3e}  {why} (not counted)")
        else:
            worst = max(worst, err)
            print(f"{q:<{width}}  {err:.3e}  {'ok' if err <= TOL else 'FAIL'}")
    print(f"parity_max_rel_err={worst:.3e}")
    return 0 if worst <= TOL else 1


if __name__ == "__main__":
    sys.exit(main())

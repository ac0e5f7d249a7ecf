"""Parity of the state-based skill baselines (DIAYN, SMM, APS, CIC, BeCL, DIAYN-Context) with the official code.

    python benchmarks/parity_ddpg_skill.py --official /path/to/CEURL/DMC_state
        [--official-73a970f /path/to/CEURL@73a970f/DMC_state] [--method NAME|all] [--sizes paper|small]

The harness of benchmarks/parity_ddpg.py (rows, comparison, one thread, deterministic fp32 CPU:
benchmarks/harness/ddpg_parity.py) extended to the skill agents, with the loading and batch layout of
benchmarks/harness/ceurl_state.py:
1. the official agent (its `agent/<name>.py` from the given DMC_state/ folder, its configs/agent/<name>.yaml
   through `ceurl_state.official_kwargs`, paper sizes by default) and ours (DDPGAgent from
   dreamer_peac.config, `backbone=ddpg method=<name>`) are built; every official weight is copied into ours
   through the method's name map (a parameter left without a counterpart on either side fails, except the
   official CIC's `next_state_net`, which its code never calls);
2. one batch (BeCL pre-training: its three, the official drawing them in turn from the replay iterator,
   ours taking the first two as `before/` extras) with the meta in the official replay's last position,
   the TruncatedNormal noise pinned (`ceurl_state.pinned_noise`), and torch's RNG seeded alike before
   both updates (SMM's VAE draws its code noise from it);
3. one full update on each side; a step pre-hook on every optimiser records each parameter's gradient at
   each of its steps (BeCL's contrastive optimiser steps three times), the critic's reward is taken per
   sample (the official: the `reward` its `update_critic` receives; ours: the method's reward), the method
   losses from the metrics, the running k-NN moments (APS, CIC) after the update;
4. rows compare rel_err = max|ours - official| / max|official| (PASS at <= 1e-5).

Cases: `<m>` pre-training (reward_free=true) and `<m>_finetune` (reward_free=false: the extrinsic reward, the
fine-tuning meta in the batch; the method's modules do not train). `aps_finetune` also runs the official
`regress_meta` on four batches before the update and compares the solved task with ours (solved in
`prepare_update` from the same batches as `after/` extras). `torch.lstsq`, which that method calls and
torch >= 2 no longer has, is provided for the call by torch.linalg.lstsq with torch 1.8's argument order
(lstsq(B, A) solves A X = B). DIAYN-Context was deleted after commit 73a970f: its case needs
--official-73a970f (a DMC_state/ folder exported at that commit) and is skipped without it.
The last line is `parity_max_rel_err=<max over all rows>`.
"""
from __future__ import annotations

import argparse
import contextlib
import math
import platform
import types
from pathlib import Path
from typing import Dict, List, Optional, Sequence, Tuple

import torch

import harness  # noqa: F401  (the repository on sys.path)
from harness import ceurl_state as O
from harness import ddpg_parity as P
from harness.compare import GradRecorder
from dreamer_peac.backbones.ddpg.agent import DDPGAgent

Tensor = torch.Tensor
Row = P.Row
SKILLS = ("diayn", "smm", "aps", "cic", "becl", "diayn_context")
CASES = tuple(c for m in SKILLS for c in (m, f"{m}_finetune"))

# official module name, agent class, its network attribute(s), its optimiser attributes
OFFICIAL = {
    "diayn": ("agent.diayn", "DIAYNAgent", ("diayn",), ("diayn_opt",)),
    "smm": ("agent.smm", "SMMAgent", ("smm",), ("vae_optimizer", "pred_optimizer")),
    "aps": ("agent.aps", "APSAgent", ("aps",), ("aps_opt",)),
    "cic": ("agent.cic", "CICAgent", ("cic",), ("cic_optimizer",)),
    "becl": ("agent.becl", "BECLAgent", ("becl",), ("becl_opt",)),
    "diayn_context": ("agent.diayn_context", "DIAYN_ContextAgent", ("task_model",), ("task_opt",)),
}
# our method module -> the official one (parameters below them keep their leaf names)
METHOD_MAP = {
    "diayn": [("method.disc.trunk.0", "diayn.skill_pred_net.0"), ("method.disc.trunk.2", "diayn.skill_pred_net.2"),
              ("method.disc.skill_head", "diayn.skill_pred_net.4")],
    "smm": [("method.z_pred", "smm.z_pred_net"), ("method.vae", "smm.vae")],
    "aps": [("method.phi.net", "aps.state_feat_net")],
    "cic": [("method.net.state_net", "cic.state_net"), ("method.net.pred_net", "cic.pred_net"),
            ("method.net.skill_proj", "cic.skill_net")],
    "becl": [("method.net.embed", "becl.embed"), ("method.net.project", "becl.project_head")],
    "diayn_context": [("method.task_model.context.gru", "task_model.model"),
                      ("method.task_model.context.head", "task_model.context_head.1"),
                      ("method.task_model.skill_head", "task_model.skill_head")],
}
UNUSED_OFFICIAL = {"cic": ("cic.next_state_net.",)}    # built, in the optimiser, never called (cic.py:25-27)
# the method's loss metric: ours -> the official
LOSS_METRICS = {"diayn": [("diayn_loss", "diayn_loss")], "smm": [("vae_loss", "loss_vae"), ("pred_loss", "loss_pred")],
                "aps": [("aps_loss", "aps_loss")], "cic": [("cic_loss", "cic_loss")],
                "becl": [("becl_loss", "contrastive_loss")], "diayn_context": [("task_loss", "task_loss")]}


def split(case: str) -> Tuple[str, bool]:
    return (case[: -len("_finetune")], True) if case.endswith("_finetune") else (case, False)


# ---------------------------------------------------------------------------------------------------
# Loading the official agents
# ---------------------------------------------------------------------------------------------------
def load_official(path: str, modules: Sequence[str]) -> types.SimpleNamespace:
    """`utils`, `agent.ddpg` and `modules` (e.g. agent.diayn) from a CEURL DMC_state/ folder
    (ceurl_state.load_official)."""
    return O.load_official(path, ["agent.ddpg", *modules])


def build_official(off, method: str, finetune: bool, s: P.Sizes):
    modname, klass, _, _ = OFFICIAL[method]
    # diayn_context: context_dim as pretrain.py:79-80 sets it (the name holds "context"); reward_type, a
    # constructor argument its yaml lacks, is never read
    after = dict(context_dim=s.num_embodiments, reward_type=None) if method == "diayn_context" else {}
    return P.official_agent(off, getattr(off.mods[modname], klass), method, s, not finetune,
                            history=method == "diayn_context", **after)


def official_params(agent, method: str) -> Dict[str, Tensor]:
    return O.named_parameters(agent, OFFICIAL[method][2])


def official_optims(agent, method: str) -> List[torch.optim.Optimizer]:
    return [agent.actor_opt, agent.critic_opt] + [getattr(agent, a) for a in OFFICIAL[method][3]]


# ---------------------------------------------------------------------------------------------------
# Ours
# ---------------------------------------------------------------------------------------------------
def build_ours(method: str, finetune: bool, s: P.Sizes, extra: Sequence[str] = ()) -> DDPGAgent:
    return P.our_agent(method, "finetune" if finetune else "pretrain", s, extra, history=method == "diayn_context")


def name_map(method: str) -> List[Tuple[str, str]]:
    return P.name_map("ddpg") + METHOD_MAP[method]


def official_name(ours: str, method: str) -> str:
    return P.rename(ours, name_map(method), method)


def copy_official_into_ours(off_agent, ours: DDPGAgent, method: str) -> None:
    P.copy_params(official_params(off_agent, method), dict(ours.nets.named_parameters()),
                  lambda n: official_name(n, method), method, UNUSED_OFFICIAL.get(method, ()))


# ---------------------------------------------------------------------------------------------------
# Batches, noise, and the two runs
# ---------------------------------------------------------------------------------------------------
def make_meta(method: str, ours: DDPGAgent, B: int, g: torch.Generator, finetune: bool) -> Tensor:
    K = ours.method.meta_dim
    if method == "aps":
        w = torch.randn(B, K, generator=g)
        return w / w.norm(dim=1, keepdim=True)
    if method == "cic":
        return torch.full((B, K), 0.5) if finetune else torch.rand(B, K, generator=g)
    if method == "becl" and finetune:
        return torch.nn.functional.one_hot(torch.full((B,), int(ours.method.finetune_skill)), K).float()
    return torch.nn.functional.one_hot(torch.randint(0, K, (B,), generator=g), K).float()


def make_batch(method: str, ours: DDPGAgent, s: P.Sizes, finetune: bool, seed: int) -> Dict[str, Tensor]:
    base = P.make_batch("peac" if method == "diayn_context" else "ddpg", s, seed)   # obs, action, reward, ...
    if not finetune:
        base.pop("reward", None)
    elif "reward" not in base:
        base["reward"] = torch.rand(s.batch, generator=torch.Generator().manual_seed(seed + 99)) * 3
    g = torch.Generator().manual_seed(seed + 50)
    base["skill"] = make_meta(method, ours, s.batch, g, finetune)
    return base


def official_tuple(batch: Dict[str, Tensor], method: str) -> Tuple[Tensor, ...]:
    return O.official_batch(batch, history=method == "diayn_context") + (batch["skill"],)


def stack(parts: Sequence[Dict[str, Tensor]], tag: str) -> Dict[str, Tensor]:
    return {f"{tag}/{k}": torch.stack([b[k] for b in parts]) for k in parts[0]}


@contextlib.contextmanager
def torch_lstsq():
    """torch.lstsq(B, A) of torch 1.8 (the solution of A X = B in the first rows) for the official
    regress_meta (aps.py:259), on torch.linalg.lstsq."""
    had = hasattr(torch, "lstsq")
    saved = getattr(torch, "lstsq", None)
    torch.lstsq = lambda b, a: (torch.linalg.lstsq(a, b).solution, None)
    try:
        yield
    finally:
        if had:
            torch.lstsq = saved
        else:
            del torch.lstsq


def run_official(off, agent, method: str, batches: Sequence[Tuple[Tensor, ...]], noise, seed: int,
                 regress: Sequence[Tuple[Tensor, ...]] = ()) -> Dict:
    out: Dict = {"rewards": []}
    rec = GradRecorder(official_params(agent, method), official_optims(agent, method), every_step=True)
    orig_critic, orig_actor = agent.update_critic, agent.update_actor
    # SMM's fine-tuning update reads metrics it only makes when pre-training if use_tb is on (smm.py:272-277):
    # there the flag is on only inside the critic and actor updates, whose losses the rows compare
    tb_inside = method == "smm" and not agent.reward_free
    if tb_inside:
        agent.use_tb = False

    def with_tb(fn, *args):
        if not tb_inside:
            return fn(*args)
        agent.use_tb = True
        try:
            return fn(*args)
        finally:
            agent.use_tb = False

    def update_critic(obs, action, reward, *rest):      # the critic's per-sample reward (B,1)
        out["rewards"].append(reward.detach().clone().reshape(-1))
        return with_tb(orig_critic, obs, action, reward, *rest)
    agent.update_critic = update_critic
    agent.update_actor = lambda *args: with_tb(orig_actor, *args)
    try:
        if regress:
            with torch_lstsq():
                agent.regress_meta(iter(list(regress)), 0)
            out["solved"] = torch.as_tensor(agent.solved_meta["task"]).clone()
        torch.manual_seed(seed)
        with O.pinned_noise(off, noise) as q:
            out["metrics"] = agent.update(iter(list(batches)), 0)
        if q.used != len(q.draws):
            raise RuntimeError(f"official: {q.used} noise draws used, {len(q.draws)} prepared")
    finally:
        rec.close()
        del agent.update_critic, agent.update_actor
        agent.use_tb = True
    out["grads"] = rec.grads
    out["params"] = {n: p.detach().clone() for n, p in official_params(agent, method).items()}
    rms = getattr(agent, "rms", None) or getattr(getattr(agent, "pbe", None), "rms", None)
    if rms is not None:
        out["moments"] = (rms.M.clone(), rms.S.clone())
    return out


def run_ours(agent: DDPGAgent, batch: Dict[str, Tensor], noise, seed: int) -> Dict:
    out: Dict = {"rewards": []}
    rec = GradRecorder(dict(agent.nets.named_parameters()), list(agent.optims.values()), every_step=True)
    m = agent.method
    losses, intr = m.losses, m.intrinsic_reward

    def losses_hook(b):
        res = losses(b)
        if res[2] is not None:
            out["rewards"].append(res[2].detach().clone())
        return res

    def intr_hook(b):
        r, metrics = intr(b)
        out["rewards"].append(r.detach().clone())
        return r, metrics
    m.losses, m.intrinsic_reward = losses_hook, intr_hook
    try:
        torch.manual_seed(seed)
        out["metrics"] = {k: v.detach().clone() for k, v in agent.update(batch, noise=noise).items()}
    finally:
        rec.close()
        del m.losses, m.intrinsic_reward
    if agent.cfg.phase != "pretrain":
        out["rewards"] = [batch["reward"]]
    out["grads"] = rec.grads
    out["params"] = {n: p.detach().clone() for n, p in agent.nets.named_parameters()}
    mom = getattr(m, "moments", None)
    if mom is not None:
        out["moments"] = (mom.mean.clone(), mom.var.clone())
    if hasattr(m, "solved_task"):
        out["solved"] = m.solved_task.clone()
    return out


def _group(name: str) -> str:
    parts = name.split(".")
    return ".".join(parts[:3] if parts[0] == "method" else parts[:2])


def tensor_rows(case: str, method: str, kind: str, ours: Dict, off: Dict, names: Sequence[str]) -> List[Row]:
    errs: Dict[str, Tuple[float, str]] = {}
    for n in names:
        a, b = ours.get(n), off.get(official_name(n, method))
        if a is None and b is None:
            continue
        if isinstance(a, list) or isinstance(b, list):
            a, b = a or [], b or []
            if len(a) != len(b):
                e = float("inf")
            else:
                e = max((float("inf") if (x is None) != (y is None) else 0.0 if x is None else P.rel_err(x, y))
                        for x, y in zip(a, b))
        else:
            e = float("inf") if (a is None or b is None) else P.rel_err(a, b)
        key = _group(n)
        if key not in errs or e > errs[key][0]:
            errs[key] = (e, n.split(".")[-1])
    return [Row(case, f"{kind}/{k}", e, w) for k, (e, w) in errs.items()]


def compare_case(offs: Dict[str, object], case: str, s: P.Sizes = P.PAPER, seed: int = 0,
                 our_extra: Sequence[str] = ()) -> List[Row]:
    method, finetune = split(case)
    off = offs[method]
    torch.manual_seed(seed)
    off_agent = build_official(off, method, finetune, s)
    ours = build_ours(method, finetune, s, our_extra)
    copy_official_into_ours(off_agent, ours, method)
    batch = make_batch(method, ours, s, finetune, seed)
    noise = P.make_noise(s, seed + 1)
    off_batches, extra, regress = [official_tuple(batch, method)], {}, []
    if method == "becl" and not finetune:        # three contrastive batches, the critic's last
        firsts = [make_batch(method, ours, s, finetune, seed + 10 + j) for j in range(2)]
        off_batches = [official_tuple(b, method) for b in firsts] + off_batches
        extra = stack(firsts, "before")
    if method == "aps" and finetune:             # the regression's ceil(4096 / B) batches
        n = math.ceil(off_agent.lstsq_batch_size / s.batch)
        parts = [make_batch(method, ours, s, finetune, seed + 20 + j) for j in range(n)]
        regress = [official_tuple(b, method) for b in parts]
        extra = stack(parts, "after")
    off_out = run_official(off, off_agent, method, off_batches, noise, seed + 7, regress)
    our_out = run_ours(ours, {**batch, **extra}, noise, seed + 7)

    om, mm = off_out["metrics"], our_out["metrics"]
    rows = [Row(case, "loss/critic", P.rel_err(mm["critic_loss"], om["critic_loss"])),
            Row(case, "loss/actor", P.rel_err(mm["actor_loss"], om["actor_loss"]))]
    if not finetune:
        for mine, theirs in LOSS_METRICS[method]:
            rows.append(Row(case, f"loss/{mine}", P.rel_err(mm[mine], om[theirs])))
    r_off = off_out["rewards"][-1]
    r_our = our_out["rewards"][-1] if our_out["rewards"] else None
    rows.append(Row(case, "reward/critic[per sample]", float("inf") if r_our is None else P.rel_err(r_our, r_off)))
    if "batch_reward" in om:
        rows.append(Row(case, "reward/batch_mean", P.rel_err(mm["batch_reward"], om["batch_reward"])))
    if "moments" in off_out:
        rows.append(Row(case, "knn_moments/mean", P.rel_err(our_out["moments"][0].float().reshape(-1), off_out["moments"][0].reshape(-1))))
        rows.append(Row(case, "knn_moments/var", P.rel_err(our_out["moments"][1].float().reshape(-1), off_out["moments"][1].reshape(-1))))
    if "solved" in off_out:
        rows.append(Row(case, "regress_meta/task", P.rel_err(our_out["solved"], off_out["solved"])))
    names = [n for n, _ in ours.nets.named_parameters()]
    trained = [n for n in names if not n.startswith("critic_target.")]
    rows += tensor_rows(case, method, "grad", our_out["grads"], off_out["grads"], trained)
    missing = [n for n in trained if (n in our_out["grads"]) != (official_name(n, method) in off_out["grads"])]
    if missing:
        rows.append(Row(case, "grad/recorded", float("inf"), ",".join(missing)))
    rows += tensor_rows(case, method, "param_after_update", our_out["params"], off_out["params"], names)
    return rows


def run(official: str, cases: Sequence[str], s: P.Sizes = P.PAPER, seed: int = 0,
        official_73a970f: Optional[str] = None, our_extra: Sequence[str] = ()) -> List[Row]:
    offs: Dict[str, object] = {}
    head = [m for m in SKILLS if m != "diayn_context" and any(split(c)[0] == m for c in cases)]
    if head:
        ns = load_official(official, [OFFICIAL[m][0] for m in head])
        offs.update({m: ns for m in head})
    if any(split(c)[0] == "diayn_context" for c in cases):
        if official_73a970f is None:
            cases = [c for c in cases if split(c)[0] != "diayn_context"]
            print("diayn_context: skipped (no --official-73a970f)")
        else:
            offs["diayn_context"] = load_official(official_73a970f, ["agent.diayn_context"])
    rows: List[Row] = []
    with P.deterministic_cpu(1):
        for c in cases:
            rows += compare_case(offs, c, s, seed, our_extra)
    return rows


def main(argv=None) -> float:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--official", required=True, help="the DMC_state/ folder of a thu-ml/CEURL checkout (HEAD)")
    p.add_argument("--official-73a970f", default=None, help="DMC_state/ exported at commit 73a970f (DIAYN-Context)")
    p.add_argument("--method", default="all", choices=list(CASES) + list(SKILLS) + ["all"],
                   help="a case (<m> pre-training, <m>_finetune), a method (both cases) or all")
    p.add_argument("--sizes", default="paper", choices=["paper", "small"])
    p.add_argument("--seed", type=int, default=0)
    args = p.parse_args(argv)
    if args.method == "all":
        cases = list(CASES)
    elif args.method in SKILLS:
        cases = [args.method, f"{args.method}_finetune"]
    else:
        cases = [args.method]
    s = P.PAPER if args.sizes == "paper" else P.SMALL
    print(f"official: {Path(args.official).resolve()}  torch {torch.__version__}  {platform.machine()}  fp32 CPU, "
          f"1 thread, deterministic; sizes {s}")
    rows = run(args.official, cases, s, args.seed, args.official_73a970f)
    worst = P.print_table(rows)
    print(f"parity_max_rel_err={worst:.3g}")
    return worst


if __name__ == "__main__":
    main()

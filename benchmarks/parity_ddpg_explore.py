"""Parity of the exploration baselines on the state-based DDPG backbone with the official CEURL DMC_state agents.

    python benchmarks/parity_ddpg_explore.py --official /path/to/CEURL/DMC_state \\
        [--ablations /path/to/CEURL-at-73a970f/DMC_state] [--method icm|...|all] [--sizes paper|small]
        [--updates 2] [--per-tensor]

Methods: icm, rnd, disagreement, proto, lbs (from --official, thu-ml/CEURL HEAD) and lbs_context (from
--ablations, the DMC_state folder of commit 73a970f, where agent/lbs_context.py still exists; the row is
skipped without it), each in pre-training, and `<method>_finetune` (reward_free=false: the extrinsic
reward, no module step; ProtoRL's target predictor still moves).

The procedure is benchmarks/parity_ddpg.py's, on the same helpers (benchmarks/harness/ddpg_parity.py: sizes,
the noise, the comparison, the table; harness/compare.py: the deterministic CPU block); the official agents
are imported and driven by benchmarks/harness/ceurl_state.py (its loader, batch tuple and pinned noise):
1. the official agent is built from its own configs/agent/<name>.yaml (paper sizes: width 1024, batch 1024,
   walker 24-dim states, 6 actions, 5 embodiments, history 10 for lbs_context) and ours from
   dreamer_peac.config with the same sizes; every official parameter is copied into ours through
   `name_map` (fails loudly on a parameter of either side left out or a shape mismatch);
2. `--updates` consecutive updates (default 2, so that the running moments of RND, the Adam state and
   ProtoRL's queue carry over) on one batch, with the same two standard-normal draws per update on both
   sides (target smoothing, then the actor's sample); ProtoRL's candidate draw (Categorical over the
   batch, proto.py:107) is recorded on the official side and handed to ours;
3. compared as rel_err = max|ours - official| / max(max|official|, 1e-12), per update u ([u1], [u2]):
   the losses, the per-sample intrinsic reward, the gradient of every parameter at its optimiser's step
   and every parameter after the update; then the method's running state (RND's moments, ProtoRL's queue).
   Of update 2 and later, the actor's and critic's gradients and parameters are info/ rows, printed and
   not counted (compare_method says why; benchmarks/parity_ddpg.py checks the backbone on one update).
   A row PASSes at rel_err <= 1e-5. The last line is parity_max_rel_err=<max over the counted rows>.
"""
from __future__ import annotations

import argparse
import platform
import types
from pathlib import Path
from dataclasses import replace
from typing import Dict, List, Optional, Sequence, Tuple

import torch

import harness  # noqa: F401  (the repository on sys.path)
from harness import ceurl_state as O
from harness import ddpg_parity as P
from harness.compare import GradRecorder
from dreamer_peac.backbones.ddpg.agent import DDPGAgent

Tensor = torch.Tensor
Row = P.Row
BASE = ("icm", "rnd", "disagreement", "proto", "lbs", "lbs_context")
METHODS = BASE + tuple(f"{m}_finetune" for m in BASE)
ABLATIONS = ("lbs_context",)

# official agent class per method, its modules (attribute names), its optimisers, its reward function
OFFICIAL = {
    "icm": ("icm", "ICMAgent", ("icm",), ("icm_opt",), "compute_intr_reward"),
    "rnd": ("rnd", "RNDAgent", ("rnd",), ("rnd_opt",), "compute_intr_reward"),
    "disagreement": ("disagreement", "DisagreementAgent", ("disagreement",), ("disagreement_opt",),
                     "compute_intr_reward"),
    "proto": ("proto", "ProtoAgent", ("predictor", "predictor_target", "projector", "protos"), ("proto_opt",),
              "compute_intr_reward"),
    "lbs": ("lbs", "LBSAgent", ("lbs", "lbs_pred"), ("lbs_opt", "lbs_pred_opt"), "compute_intr_reward"),
    "lbs_context": ("lbs_context", "LBS_ContextAgent", ("lbs", "lbs_pred", "task_model"),
                    ("lbs_opt", "lbs_pred_opt", "task_opt"), "compute_lbs_reward"),
}
# losses: our metric -> the official metric
LOSSES = {
    "icm": {"icm_loss": "icm_loss"}, "rnd": {"rnd_loss": "rnd_loss"},
    "disagreement": {"disagreement_loss": "disagreement_loss"}, "proto": {"proto_loss": "repr_loss"},
    "lbs": {"lbs_loss": "lbs_loss", "lbs_pred_loss": "lbs_pred_loss"},
    "lbs_context": {"lbs_loss": "lbs_loss", "lbs_pred_loss": "lbs_pred_loss", "context_loss": "task_loss"},
}


def base_of(method: str) -> str:
    return method[:-len("_finetune")] if method.endswith("_finetune") else method


# ---------------------------------------------------------------------------------------------------
# Loading the official baseline modules beside ceurl_state's utils / agent.ddpg
# ---------------------------------------------------------------------------------------------------
def load_agents(path: str, names: Sequence[str]) -> types.SimpleNamespace:
    """ceurl_state.load_official(path) (utils, agent.ddpg, agent.peac) plus agent/<name>.py for each name,
    each under its name (off.icm, off.lbs_context, ...)."""
    return O.load_official(path, ["agent.ddpg", "agent.peac", *(f"agent.{n}" for n in names)])


# ---------------------------------------------------------------------------------------------------
# Both sides
# ---------------------------------------------------------------------------------------------------
def build_official(off, method: str, s: P.Sizes):
    mod_name, klass, *_ = OFFICIAL[base_of(method)]
    # lbs_context: reward_type is a required argument its yaml lacks; only stored (lbs_context.py:102,108)
    after = {"reward_type": None} if base_of(method) == "lbs_context" else {}
    return P.official_agent(off, getattr(getattr(off, mod_name), klass), mod_name, s, not method.endswith("_finetune"),
                            history=base_of(method) == "lbs_context", **after)


def build_ours(method: str, s: P.Sizes, extra: Sequence[str] = ()) -> DDPGAgent:
    return P.our_agent(base_of(method), "finetune" if method.endswith("_finetune") else "pretrain", s, extra)


def official_params(agent, method: str) -> Dict[str, Tensor]:
    return O.named_parameters(agent, OFFICIAL[base_of(method)][2])


def name_map(method: str) -> List[Tuple[str, str]]:
    """Our module -> the official module (parameters below keep their leaf names)."""
    rows = P.name_map("ddpg")
    m = base_of(method)
    if m == "icm":
        rows += [("method.icm.net.0", "icm.forward_net.0"), ("method.icm.net.2", "icm.forward_net.2"),
                 ("method.inverse.net.0", "icm.backward_net.0"), ("method.inverse.net.2", "icm.backward_net.2")]
    elif m == "rnd":     # the official Sequentials start with the (identity) encoder
        rows += [(f"method.{net}.{i}", f"rnd.{net}.{i + 1}") for net in ("predictor", "target") for i in (0, 2, 4)]
    elif m == "disagreement":
        rows += [(f"method.ensemble.models.{k}", f"disagreement.ensemble.{k}") for k in range(5)]
    elif m == "proto":
        rows += [("method.predictor_target", "predictor_target"), ("method.predictor", "predictor"),
                 ("method.projector", "projector.trunk"), ("method.protos", "protos")]
    elif m in ("lbs", "lbs_context"):
        rows += [("method.lbs.prior", "lbs.pri_forward_net"), ("method.lbs.posterior", "lbs.pos_forward_net"),
                 ("method.lbs.decoder", "lbs.reconstruction_net"), ("method.lbs_pred", "lbs_pred.pred_net")]
        if m == "lbs_context":
            rows += [("method.context.gru", "task_model.model"), ("method.context.head", "task_model.context_head.1")]
    return rows


def official_name(ours: str, method: str) -> str:
    return P.rename(ours, name_map(method), method)


def copy_official_into_ours(off_agent, ours: DDPGAgent, method: str) -> None:
    P.copy_params(official_params(off_agent, method), P.our_params(ours), lambda n: official_name(n, method), method)


# ---------------------------------------------------------------------------------------------------
# Driving updates
# ---------------------------------------------------------------------------------------------------
class CategoricalRecorder:
    """Stands in for torch.distributions in the official proto module: Categorical(...).sample() draws as
    usual and records each draw."""

    def __init__(self, real):
        self.real, self.draws = real, []
        rec = self

        class Categorical(real.Categorical):
            def sample(self, *a, **k):
                x = super().sample(*a, **k)
                rec.draws.append(x.clone())
                return x
        self.Categorical = Categorical

    def __getattr__(self, name):
        return getattr(self.real, name)


def run_official(off, agent, method: str, batch: Tuple[Tensor, ...], noises, updates: int) -> List[Dict]:
    """`updates` official updates on `batch` -> one dict per update: 'metrics', 'reward' (per sample, or
    absent), 'grads' (at each optimiser's step), 'params' (after it), 'draws' (ProtoRL's candidates)."""
    base = base_of(method)
    _, _, _, opt_names, reward_fn = OFFICIAL[base]
    outs: List[Dict] = []
    opts = [agent.actor_opt, agent.critic_opt] + [getattr(agent, n) for n in opt_names]
    rec = GradRecorder(official_params(agent, method), opts)
    orig = getattr(agent, reward_fn)

    def reward(*a, **k):
        r = orig(*a, **k)
        outs[-1]["reward"] = r.detach().clone().reshape(-1)
        return r
    setattr(agent, reward_fn, reward)
    mod = getattr(off, OFFICIAL[base][0])
    recorder = CategoricalRecorder(mod.pyd) if base == "proto" else None
    if recorder is not None:
        mod.pyd = recorder
    try:
        for u in range(updates):
            outs.append({"grads": {}})
            rec.grads = outs[-1]["grads"]
            with O.pinned_noise(off, noises[u]) as q:
                outs[-1]["metrics"] = agent.update(iter([batch]), 0)
            if q.used != len(q.draws):
                raise RuntimeError(f"official: {q.used} noise draws used, {len(q.draws)} prepared")
            outs[-1]["params"] = {n: p.detach().clone() for n, p in official_params(agent, method).items()}
            outs[-1]["draws"] = list(recorder.draws) if recorder is not None else []
            if recorder is not None:
                recorder.draws.clear()
    finally:
        rec.close()
        delattr(agent, reward_fn)
        if recorder is not None:
            mod.pyd = recorder.real
    return outs


def run_ours(agent: DDPGAgent, batch: Dict[str, Tensor], noises, draws: Sequence[Sequence[Tensor]]) -> List[Dict]:
    """One of our updates per entry of `noises` (harness.ddpg_parity.run_ours each: metrics, grads at each step,
    params after), recording the intrinsic reward and handing ProtoRL the official candidate draws."""
    m = agent.method
    outs: List[Dict] = []
    pinned: List[Tensor] = []
    orig = m.intrinsic_reward

    def reward(b):
        r, metrics = orig(b)
        rec["reward"] = r.detach().clone().reshape(-1)
        return r, metrics
    m.intrinsic_reward = reward
    if any(draws):
        m.draw_candidates = lambda prob: pinned.pop(0).to(prob.device)
    try:
        for u, eps in enumerate(noises):
            rec: Dict = {}
            pinned[:] = list(draws[u])
            rec.update(P.run_ours(agent, batch, eps))
            if pinned:
                raise RuntimeError(f"update {u + 1}: {len(pinned)} official candidate draws left unused")
            outs.append(rec)
    finally:
        del m.intrinsic_reward
        if "draw_candidates" in vars(m):
            del m.draw_candidates
    return outs


def state_rows(method: str, ours: DDPGAgent, off_agent) -> List[Row]:
    """The method's own running state after the updates."""
    base, m, rows = base_of(method), ours.method, []
    if base == "rnd":
        rms = off_agent.intrinsic_reward_rms
        rows += [Row(method, "state/rnd_moments.mean", P.rel_err(m.err_moments.mean, rms.M.reshape(()))),
                 Row(method, "state/rnd_moments.var", P.rel_err(m.err_moments.var, rms.S.reshape(())))]
    if base == "proto":
        rows += [Row(method, "state/proto_queue", P.rel_err(m.queue, off_agent.queue)),
                 Row(method, "state/proto_queue_ptr", 0.0 if int(m.queue_ptr) == off_agent.queue_ptr else float("inf"))]
    return rows


def update_rows(method: str, u: int, mine: Dict, theirs: Dict, trained: List[str], names: List[str],
                per_tensor: bool, pretrain: bool) -> List[Row]:
    """The rows of update u (1-based): losses, the intrinsic reward, gradients, parameters after it."""
    base, tag = base_of(method), f"[u{u}]"
    om, mm = theirs["metrics"], mine["metrics"]
    rows = [Row(method, f"loss/critic{tag}", P.rel_err(mm["critic_loss"], om["critic_loss"])),
            Row(method, f"loss/actor{tag}", P.rel_err(mm["actor_loss"], om["actor_loss"])),
            Row(method, f"reward/batch_mean{tag}", P.rel_err(mm["batch_reward"], om["batch_reward"]))]
    if pretrain:
        rows += [Row(method, f"loss/{k}{tag}", P.rel_err(mm[k], om[v])) for k, v in LOSSES[base].items()]
        if "reward" in mine and "reward" in theirs:
            rows.append(Row(method, f"reward/intrinsic[per sample]{tag}", P.rel_err(mine["reward"], theirs["reward"])))
        else:
            rows.append(Row(method, f"reward/intrinsic[per sample]{tag}", float("inf"), "not recorded"))
    else:
        stepped = [k for k in LOSSES[base] if k in mm] + ["reward"] * ("reward" in mine or "reward" in theirs)
        rows.append(Row(method, f"finetune/no method step{tag}", float("inf") if stepped else 0.0, ",".join(stepped)))
    rows += _tensor_rows(method, f"grad{tag}", mine["grads"], theirs["grads"], trained, per_tensor)
    missing = [n for n in trained if n not in mine["grads"] or official_name(n, method) not in theirs["grads"]]
    if missing:
        rows.append(Row(method, f"grad/recorded{tag}", float("inf"), ",".join(missing)))
    rows += _tensor_rows(method, f"param_after{tag}", mine["params"], theirs["params"], names, per_tensor)
    return rows


INFO = "info/"     # rows printed for information, not counted (see compare_method)


def compare_method(off, method: str, s: P.Sizes = P.PAPER, seed: int = 0, updates: int = 2,
                   per_tensor: bool = False, our_extra: Sequence[str] = ()) -> List[Row]:
    """Every row of update 1; of the later updates, the losses, the intrinsic reward, the method's own
    gradients and parameters and its running state. The actor's and critic's gradients and parameters
    after a later update are listed as info/ rows and not counted: Adam's second step divides each
    gradient by its own running magnitude, so on the zero-initialised biases it turns the fp32 rounding
    of the first update (e.g. the critic target's Polyak step, a lerp here and tau*a + (1-tau)*b in the
    official) into relative differences of 1e-5 of those biases' small values; parity_ddpg.py checks the
    backbone on one update."""
    torch.manual_seed(seed)
    base, pretrain = base_of(method), not method.endswith("_finetune")
    off_agent = build_official(off, method, s)
    ours = build_ours(method, s, our_extra)
    copy_official_into_ours(off_agent, ours, method)
    batch = P.make_batch("peac" if pretrain else "peac_finetune", s, seed)   # with the history keys
    if base != "lbs_context":
        batch = {k: v for k, v in batch.items() if not k.startswith("his_")}
    noises = [P.make_noise(s, seed + 1 + u) for u in range(updates)]
    before = {n: t.detach().clone() for n, t in official_params(off_agent, method).items()}
    torch.manual_seed(seed + 100)      # the official candidate draws (ProtoRL)
    off_outs = run_official(off, off_agent, method, O.official_batch(batch, history=base == "lbs_context"),
                            noises, updates)
    our_outs = run_ours(ours, batch, noises, [o["draws"] for o in off_outs])

    names = list(P.our_params(ours))
    trained = [n for n, p in P.our_params(ours).items() if p.requires_grad and not n.startswith("critic_target.")
               and (pretrain or not n.startswith("method."))]
    rows: List[Row] = []
    for u, (mine, theirs) in enumerate(zip(our_outs, off_outs), 1):
        part = update_rows(method, u, mine, theirs, trained, names, per_tensor, pretrain)
        if u > 1:
            part = [r if (r.quantity.startswith(("loss/", "reward/", "finetune/")) or ".method." in r.quantity
                          or "/method." in r.quantity) else replace(r, quantity=INFO + r.quantity) for r in part]
        rows += part
    if pretrain:    # every parameter the method's optimisers hold moved (the rows above are not of idle weights)
        held = {id(p) for o in OFFICIAL[base][3] for g in getattr(off_agent, o).param_groups for p in g["params"]
                if p.requires_grad}
        idle = [n for n, t in official_params(off_agent, method).items()
                if id(t) in held and torch.equal(t.detach(), before[n])]
        rows.append(Row(method, "steps/method parameters moved", float("inf") if idle else 0.0, ",".join(idle)))
    return rows + state_rows(method, ours, off_agent)


def _tensor_rows(method, kind, ours, theirs, names, per_tensor) -> List[Row]:
    return P.tensor_rows(method, kind, ours, theirs, names, per_tensor, name_of=official_name)


def run(official: str, methods: Sequence[str], ablations: Optional[str] = None, s: P.Sizes = P.PAPER,
        seed: int = 0, updates: int = 2, per_tensor: bool = False, our_extra: Sequence[str] = ()) -> List[Row]:
    head = [m for m in methods if base_of(m) not in ABLATIONS]
    abl = [m for m in methods if base_of(m) in ABLATIONS]
    rows: List[Row] = []
    sides = []
    if head:
        sides.append((load_agents(official, sorted({OFFICIAL[base_of(m)][0] for m in head})), head))
    if abl:
        if ablations:
            sides.append((load_agents(ablations, sorted({OFFICIAL[base_of(m)][0] for m in abl})), abl))
        else:
            print(f"skipped {abl}: no --ablations folder (CEURL DMC_state at commit 73a970f)")
    with P.deterministic_cpu(1):
        for off, ms in sides:
            for m in ms:
                rows += compare_method(off, m, s, seed, updates, per_tensor, our_extra)
    return rows


def main(argv=None) -> float:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--official", required=True, help="the DMC_state/ folder of a thu-ml/CEURL checkout")
    p.add_argument("--ablations", default="", help="the DMC_state/ folder of CEURL at commit 73a970f (lbs_context)")
    p.add_argument("--method", default="all", choices=list(METHODS) + ["all"])
    p.add_argument("--sizes", default="paper", choices=["paper", "small"])
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--updates", type=int, default=2)
    p.add_argument("--per-tensor", action="store_true")
    args = p.parse_args(argv)
    methods = list(METHODS) if args.method == "all" else [args.method]
    s = P.PAPER if args.sizes == "paper" else P.SMALL
    print(f"official: {Path(args.official).resolve()}  ablations: {args.ablations or '-'}  torch {torch.__version__}  "
          f"{platform.machine()}  fp32 CPU, 1 thread, deterministic; sizes {s}; {args.updates} updates")
    rows = run(args.official, methods, args.ablations or None, s, args.seed, args.updates, args.per_tensor)
    P.print_table(rows)
    worst = max((r.err for r in rows if not r.quantity.startswith(INFO)), default=0.0)
    info = max((r.err for r in rows if r.quantity.startswith(INFO)), default=0.0)
    print(f"info rows (not counted): max {info:.3g}")
    print(f"parity_max_rel_err={worst:.3g}")
    return worst


if __name__ == "__main__":
    main()

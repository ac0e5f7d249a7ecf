"""Parity of the PPO backbone's update with the reference's rsl_rl fork (github:ZiwenZhuang/parkour at 96317ac,
rsl_rl/rsl_rl/algorithms/ppo.py with its modules/actor_critic.py and storage/rollout_storage.py), number by number.

    PARKOUR_DIR=DIR python benchmarks/parity_ppo.py [--size paper|small|tiny] [--schedule fixed|adaptive]
                                                    [--device cpu|cuda] [--per-tensor] [--perturb weight|clip]

DIR is a checkout of the reference, or an export of its rsl_rl/ folder at the commit the notes cite:
    git clone https://github.com/ZiwenZhuang/parkour && git -C parkour archive 96317ac rsl_rl | tar -x -C DIR
(--parkour DIR instead of the variable). Nothing of the fork is copied here and none of its files is edited:
`load_fork` imports the package `rsl_rl` from DIR/rsl_rl as it is (it needs torch and numpy only), within
harness.isolation.official_import; the blob hashes of the three files are printed against those of 96317ac.

One full update on each side (fp32, deterministic algorithms, one CPU thread by default):
1. The fork's ActorCritic(S, S, A, [512, 256, 128] x2, elu, init_noise_std 1.0, mu_activation tanh) and its
   PPO(num_learning_epochs 5, num_mini_batches 4, clip_param 0.2, gamma 0.99, lam 0.95, value_loss_coef 1.0,
   entropy_coef 0.01, learning_rate, max_grad_norm 1.0, use_clipped_value_loss, clip_min_std 0.2, Adam,
   schedule, desired_kl 0.01) - the A1 configs' values with the paper's lr 1e-4 fixed (`--schedule adaptive`:
   the fork's lr 1e-3 and KL rule) - and ours (backbones/ppo: ActorCritic, PPO) from the same PPOConfig. Ours
   loads the fork's state dict strictly (the names are the same), so a parameter without its counterpart stops
   the run.
2. The same rollout, T steps x N envs, drawn from a seeded torch.Generator: obs N(0, 1) (S = 48, the A1's
   proprioception), rewards N(0, 1), dones Bernoulli(0.05) of which a third are time-outs. The fork acts as its
   runner does (under torch.inference_mode: alg.act, then alg.process_env_step(rewards, dones,
   {"time_outs": ...}), T times, then alg.compute_returns(obs_T)); its sampled actions are the actions on our
   side too (ours evaluates its own V, log-prob, mean and std on them), then ours runs compute_returns.
3. The mini-batch order: the fork draws `torch.randperm(T*N, device=...)` from the global RNG; the harness
   seeds it with the permutation seed and records that permutation (re-seeding, so the fork draws it again),
   and passes it to ours. On CPU it also checks that our own torch.Generator, seeded alike, draws that same
   permutation (`perm` row).
4. Both run one update (5 epochs x 4 mini-batches). The fork's per-mini-batch losses are read by wrapping its
   alg.compute_losses (an observer: the wrapped method runs unchanged and its outputs are returned as they are)
   and its learning rate after each call; ours records them through update(trace=...).
5. Compared: the rollout (V, log-prob, mean, std at acting), the GAE returns and normalised advantages, every
   mini-batch's surrogate / value / entropy loss (and the KL and lr of the adaptive rule), the update's mean
   losses, every parameter after the update (the std after its clamp) and every Adam moment. Each quantity:
   max_abs = max|ours - fork|, max_rel = max_abs / max(max|fork|, 1e-12); a row PASSes at max_rel <= 1e-5.
   The last line is `parity_max_rel_err=<max over the rows>`.

`--perturb` makes one deliberate change on our side, to show the check can fail: `weight` swaps two rows of our
actor's first weight after the sync (a moved weight); `clip` runs ours with clip 0.1 in place of 0.2.
"""
from __future__ import annotations

import argparse
import contextlib
import hashlib
import io
import os
import sys
import time
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Dict, List, Optional

import torch

REPO = Path(__file__).resolve().parent.parent
for _p in (REPO, REPO / "benchmarks"):
    if str(_p) not in sys.path:
        sys.path.insert(0, str(_p))

from harness.isolation import official_import  # noqa: E402
from dreamer_peac.backbones.ppo.algorithm import PPO  # noqa: E402
from dreamer_peac.backbones.ppo.config import PPOConfig  # noqa: E402
from dreamer_peac.backbones.ppo.nets import ActorCritic  # noqa: E402

TOL = 1e-5
FORK_FILES = {  # git blob ids at 96317ac (git ls-tree 96317ac <path>)
    "rsl_rl/algorithms/ppo.py": "9a70094ec2d886cd1b3f2dd1c8021675c8568628",
    "rsl_rl/modules/actor_critic.py": "ef75815ce7125640e9c72bebec68a3603a20a9ae",
    "rsl_rl/storage/rollout_storage.py": "b6e23fd1864c28e8cc13d608672a53246a5c24d6",
}


@dataclass
class Size:
    num_envs: int
    steps: int
    obs_dim: int
    act_dim: int
    hidden: tuple


SIZES = {
    "paper": Size(4096, 24, 48, 12, (512, 256, 128)),   # the table's 4096 x 24, the fork's widths
    "small": Size(256, 24, 48, 12, (512, 256, 128)),
    "tiny": Size(16, 8, 10, 4, (32, 32)),                # tests
}


# ---------------------------------------------------------------------------------------------- the fork
def fork_root(path: str) -> Path:
    """DIR/rsl_rl (the folder holding the package rsl_rl) of a checkout or export at DIR."""
    p = Path(path).expanduser().resolve()
    for root in (p / "rsl_rl", p):
        if (root / "rsl_rl" / "algorithms" / "ppo.py").is_file():
            return root
    raise FileNotFoundError(f"no rsl_rl/rsl_rl/algorithms/ppo.py under {p} (PARKOUR_DIR must be a checkout of "
                            f"github:ZiwenZhuang/parkour or an export of its rsl_rl/ folder)")


def git_blob(path: Path) -> str:
    data = path.read_bytes()
    return hashlib.sha1(b"blob %d\0" % len(data) + data).hexdigest()


def load_fork(path: str):
    """The fork's modules, imported unmodified: (ppo module, ActorCritic, {file: matches 96317ac}). The import
    runs in harness.isolation.official_import, so sys.path and sys.modules are as before afterwards (an
    installed `rsl_rl`, such as rsl-rl-lib's, is put aside meanwhile and comes back)."""
    root = fork_root(path)
    with official_import(root, top=("rsl_rl",)) as clone:
        fork_ppo = clone.load("rsl_rl.algorithms.ppo")
        fork_ac = clone.load("rsl_rl.modules.actor_critic")
    same = {name: git_blob(root / name) == blob for name, blob in FORK_FILES.items()}
    return fork_ppo, fork_ac.ActorCritic, same


# ---------------------------------------------------------------------------------------------- rows
@dataclass
class Row:
    quantity: str
    max_abs: float
    max_rel: float
    note: str = ""

    @property
    def ok(self) -> bool:
        return self.max_rel <= TOL


def compare(name: str, ours, fork, note: str = "") -> Row:
    a, b = (x.detach().double().cpu().reshape(-1) if torch.is_tensor(x)
            else torch.tensor(x, dtype=torch.float64).reshape(-1) for x in (ours, fork))
    if a.shape != b.shape:
        return Row(name, float("inf"), float("inf"), f"shape {tuple(a.shape)} vs {tuple(b.shape)}")
    if not (torch.isfinite(a).all() and torch.isfinite(b).all()):
        return Row(name, float("inf"), float("inf"), "non-finite")
    diff = (a - b).abs().max().item() if a.numel() else 0.0
    scale = max(b.abs().max().item() if b.numel() else 0.0, 1e-12)
    return Row(name, diff, diff / scale, note)


def group(rows: List[Row]) -> List[Row]:
    """One row per prefix before the last '/', with the worst member named."""
    out: Dict[str, Row] = {}
    for r in rows:
        key = r.quantity.rsplit("/", 1)[0] if "/" in r.quantity else r.quantity
        cur = out.get(key)
        if cur is None or r.max_rel > cur.max_rel:
            worst = r.quantity.rsplit("/", 1)[-1]
            out[key] = Row(key, r.max_abs, r.max_rel, f"worst {worst}" + (f"; {r.note}" if r.note else ""))
    return list(out.values())


def table(rows: List[Row]) -> str:
    lines = [f"{'quantity':<44} {'max_abs':>11} {'max_rel':>11}  ok    note"]
    for r in rows:
        lines.append(f"{r.quantity:<44} {r.max_abs:>11.3e} {r.max_rel:>11.3e}  {'PASS' if r.ok else 'FAIL'}  {r.note}")
    return "\n".join(lines)


# ---------------------------------------------------------------------------------------------- the run
@contextlib.contextmanager
def deterministic(threads: int = 1):
    old_threads, old_det = torch.get_num_threads(), torch.are_deterministic_algorithms_enabled()
    torch.set_num_threads(threads)
    torch.use_deterministic_algorithms(True, warn_only=True)
    try:
        yield
    finally:
        torch.set_num_threads(old_threads)
        torch.use_deterministic_algorithms(old_det)


def make_cfg(size: Size, schedule: str) -> PPOConfig:
    lr = 1e-3 if schedule == "adaptive" else 1e-4
    return PPOConfig(num_envs=size.num_envs, steps_per_env=size.steps, actor_hidden=list(size.hidden),
                     critic_hidden=list(size.hidden), lr=lr, schedule=schedule)


def make_rollout(size: Size, seed: int, device):
    g = torch.Generator().manual_seed(seed)
    T, N, S = size.steps, size.num_envs, size.obs_dim
    obs = torch.randn(T + 1, N, S, generator=g)
    rewards = torch.randn(T, N, generator=g)
    dones = torch.rand(T, N, generator=g) < 0.05
    time_outs = dones & (torch.rand(T, N, generator=g) < 1.0 / 3.0)
    return {k: v.to(device) for k, v in dict(obs=obs, rewards=rewards, dones=dones, time_outs=time_outs).items()}


def run(ns, size: Size, schedule: str = "fixed", device: str = "cpu", seed: int = 0, perturb: Optional[str] = None,
        timings: Optional[dict] = None) -> List[Row]:
    """One update on each side; the rows (ungrouped)."""
    fork_ppo, ForkActorCritic, _ = ns
    dev = torch.device(device)
    cfg = make_cfg(size, schedule)
    S, A = size.obs_dim, size.act_dim

    torch.manual_seed(seed)
    with contextlib.redirect_stdout(io.StringIO()):   # the fork prints its MLPs
        fork_ac = ForkActorCritic(S, S, A, actor_hidden_dims=list(size.hidden), critic_hidden_dims=list(size.hidden),
                                  activation="elu", init_noise_std=cfg.init_std, mu_activation="tanh")
    fork = fork_ppo.PPO(fork_ac, num_learning_epochs=cfg.epochs, num_mini_batches=cfg.mini_batches,
                        clip_param=cfg.clip, gamma=cfg.gamma, lam=cfg.lam, value_loss_coef=cfg.value_coef,
                        entropy_coef=cfg.entropy_coef, learning_rate=cfg.lr, max_grad_norm=cfg.max_grad_norm,
                        use_clipped_value_loss=cfg.clipped_value_loss, clip_min_std=cfg.min_std,
                        optimizer_class_name="Adam", schedule=schedule, desired_kl=cfg.desired_kl, device=device)
    fork.init_storage(size.num_envs, size.steps, [S], [None], [A])

    ours_cfg = replace(cfg, clip=0.1) if perturb == "clip" else cfg
    ours_ac = ActorCritic.from_config(ours_cfg, S, A)
    ours_ac.load_state_dict(fork_ac.state_dict(), strict=True)
    if perturb == "weight":
        with torch.no_grad():
            w = ours_ac.actor[0].weight
            w[[0, 1]] = w[[1, 0]].clone()
    elif perturb not in (None, "clip"):
        raise ValueError(f"unknown perturbation {perturb!r}")
    ours = PPO(ours_ac, ours_cfg, device=device, seed=seed)

    ro = make_rollout(size, seed + 1, dev)
    rows: List[Row] = []
    t0 = time.perf_counter()
    # the fork, as its runner (on_policy_runner.py:107-129)
    torch.manual_seed(seed + 2)
    acted = []
    with torch.inference_mode():
        for t in range(size.steps):
            obs = ro["obs"][t]
            fork.act(obs, obs)
            tr = fork.transition
            acted.append({k: getattr(tr, k).clone() for k in ("actions", "values", "actions_log_prob",
                                                               "action_mean", "action_sigma")})
            fork.process_env_step(ro["rewards"][t], ro["dones"][t], {"time_outs": ro["time_outs"][t]})
        fork.compute_returns(ro["obs"][size.steps])
    # ours, on the fork's actions
    for t in range(size.steps):
        obs, a = ro["obs"][t], acted[t]["actions"].clone()
        with torch.no_grad():
            dist = ours_ac.distribution(obs)
            out = {"action": a, "value": ours_ac.value(obs), "log_prob": dist.log_prob(a).sum(-1),
                   "mu": dist.mean, "sigma": dist.stddev}
        ours.record(obs, out, ro["rewards"][t], ro["dones"][t], time_outs=ro["time_outs"][t])
        for name, key, fk in (("value", "values", "value"), ("log_prob", "actions_log_prob", "log_prob"),
                              ("mu", "action_mean", "mu"), ("sigma", "action_sigma", "sigma")):
            rows.append(compare(f"rollout/{name}/t{t}", out[fk], acted[t][key]))
    ours.compute_returns(ro["obs"][size.steps])
    st, fs = ours.storage, fork.storage
    rows.append(compare("gae/returns", st.returns, fs.returns.squeeze(-1)))
    rows.append(compare("gae/advantages", st.advantages, fs.advantages.squeeze(-1)))
    t1 = time.perf_counter()

    # the mini-batch order: the fork's own draw, recorded
    n = size.steps * size.num_envs
    torch.manual_seed(seed + 3)
    perm = torch.randperm(n, requires_grad=False, device=dev)
    if dev.type == "cpu":
        ours.perm_generator.manual_seed(seed + 3)
        rows.append(compare("perm/generator vs fork randperm", ours.permutation().float(), perm.float(),
                            "our torch.Generator, seeded alike"))
    fork_trace: List[dict] = []
    orig = fork.compute_losses

    def observed(minibatch):
        losses, inter_vars, stats = orig(minibatch)
        rec = {k: v.detach().clone() for k, v in losses.items()}
        rec["lr"] = fork.learning_rate
        if "kl" in inter_vars:
            rec["kl"] = inter_vars["kl"].detach().mean()
        fork_trace.append(rec)
        return losses, inter_vars, stats

    fork.compute_losses = observed
    torch.manual_seed(seed + 3)
    t2 = time.perf_counter()
    fork_means, _ = fork.update(0)
    t3 = time.perf_counter()
    ours_trace: List[dict] = []
    ours_means = ours.update(perm=perm.cpu(), trace=ours_trace)
    t4 = time.perf_counter()
    if timings is not None:
        timings.update(rollout_and_gae_s=t1 - t0, fork_update_s=t3 - t2, ours_update_s=t4 - t3,
                       clip_fraction_max=max(float(o["clip_fraction"]) for o in ours_trace),
                       lr_after=ours.learning_rate)

    if len(fork_trace) != len(ours_trace):
        rows.append(Row("loss/mini-batches", float("inf"), float("inf"),
                        f"{len(ours_trace)} ours vs {len(fork_trace)} fork"))
    for i, (o, f) in enumerate(zip(ours_trace, fork_trace)):
        for term in ("surrogate_loss", "value_loss", "entropy"):
            rows.append(compare(f"loss/{term}/mb{i}", o[term], f[term]))
        rows.append(compare(f"lr/step lr/mb{i}", o["lr"], f["lr"]))
        if "kl" in f:
            rows.append(compare(f"kl/mean kl/mb{i}", o["kl"], f["kl"]))
    for term in ("surrogate_loss", "value_loss", "entropy", "total_loss"):
        rows.append(compare(f"mean loss/{term}", ours_means[term], fork_means[term]))
    fork_params = dict(fork_ac.named_parameters())
    for name, p in ours_ac.named_parameters():
        rows.append(compare(f"param/{name}", p, fork_params[name]))
    fork_state = {id(p): fork.optimizer.state[p] for p in fork_ac.parameters()}
    ours_state = ours.optimizer.state
    for (name, p), fp in zip(ours_ac.named_parameters(), fork_ac.parameters()):
        for k in ("exp_avg", "exp_avg_sq"):
            rows.append(compare(f"adam {k}/{name}", ours_state[p][k], fork_state[id(fp)][k]))
    rows.append(compare("lr after update", ours.learning_rate, fork.learning_rate))
    return rows


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--parkour", default=os.environ.get("PARKOUR_DIR", ""), help="the fork's checkout (PARKOUR_DIR)")
    ap.add_argument("--size", choices=sorted(SIZES), default="paper")
    ap.add_argument("--schedule", choices=("fixed", "adaptive", "both"), default="both")
    ap.add_argument("--device", choices=("cpu", "cuda"), default="cpu")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--perturb", choices=("weight", "clip"), default=None)
    ap.add_argument("--per-tensor", action="store_true")
    args = ap.parse_args(argv)
    if not args.parkour:
        print("set PARKOUR_DIR (or --parkour) to a checkout of github:ZiwenZhuang/parkour or an export of its rsl_rl/",
              file=sys.stderr)
        return 2
    if args.device == "cuda" and not torch.cuda.is_available():
        print("--device cuda: no CUDA device", file=sys.stderr)
        return 2
    ns = load_fork(args.parkour)
    size = SIZES[args.size]
    print(f"fork: {fork_root(args.parkour)}; files as at 96317ac: "
          + ", ".join(f"{k.split('/')[-1]} {'yes' if v else 'NO'}" for k, v in ns[2].items()))
    print(f"size {args.size}: {size.num_envs} envs x {size.steps} steps, obs {size.obs_dim}, actions {size.act_dim}, "
          f"widths {list(size.hidden)}; device {args.device}; torch {torch.__version__}"
          + (f"; perturbation: {args.perturb}" if args.perturb else ""))
    schedules = ("fixed", "adaptive") if args.schedule == "both" else (args.schedule,)
    worst = 0.0
    for schedule in schedules:
        timings: dict = {}
        with deterministic(args.threads):
            rows = run(ns, size, schedule, args.device, args.seed, args.perturb, timings)
        shown = rows if args.per_tensor else group(rows)
        print(f"\n== schedule {schedule} (lr {1e-3 if schedule == 'adaptive' else 1e-4:g}); "
              + ", ".join(f"{k} {v:.3g}" for k, v in timings.items()))
        print(table(shown))
        worst = max(worst, max(r.max_rel for r in rows))
        failed = [r.quantity for r in rows if not r.ok]
        print(f"{len(rows)} quantities, {len(failed)} above {TOL:g}" + (f": {failed[:6]}" if failed else ""))
    print(f"parity_max_rel_err={worst:.3e}")
    return 0 if worst <= TOL else 1


if __name__ == "__main__":
    sys.exit(main())

"""Parity of the DrQ backbone with RL-ViGen (github:gemcollector/RL-ViGen, algos/drq.py), number by number.

    python benchmarks/parity_drq.py --official DIR [--size small|paper] [--updates 3] [--per-tensor]
    python benchmarks/parity_drq.py --official DIR --smoke          # width 32, batch 4, one update

DIR is an RL-ViGen checkout, or an export of the two files the harness reads:
    git clone https://github.com/gemcollector/RL-ViGen && git -C RL-ViGen archive HEAD algos utils.py | tar -x -C DIR
Nothing of RL-ViGen is copied here and none of its files is edited: `load_rlvigen` (benchmarks/harness/rlvigen.py,
beside the sizes, both agents' constructors and the batch, which update_throughput_drq.py shares too) imports
`DIR/utils.py` (as the top-level name `utils`, which algos/drq.py imports) and `DIR/algos/drq.py` (by file, so
algos/__init__.py and its torchvision models are not imported). Modules they import but this check never calls stand
in as placeholders when they are not installed: `hydra` (drq.py:5, unused there; train.py builds the agent with
hydra.utils.instantiate, done here by hand), `torchvision` / `torchvision.transforms` / `torchvision.datasets`
(utils.py:159-160, the Places365 overlay of other algorithms) and `omegaconf` (utils.py:13, unused by drq.py).
The names are in sys.modules only while the files import; earlier entries are restored.

For `--updates` consecutive updates, fp32 on CPU, one thread, deterministic algorithms:
1. RL-ViGen's DrQAgent is built with the constructor arguments of cfgs/drq_config.yaml:39-55 (lr 1e-4,
   feature_dim 50, critic_target_tau 0.01, update_every_steps 2, num_expl_steps 2000, init_temperature 0.1,
   log_std_bounds [-10, 2], hidden_depth 2; stddev_schedule 'linear(1.0,0.1,100000)' and stddev_clip 0.3,
   both unused by drq.py) for obs (9, 84, 84) and 7 actions, and ours (backbone=drq, phase=train) with the same
   width. Every RL-ViGen parameter is copied into ours through NAME_MAP (encoder.convnet, actor.trunk,
   critic.trunk / Q1 / Q2 -> q1 / q2, critic_target, log_alpha -> alpha.log_alpha); a parameter of either side
   left without a counterpart, or a shape that differs, stops the run.
2. Each update gets a fresh batch (uint8 frames, 3 stacked; the replay tuple obs, action, reward (B,1),
   discount (B,1), next_obs for RL-ViGen, replay_buffer.py's order) and fresh noise, the same on both sides:
   - the two random shifts: RL-ViGen's RandomShiftsAug draws them with `torch.randint(0, 9, (n,1,1,2))`
     (drq.py:34-38) and applies them through grid_sample; for the call the `torch` that drq.py sees is a
     stand-in that hands out the given integer (dx, dy) in draw order (obs, then next_obs, drq.py:343-344) and
     forwards everything else to torch, so their own grid_sample runs on our shifts. The augmented images
     themselves are compared too (`aug/` rows: their grid_sample output, recorded by a forward hook, against
     our random_shift), since bilinear sampling at integer offsets reads the same pixels only up to the
     rounding of the grid coordinates;
   - the three standard normals of the policy samples: Normal.rsample draws through the name
     `torch.distributions.normal._standard_normal`, replaced for the call by a queue in draw order: the target
     on un-augmented next_obs, the target on augmented next_obs (drq.py:256-269), the actor (:305).
3. Both run their own full update (RL-ViGen: `update(iter([batch]), step)` with step = 2k, so that
   `step % update_every_steps == 0`; ours: `update(batch, noise=...)`): real Adam steps, the Polyak target.
   A step pre-hook on every optimiser records each parameter's gradient at its step. The losses come from
   the metrics: RL-ViGen's with use_tb on (it only adds .item() reads), which needs one stand-in: use_tb
   makes update_actor call `dist.entropy()` on a TransformedDistribution (drq.py:326), which raises
   NotImplementedError (facts sheet quirk 7), so for the call SquashedNormal.entropy returns the base
   normal's entropy; it runs after the optimiser steps, and `actor_ent` is not compared.
4. Each quantity is compared as max_abs = max|ours - official| and
   max_rel = max_abs / max(max|official|, 1e-12), rows grouped by module (the worst tensor is named;
   --per-tensor prints every tensor). A row PASSes at max_rel <= 1e-5.

Sections (run_section): `stepwise` holds the counted rows. Before each update ours is re-synced to RL-ViGen's
parameters and Adam states (exp_avg, exp_avg_sq, step), so every update starts from one state and the
optimiser state of updates 2, 3 is the one both sides built; RL-ViGen's log_alpha is made float32 and its
grid_sample output is rounded to integers before its encoder reads it (the pixel values are integers, so
this is exactly "the same pixels"; the unrounded output is printed as an `aug/... grid_sample` info row).
`replay/` rows: RL-ViGen's own Adams (copies with their settings and state) stepped with OUR gradients and its
own soft_update_params on our critic, against our parameters after the update. A `param/` row above 1e-5
is marked [A] (not counted) when the gradients all pass and its replay row passes: the gap is then Adam's
first-step normalisation lr g / (|g| + eps), which magnifies the gradients' last-bit rounding on entries
with |g| near eps. The information sections change one thing each: `free-running` (no re-sync; the gaps
compound), `float64-alpha` (RL-ViGen's float64 log_alpha as shipped), `raw-grid_sample` (its encoder reads
the unrounded grid_sample output); `unit` isolates the one fp32 difference of the actor's gradient (the
tanh-normal log-prob's terms are summed in another order: 0 - log|det J| + log N there, log N - log|det J|
here), in fp32 and fp64. The last line is `parity_max_rel_err=<max over the counted rows>`.

log_alpha: RL-ViGen's is a float64 0-dim tensor (torch.tensor(np.log(0.1)), drq.py:211; quirk 17) with a float64
Adam; ours is float32 (the copy rounds theirs, a relative change below 3e-8). Where alpha meets float32 tensors
type promotion (a 0-dim tensor does not raise a dimensioned tensor's dtype) makes every product float32, so the
float64 shows only as alpha = float32(exp(log_alpha)) computed in float64 there and in float32 here, one unit
in the last place apart at most, and as log_alpha's float64 Adam step. That one-ulp alpha enters the critic
target (alpha log pi) and the actor loss, and from there every gradient; the `float64-alpha` section prints
its size, the `stepwise` section runs RL-ViGen with a float32 log_alpha (float32_temperature).
"""
from __future__ import annotations

import argparse
import contextlib
import copy
import sys
import types
from dataclasses import dataclass
from typing import Dict, List, Optional, Sequence, Tuple

import torch

import harness  # noqa: F401  (the repository on sys.path)
from harness.compare import DrawQueue, GradRecorder, copy_params, deterministic_cpu
from harness.machine import cpu_name, our_commit
from harness.rlvigen import (ACT, PAD, PLACEHOLDERS, SIZE, SIZES, STACK, Sizes, build_official,  # noqa: F401
                             build_ours, load_rlvigen, make_batch, official_batch)
from dreamer_peac.backbones.drq.nets import random_shift

Tensor = torch.Tensor
TOL = 1e-5


@dataclass
class Row:
    section: str
    update: int
    quantity: str
    abs_err: float
    rel_err: float
    worst: str = ""
    note: str = ""            # set: an info row (printed, not counted), with the reason

    @property
    def ok(self) -> bool:
        return self.rel_err <= TOL

    @property
    def counted(self) -> bool:
        return not self.note


# ---------------------------------------------------------------------------------------------------
# Building both sides
# ---------------------------------------------------------------------------------------------------
def float32_temperature(agent) -> None:
    """RL-ViGen's float64 log_alpha (drq.py:211) -> a float32 leaf of the same value, with a fresh Adam of the
    same lr (drq.py:221; called before any step, so no optimiser state is lost)."""
    if agent.log_alpha_optimizer.state:
        raise RuntimeError("float32_temperature must run before the first update")
    lr = agent.log_alpha_optimizer.param_groups[0]["lr"]
    agent.log_alpha = agent.log_alpha.detach().float().requires_grad_(True)
    agent.log_alpha_optimizer = torch.optim.Adam([agent.log_alpha], lr=lr)


# NAME_MAP: our prefix -> RL-ViGen's (the rest of a parameter's name is the same on both sides)
NAME_MAP = [("encoder.convnet.", "encoder.convnet."),      # 4 x Conv2d(3x3), strides 2,1,1,1 (drq.py:55-59)
            ("actor.trunk.", "actor.trunk."),              # mlp Linear-ReLU-Linear-ReLU-Linear (drq.py:135)
            ("critic.trunk.", "critic.trunk."),            # Linear(39200 -> 50), LayerNorm, Tanh (:163-164)
            ("critic.q1.", "critic.Q1."), ("critic.q2.", "critic.Q2."),               # :166-174
            ("critic_target.trunk.", "critic_target.trunk."),
            ("critic_target.q1.", "critic_target.Q1."), ("critic_target.q2.", "critic_target.Q2."),
            ("alpha.log_alpha", "log_alpha")]              # float64 there (drq.py:211)


def official_name(ours: str) -> str:
    for mine, theirs in NAME_MAP:
        if ours.startswith(mine):
            return theirs + ours[len(mine):]
    raise KeyError(f"our parameter {ours} has no entry in NAME_MAP")


def official_params(agent) -> Dict[str, Tensor]:
    out = {f"{m}.{n}": p for m in ("encoder", "actor", "critic", "critic_target")
           for n, p in getattr(agent, m).named_parameters()}
    out["log_alpha"] = agent.log_alpha
    return out


def official_optimisers(agent) -> Dict[str, torch.optim.Optimizer]:
    return {"encoder": agent.encoder_opt, "actor": agent.actor_opt, "critic": agent.critic_opt,
            "log_alpha": agent.log_alpha_optimizer}


def our_params(agent) -> Dict[str, Tensor]:
    return dict(agent.nets.named_parameters())


def copy_official_into_ours(off_agent, ours) -> None:
    copy_params(official_params(off_agent), our_params(ours), official_name, "RL-ViGen")


# ---------------------------------------------------------------------------------------------------
# Batches and noise
# ---------------------------------------------------------------------------------------------------
def make_noise(s: Sizes, seed: int = 1) -> Dict[str, Tensor]:
    """draw_noise's dict, from a seeded generator; the first four shifts of each view are the corners
    (0,0), (8,8), (0,8), (8,0) so the replicate padding on every side is exercised."""
    g = torch.Generator().manual_seed(seed)
    B, hi = s.batch, 2 * PAD

    def shifts():
        x = torch.randint(0, hi + 1, (B, 2), generator=g)
        corners = torch.tensor([[0, 0], [hi, hi], [0, hi], [hi, 0]])[:B]
        x[:len(corners)] = corners
        return x
    return dict(shift_obs=shifts(), shift_next=shifts(), eps_next=torch.randn(B, ACT, generator=g),
                eps_next_aug=torch.randn(B, ACT, generator=g), eps_actor=torch.randn(B, ACT, generator=g))


class TorchWithShifts(types.ModuleType):
    """What drq.py sees as `torch` for one update: torch itself, except that `randint` (called only by
    RandomShiftsAug.forward, drq.py:34-38) returns the prepared shifts (B,2) = (dx, dy) as (B,1,1,2)."""

    def __init__(self, queue: DrawQueue):
        super().__init__("torch")
        self._queue = queue

    def __getattr__(self, name):
        return getattr(torch, name)

    def randint(self, low, high, size, device=None, dtype=None, **kw):
        if (low, high) != (0, 2 * PAD + 1) or len(size) != 4 or tuple(size[1:]) != (1, 1, 2):
            raise RuntimeError(f"unexpected torch.randint({low}, {high}, {size}) in drq.py")
        shifts = self._queue.next((size[0], 2))
        return shifts.reshape(size).to(device=device, dtype=dtype).clone()   # scaled in place (drq.py:39)


def _base_entropy(self):
    return self.base_dist.entropy()


@contextlib.contextmanager
def pinned(ns, noise: Optional[Dict[str, Tensor]]):
    """Within the block RL-ViGen's update uses `noise` (None: torch's RNG); yields the two queues."""
    import torch.distributions.normal as normal_mod
    had_entropy = "entropy" in vars(ns.drq.SquashedNormal)
    if not had_entropy:
        ns.drq.SquashedNormal.entropy = _base_entropy      # use_tb's actor_ent only (drq.py:326)
    if noise is None:
        try:
            yield None
        finally:
            if not had_entropy:
                del ns.drq.SquashedNormal.entropy
        return
    shifts = DrawQueue("RL-ViGen", "shift", [noise["shift_obs"], noise["shift_next"]])
    eps = DrawQueue("RL-ViGen", "normal", [noise["eps_next"], noise["eps_next_aug"], noise["eps_actor"]])
    saved_torch, saved_normal = ns.drq.torch, normal_mod._standard_normal
    ns.drq.torch = TorchWithShifts(shifts)
    normal_mod._standard_normal = lambda shape, dtype=None, device=None: \
        eps.next(shape).to(dtype=dtype, device=device).clone()
    try:
        yield shifts, eps
        shifts.check_done()
        eps.check_done()
    finally:
        ns.drq.torch, normal_mod._standard_normal = saved_torch, saved_normal
        if not had_entropy:
            del ns.drq.SquashedNormal.entropy


# ---------------------------------------------------------------------------------------------------
# Running both sides, recording gradients
# ---------------------------------------------------------------------------------------------------
def run_official(ns, agent, batch: Dict[str, Tensor], noise: Dict[str, Tensor], step: int,
                 rounded: bool = True) -> Dict:
    """One RL-ViGen update with the noise pinned. `rounded`: its augmented images are rounded to integers
    before its encoder reads them (the raw grid_sample output is recorded either way)."""
    out: Dict = {"grads": {}, "aug": []}
    rec = GradRecorder(official_params(agent), list(official_optimisers(agent).values()), grads=out["grads"])

    def aug_hook(module, inputs, output):
        out["aug"].append(output.detach().clone())
        return output.round() if rounded else output
    handle = agent.aug.register_forward_hook(aug_hook)
    try:
        with pinned(ns, noise):
            out["metrics"] = agent.update(iter([official_batch(batch)]), step)
    finally:
        rec.close()
        handle.remove()
    out["params"] = {n: p.detach().clone() for n, p in official_params(agent).items()}
    return out


def run_ours(agent, batch: Dict[str, Tensor], noise: Dict[str, Tensor]) -> Dict:
    out: Dict = {"grads": {}}
    with GradRecorder(our_params(agent), list(agent.optims.values()), grads=out["grads"]):
        out["metrics"] = {k: v.detach().clone() for k, v in agent.update(batch, noise=noise).items()}
    out["params"] = {n: p.detach().clone() for n, p in our_params(agent).items()}
    out["aug"] = [random_shift(batch[k].float(), PAD, noise[n])
                  for k, n in (("obs", "shift_obs"), ("next_obs", "shift_next"))]
    return out


# our optimiser -> RL-ViGen's (drq.py:217-221)
OPTIM_MAP = {"encoder": "encoder", "actor": "actor", "critic": "critic", "alpha": "log_alpha"}


def sync_ours(off_agent, ours) -> None:
    """Ours <- RL-ViGen's state: every parameter and every Adam state (exp_avg, exp_avg_sq, step)."""
    copy_official_into_ours(off_agent, ours)
    theirs = official_params(off_agent)
    their_opts = official_optimisers(off_agent)
    for key, opt in ours.optims.items():
        topt = their_opts[OPTIM_MAP[key]]
        names = {id(p): n for n, p in our_params(ours).items()}
        for group in opt.param_groups:
            for p in group["params"]:
                st = topt.state.get(theirs[official_name(names[id(p)])])
                if st:
                    opt.state[p] = {k: (v.detach().clone() if k == "step" else v.detach().to(p.dtype).clone())
                                    for k, v in st.items()}
                else:
                    opt.state.pop(p, None)


class Replay:
    """RL-ViGen's optimisers and soft update applied to OUR gradients, from RL-ViGen's state before the update:
    a copy of each of its Adams (its settings and state, loaded through its state_dict) over clones of its
    parameters, stepped with the gradients our update recorded; its `utils.soft_update_params(critic,
    critic_target, critic_target_tau)` (utils.py:42-45) blending our updated critic into a copy of its target.
    Matching our parameters after the update, it shows the optimiser steps, their settings and the Polyak
    blend are the same and the parameter gap is the gradients' rounding as Adam scales it."""

    def __init__(self, ns, agent):
        self.ns, self.tau = ns, agent.critic_target_tau
        params = official_params(agent)
        self.clones = {n: p.detach().clone().requires_grad_(True) for n, p in params.items()}
        by_id = {id(p): n for n, p in params.items()}
        self.opts = []
        for opt in official_optimisers(agent).values():
            groups = [dict({k: v for k, v in g.items() if k != "params"},
                           params=[self.clones[by_id[id(p)]] for p in g["params"]]) for g in opt.param_groups]
            new = type(opt)(groups)
            new.load_state_dict(copy.deepcopy(opt.state_dict()))   # load_state_dict keeps the tensors
            self.opts.append(new)
        self.critic = copy.deepcopy(agent.critic)
        self.target = copy.deepcopy(agent.critic_target)

    def apply(self, our_grads: Dict[str, Optional[Tensor]], our_after: Dict[str, Tensor]) -> Dict[str, Tensor]:
        """-> {our parameter name: RL-ViGen's step of it with our gradient}."""
        for n, g in our_grads.items():
            c = self.clones[official_name(n)]
            c.grad = None if g is None else g.to(c.dtype).clone()
        with torch.no_grad():
            for opt in self.opts:
                opt.step()
            for n, p in self.critic.named_parameters():
                p.copy_(our_after[f"critic.{n.replace('Q1', 'q1').replace('Q2', 'q2')}"])
        self.ns.utils.soft_update_params(self.critic, self.target, self.tau)
        out = {}
        for n in our_after:
            if n.startswith("critic_target."):
                out[n] = dict(self.target.named_parameters())[official_name(n)[len("critic_target."):]].detach()
            else:
                out[n] = self.clones[official_name(n)].detach()
        return out


# ---------------------------------------------------------------------------------------------------
# Comparison
# ---------------------------------------------------------------------------------------------------
def errors(ours, official) -> Tuple[float, float]:
    a = torch.as_tensor(ours, dtype=torch.float64)
    b = torch.as_tensor(official, dtype=torch.float64)
    if a.shape != b.shape:
        return float("inf"), float("inf")
    d = float((a - b).abs().max()) if a.numel() else 0.0
    return d, d / max(float(b.abs().max()) if b.numel() else 0.0, 1e-12)


def _group(name: str) -> str:
    """encoder.convnet.0.weight -> encoder; critic.q1.2.bias -> critic.q1; alpha.log_alpha -> log_alpha."""
    parts = name.split(".")
    if parts[0] in ("encoder", "actor"):
        return parts[0]
    if parts[0] == "alpha":
        return "log_alpha"
    return ".".join(parts[:2])


def tensor_rows(section: str, k: int, kind: str, ours: Dict, off: Dict, names: Sequence[str], per_tensor: bool,
                off_named_ours: bool = False) -> List[Row]:
    """Rows of the worst tensor per module (or per tensor). `off` is keyed by RL-ViGen's names, or by ours
    with `off_named_ours`."""
    worst: Dict[str, Row] = {}
    for n in names:
        a, b = ours.get(n), off.get(n if off_named_ours else official_name(n))
        if a is None and b is None:
            continue
        ae, re_ = (float("inf"),) * 2 if (a is None or b is None) else errors(a, b)
        key = n if per_tensor else _group(n)
        leaf = "" if per_tensor else n.split(".", 1)[-1]
        row = worst.get(key)
        if row is None:
            worst[key] = Row(section, k, f"{kind}/{key}", ae, re_, leaf)
        else:
            if re_ > row.rel_err:
                row.rel_err, row.worst = re_, leaf
            row.abs_err = max(row.abs_err, ae)
    return list(worst.values())


# our metric -> RL-ViGen's use_tb metric (drq.py:286-289, 323-325, 355)
LOSSES = [("critic_loss", "critic_loss"), ("actor_loss", "actor_loss"), ("actor_logprob", "actor_logprob"),
          ("critic_q1", "critic_q1"), ("critic_target_q", "critic_target_q"), ("batch_reward", "batch_reward")]
NOTE_GRID = ("[G] RL-ViGen's grid_sample output as it is (information): at integer offsets its bilinear weights are "
             "off 0/1 by the fp32 rounding of the grid coordinates; rounded to integers it is our crop (next row)")
NOTE_ADAM = ("[A] Adam's first steps are ~ lr g / (|g| + eps): on entries with |g| near eps=1e-8 it magnifies the "
             "gradients' fp32 rounding (grad row <= 1e-5); RL-ViGen's own Adam stepped with our gradients gives our "
             "parameters (replay row)")
NOTE_INFO = "[I] information: not counted"


def compare_update(section: str, k: int, ours_out: Dict, off_out: Dict, names: Sequence[str], per_tensor: bool,
                   replay: Optional[Dict[str, Tensor]], info: bool) -> List[Row]:
    rows = []
    for view, a, b in zip(("obs", "next_obs"), ours_out["aug"], off_out["aug"]):
        rows.append(Row(section, k, f"aug/{view} grid_sample", *errors(a, b), note=NOTE_GRID))
        rows.append(Row(section, k, f"aug/{view} grid_sample, rounded", *errors(a, b.round())))
    om, mm = off_out["metrics"], ours_out["metrics"]
    for mine, theirs in LOSSES:
        if theirs not in om:
            rows.append(Row(section, k, f"loss/{mine}", float("inf"), float("inf"), "RL-ViGen gave none"))
        else:
            rows.append(Row(section, k, f"loss/{mine}", *errors(float(mm[mine]), om[theirs])))
    trained = [n for n in names if not n.startswith("critic_target.")]
    grad_rows = tensor_rows(section, k, "grad", ours_out["grads"], off_out["grads"], trained, per_tensor)
    rows += grad_rows
    missing = [n for n in trained if n not in ours_out["grads"] or official_name(n) not in off_out["grads"]]
    if missing:
        rows.append(Row(section, k, "grad/recorded", float("inf"), float("inf"), ",".join(missing)))
    param_rows = tensor_rows(section, k, "param", ours_out["params"], off_out["params"], names, per_tensor)
    rows += param_rows
    if replay is not None:
        replay_rows = tensor_rows(section, k, "replay", ours_out["params"], replay, names, per_tensor,
                                  off_named_ours=True)
        rows += replay_rows
        grads_ok = all(r.ok for r in grad_rows)
        by_key = {r.quantity.split("/", 1)[1]: r for r in replay_rows}
        for r in param_rows:
            rep = by_key.get(r.quantity.split("/", 1)[1])
            if not r.ok and grads_ok and rep is not None and rep.ok:
                r.note = NOTE_ADAM
    if info:
        for r in rows:
            r.note = r.note or NOTE_INFO
    return rows


def logprob_grad_rows() -> List[Row]:
    """The actor's only fp32 gap, alone: the gradient of mean(alpha log pi(a~) - w.a~) with respect to mu and
    log_std, through RL-ViGen's SquashedNormal (rsample, then log_prob of the cached sample: 0 - log|det J| +
    Normal.log_prob) and through ours (sample_with_logp: Normal.log_prob - log|det J|), on the same
    (256, 7) inputs and noise; in fp32 and in fp64. Filled in by `run` (it needs the loaded module)."""
    return []


def _logprob_grad(ns, dtype) -> Tuple[float, float]:
    import torch.distributions.normal as normal_mod
    from dreamer_peac.backbones.drq.agent import sample_with_logp
    from dreamer_peac.backbones.drq.nets import squashed_normal
    g = torch.Generator().manual_seed(0)
    mu0 = torch.randn(256, ACT, generator=g, dtype=dtype)
    ls0 = torch.rand(256, ACT, generator=g, dtype=dtype) * 2 - 1
    eps, w = torch.randn(256, ACT, generator=g, dtype=dtype), torch.randn(ACT, generator=g, dtype=dtype)
    grads = []
    for side in ("rlvigen", "ours"):
        mu, ls = mu0.clone().requires_grad_(True), ls0.clone().requires_grad_(True)
        if side == "rlvigen":
            d = ns.drq.SquashedNormal(mu, ls.exp())
            saved = normal_mod._standard_normal
            normal_mod._standard_normal = lambda shape, dtype=None, device=None: eps.clone()
            try:
                a = d.rsample()
            finally:
                normal_mod._standard_normal = saved
            lp = d.log_prob(a).sum(-1, keepdim=True)
        else:
            a, lp = sample_with_logp(squashed_normal(mu, ls.exp()), eps)
        (0.1 * lp - (a * w).sum(-1, keepdim=True)).mean().backward()
        grads.append(torch.cat([mu.grad.flatten(), ls.grad.flatten()]))
    return errors(grads[1], grads[0])


# section -> (ours re-synced to RL-ViGen before each update, RL-ViGen's float64 log_alpha as shipped,
#             its grid_sample output rounded, information only)
SECTIONS = {"stepwise": (True, False, True, False),
            "free-running": (False, False, True, True),
            "float64-alpha": (True, True, True, True),
            "raw-grid_sample": (True, False, False, True)}


def run_section(ns, section: str, s: Sizes, updates: int, seed: int, per_tensor: bool,
                our_extra: Sequence[str] = (), perturb: Optional[Tuple[str, float]] = None,
                progress: bool = False) -> List[Row]:
    """The rows of `updates` consecutive updates (fresh batch and noise each), both agents built from seed.
    stepwise (the counted rows): before each update ours is re-synced to RL-ViGen's parameters and Adam
    states, so every update starts from one state, and the replay rows are computed; RL-ViGen's log_alpha is
    made float32 and its grid_sample output rounded. The information sections change one thing each:
    free-running: no re-sync, the gaps compound over the updates; float64-alpha: RL-ViGen's float64 log_alpha
    as shipped; raw-grid_sample: its encoder reads the unrounded grid_sample output. `our_extra`: config
    overrides for our side only; `perturb` = (our parameter name, delta), added to its first entry after each
    sync: both show that the harness catches a deviation."""
    resync, alpha64, rounded, info = SECTIONS[section]
    rows: List[Row] = []
    torch.manual_seed(seed)
    off_agent = build_official(ns, s)
    if not alpha64:
        float32_temperature(off_agent)
    ours = build_ours(s, our_extra)
    names = list(our_params(ours))
    for k in range(updates):
        if resync or k == 0:
            sync_ours(off_agent, ours)
            if perturb is not None:
                with torch.no_grad():
                    our_params(ours)[perturb[0]].view(-1)[0] += perturb[1]
        replay = Replay(ns, off_agent) if resync else None
        batch, noise = make_batch(s, seed + 100 * k), make_noise(s, seed + 100 * k + 1)
        off_out = run_official(ns, off_agent, batch, noise, step=2 * k, rounded=rounded)
        ours_out = run_ours(ours, batch, noise)
        rep = replay.apply(ours_out["grads"], ours_out["params"]) if replay is not None else None
        rows += compare_update(section, k + 1, ours_out, off_out, names, per_tensor, rep, info)
        if progress:
            print(f"{section}: update {k + 1}/{updates} done", file=sys.stderr, flush=True)
    return rows


def run(official: str, s: Sizes, updates: int = 3, seed: int = 0, per_tensor: bool = False,
        sections: Sequence[str] = tuple(SECTIONS), our_extra: Sequence[str] = (),
        perturb: Optional[Tuple[str, float]] = None, ns=None, progress: bool = False) -> List[Row]:
    ns = ns or load_rlvigen(official)
    rows: List[Row] = []
    with deterministic_cpu(1):
        for sec in sections:
            rows += run_section(ns, sec, s, updates, seed, per_tensor, our_extra, perturb, progress)
            if progress:       # each section's table as soon as it is done
                print_table([r for r in rows if r.section == sec], notes=False)
        for name, dt in (("fp32", torch.float32), ("fp64", torch.float64)):
            rows.append(Row("unit", 0, f"tanh-normal logp grad, {name}", *_logprob_grad(ns, dt), note=NOTE_INFO))
        if progress:
            print_table([r for r in rows if r.section == "unit"], notes=False)
    return rows


def print_table(rows: List[Row], notes: bool = True) -> float:
    seen: List[str] = []
    section = None
    for r in rows:
        if r.section != section:
            section = r.section
            print(f"\n[{section}]")
            print(f"{'upd':>3} {'row':<40} {'max_abs_err':>11} {'max_rel_err':>11}  status")
        if r.note and r.note not in seen:
            seen.append(r.note)
        status = "PASS" if r.ok else "FAIL"
        if r.note:
            status = f"{status.lower()} {r.note.split(']')[0]}]"
        worst = f"  ({r.worst})" if r.worst else ""
        print(f"{r.update:>3} {r.quantity:<40} {r.abs_err:11.2e} {r.rel_err:11.2e}  {status}{worst}")
    if notes:
        print()
        for n in seen:
            print(n)
    counted = [r.rel_err for r in rows if r.counted]
    return max(counted, default=0.0)


def main(argv=None) -> float:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--official", required=True, help="an RL-ViGen checkout or export holding algos/drq.py, utils.py")
    p.add_argument("--size", default="small", choices=["small", "paper"],
                   help="small: width 64, batch 16; paper: width 1024, batch 256 (drq_config.yaml)")
    p.add_argument("--updates", type=int, default=3, help="consecutive updates, fresh batch and noise each")
    p.add_argument("--sections", default=",".join(SECTIONS), help=f"comma-separated among {','.join(SECTIONS)}")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--per-tensor", action="store_true", help="one row per parameter tensor")
    p.add_argument("--smoke", action="store_true", help="width 32, batch 4, one update per section")
    args = p.parse_args(argv)
    s = SIZES["smoke" if args.smoke else args.size]
    updates = 1 if args.smoke else args.updates
    sections = [x for x in args.sections.split(",") if x]
    bad = [x for x in sections if x not in SECTIONS]
    if bad or not sections:
        raise SystemExit(f"--sections: {bad or 'empty'}; choose among {','.join(SECTIONS)}")
    ns = load_rlvigen(args.official)
    print("command: python benchmarks/parity_drq.py " + " ".join(sys.argv[1:] if argv is None else argv))
    print(f"ours: dreamer-peac {our_commit()}  torch {torch.__version__}  cpu: {cpu_name()}")
    print(f"RL-ViGen: {ns.root}  algos/drq.py blob {ns.blobs['drq'][:10]}, utils.py blob {ns.blobs['utils'][:10]}"
          f"{'  placeholders: ' + ', '.join(ns.placeholders) if ns.placeholders else ''}")
    print(f"fp32 CPU, 1 thread, deterministic; width {s.hidden}, batch {s.batch}, obs ({3 * STACK},{SIZE},{SIZE}) "
          f"uint8, {ACT} actions, {updates} update(s) per section; PASS: max_rel_err <= {TOL:g}")
    rows = run(args.official, s, updates, args.seed, args.per_tensor, sections, ns=ns, progress=True)
    print()
    for note in dict.fromkeys(r.note for r in rows if r.note):
        print(note)
    worst = max((r.rel_err for r in rows if r.counted), default=0.0)
    print(f"parity_max_rel_err={worst:.3g}  (counted rows: section stepwise)")
    return worst


if __name__ == "__main__":
    sys.exit(0 if main() <= TOL else 1)

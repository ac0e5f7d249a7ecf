"""Learning checks of the DrQ backbone from pixels on this CPU (`preset=cpu` of configs/drq/preset/).

    python benchmarks/learning_drq.py drq_lift_panda                 # DrQ, Lift, Panda: return vs a random policy
    python benchmarks/learning_drq.py peac_disc_arms                 # PEAC pre-training on Lift: held-out accuracy of q(e | h)

Each study trains through the package's command line (`dreamer_peac.cli.main`); running the same command
again resumes an unfinished run and re-analyses a finished one (`--analyse` never trains). It writes
docs/learning/NAME.csv and NAME.png and prints the verdict, the command, the commit and the machine.

drq_lift_panda: DrQ trains on Lift with Panda alone (phase=train) and is evaluated (mean action, 3 episodes
of 500 steps) every `--eval-every` frames; the random policy (uniform actions in [-1, 1]) is measured on
`--random-episodes` episodes with env seeds never used in training. PASS when the last evaluation's mean
return is above the random policy's by more than twice the standard error of the difference.

peac_disc_arms: PEAC pre-trains reward-free on Lift with Panda, IIWA, Kinova3 (round-robin episodes). For
each snapshot, fresh episodes (env seeds never used in training) on each arm are collected with the
snapshot's exploration policy; every step t >= H gives a history h_t = ((stack_j, a_j), j = t-H .. t-1),
encoded as in training (the encoder on un-augmented 3-frame stacks), and
    acc = mean_t [argmax_e' q(e' | h_t) == e],   R_CE = mean_t [-log q(e | h_t)]    (chance: 1/3, log 3)
PASS when the last snapshot's accuracy is at least 1.5 x chance (0.5).
"""
from __future__ import annotations

import argparse
import functools
import math
import sys
from pathlib import Path
from typing import List

import harness  # noqa: F401  (the repository on sys.path)
from harness.episodes import heldout_accuracy as heldout
from harness.records import (eval_curve, plot_curves as plot, read_jsonl, report as print_report, run_study,
                             train_run, write_csv)

ROOT = harness.REPO
report = functools.partial(print_report, "learning_drq.py")     # report(name, verdict, argv, wall_s, table)

COMMON = ["backbone=drq", "preset=cpu", "train.threads=1", "logger.progress=false", "logger.tensorboard=false",
          "env.suite=robosuite_lift", "train.log_every=2000"]
PANDA = 0


def random_returns(episodes: int, seed: int) -> List[float]:
    """Returns of uniform random actions on Lift / Panda (the env as the DrQ runs build it)."""
    import numpy as np

    from dreamer_peac.config import load_config
    from dreamer_peac.driver import episode_seed
    from dreamer_peac.trainer import env_factory

    cfg = load_config([w for w in COMMON if not w.startswith("train.threads")])
    env = env_factory(cfg, reward_free=False)(PANDA)
    rng = np.random.default_rng(seed)
    out = []
    for k in range(episodes):
        env.reset(seed=episode_seed(seed + 30_000, PANDA, k))
        total, done = 0.0, False
        while not done:
            _, r, term, trunc, _ = env.step(rng.uniform(-1, 1, env.action_space.shape).astype(np.float32))
            total, done = total + float(r), term or trunc
        out.append(total)
    env.close()
    return out


def drq_lift_panda(args, root: Path, docs: Path) -> None:
    import numpy as np

    words = COMMON + ["task=lift", f"env.embodiments={PANDA}", f"env.eval_embodiments={PANDA}",
                      f"train.frames={args.frames}", f"train.eval_every={args.eval_every}",
                      "train.eval_episodes=3", f"train.snapshot_frames=[{args.frames}]"]
    run = root / f"drq_lift_panda-s{args.seed}"
    wall = 0.0 if args.analyse else train_run("train", words + [f"seed={args.seed}"], run)
    curve = eval_curve(run)
    per_ep = {int(r["frame"]): r["returns"] for r in read_jsonl(run / "eval.jsonl")} if (run / "eval.jsonl").exists() else {}
    rand = random_returns(args.random_episodes, args.seed)
    rm, rse = float(np.mean(rand)), float(np.std(rand, ddof=1) / math.sqrt(len(rand)))
    rows = [dict(frame=f, return_mean=r, returns=" ".join(f"{x:.1f}" for x in per_ep.get(f, []))) for f, r in curve]
    rows.append(dict(frame="random", return_mean=rm, returns=" ".join(f"{x:.1f}" for x in rand)))
    write_csv(docs / "drq_lift_panda.csv", rows)
    plot(docs / "drq_lift_panda.png", [("DrQ (eval, mean action)", [f for f, _ in curve], [r for _, r in curve],
                                        dict(color="C0"))],
         "eval return (3 episodes of 500 steps)", "DrQ from 84x84 pixels, Lift, Panda (preset=cpu)",
         (rm, f"random policy {rm:.1f}"))
    verdict = "MISS: no evaluation recorded"
    if curve:
        last = per_ep.get(curve[-1][0], [curve[-1][1]])
        lm = float(np.mean(last))
        lse = float(np.std(last, ddof=1) / math.sqrt(len(last))) if len(last) > 1 else 0.0
        margin = 2 * math.sqrt(lse ** 2 + rse ** 2)
        ok = curve[-1][0] >= args.frames and lm - rm > margin
        verdict = (f"{'PASS' if ok else 'MISS'}: eval return {lm:.1f} (se {lse:.1f}) at {curve[-1][0]} frames vs the "
                   f"random policy's {rm:.1f} (se {rse:.1f}, {len(rand)} episodes); goal: above it by more than "
                   f"2 se of the difference ({margin:.1f})")
    table = "| frame | eval return |\n|---|---|\n" + "".join(f"| {f} | {r:.1f} |\n" for f, r in curve)
    table += f"| random policy | {rm:.1f} |\n"
    report("drq_lift_panda", verdict, sys.argv[1:], wall, table)


def heldout_accuracy(snapshot: Path, episodes: int, seed: int, mode: str = "explore") -> dict:
    """Accuracy and R_CE of the snapshot's q(e | h) on fresh episodes collected with the policy's `mode`; the
    history holds the encoded 3-frame stacks (the encoder on un-augmented stacks, as in training)."""
    import torch

    def encode(agent, stacks):
        return torch.cat([agent.encoder(torch.stack(stacks[i:i + 100])) for i in range(0, len(stacks), 100)])

    return heldout(snapshot, episodes, seed, keep=lambda obs, state: state["frames"][0].clone(), features=encode,
                   mode=mode)


def peac_disc_arms(args, root: Path, docs: Path) -> None:
    snaps = sorted({f for f in (4000, 5000, 6000, 8000, 10_000) if f <= args.frames} | {args.frames})
    words = COMMON + ["method=peac", "task=lift", f"train.frames={args.frames}", f"train.snapshot_frames={snaps}",
                      "train.eval_every=0"]
    run = root / f"peac_disc_arms-s{args.seed}"
    wall = 0.0 if args.analyse else train_run("pretrain", words + [f"seed={args.seed}"], run)
    rows = []
    for f in snaps:
        path = run / "snapshots" / f"{f}.pt"
        if path.exists():
            rows.append(dict(frame=f, **heldout_accuracy(path, args.episodes, args.seed)))
    write_csv(docs / "peac_disc_arms.csv", rows)
    if rows:
        plot(docs / "peac_disc_arms.png", [("held-out accuracy", [r["frame"] for r in rows], [r["acc"] for r in rows],
                                            dict(color="C1"))],
             "accuracy of q(e | h) on fresh episodes", "PEAC on DrQ from pixels, Lift: Panda, IIWA, Kinova3",
             (1 / 3, "chance 1/3"))
    last = rows[-1] if rows else None
    ok = last is not None and last["frame"] >= args.frames and last["acc"] >= 1.5 * last["chance"]
    verdict = (f"{'PASS' if ok else 'MISS'}: held-out accuracy " +
               ", ".join(f"{r['acc']:.3f} at {r['frame']}" for r in rows) +
               " (chance 0.333; goal: at least 1.5 x chance at the last snapshot; updates start at 4000 frames)")
    table = "| frame | accuracy | mean R_CE (log 3 = 1.099) |\n|---|---|---|\n" + "".join(
        f"| {r['frame']} | {r['acc']:.3f} | {r['r_ce']:.3f} |\n" for r in rows)
    report("peac_disc_arms", verdict, sys.argv[1:], wall, table)


def main(argv=None) -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("study", choices=["drq_lift_panda", "peac_disc_arms"])
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--root", default=str(ROOT / "runs" / "learning_drq"))
    p.add_argument("--docs", default=str(ROOT / "docs" / "learning"))
    p.add_argument("--frames", type=int, default=None, help="training frames (16000 / 6000 by study)")
    p.add_argument("--eval-every", type=int, default=2000, help="drq_lift_panda evaluation interval in frames")
    p.add_argument("--random-episodes", type=int, default=6, help="drq_lift_panda random-policy episodes")
    p.add_argument("--episodes", type=int, default=2, help="peac_disc_arms held-out episodes per arm")
    p.add_argument("--analyse", action="store_true", help="only analyse the run folders; never train")
    p.add_argument("--set", nargs="*", default=[], metavar="KEY=VALUE",
                   help="extra overrides for the runs (a smoke test: --set preset=tiny env.episode_frames=50)")
    args = p.parse_args(argv)
    COMMON.extend(args.set)
    if args.frames is None:
        args.frames = 16_000 if args.study == "drq_lift_panda" else 6000
    run_study(globals()[args.study], args, Path(args.root), Path(args.docs))


if __name__ == "__main__":
    main()

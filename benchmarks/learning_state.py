"""Learning studies of the state-based DDPG backbone on this CPU (`preset=cpu` of configs/ddpg/preset/).

    python benchmarks/learning_state.py ddpg_walker_stand --seeds 0,1   # DDPG, walker mass 1.0, stand, 100k frames
    python benchmarks/learning_state.py peac_disc_states                # PEAC pre-training: held-out accuracy of q(e | h)
    python benchmarks/learning_state.py peac_finetune_run --seeds 0,1,2 # PEAC pre-train -> fine-tune run vs DDPG from scratch

Each study trains through the package's command line (`dreamer_peac.cli.main`); running the same
command again resumes an unfinished run and re-analyses a finished one (`--analyse` never trains). It
writes docs/learning/NAME.csv and NAME.png and prints the verdict, the command, the commit and the machine.

Held-out accuracy (peac_disc_states): for each pre-training snapshot, fresh episodes (seeds never used
in training) on each training embodiment e are collected with the snapshot's exploration policy; every
step t >= H gives a history h_t = ((o_j, a_j), j = t-H .. t-1) and

    acc = mean_t [argmax_e' q(e' | h_t) == e],   R_CE = mean_t [-log q(e | h_t)]    (chance: 1/N, log N)
"""
from __future__ import annotations

import argparse
import functools
import sys
from pathlib import Path

import harness  # noqa: F401  (the repository on sys.path)
from harness.episodes import heldout_accuracy as heldout
from harness.records import (eval_curve, plot_curves as plot, report as print_report, run_study, train_run,
                             write_csv)

ROOT = harness.REPO
report = functools.partial(print_report, "learning_state.py")     # report(name, verdict, argv, wall_s, table)

COMMON = ["backbone=ddpg", "preset=cpu", "train.threads=1", "logger.progress=false", "logger.tensorboard=false",
          "suite=walker_mass", "train.log_every=5000"]
STAND_ID = 2          # walker_mass "mass_1.0"
STAND_GOAL = 800.0


# ----------------------------------------------------------------------------------------------
def ddpg_walker_stand(args, root: Path, docs: Path) -> None:
    words = COMMON + ["task=stand", f"env.embodiments={STAND_ID}", f"env.eval_embodiments={STAND_ID}",
                      "train.frames=100000", "train.eval_every=10000", "train.eval_at_start=true"]
    wall, curves = 0.0, {}
    for seed in args.seeds:
        run = root / f"ddpg_walker_stand-s{seed}"
        if not args.analyse:
            wall += train_run("train", words + [f"seed={seed}"], run)
        curves[seed] = eval_curve(run)
    rows = [dict(seed=s, frame=f, return_mean=r) for s, c in curves.items() for f, r in c]
    write_csv(docs / "ddpg_walker_stand.csv", rows)
    plot(docs / "ddpg_walker_stand.png",
         [(f"seed {s}", [f for f, _ in c], [r for _, r in c], dict(color="C0", ls=["-", "--", ":"][i % 3]))
          for i, (s, c) in enumerate(curves.items())],
         "eval return (5 episodes, mean action)", "DDPG from states, walker mass 1.0, stand (preset=cpu)",
         (STAND_GOAL, f"goal {STAND_GOAL:.0f}"))
    at100 = [c[-1][1] for c in curves.values() if c and c[-1][0] >= 100_000]
    ok = len(at100) == len(args.seeds) and min(at100) >= STAND_GOAL
    verdict = (f"{'PASS' if ok else 'MISS'}: return at 100k frames " +
               ", ".join(f"seed {s} {c[-1][1]:.0f}" if c else f"seed {s} -" for s, c in curves.items()) +
               f" (goal >= {STAND_GOAL:.0f} for every seed)")
    table = "| frame | " + " | ".join(f"seed {s}" for s in curves) + " |\n|---|" + "---|" * len(curves) + "\n"
    frames = sorted({f for c in curves.values() for f, _ in c})
    for f in frames:
        table += f"| {f} | " + " | ".join(f"{dict(c).get(f, float('nan')):.0f}" for c in curves.values()) + " |\n"
    report("ddpg_walker_stand", verdict, sys.argv[1:], wall, table)


def heldout_accuracy(snapshot: Path, episodes: int, seed: int, mode: str = "explore") -> dict:
    """Accuracy and R_CE of the snapshot's q(e | h) on fresh episodes collected with the policy's `mode`
    (explore: the pre-training data distribution; random: uniform actions, as in the seed frames); the
    history holds the states o_j (harness/episodes.py)."""
    import numpy as np
    import torch

    return heldout(snapshot, episodes, seed, keep=lambda obs, state: obs["state"].copy(),
                   features=lambda agent, states: torch.as_tensor(np.stack(states)), mode=mode)


def peac_disc_states(args, root: Path, docs: Path) -> None:
    snaps = [f for f in (10_000, 20_000, 30_000, 50_000, 100_000) if f <= args.frames]
    words = COMMON + ["method=peac", f"train.frames={args.frames}", f"train.snapshot_frames={snaps}"]
    run = root / "peac_disc_states"
    wall = 0.0 if args.analyse else train_run("pretrain", words + ["seed=0"], run)
    rows = []
    for f in sorted(set(snaps) | {args.frames}):   # the fixed snapshots and the run's final one
        path = run / "snapshots" / f"{f}.pt"
        if path.exists():
            rows.append(dict(frame=f, **heldout_accuracy(path, args.episodes, 0)))
    write_csv(docs / "peac_disc_states.csv", rows)
    if rows:
        plot(docs / "peac_disc_states.png", [("held-out accuracy", [r["frame"] for r in rows],
                                               [r["acc"] for r in rows], dict(color="C1"))],
             "accuracy of q(e | h) on fresh episodes", "PEAC on DDPG from states, walker_mass (5 masses)",
             (rows[0]["chance"], "chance 0.2"))
    torch_seed_note = "(fresh episodes: env seeds never used in training; the policy's noise is unseeded)"
    print(torch_seed_note)
    last = rows[-1] if rows else None
    ok = last is not None and last["acc"] >= 2 * last["chance"]
    verdict = (f"{'PASS' if ok else 'MISS'}: held-out accuracy " +
               ", ".join(f"{r['acc']:.3f} at {r['frame']}" for r in rows) +
               f" (chance {1 / 5:.1f}; goal: at least twice chance at the last snapshot)")
    table = "| frame | accuracy | mean R_CE (log N = 1.609) |\n|---|---|---|\n" + "".join(
        f"| {r['frame']} | {r['acc']:.3f} | {r['r_ce']:.3f} |\n" for r in rows)
    report("peac_disc_states", verdict, sys.argv[1:], wall, table)


def peac_finetune_run(args, root: Path, docs: Path) -> None:
    pre_frames = args.pretrain_frames
    ft = ["task=run", "train.frames=100000", "train.eval_every=10000", "train.eval_episodes=2"]
    wall, arms = 0.0, {"PEAC fine-tuned": {}, "DDPG from scratch": {}}
    for seed in args.seeds:
        pre = root / f"peac_run_pre-s{seed}"
        if not args.analyse:
            wall += train_run("pretrain", COMMON + ["method=peac", f"train.frames={pre_frames}",
                                                   f"train.snapshot_frames=[{pre_frames}]", f"seed={seed}"], pre)
        ftr, scr = root / f"peac_run_ft-s{seed}", root / f"ddpg_run_scratch-s{seed}"
        if not args.analyse:
            wall += train_run("finetune", [f"snapshot={pre / 'snapshots' / f'{pre_frames}.pt'}", *ft,
                                           "train.threads=1", "logger.progress=false", "logger.tensorboard=false"], ftr)
            wall += train_run("train", COMMON + ft + [f"seed={seed}"], scr)
        arms["PEAC fine-tuned"][seed] = eval_curve(ftr)
        arms["DDPG from scratch"][seed] = eval_curve(scr)
    rows = [dict(arm=a, seed=s, frame=f, return_mean=r) for a, d in arms.items() for s, c in d.items() for f, r in c]
    write_csv(docs / "peac_finetune_run.csv", rows)
    series = []
    for ai, (a, d) in enumerate(arms.items()):
        for si, (s, c) in enumerate(d.items()):
            series.append((f"{a} s{s}", [f for f, _ in c], [r for _, r in c],
                           dict(color=f"C{ai}", ls=["--", ":", "-."][si % 3], lw=0.8, alpha=0.6)))
        frames = sorted(set.intersection(*[{f for f, _ in c} for c in d.values()])) if d else []
        mean = [sum(dict(c)[f] for c in d.values()) / len(d) for f in frames]
        series.append((f"{a} mean", frames, mean, dict(color=f"C{ai}", ls="-", lw=2)))
    plot(docs / "peac_finetune_run.png", series, "eval return, training embodiments",
         "walker_mass run: PEAC pre-trained vs DDPG from scratch (preset=cpu)")
    finals = {a: [c[-1][1] for c in d.values() if c] for a, d in arms.items()}
    verdict = "; ".join(f"{a}: {sum(v) / len(v):.1f} at the last eval ({', '.join(f'{x:.0f}' for x in v)})"
                        for a, v in finals.items() if v)
    report("peac_finetune_run", verdict, sys.argv[1:], wall, "")


def main(argv=None) -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("study", choices=["ddpg_walker_stand", "peac_disc_states", "peac_finetune_run"])
    p.add_argument("--seeds", default="0,1", type=lambda s: [int(x) for x in s.split(",")])
    p.add_argument("--root", default=str(ROOT / "runs" / "learning_state"))
    p.add_argument("--docs", default=str(ROOT / "docs" / "learning"))
    p.add_argument("--episodes", type=int, default=2, help="held-out episodes per embodiment (peac_disc_states)")
    p.add_argument("--frames", type=int, default=30_000, help="peac_disc_states pre-training frames")
    p.add_argument("--pretrain-frames", type=int, default=100_000, help="peac_finetune_run pre-training frames")
    p.add_argument("--analyse", action="store_true", help="only analyse the run folders; never train")
    args = p.parse_args(argv)
    run_study(globals()[args.study], args, Path(args.root), Path(args.docs))


if __name__ == "__main__":
    main()

"""Learning studies of the PPO backbone on the batched A1 env (`backbone=ppo preset=cpu`, 256 envs).

    python benchmarks/learning_ppo.py ppo_run             # plain PPO on run, one failed joint: forward speed
    python benchmarks/learning_ppo.py peac_disc_a1        # PEAC pre-training: held-out accuracy of q(e | h)

Each study trains through the package's command line (`dreamer_peac.cli.main`) into an ordinary run folder
under runs/learning_ppo/; running the same command again resumes an unfinished run (from its last
checkpoint) and re-analyses a finished one; `--analyse` never trains, so a run stopped by hand is analysed
as far as it got. It writes docs/learning/NAME.csv and NAME.png and prints the record (verdict, command,
commit, machine, load average, the process CPU time).

ppo_run: `train backbone=ppo method=ppo task=run` on one embodiment (`--embodiment`, default 0: one failed
joint), evaluated every `--eval-every` frames by the policy's mean action on `--eval-envs` envs restored
to the same start states, for `--eval-steps` control steps (50 Hz). The figure is the mean forward speed

    v = x / (eval_steps * 0.02 s)

where x is each env's forward distance over its first episode within the window (a robot that falls
counts as standing still from then on); goal v >= 0.5 m/s.

peac_disc_a1: `pretrain backbone=ppo method=peac` over the 12 embodiments; for each snapshot, fresh
episodes on a batched env of `--heldout-envs` envs per embodiment whose seed (cfg.seed + 20000) no
training or evaluation env used, stepped `--heldout-steps` control steps with the snapshot's exploration
policy; every step t whose episode already holds H = 24 pairs gives h_t = ((s_j, a_j), j = t-H .. t-1) and

    acc = mean_t [argmax_e' q(e' | h_t) == e],   R_CE = mean_t [-log q(e | h_t)]    (chance 1/12, log 12)
"""
from __future__ import annotations

import argparse
import functools
import os
import sys
import time
from pathlib import Path

import harness  # noqa: F401  (the repository on sys.path)
from harness.machine import load_average
from harness.records import (plot_curves as plot, read_jsonl, report as print_report, run_study, train_run,
                             write_csv)

ROOT = harness.REPO
report = functools.partial(print_report, "learning_ppo.py")     # report(name, verdict, argv, wall_s, table)
DT = 0.02              # one control step: 4 physics steps of 5 ms
SPEED_GOAL = 0.5       # m/s
COMMON = ["backbone=ppo", "suite=a1_disabled", "preset=cpu", "train.threads=1", "logger.progress=false",
          "logger.tensorboard=false", "train.checkpoint_minutes=3"]


def cpu_note(t0_cpu: float, t0_wall: float) -> str:
    """This process's CPU time against its wall time, with the load average now."""
    cpu, wall = time.process_time() - t0_cpu, time.time() - t0_wall
    return (f"this process: {cpu / 60:.1f} min CPU in {wall / 60:.1f} min wall "
            f"({cpu / max(wall, 1e-9):.2f} of a core); load average now {load_average()}")


# ----------------------------------------------------------------------------------------------
def ppo_run(args, root: Path, docs: Path) -> None:
    e = args.embodiment
    words = COMMON + ["method=ppo", "task=run", f"env.embodiments={e}", f"env.eval_embodiments={e}",
                      f"train.frames={args.frames}", f"train.eval_every={args.eval_every}",
                      "train.eval_at_start=true", f"train.eval_episodes={args.eval_envs}",
                      f"ppo.eval_steps={args.eval_steps}", f"train.log_every={args.eval_every}",
                      f"train.snapshot_frames=[{args.frames}]", "seed=0", *args.set]
    run = root / "ppo_run"
    t0c, t0w = time.process_time(), time.time()
    wall = 0.0 if args.analyse else train_run("train", words, run)
    window = args.eval_steps * DT
    evals = [r for r in read_jsonl(run / "eval.jsonl") if r["split"] == "train"]
    rows = [dict(frame=r["frame"], iteration=r["frame"] // (256 * 24), return_mean=r["return_mean"],
                 x_mean=r["x_mean"], speed=r["x_mean"] / window) for r in evals]
    train = {}
    for m in read_jsonl(run / "metrics.jsonl"):
        if "episode/x" in m:
            train[int(m.get("step", m.get("frame", 0)))] = (m.get("episode/x"), m.get("episode/length"),
                                                               m.get("episode/level"))
    write_csv(docs / "ppo_run.csv", rows)
    if rows:
        plot(docs / "ppo_run.png", [("eval forward speed (mean action)", [r["frame"] for r in rows],
                                     [r["speed"] for r in rows], dict(color="C0"))],
             f"mean forward speed over {window:.0f} s (m/s)",
             f"plain PPO, A1-disabled embodiment {e}, run (preset=cpu, 256 envs)", (SPEED_GOAL, "goal 0.5 m/s"))
    last = rows[-1] if rows else None
    ok = last is not None and last["speed"] >= SPEED_GOAL
    verdict = (f"{'PASS' if ok else 'MISS'}: mean forward speed " +
               (f"{last['speed']:.3f} m/s at {last['frame']} frames ({last['iteration']} PPO iterations); best "
                f"{max(r['speed'] for r in rows):.3f}" if last else "-") + f" (goal >= {SPEED_GOAL} m/s)")
    table = ("| frame | iteration | eval return | forward distance (m) | speed (m/s) |\n|---|---|---|---|---|\n" +
             "".join(f"| {r['frame']} | {r['iteration']} | {r['return_mean']:.3f} | {r['x_mean']:.3f} | "
                     f"{r['speed']:.3f} |\n" for r in rows))
    if train:
        table += ("\nTraining episodes (stochastic policy), at the logged frames:\n\n| frame | mean x (m) | "
                  "mean length (steps) | mean level |\n|---|---|---|---|\n" +
                  "".join(f"| {f} | {x:.3f} | {n:.0f} | {lv:.2f} |\n" for f, (x, n, lv) in sorted(train.items())
                          if x is not None and n is not None and lv is not None))
    report("ppo_run", verdict, sys.argv[1:], wall, table)
    print(cpu_note(t0c, t0w))


# ----------------------------------------------------------------------------------------------
def heldout_accuracy(snapshot: Path, envs_per: int, steps: int) -> dict:
    """Accuracy and R_CE of the snapshot's q(e | h) on fresh batched episodes (module doc)."""
    import numpy as np
    import torch

    import envs as E
    from dreamer_peac.backbones.ppo.vec_env import env_spec, make_vector_env
    from dreamer_peac.backbones.registry import make_agent
    from dreamer_peac.checkpoint import load_snapshot
    from dreamer_peac.config import config_from_dict
    from dreamer_peac.methods.peac import r_ce

    state = load_snapshot(str(snapshot), True)
    cfg = config_from_dict(state["config"])
    cfg.train.device = "cpu"
    suite = E.get_suite(cfg.env.suite)
    spec, act_dim = env_spec(cfg)
    agent = make_agent(cfg, spec, act_dim, suite.num_train, torch.device("cpu"))
    agent.load_state_dict(state["agent"])
    ids = list(suite.train_ids)
    env = make_vector_env(cfg, ids, True, int(cfg.seed) + 20_000, num_envs=len(ids) * envs_per)
    H = agent.method.history
    obs = torch.as_tensor(env.reset())
    eids = torch.as_tensor(np.asarray(env.embodiment_ids), dtype=torch.long)
    n = obs.shape[0]
    S, A = [], []
    start = torch.zeros(n, dtype=torch.long)          # the step at which each env's episode began
    hits = ces = count = 0.0
    with torch.no_grad():
        for t in range(steps):
            out, _ = agent.policy({"state": obs}, None, "explore")
            a = out["action"].float()
            S.append(obs.float())
            A.append(a)
            obs_np, _, done, _ = env.step(a.numpy())
            done = torch.as_tensor(np.asarray(done), dtype=torch.bool)
            # s_{t+1} is scored on the pairs t-H+1 .. t when they are all of its episode
            k = t + 1
            ok = (k - start >= H) & ~done
            if k >= H and ok.any():
                his_s = torch.stack(S[k - H:k], 1)[ok]      # (B, H, S)
                his_a = torch.stack(A[k - H:k], 1)[ok]
                logits = agent.method.context(his_s, his_a)
                labels = eids[ok]
                hits += float((logits.argmax(-1) == labels).sum())
                ces += float(r_ce(logits, labels).sum())
                count += int(ok.sum())
            start[done] = k
            obs = torch.as_tensor(obs_np)
    env.close()
    return dict(acc=hits / max(count, 1), r_ce=ces / max(count, 1), histories=int(count),
                chance=1 / len(ids), log_n=float(np.log(len(ids))))


def peac_disc_a1(args, root: Path, docs: Path) -> None:
    per_iter = 256 * 24
    snaps = sorted({f for f in args.snapshots if f <= args.frames} | {args.frames})
    words = COMMON + ["method=peac", f"train.frames={args.frames}", f"train.snapshot_frames={snaps}",
                      "train.eval_every=0", f"train.log_every={per_iter * 5}", "seed=0", *args.set]
    name = "peac_disc_a1" + (f"-{args.tag}" if args.tag else "")
    run = root / name
    t0c, t0w = time.process_time(), time.time()
    wall = 0.0 if args.analyse else train_run("pretrain", words, run)
    rows = []
    for f in snaps:
        path = run / "snapshots" / f"{f}.pt"
        if path.exists():
            rows.append(dict(frame=f, iteration=f // per_iter,
                             **heldout_accuracy(path, args.heldout_envs, args.heldout_steps)))
    train_acc = {int(m.get("step", m.get("frame", 0))): m["method/context_acc"] for m in read_jsonl(run / "metrics.jsonl")
                 if "method/context_acc" in m}
    for r in rows:   # the discriminator's accuracy on its own rollouts at the nearest logged frame before
        before = [f for f in train_acc if f <= r["frame"]]
        r["rollout_acc"] = train_acc[max(before)] if before else float("nan")
    write_csv(docs / f"{name}.csv", rows)
    if rows:
        plot(docs / f"{name}.png", [("held-out accuracy", [r["frame"] for r in rows],
                                           [r["acc"] for r in rows], dict(color="C1")),
                                          ("on its rollouts (training; the logged mean before)", [r["frame"] for r in rows],
                                           [r["rollout_acc"] for r in rows], dict(color="C2", ls="--"))],
             "accuracy of q(e | h)", "PEAC on PPO, A1-disabled (12 failed joints), preset=cpu" + (f"\n{' '.join(args.set)}" if args.set else ""),
             (2 / 12, "2 x chance"))
    last = rows[-1] if rows else None
    ok = last is not None and last["acc"] >= 2 * last["chance"]
    verdict = (f"{'PASS' if ok else 'MISS'}: held-out accuracy " +
               ", ".join(f"{r['acc']:.3f} at {r['frame']}" for r in rows) +
               f" (chance {1 / 12:.3f}; goal: at least twice chance, {2 / 12:.3f}, at the last snapshot)")
    table = ("| frame | PPO iterations | held-out accuracy | held-out R_CE (log 12 = 2.485) | histories | "
             "accuracy on its rollouts |\n|---|---|---|---|---|---|\n" +
             "".join(f"| {r['frame']} | {r['iteration']} | {r['acc']:.3f} | {r['r_ce']:.3f} | {r['histories']} | "
                     f"{r['rollout_acc']:.3f} |\n" for r in rows))
    report(name, verdict, sys.argv[1:], wall, table)
    print(cpu_note(t0c, t0w))


def main(argv=None) -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("study", choices=["ppo_run", "peac_disc_a1"])
    p.add_argument("--root", default=str(ROOT / "runs" / "learning_ppo"))
    p.add_argument("--docs", default=str(ROOT / "docs" / "learning"))
    p.add_argument("--frames", type=int, default=None,
                   help="training frames (ppo_run: 20M; peac_disc_a1: 61440 = 10 iterations of 256 x 24)")
    p.add_argument("--embodiment", type=int, default=0, help="ppo_run: the embodiment (a failed joint)")
    p.add_argument("--eval-every", type=int, default=30_720, help="ppo_run: frames between evaluations")
    p.add_argument("--eval-envs", type=int, default=8, help="ppo_run: evaluation envs")
    p.add_argument("--eval-steps", type=int, default=500, help="ppo_run: evaluation window, control steps")
    p.add_argument("--snapshots", default="12288,30720", type=lambda s: [int(x) for x in s.split(",") if x],
                   help="peac_disc_a1: snapshot frames besides the last")
    p.add_argument("--heldout-envs", type=int, default=4, help="peac_disc_a1: held-out envs per embodiment")
    p.add_argument("--heldout-steps", type=int, default=150, help="peac_disc_a1: held-out control steps")
    p.add_argument("--set", nargs="*", default=[], help="extra key=value overrides for the training run")
    p.add_argument("--tag", default="", help="peac_disc_a1: a variant's name (its run folder and curve "
                                             "get -TAG), e.g. with --set overrides")
    p.add_argument("--analyse", action="store_true", help="only analyse the run folders; never train")
    args = p.parse_args(argv)
    if args.frames is None:
        args.frames = 20_000_000 if args.study == "ppo_run" else 61_440
    run_study(globals()[args.study], args, Path(args.root), Path(args.docs))


if __name__ == "__main__":
    main()

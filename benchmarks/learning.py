"""Learning studies from 64x64 pixels on this CPU: one named study per call.

    python benchmarks/learning.py dreamer_walker_stand     # plain DreamerV2, walker mass 1.0, stand, 100k frames
    python benchmarks/learning.py peac_disc_pixels         # PEAC-LBS pre-training: held-out discriminator accuracy
    python benchmarks/learning.py pretrain_helps           # PEAC-LBS pre-train -> fine-tune stand vs from scratch

Each study trains through the package's own command line (`dreamer_peac.cli.main`, the one training
loop), writes its curve as docs/learning/NAME.csv and NAME.png, prints one verdict line and appends
a section to docs/results.md with the command, the config, the wall-clock and the machine.

Running the same command again resumes an unfinished run (the trainer's resume) or, for a finished
one, only re-analyses it; `--analyse` never trains (a run still in progress is reported as PARTIAL).
The wall-clock reported is the sum of the training sessions recorded in RUN/study_time.json (each
session that ends appends its own seconds; a killed session's time is not counted).

Held-out discriminator accuracy (peac_disc_pixels): for every pre-training snapshot, fresh episodes
(seeds never used in training, so not in replay) on each training embodiment e are collected with the
snapshot's own policy; agent.observe gives the posterior features h_t, s_t of each episode and

    acc = mean_t [argmax_e' q(e' | h_t, s_t) == e],   R_CE = mean_t [-log q(e | h_t, s_t)]

(R_CE without the constant log(1/N), as the official code computes it; chance accuracy is 1/N).
"""
from __future__ import annotations

import argparse
import csv
import json
import os
import platform
import shlex
import sys
import time
from pathlib import Path
from typing import Dict, List, Sequence

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

# Shared by every study: the CPU model size, one torch thread (see configs/preset/cpu.yaml), no
# TensorBoard or progress bar (a log file is the output), no snapshots unless a study asks.
# env.shadowsize=512: the software-rendered (EGL/llvmpipe, no GPU) 64x64 frame cost 25.7 CPU ms per agent
# step with the model's own shadow map and 16.9 ms at 512 (measured 2026-12-16 on this machine); the
# env is ~1/4 of a study's CPU time, so this saves ~10 CPU minutes per 100k frames. Shadows stay on.
COMMON = ["preset=cpu", "train.threads=1", "logger.progress=false", "logger.tensorboard=false",
          "suite=walker_mass", "train.replay_capacity=200000", "train.log_every=2000", "env.shadowsize=512"]

# The update schedule of the stand studies: one update of batch 8x50 per 15 frames. At a fixed CPU budget
# (an update's cost is ~linear in its batch here: 1021 ms at 16x50, 571 ms at 8x50, preset=cpu, bf16, one
# thread, idle machine, 2026-12-16) this gives twice the updates of 16x50 every 30 frames, the schedule of
# the first dreamer_walker_stand run, whose actor stalled at ~250 (a sitting pose) from 30k to 70k frames
# with ~2300 updates. The paper's ratio (every 10 frames at 16x50) would need ~3 h of one core per 100k.
STAND_SCHEDULE = ["train.batch_size=8", "train.train_every=15"]

STAND_ID = 2          # walker_mass embodiment "mass_1.0" (envs/registry.py: ids 0-4 train 0.2..1.8)
RANDOM_STAND = 135.0  # uniform random actions, 1000-frame episode of stand (issue 10)


# ----------------------------------------------------------------------------------------------
# Helpers
# ----------------------------------------------------------------------------------------------
def read_jsonl(path: Path) -> List[dict]:
    if not path.exists():
        return []
    return [json.loads(l) for l in path.read_text().splitlines() if l.strip()]


def machine() -> str:
    import torch

    cpu = platform.processor() or "?"
    try:
        for line in open("/proc/cpuinfo"):
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    load = " ".join(open("/proc/loadavg").read().split()[:3]) if os.path.exists("/proc/loadavg") else "?"
    return f"nproc={os.cpu_count()}, CPU {cpu}, torch {torch.__version__}, load average at the end {load}"


def git_commit() -> str:
    import subprocess

    try:
        out = subprocess.run(["git", "rev-parse", "--short", "HEAD"], cwd=ROOT, capture_output=True, text=True)
        return out.stdout.strip() or "(not a git checkout)"
    except OSError:
        return "(git not available)"


def time_of(run: Path) -> float:
    """Training wall-clock of a run folder: the recorded sessions of a finished run, else (a run still in
    progress, analysed with --analyse) the time since its run.log began."""
    stamp = run / "study_time.json"
    if stamp.exists():
        return float(sum(s["seconds"] for s in json.loads(stamp.read_text())))
    log = run / "run.log"
    if log.exists() and log.read_text().startswith("["):
        first = log.read_text()[1:20]
        return time.time() - time.mktime(time.strptime(first, "%Y-%m-%d %H:%M:%S"))
    return float("nan")


def finished(run: Path) -> bool:
    return (run / "DONE").exists()


def train_run(phase: str, words: Sequence[str], run_dir: Path) -> float:
    """One run through the CLI (resumes when the folder holds a checkpoint); returns the total training
    wall-clock of this run folder over all sessions (RUN/study_time.json)."""
    from dreamer_peac.cli import main as cli_main

    stamp = run_dir / "study_time.json"
    done = (run_dir / "DONE").exists()
    if not done:
        t0 = time.time()
        rc = cli_main([phase, *words, f"run_dir={run_dir}"])
        if rc != 0:
            raise SystemExit(f"{phase} run in {run_dir} failed with status {rc}")
        sessions = json.loads(stamp.read_text()) if stamp.exists() else []
        sessions.append(dict(start=time.strftime("%Y-%m-%d %H:%M:%S", time.localtime(t0)), seconds=time.time() - t0))
        stamp.write_text(json.dumps(sessions, indent=1))
        (run_dir / "DONE").write_text("")
    sessions = json.loads(stamp.read_text()) if stamp.exists() else []
    return float(sum(s["seconds"] for s in sessions))


def write_csv(path: Path, rows: List[dict]) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    keys: List[str] = []
    for r in rows:
        keys += [k for k in r if k not in keys]
    with open(path, "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=keys)
        w.writeheader()
        w.writerows(rows)


def plot(path: Path, panels: List[dict], title: str) -> None:
    """panels: [{"ylabel", "series": [(label, xs, ys)], "hline": (y, label) or None}]"""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, len(panels), figsize=(5.5 * len(panels), 3.8), squeeze=False)
    for ax, p in zip(axes[0], panels):
        for label, xs, ys in p["series"]:
            ax.plot(xs, ys, marker="o", ms=3, label=label)
        for y, label in p.get("hlines", []):
            ax.axhline(y, ls="--", lw=1, color="grey")
            ax.text(ax.get_xlim()[0], y, f" {label}", va="bottom", fontsize=8, color="grey")
        ax.set_xlabel("env frames")
        ax.set_ylabel(p["ylabel"])
        ax.grid(alpha=0.3)
        if len(p["series"]) > 1:
            ax.legend(fontsize=8)
    fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)


def metric_rows(metrics: List[dict], keys: Sequence[str]) -> Dict[int, dict]:
    """metrics.jsonl records -> {step: {key: value}} for the keys present."""
    out: Dict[int, dict] = {}
    for m in metrics:
        vals = {k: m[k] for k in keys if k in m and isinstance(m[k], (int, float))}
        if vals:
            out.setdefault(int(m["step"]), {}).update(vals)
    return out


def append_results(docs: Path, name: str, verdict: str, command: str, words: Sequence[str], wall_s: float,
                   body: str, partial: bool = False) -> None:
    path = docs / "results.md"
    if not path.exists():
        path.write_text("# Learning results\n\nWritten by `benchmarks/learning.py NAME` (one section per run of a "
                        "study; newest last). Curves: `docs/learning/NAME.csv` and `.png`.\n")
    state = " - PARTIAL: the run was still in progress" if partial else ""
    text = (f"\n## {name} ({time.strftime('%Y-%m-%d %H:%M')}){state}\n\n"
            f"**Verdict:** {verdict}\n\n"
            f"- command: `{command}` (code at commit {git_commit()})\n"
            f"- config overrides: `{' '.join(words)}`\n"
            f"- training wall-clock: {wall_s / 60:.1f} min{' so far' if partial else ''}\n"
            f"- machine: {machine()}\n"
            f"- curve: [docs/learning/{name}.csv](learning/{name}.csv), ![{name}](learning/{name}.png)\n\n"
            f"{body.rstrip()}\n")
    with open(path, "a") as f:
        f.write(text)


def diagnosis(metrics: List[dict]) -> str:
    """A table of the training signals that explain a curve (entropy, imagined return, losses)."""
    keys = ["actor_entropy", "imag_return", "image_nll", "reward_nll", "kl", "critic_loss", "fps"]
    rows = metric_rows(metrics, keys)
    if not rows:
        return ""
    present = [k for k in keys if any(k in r for r in rows.values())]
    lines = ["| frames | " + " | ".join(present) + " |", "|---" * (len(present) + 1) + "|"]
    steps = sorted(rows)
    pick = steps[:: max(1, len(steps) // 10)] + ([steps[-1]] if steps[-1] not in steps[:: max(1, len(steps) // 10)] else [])
    for s in pick:
        lines.append(f"| {s} | " + " | ".join(f"{rows[s][k]:.4g}" if k in rows[s] else "" for k in present) + " |")
    return "Training signals (metrics.jsonl, means over each log interval):\n\n" + "\n".join(lines) + "\n"


# ----------------------------------------------------------------------------------------------
# Studies
# ----------------------------------------------------------------------------------------------
def dreamer_walker_stand(args) -> str:
    run = args.runs / "dreamer_walker_stand"
    words = [*COMMON, "task=stand", f"embodiments={STAND_ID}", f"env.eval_embodiments={STAND_ID}",
             "train.frames=100000", "train.eval_every=10000", "train.eval_episodes=5", *STAND_SCHEDULE,
             "train.snapshot_frames=[]", f"seed={args.seed}", *args.set]
    wall = train_run("train", words, run) if not args.analyse else time_of(run)
    evals = read_jsonl(run / "eval.jsonl")
    by_frame: Dict[int, List[float]] = {}
    for r in evals:
        by_frame.setdefault(int(r["frame"]), []).extend(float(x) for x in r["returns"])
    frames = sorted(by_frame)
    import numpy as np

    means = [float(np.mean(by_frame[f])) for f in frames]
    stds = [float(np.std(by_frame[f])) for f in frames]
    rows = [dict(frame=f, return_mean=m, return_std=s, episodes=len(by_frame[f])) for f, m, s in zip(frames, means, stds)]
    metrics = read_jsonl(run / "metrics.jsonl")
    ent = metric_rows(metrics, ["actor_entropy", "imag_return", "image_nll"])
    write_csv(args.docs / "learning" / "dreamer_walker_stand.csv", rows)
    es = sorted(ent)
    plot(args.docs / "learning" / "dreamer_walker_stand.png", [
        dict(ylabel="eval return (mass 1.0, stand)", series=[("DreamerV2, preset=cpu", frames, means)],
             hlines=[(600, "goal 600"), (RANDOM_STAND, "random ~135")]),
        dict(ylabel="actor entropy", series=[("actor_entropy", [s for s in es if "actor_entropy" in ent[s]],
                                              [ent[s]["actor_entropy"] for s in es if "actor_entropy" in ent[s]])]),
    ], "dreamer_walker_stand: plain DreamerV2 from 64x64 pixels, walker mass 1.0")
    final = means[-1] if means else float("nan")
    ok = bool(frames) and frames[-1] >= 100000 and final >= 600
    verdict = (f"{'PASS' if ok else 'MISS'}: mean eval return {final:.0f} at {frames[-1] if frames else 0} frames "
               f"(goal >= 600; random ~{RANDOM_STAND:.0f}); curve " + ", ".join(f"{f // 1000}k:{m:.0f}" for f, m in zip(frames, means)))
    table = "| frames | mean return | std | episodes |\n|---|---|---|---|\n" + "\n".join(
        f"| {r['frame']} | {r['return_mean']:.1f} | {r['return_std']:.1f} | {r['episodes']} |" for r in rows)
    partial = not finished(run)
    if partial:
        verdict = "PARTIAL (run in progress, not a result): " + verdict
    append_results(args.docs, "dreamer_walker_stand", verdict, args.command, words, wall,
                   table + "\n\n" + diagnosis(metrics), partial)
    return verdict


def heldout_discriminator(snapshot: Path, episodes: int, max_steps: int, seed: int) -> dict:
    """Held-out accuracy and mean R_CE of a PEAC snapshot's discriminator on fresh episodes (module doc)."""
    import numpy as np
    import torch

    from dreamer_peac.analysis.snapshot_eval import load_agent
    from dreamer_peac.analysis.tsne import collect_features
    from dreamer_peac.driver import acting_threads
    from dreamer_peac.methods.peac import r_ce

    agent, cfg, suite, make_env, device, state = load_agent(str(snapshot))
    ids = list(suite.train_ids)
    with acting_threads(device):
        feats, labels, _ = collect_features(agent, lambda eid, s: make_env(eid), ids, episodes, max_steps,
                                            False, device, seed=seed)
    with torch.no_grad():
        logits = agent.method.disc(torch.as_tensor(feats, device=device)).float()   # (P, N)
        lab = torch.as_tensor(labels, device=device).long()                         # (P,)
        hit = (logits.argmax(-1) == lab).float().cpu().numpy()
        rce = r_ce(logits, lab).cpu().numpy()
    per = {int(e): float(hit[labels == e].mean()) for e in ids}
    return dict(frame=int(state.get("frame", 0)), acc=float(hit.mean()), r_ce=float(rce.mean()), points=int(len(hit)),
                chance=1.0 / len(ids), **{f"acc_e{e}": a for e, a in per.items()})


def peac_disc_pixels(args) -> str:
    run = args.runs / "peac_disc_pixels"
    words = [*COMMON, "method=peac_lbs", "train.frames=30000", "train.train_every=30",
             "train.snapshot_frames=[4000,10000,20000]", f"seed={args.seed}", *args.set]
    wall = train_run("pretrain", words, run) if not args.analyse else time_of(run)
    out = run / "heldout.jsonl"
    done = {r["frame"] for r in read_jsonl(out)}
    t0 = time.time()
    for snap in sorted((run / "snapshots").glob("*.pt"), key=lambda p: int(p.stem)):
        if int(snap.stem) in done:
            continue
        rec = heldout_discriminator(snap, episodes=2, max_steps=250, seed=777_000 + args.seed)
        with open(out, "a") as f:
            f.write(json.dumps(rec) + "\n")
    eval_s = time.time() - t0
    rows = sorted(read_jsonl(out), key=lambda r: r["frame"])
    metrics = read_jsonl(run / "metrics.jsonl")
    train_acc = metric_rows(metrics, ["disc_acc", "disc_ce"])
    ts = sorted(train_acc)
    write_csv(args.docs / "learning" / "peac_disc_pixels.csv", rows)
    plot(args.docs / "learning" / "peac_disc_pixels.png", [
        dict(ylabel="discriminator accuracy (5 masses)",
             series=[("held-out episodes", [r["frame"] for r in rows], [r["acc"] for r in rows]),
                     ("training batches", [s for s in ts if "disc_acc" in train_acc[s]],
                      [train_acc[s]["disc_acc"] for s in ts if "disc_acc" in train_acc[s]])],
             hlines=[(0.2, "chance 0.2")]),
        dict(ylabel="mean R_CE = -log q(e|h,s) (held-out)",
             series=[("held-out", [r["frame"] for r in rows], [r["r_ce"] for r in rows])],
             hlines=[(float(__import__("math").log(5)), "log 5 (uniform q)")]),
    ], "peac_disc_pixels: PEAC-LBS pre-training from 64x64 pixels on walker_mass (5 training masses)")
    last = rows[-1] if rows else dict(frame=0, acc=float("nan"), r_ce=float("nan"))
    ok = bool(rows) and last["acc"] >= 0.3
    verdict = (f"{'PASS' if ok else 'MISS'}: held-out discriminator accuracy {last['acc']:.3f} at {last['frame']} frames "
               f"(chance 0.2; 'clearly above' taken as >= 0.3), mean R_CE {last['r_ce']:.3f} (log 5 = 1.609); "
               "curve " + ", ".join(f"{r['frame'] // 1000}k:{r['acc']:.2f}" for r in rows))
    ids = sorted(int(k[5:]) for k in (rows[-1] if rows else {}) if k.startswith("acc_e"))
    head = "| frames | held-out acc | mean R_CE | " + " | ".join(f"acc e{e}" for e in ids) + " | points |"
    table = "\n".join([head, "|---" * (4 + len(ids)) + "|"] + [
        f"| {r['frame']} | {r['acc']:.3f} | {r['r_ce']:.3f} | " + " | ".join(f"{r[f'acc_e{e}']:.2f}" for e in ids)
        + f" | {r['points']} |" for r in rows])
    body = (table + f"\n\nHeld-out: 2 fresh episodes of 500 frames per training mass (env seeds 777000+, never used "
            f"by the trainer's SeedSequence seeds), the snapshot's eval policy; held-out evaluation took {eval_s / 60:.1f} "
            "min this session.\n\n" + diagnosis(metrics))
    partial = not finished(run)
    if partial:
        verdict = "PARTIAL (run in progress, not a result): " + verdict
    append_results(args.docs, "peac_disc_pixels", verdict, args.command, words, wall, body, partial)
    return verdict


def eval_curve(run: Path) -> Dict[int, float]:
    """eval.jsonl -> {frame: mean return over all embodiments and episodes}."""
    import numpy as np

    by: Dict[int, List[float]] = {}
    for r in read_jsonl(run / "eval.jsonl"):
        by.setdefault(int(r["frame"]), []).extend(float(x) for x in r["returns"])
    return {f: float(np.mean(v)) for f, v in sorted(by.items())}


def pretrain_helps(args) -> str:
    """Fine-tune the peac_disc_pixels pre-training (its final snapshot) on stand for 20k frames, against
    plain DreamerV2 from scratch for 20k frames with the same seed, env and schedule. Each --seed has its own
    pair of run folders; the analysis reports every seed present and the means over seeds."""
    import numpy as np

    pre = args.runs / "peac_disc_pixels"
    snaps = sorted((pre / "snapshots").glob("*.pt"), key=lambda p: int(p.stem)) if (pre / "DONE").exists() else []
    if not snaps:
        raise SystemExit(f"pretrain_helps fine-tunes the peac_disc_pixels pre-training: run "
                         f"`python benchmarks/learning.py peac_disc_pixels` first (no finished run in {pre})")
    snap = snaps[-1]
    sched = [*COMMON, "task=stand", "env.embodiments=train", f"env.eval_embodiments={STAND_ID}",
             "train.frames=20000", "train.eval_every=5000", "train.eval_episodes=3", *STAND_SCHEDULE,
             "train.snapshot_frames=[]", f"seed={args.seed}", *args.set]
    ft_words = [*sched, f"snapshot={snap}"]
    sc_words = [*sched, "method=dreamer"]
    ft_run, sc_run = (args.runs / f"pretrain_helps_finetune_s{args.seed}", args.runs / f"pretrain_helps_scratch_s{args.seed}")
    if not args.analyse:
        train_run("finetune", ft_words, ft_run)
        train_run("train", sc_words, sc_run)
    # Every seed with both runs finished (or, with --analyse, started) goes into the table and the means.
    seeds = sorted(int(d.name.rsplit("_s", 1)[1]) for d in args.runs.glob("pretrain_helps_finetune_s*")
                   if (args.runs / d.name.replace("finetune", "scratch")).exists())
    ft = {s: eval_curve(args.runs / f"pretrain_helps_finetune_s{s}") for s in seeds}
    sc = {s: eval_curve(args.runs / f"pretrain_helps_scratch_s{s}") for s in seeds}
    walls = {s: (time_of(args.runs / f"pretrain_helps_finetune_s{s}"), time_of(args.runs / f"pretrain_helps_scratch_s{s}"))
             for s in seeds}
    partial = not all(finished(args.runs / f"pretrain_helps_{k}_s{s}") for s in seeds for k in ("finetune", "scratch"))
    frames = sorted({f for s in seeds for f in (*ft[s], *sc[s])})

    def mean_at(curves, f):
        vals = [c[f] for c in curves.values() if f in c]
        return (float(np.mean(vals)), len(vals)) if vals else (float("nan"), 0)

    rows = []
    for f in frames:
        r = dict(frame=f)
        for s in seeds:
            r[f"finetune_s{s}"], r[f"scratch_s{s}"] = ft[s].get(f, ""), sc[s].get(f, "")
        r["finetune_mean"], r["finetune_seeds"] = mean_at(ft, f)
        r["scratch_mean"], r["scratch_seeds"] = mean_at(sc, f)
        rows.append(r)
    write_csv(args.docs / "learning" / "pretrain_helps.csv", rows)
    series = []
    for s in seeds:
        series.append((f"fine-tuned, seed {s}", list(ft[s]), list(ft[s].values())))
        series.append((f"scratch, seed {s}", list(sc[s]), list(sc[s].values())))
    plot(args.docs / "learning" / "pretrain_helps.png", [
        dict(ylabel="eval return (mass 1.0, stand)", series=series, hlines=[(RANDOM_STAND, "random ~135")])],
        f"pretrain_helps: PEAC-LBS pre-trained {int(snap.stem) // 1000}k frames then fine-tuned, vs DreamerV2 "
        f"from scratch; walker_mass stand, 20k frames, seeds {seeds}")
    last = max(frames) if frames else 0
    f_m, f_n = mean_at(ft, last)
    s_m, s_n = mean_at(sc, last)
    per_seed = ", ".join(f"seed {s}: {ft[s].get(last, float('nan')):.0f} vs {sc[s].get(last, float('nan')):.0f}" for s in seeds)
    verdict = (f"at {last} frames fine-tuned {f_m:.0f} (mean of {f_n} seeds) vs scratch {s_m:.0f} ({s_n} seeds), mass 1.0 "
               f"stand, pre-training {int(snap.stem)} frames: fine-tuned {'above' if f_m > s_m else 'not above'} scratch "
               f"({per_seed}; 3 eval episodes per point, {len(seeds)} seed(s): no significance claimed)")
    if partial:
        verdict = "PARTIAL (a run in progress, not a result): " + verdict

    def fmt(v):
        return "" if v == "" else f"{v:.1f}"

    cols = [k for s in seeds for k in (f"finetune_s{s}", f"scratch_s{s}")] + ["finetune_mean", "scratch_mean"]
    table = ("| frames | " + " | ".join(cols) + " |\n" + "|---" * (len(cols) + 1) + "|\n" + "\n".join(
        f"| {r['frame']} | " + " | ".join(fmt(r[k]) for k in cols) + " |" for r in rows))
    body = (table + f"\n\nSnapshot: {snap} (the peac_disc_pixels run, seed 0; every fine-tuning seed starts from it). "
            + "Wall-clock per seed (fine-tune, scratch): "
            + ", ".join(f"seed {s}: {w[0] / 60:.1f} + {w[1] / 60:.1f} min" for s, w in walls.items())
            + f". Fine-tuning command words (seed {args.seed}): `{' '.join(ft_words)}`; scratch: `{' '.join(sc_words)}`.\n")
    wall = sum(a + b for a, b in walls.values())
    append_results(args.docs, "pretrain_helps", verdict, args.command, sc_words, wall, body, partial)
    return verdict


STUDIES = {"dreamer_walker_stand": dreamer_walker_stand, "peac_disc_pixels": peac_disc_pixels,
           "pretrain_helps": pretrain_helps}


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("name", choices=sorted(STUDIES))
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--runs", type=Path, default=ROOT / "runs" / "learning", help="run folders (default runs/learning)")
    p.add_argument("--docs", type=Path, default=ROOT / "docs", help="where results.md and learning/ go")
    p.add_argument("--analyse", action="store_true", help="only analyse the existing run folders")
    p.add_argument("--set", nargs="*", default=[], metavar="KEY=VALUE",
                   help="config overrides applied last to every run of the study (e.g. a quick smoke run); "
                        "they are listed in the results section")
    args = p.parse_args(argv)
    args.command = "python benchmarks/learning.py " + " ".join(shlex.quote(a) for a in (argv or sys.argv[1:]))
    args.runs, args.docs = args.runs.resolve(), args.docs.resolve()
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    verdict = STUDIES[args.name](args)
    print(verdict)
    return 0


if __name__ == "__main__":
    sys.exit(main())
